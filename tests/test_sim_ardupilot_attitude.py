"""ArduCopter's body-rate input path (sim_bridge.ardupilot_attitude), against ArduPilot's own rules."""

from __future__ import annotations

import math

import pytest

from sim_bridge.ardupilot_attitude import (
    ArduCopterRateInput,
    RateInputParams,
    input_shaping_ang_vel,
    sqrt_controller,
    thrust_heading_errors,
)


def _quat_euler(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def test_sqrt_controller_is_p_inside_its_band_square_root_beyond_and_never_overshoots_a_step() -> None:
    p, lim, dt = 4.5, 9.6, 0.0025
    band = lim / p**2
    assert sqrt_controller(0.5 * band, p, lim, dt) == pytest.approx(p * 0.5 * band)
    # beyond the band: sqrt(2·lim·(e − band/2)), continuous at the edge
    e = 3.0 * band
    assert sqrt_controller(e, p, lim, dt) == pytest.approx(math.sqrt(2 * lim * (e - band / 2)))
    assert sqrt_controller(band * (1 + 1e-9), p, lim, dt) == pytest.approx(p * band, rel=1e-6)
    assert sqrt_controller(-e, p, lim, dt) == pytest.approx(-sqrt_controller(e, p, lim, dt))
    # no limit: plain P; no P: pure square root; and the correction never exceeds |e|/dt
    assert sqrt_controller(e, p, 0.0, dt) == pytest.approx(p * e)
    assert sqrt_controller(e, 0.0, lim, dt) == pytest.approx(math.sqrt(2 * lim * e))
    assert sqrt_controller(1e-6, 1000.0, 0.0, dt) == pytest.approx(1e-6 / dt)


def test_rate_input_is_slewed_at_the_acceleration_limit_and_a_time_constant_rounds_it() -> None:
    accel, dt = math.radians(1100.0), 0.001   # ATC_ACCEL_R_MAX 110000 cdeg/s²
    w, steps = 0.0, 0
    while w < 0.5:
        w = input_shaping_ang_vel(w, 0.5, accel, dt, 0.0)
        steps += 1
    assert steps == math.ceil(0.5 / (accel * dt) - 1e-9)   # a ramp at 19.2 rad/s², then held
    assert input_shaping_ang_vel(0.0, 0.5, 0.0, dt, 0.0) == 0.5   # 0: no limit
    # with a rate time constant the first step moves dt/tc of the way (sqrt controller, linear part)
    assert input_shaping_ang_vel(0.0, 0.5, 0.0, dt, 0.1) == pytest.approx(0.5 * dt / 0.1)


def test_attitude_errors_are_the_body_frame_rotation_to_the_target() -> None:
    level = _quat_euler(0.0, 0.0, 0.3)
    (ex, ey, ez), tilt = thrust_heading_errors(_quat_euler(0.02, 0.0, 0.3), level)
    assert ex == pytest.approx(0.02, rel=1e-3) and abs(ey) < 1e-6 and abs(ez) < 1e-4
    assert tilt == pytest.approx(0.02, rel=1e-3)
    (ex, ey, ez), tilt = thrust_heading_errors(_quat_euler(0.0, -0.03, 0.3), level)
    assert ey == pytest.approx(-0.03, rel=1e-3) and abs(ex) < 1e-6
    (ex, ey, ez), tilt = thrust_heading_errors(_quat_euler(0.0, 0.0, 0.35), level)
    assert ez == pytest.approx(0.05, rel=1e-6) and abs(ex) < 1e-9 and tilt == pytest.approx(0.0, abs=1e-7)


def _roll_step(params: RateInputParams, inner_gain: float, rate: float, seconds: float) -> tuple[float, float]:
    """A roll-rate input ``rate`` (rad/s) held for ``seconds`` through the path and a first-order inner
    loop of ``inner_gain`` (1/s); returns (body roll angle, body roll rate) at the end."""
    dt = 0.001
    path = ArduCopterRateInput(params, dt)
    path.reset((1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    roll = p = 0.0
    for _ in range(round(seconds / dt)):
        target = path.update((rate, 0.0, 0.0), _quat_euler(roll, 0.0, 0.0), (p, 0.0, 0.0))
        p += inner_gain * (target[0] - p) * dt
        roll += p * dt
    return roll, p


def test_the_angle_loop_takes_back_what_the_rate_loop_lags_by() -> None:
    rate, seconds = 0.2, 1.5
    # A bare first-order loop of 20 1/s lags the integral of its input by 1/20 s for good.
    bare_lag = 1.0 / 20.0
    roll, p = _roll_step(RateInputParams(), 20.0, rate, seconds)
    lag = seconds - roll / rate
    # ArduCopter integrates the input into its attitude target: the vehicle catches up with it
    # (the only lag left is the acceleration-limited start, rate / (2·ATC_ACCEL_R_MAX) ≈ 5 ms).
    assert lag < 0.2 * bare_lag
    assert lag == pytest.approx(rate / (2 * math.radians(1100.0)), abs=0.002)
    assert p == pytest.approx(rate, rel=0.01)


def test_without_rate_feedforward_only_the_angle_p_moves_the_vehicle() -> None:
    # ATC_RATE_FF_ENAB 0: the input rotates the target and the angle P (4.5 1/s) follows it: the body
    # lags the input's integral by about 1/P (here with a fast inner loop).
    rate, seconds = 0.2, 2.0
    roll, p = _roll_step(RateInputParams(rate_ff=False), 500.0, rate, seconds)
    assert seconds - roll / rate == pytest.approx(1.0 / 4.5, rel=0.05)
    assert p == pytest.approx(rate, rel=0.01)


ARDUPILOT_DEFAULTS = {"atc_rate_ff_enab": 1, "atc_accel_r_max": 110000, "atc_accel_p_max": 110000,
                      "atc_accel_y_max": 27000, "atc_ang_rll_p": 4.5, "atc_ang_pit_p": 4.5, "atc_ang_yaw_p": 4.5,
                      "acro_rp_rate_tc": 0.0, "pilot_y_rate_tc": 0.0}


def _roll_lag_in_guided(attitude_control: dict[str, float] | str | None = "profile", rate: float = 0.2,
                        seconds: float = 1.0) -> float:
    """GUIDED_NOGPS on the ardupilot profile (its attitude_control unless given), a roll-rate setpoint
    held: how far (s) the roll angle lags the setpoint's integral at the end."""
    from companion.config import load_config
    from sim_bridge.simulator import Simulator

    overrides = {"sim.sensors.attitude.noise_std": 0.0, "sim.initial.altitude": 20.0}
    if attitude_control != "profile":
        overrides["autopilot.ardupilot.attitude_control"] = attitude_control
    cfg = load_config(None, sections=("vehicle", "autopilot", "sim"), autopilot_profile="ardupilot",
                      overrides=overrides)
    sim = Simulator(cfg, seed=0)
    assert sim.command(176, [1, 20])[0] == 0 and sim.command(400, [1])[0] == 0
    sim.autopilot.params.set("GUID_OPTIONS", 8)
    for _ in range(20):
        sim.rate_setpoint((0.0, 0.0, 0.0), sim.hover_thrust)
        sim.advance_period()
    roll0 = sim.vehicle.truth()["roll"]
    for _ in range(round(seconds / sim.control_period)):
        sim.rate_setpoint((rate, 0.0, 0.0), sim.hover_thrust)
        sim.advance_period()
    return seconds - (sim.vehicle.truth()["roll"] - roll0) / rate


def test_the_attitude_target_path_takes_back_the_rate_loops_lag() -> None:
    from companion.config import ConfigError, load_config

    # without the attitude target: rate_loop is the whole path, the lag is its delay plus 1/k for good
    # (and up to a 400 Hz loop's wait)
    lag = _roll_lag_in_guided(None)
    rl = load_config(None, sections=("autopilot",), autopilot_profile="ardupilot").autopilot.rate_loop.first_order
    assert lag == pytest.approx(rl.delay.roll + 1.0 / rl.gain.roll + 0.00125, abs=0.003)
    # ArduPilot's attitude target in front (its defaults): taken back
    assert _roll_lag_in_guided(ARDUPILOT_DEFAULTS) < 0.5 * lag
    # the profile's, calibrated on §5's angles: the rate input's time constant is the lag
    tc = load_config(None, sections=("autopilot",), autopilot_profile="ardupilot").autopilot.ardupilot
    assert tc is not None and tc.attitude_control is not None
    assert _roll_lag_in_guided() == pytest.approx(tc.attitude_control.acro_rp_rate_tc, abs=0.004)
    with pytest.raises(ConfigError, match=r"attitude_control\.atc_accel_r_max"):
        load_config(None, sections=("vehicle", "autopilot", "sim"), autopilot_profile="ardupilot",
                    overrides={"autopilot.ardupilot.attitude_control": {**ARDUPILOT_DEFAULTS, "atc_accel_r_max": -1}})
    with pytest.raises(ConfigError, match=r"attitude_control\.atc_ang_rll_i"):
        load_config(None, sections=("vehicle", "autopilot", "sim"), autopilot_profile="ardupilot",
                    overrides={"autopilot.ardupilot.attitude_control": {**ARDUPILOT_DEFAULTS, "atc_ang_rll_i": 1.0}})
