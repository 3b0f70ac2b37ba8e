"""The simulated autopilot's low-level control (sim_bridge.flight_control) and the vehicle API."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import ConfigError, load_config
from sim_bridge.flight_control import Allocator, effectiveness_matrix
from sim_bridge.physics import PhysicsTermination
from sim_bridge.vehicle import SimulatedVehicle

HOVER_OMEGA = 4270.15


def _config(**overrides):
    return load_config(None, overrides=overrides or None)


def _run(v, seconds, every=1):
    """Advance ``seconds`` of simulation time; the truth after every ``every`` steps."""
    out = []
    for _ in range(round(seconds / v.physics_dt / every)):
        v.advance(every)
        out.append(v.truth())
    return out


# --------------------------------------------------------------------------- allocation


def test_effectiveness_matrix_is_the_papers_mixer_for_the_default_layout():
    v = _config().vehicle
    G = np.array([[1, 1, 1, 1], [0, -1, 0, 1], [-1, 0, 1, 0], [-1, 1, -1, 1]], dtype=float)
    l, b, d = v.arm_length, v.thrust_coefficient, v.torque_coefficient
    np.testing.assert_allclose(effectiveness_matrix(v), np.diag([b, l * b, l * b, d]) @ G, rtol=1e-12)


def test_unsaturated_allocation_is_exact():
    v = _config().vehicle
    alloc = Allocator(v)
    want = (v.mass * v.gravity, 0.3, -0.2, 0.05)
    got = alloc.wrench(alloc.allocate(*want))
    assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert alloc.rp_scale == 1.0 and alloc.yaw_scale == 1.0
    hover = alloc.rotor_speeds(v.mass * v.gravity, 0.0, 0.0, 0.0)
    assert hover == pytest.approx([HOVER_OMEGA] * 4, abs=0.01)


def test_yaw_is_given_up_first():
    v = _config().vehicle
    alloc = Allocator(v)
    weight = v.mass * v.gravity
    t, mx, my, mz = alloc.wrench(alloc.allocate(weight, 2.0, 0.0, 5.0))
    assert t == pytest.approx(weight, rel=1e-9)
    assert mx == pytest.approx(2.0, rel=1e-9)     # roll kept in full
    assert my == pytest.approx(0.0, abs=1e-9)
    assert 0.0 <= mz < 5.0 and alloc.yaw_scale < 1.0


@settings(max_examples=200, deadline=None)
@given(thrust=st.floats(0.0, 200.0), mx=st.floats(-20.0, 20.0), my=st.floats(-20.0, 20.0),
       mz=st.floats(-3.0, 3.0))
def test_clipping_keeps_collective_and_the_roll_pitch_direction(thrust, mx, my, mz):
    v = _config().vehicle
    alloc = Allocator(v)
    w2 = alloc.allocate(thrust, mx, my, mz)
    assert all(v.omega_min ** 2 <= x <= v.omega_max ** 2 for x in w2)
    t, gx, gy, gz = alloc.wrench(w2)
    assert t == pytest.approx(min(thrust, 4 * v.thrust_coefficient * v.omega_max ** 2), rel=1e-9, abs=1e-9)
    k = alloc.rp_scale
    assert (gx, gy) == pytest.approx((k * mx, k * my), rel=1e-9, abs=1e-9)
    assert gz == pytest.approx(alloc.yaw_scale * mz, rel=1e-9, abs=1e-9)
    assert 0.0 <= k <= 1.0 and 0.0 <= alloc.yaw_scale <= 1.0
    if k < 1.0:                                   # roll/pitch only cut when they cannot fit
        w_full = [b0 + s for b0, s in zip(alloc.allocate(thrust, 0.0, 0.0, 0.0),
                                          np.linalg.pinv(alloc.matrix) @ [0.0, mx, my, 0.0], strict=True)]
        eps = 1e-9 * v.omega_max ** 2
        assert min(w_full) < v.omega_min ** 2 + eps or max(w_full) > v.omega_max ** 2 - eps


# --------------------------------------------------------------------------- rate loop


@pytest.mark.parametrize("loop_type", ["pid", "first_order"])
@pytest.mark.parametrize("axis", [0, 1, 2])
def test_rate_loop_follows_a_rate_step(loop_type, axis):
    v = SimulatedVehicle(_config(**{"autopilot.rate_loop.type": loop_type}))
    v.reset_state(altitude=50.0)
    sp = [0.0, 0.0, 0.0]
    sp[axis] = 0.5
    v.command_rates(sp, v.hover_thrust)
    rows = _run(v, 0.5)
    key = "pqr"[axis]
    w = np.array([r[key] for r in rows])
    assert w[-1] == pytest.approx(0.5, abs=0.025)                 # within 5 % after 0.5 s
    assert w.max() < 0.5 * 1.2                                     # no large overshoot
    assert np.argmax(w >= 0.5 * 0.632) * v.physics_dt < 0.1        # 63 % within 0.1 s
    for other in "pqr":
        if other != key:
            assert max(abs(r[other]) for r in rows) < 0.02         # the axes stay apart


def test_rate_setpoints_are_clipped_to_max_rate():
    v = SimulatedVehicle(_config())
    v.reset_state(altitude=200.0)
    v.command_rates((10.0, 0.0, 0.0), v.hover_thrust)
    rows = _run(v, 0.8)
    assert max(r["p"] for r in rows) < v.config.autopilot.rate_loop.max_rate.roll * 1.1


def _identify():
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    import identify_rate_loop
    return identify_rate_loop


def test_idealized_pids_first_order_fit_describes_its_step_response():
    """px4_ideal's first-order values (from benchmarks/identify_rate_loop.py) fit its PID's steps."""
    irl = _identify()
    cfg = load_config(None, autopilot_profile="px4_ideal")
    model = cfg.autopilot.rate_loop.first_order
    for axis, name in enumerate(("roll", "pitch", "yaw")):
        r = irl.step_response(cfg, axis, 0.5, 0.5)
        pred = irl.first_order_response(r.t, getattr(model.gain, name), getattr(model.delay, name), 0.5)
        rms = math.sqrt(float(np.mean((pred - r.w) ** 2))) / 0.5
        assert rms < 0.05, (name, rms)


def test_bundled_rate_loop_model_describes_the_default_px4_step_response():
    """The YAML's controller.rate_loop_model fits PX4's rate controller on the paper's vehicle (the
    default simulator), noise off: roll and pitch to 5 % of the step, yaw (second order) to 11 %."""
    irl = _identify()
    cfg = load_config(None, overrides=dict(irl.NOISE_FREE))
    model = cfg.controller.rate_loop_model
    for axis, name in enumerate(("roll", "pitch", "yaw")):
        window = 1.0 if name == "yaw" else 0.5
        r = irl.step_response(cfg, axis, 0.5, window)
        pred = irl.first_order_response(r.t, getattr(model.gain, name), getattr(model.delay, name), 0.5)
        rms = math.sqrt(float(np.mean((pred - r.w) ** 2))) / 0.5
        assert rms < (0.11 if name == "yaw" else 0.05), (name, rms)


@pytest.mark.parametrize("case", _identify().REALISE_CASES, ids=lambda c: f"{c[2]}-k{c[0]:g}-d{c[1] * 1e3:g}ms")
@pytest.mark.parametrize("profile", ["px4", "px4_ideal"])
def test_first_order_rate_loop_realises_what_is_configured(case, profile):
    """A step test of type first_order measures the configured (gain, delay) within 5 % and 1 ms
    (DESIGN §5's ArduPilot roll/pitch 120–200 1/s at 18 ms and yaw 13–16 1/s at 120–125 ms among them),
    the motor lag cancelled rather than in series with the loop."""
    irl = _identify()
    gain, delay, axis, step = case
    cfg = load_config(None, autopilot_profile=profile,
                      overrides={"autopilot.rate_loop.type": "first_order",
                                 f"autopilot.rate_loop.first_order.gain.{axis}": gain,
                                 f"autopilot.rate_loop.first_order.delay.{axis}": delay})
    r = irl.step_response(cfg, irl.AXES.index(axis), step, 1.0 if delay > 0.05 else 0.5)
    k, d, rms = irl.fit(r.t, r.w, step)
    assert k == pytest.approx(gain, rel=0.05)
    assert d == pytest.approx(delay, abs=0.001)
    assert rms < 0.01


def test_first_order_rate_loop_without_lag_cancellation_would_be_the_slow_one():
    """The motor lag left in series (the lag inversion off) is what the old loop measured: far slower."""
    irl = _identify()
    cfg = load_config(None, overrides={"autopilot.rate_loop.type": "first_order",
                                       "autopilot.rate_loop.first_order.gain.roll": 150.0,
                                       "autopilot.rate_loop.first_order.delay.roll": 0.018})
    v = SimulatedVehicle(cfg)
    v.control.rate_loop.inverted = (False, False, False)
    v.reset_state(altitude=50.0)
    v.command_rates((0.0, 0.0, 0.0), v.hover_thrust)
    v.advance(200)
    v.command_rates((0.05, 0.0, 0.0), v.hover_thrust)
    t, w = [0.0], [0.0]
    for _ in range(500):
        v.advance(1)
        t.append(v.t - 0.2)
        w.append(v.truth()["p"])
    k, _, _ = irl.fit(np.array(t), np.array(w), 0.05)
    assert k < 0.6 * 150.0


def test_first_order_rate_loop_refuses_a_discrete_motor_model():
    with pytest.raises(ConfigError, match=r"sim\.motor_update_interval"):
        SimulatedVehicle(_config(**{"autopilot.rate_loop.type": "first_order", "sim.motor_update_interval": 0.004}))


def test_allocator_cancels_the_rotor_acceleration_reaction_on_yaw():
    """The yaw torque asked for is the one the body gets at once, reaction included."""
    cfg = _config()
    for compensate in (True, False):
        v = SimulatedVehicle(cfg)
        v.reset_state(altitude=50.0)
        ph = v.physics
        alloc = v.control.allocator
        weight = cfg.vehicle.mass * cfg.vehicle.gravity
        if compensate:
            cmd = alloc.rotor_speeds_compensated(weight, 0.0, 0.0, 0.2, ph.omega)
        else:
            cmd = alloc.rotor_speeds(weight, 0.0, 0.0, 0.2)
        ph.set_rotor_commands(cmd)
        ph.step()
        got = ph.r / ph.dt * cfg.vehicle.inertia.zz
        if compensate:
            assert got == pytest.approx(0.2, rel=0.05)
        else:
            assert got > 5 * 0.2                 # the reaction alone is many times the drag torque


def test_thrust_fraction_means_collective_of_full_thrust():
    # the idealized loop on the true rates: the calibrated one flies on a noisy gyro, the rotors jitter
    v = SimulatedVehicle(load_config(None, autopilot_profile="px4_ideal"))
    v.reset_state(altitude=50.0)
    v.command_rates((0.0, 0.0, 0.0), v.hover_thrust)
    _run(v, 0.5)
    tr = v.truth()
    assert [tr[f"omega{i}"] for i in range(1, 5)] == pytest.approx([HOVER_OMEGA] * 4, rel=1e-4)
    assert abs(tr["vz"]) < 1e-3
    assert v.hover_thrust == pytest.approx(0.372, abs=5e-4)


def test_motor_commands_map_to_rotor_speeds_and_idle_stops_them():
    v = SimulatedVehicle(_config())
    v.command_motors([0.1, 0.2, 0.3, 1.5])
    _run(v, 0.3)
    tr = v.truth()
    assert [tr[f"omega{i}"] for i in range(1, 5)] == pytest.approx([700.0, 1400.0, 2100.0, 7000.0], rel=1e-5)
    v.command_idle()
    _run(v, 0.3)
    assert max(v.truth()[f"omega{i}"] for i in range(1, 5)) < 7000.0 * 1e-5


# --------------------------------------------------------------------------- stabilizer


@pytest.mark.parametrize("yaw", [0.0, 2.0, -2.5])
def test_stabilizer_catches_a_tilted_moving_vehicle(yaw):
    v = SimulatedVehicle(_config())
    v.reset_state(altitude=2.0, roll=math.radians(10.0), pitch=math.radians(-3.0), yaw=yaw,
                  velocity=(0.0, 1.0, 0.0), rates=(0.3, -0.2, 0.1))
    v.command_hold()
    rows = _run(v, 5.0)
    tilt = max(max(abs(r["roll"]), abs(r["pitch"])) for r in rows)
    assert tilt < math.radians(15.0)
    assert min(-r["z"] for r in rows) > 1.8 and not v.landed
    end = rows[-1]
    assert abs(end["roll"]) < math.radians(0.5) and abs(end["pitch"]) < math.radians(0.5)
    assert -end["z"] == pytest.approx(2.0, abs=0.05)
    assert abs(math.remainder(end["yaw"] - yaw, 2 * math.pi)) < math.radians(1.0)


def test_stabilizer_catches_worse_still():
    """30° roll, 3 m/s sideways and sinking, spinning: level again within 2 s, no ground."""
    v = SimulatedVehicle(_config())
    v.reset_state(altitude=3.0, roll=math.radians(30.0), pitch=math.radians(-10.0), velocity=(2.0, 3.0, 1.0),
                  rates=(1.0, 1.0, 1.0))
    v.command_hold()
    rows = _run(v, 4.0)
    assert min(-r["z"] for r in rows) > 1.5
    late = [r for r in rows if r["t"] > 2.0]
    assert max(max(abs(r["roll"]), abs(r["pitch"])) for r in late) < math.radians(1.0)


@pytest.mark.parametrize("before", ["motors", "rates"])
def test_stabilizer_takes_over_from_a_bad_command(before):
    """The companion stops mid-flight after a bad command (motor asymmetry, or zero thrust)."""
    v = SimulatedVehicle(_config())
    v.reset_state(altitude=3.0)
    if before == "motors":
        v.command_motors([0.55, 0.65, 0.62, 0.58])
    else:
        v.command_rates((0.5, -0.3, 0.0), 0.0)
    _run(v, 0.25)
    h0 = -v.truth()["z"]
    v.command_hold()
    rows = _run(v, 5.0)
    assert min(-r["z"] for r in rows) > 1.0 and not v.landed
    late = [r for r in rows if r["t"] > v.t - 1.0]
    assert max(max(abs(r["roll"]), abs(r["pitch"])) for r in late) < math.radians(0.5)
    assert -late[-1]["z"] == pytest.approx(h0, abs=0.1)


def test_hold_keeps_altitude_and_heading_after_a_climb():
    v = SimulatedVehicle(_config())
    v.command_rates((0.0, 0.0, 0.3), 0.45)       # climb and turn
    _run(v, 2.0)
    v.command_hold()
    h0 = -v.truth()["z"]
    rows = _run(v, 12.0, every=10)
    late = [r for r in rows if r["t"] > 10.0]
    assert max(abs(-r["z"] - h0) for r in late) < 0.05
    assert max(abs(r["vz"]) for r in late) < 0.05
    yaws = [r["yaw"] for r in late]
    assert max(yaws) - min(yaws) < math.radians(0.5)


def test_hold_on_the_ground_stays_landed():
    v = SimulatedVehicle(_config())
    assert v.landed
    v.command_hold()
    _run(v, 2.0, every=10)
    assert v.landed and v.truth()["z"] == 0.0


def test_land_descends_at_land_speed_and_reports_landed():
    v = SimulatedVehicle(_config())
    v.reset_state(altitude=3.0)
    v.command_hold()
    _run(v, 1.0)
    v.command_land()
    rows = []
    for _ in range(20000):
        v.advance(10)
        rows.append(v.truth())
        if v.landed:
            break
    assert v.landed
    mid = [-r["vz"] for r in rows if 0.5 < -r["z"] < 2.0]
    assert len(mid) > 100
    assert np.mean(mid) == pytest.approx(-v.config.autopilot.land_speed, abs=0.005)
    assert max(abs(x + 0.5) for x in mid) < 0.01
    tr = v.truth()
    assert tr["z"] == 0.0 and tr["vz"] == 0.0
    _run(v, 2.0, every=10)
    assert v.landed                               # and stays down


def test_take_off_again_after_landing():
    v = SimulatedVehicle(_config())
    v.reset_state(altitude=1.0)
    v.command_land()
    while not v.landed:
        v.advance(10)
    v.command_rates((0.0, 0.0, 0.0), 0.5)
    _run(v, 1.0)
    assert v.truth()["z"] < -0.5 and not v.landed


# --------------------------------------------------------------------------- API


def test_truth_has_the_documented_fields_and_time_starts_at_zero():
    v = SimulatedVehicle(_config())
    assert v.t == 0.0 and v.physics_dt == pytest.approx(0.001)
    keys = {"t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q", "r",
            "roll_rate", "pitch_rate", "yaw_rate", "omega1", "omega2", "omega3", "omega4"}
    assert set(v.truth()) == keys
    v.advance(250)
    assert v.t == pytest.approx(0.25)


def test_identical_runs_are_bit_identical():
    def run():
        v = SimulatedVehicle(_config())
        v.command_rates((0.1, -0.1, 0.2), 0.5)
        log = []
        for k in range(300):
            v.advance(4)
            log.append((v.truth(), v.sample_attitude(), v.sample_position() if k % 8 == 0 else None))
        v.command_hold()
        v.advance(500)
        log.append(v.truth())
        return log

    assert run() == run()


def test_vehicle_started_in_the_air_hovers_under_the_stabilizer():
    v = SimulatedVehicle(_config(**{"sim.initial.altitude": 5.0, "sim.initial.yaw": 1.0}))
    assert v.mode == "hold" and not v.landed
    _run(v, 3.0, every=10)
    tr = v.truth()
    assert tr["z"] == pytest.approx(-5.0, abs=0.02) and tr["yaw"] == pytest.approx(1.0, abs=0.01)
    ground = SimulatedVehicle(_config())
    assert ground.mode == "idle" and ground.landed


def test_non_finite_commands_are_refused_not_flown():
    v = SimulatedVehicle(_config())
    with pytest.raises(ValueError):
        v.command_rates((math.nan, 0.0, 0.0), 0.5)
    with pytest.raises(ValueError):
        v.command_rates((0.0, 0.0, 0.0), math.inf)
    with pytest.raises(ValueError):
        v.command_motors([0.5, 0.5, math.nan, 0.5])
    with pytest.raises(ValueError):
        v.command_motors([0.5, 0.5, 0.5])
    assert v.mode == "idle"


def test_advance_raises_physics_termination():
    v = SimulatedVehicle(_config(**{"sim.limits.max_speed": 3.0}))
    v.reset_state(altitude=50.0, omega=(0.0, 0.0, 0.0, 0.0))
    with pytest.raises(PhysicsTermination, match="over-speed"):
        v.advance(2000)


_COMMANDS = st.one_of(
    st.tuples(st.just("idle")),
    st.tuples(st.just("motors"), st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4)),
    st.tuples(st.just("rates"), st.lists(st.floats(-4.0, 4.0), min_size=3, max_size=3), st.floats(0.0, 1.0)),
    st.tuples(st.just("hold")),
    st.tuples(st.just("land")),
)


@settings(max_examples=12, deadline=None)
@given(st.lists(st.tuples(_COMMANDS, st.integers(1, 400)), min_size=1, max_size=8))
def test_any_command_sequence_stays_finite_and_above_ground(sequence):
    v = SimulatedVehicle(_config())
    try:
        for command, steps in sequence:
            kind, *args = command
            getattr(v, f"command_{kind}")(*args)
            for _ in range(steps // 20 + 1):
                v.advance(20)
                tr = v.truth()
                assert all(math.isfinite(x) for x in tr.values())
                assert tr["z"] <= 0.0
                if v.landed:
                    assert tr["vz"] == 0.0 and tr["roll"] == 0.0 and tr["pitch"] == 0.0
    except PhysicsTermination as exc:       # a legitimate end (e.g. a flip at full power), with a reason
        assert exc.reason
