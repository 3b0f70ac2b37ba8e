"""Observer step rules (DESIGN §1) and the step object's handling of starts, holds and inputs."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.core.controller import AttitudeController, Measurement
from companion.core.design import build_design
from companion.core.observer import HighGainObserver, bound_estimate

DT = 0.004


@pytest.fixture
def observer(paper_config):
    return HighGainObserver(build_design(paper_config.vehicle, paper_config.controller), nominal_model=True)


def test_starts_from_the_first_measurement(observer):
    observer.step([0.1, None, None, None], [0.0] * 4, DT)
    assert observer.initialized == [True, False, False, False]
    assert observer.x[0:2] == [0.1, 0.0]
    observer.step([0.1, -0.05, 0.3, -2.0], [0.0] * 4, DT)
    assert observer.x[2:8] == [-0.05, 0.0, 0.3, 0.0, -2.0, 0.0]


def test_channel_without_fresh_sample_is_predicted_by_the_model(observer, paper_config):
    observer.hold([0.0, 0.0, 0.0, -2.0])
    observer.x[7] = -1.0  # climbing at 1 m/s
    thrust_dev = 4.0      # δU1 = +4 N above hover: upward acceleration of 1 m/s² (z down)
    observer.step([0.0, 0.0, 0.0, None], [thrust_dev, 0.0, 0.0, 0.0], DT)
    a = -thrust_dev / paper_config.vehicle.mass
    assert observer.x[6] == pytest.approx(-2.0 - 1.0 * DT + 0.5 * a * DT**2, abs=1e-12)
    assert observer.x[7] == pytest.approx(-1.0 + a * DT, abs=1e-12)
    # a fresh sample corrects it: the estimate moves toward the measurement
    before = observer.x[6]
    observer.step([0.0, 0.0, 0.0, before + 0.1], [thrust_dev, 0.0, 0.0, 0.0], DT)
    predicted = before - 1.0 * DT  # roughly where prediction alone would have put it
    assert observer.x[6] > predicted + 0.01


def test_linear_hgo_ignores_the_input(paper_config):
    obs = HighGainObserver(build_design(paper_config.vehicle, paper_config.controller), nominal_model=False)
    obs.hold([0.0, 0.0, 0.0, -2.0])
    obs.step([0.0, 0.0, 0.0, None], [100.0, 5.0, 5.0, 5.0], DT)
    assert obs.x == [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -2.0, 0.0]


def test_yaw_innovation_is_wrapped_and_estimate_stays_continuous(observer):
    observer.hold([0.0, 0.0, math.radians(179.0), -2.0])
    for _ in range(200):
        observer.step([0.0, 0.0, math.radians(-179.0), -2.0], [0.0] * 4, DT)
    # −179° is 2° ahead of 179° the short way: the estimate goes to 181°, not back through 0°
    assert math.degrees(observer.x[4]) == pytest.approx(181.0, abs=0.01)


def test_bounds_clip_tilt_rates_and_windows(paper_config):
    b = paper_config.controller.estimate_bounds
    x = [2.0, 50.0, -2.0, -50.0, 10.0, 9.0, 30.0, -40.0]
    out = bound_estimate(x, latest_yaw=math.radians(170.0), latest_z=-2.0, bounds=b)
    assert out[0] == b.tilt and out[2] == -b.tilt
    assert out[1] == b.angle_rate and out[3] == -b.angle_rate and out[5] == b.angle_rate
    assert out[7] == -b.climb_rate
    assert out[6] == -2.0 + b.altitude_window
    # yaw 10 rad is 10 − 2.967 = 7.03 rad from the measurement, wrapped 0.75 rad: within the 1 rad window
    assert out[4] == 10.0
    far = bound_estimate([0, 0, 0, 0, 3.0, 0, -2.0, 0], latest_yaw=0.0, latest_z=-2.0, bounds=b)
    assert far[4] == pytest.approx(b.yaw_window)
    across = bound_estimate([0, 0, 0, 0, math.pi + 1.5, 0, -2.0, 0], latest_yaw=math.pi - 0.1, latest_z=-2.0, bounds=b)
    # 1.6 rad ahead across ±π: pulled back to 1 rad ahead of the measurement, still continuous
    assert across[4] == pytest.approx(math.pi - 0.1 + b.yaw_window)


def test_held_at_measurement_while_inactive(paper_config):
    ctrl = AttitudeController(paper_config.vehicle, paper_config.controller)
    for _ in range(50):
        out = ctrl.step(Measurement((0.0, 0.0, 0.5), 0.0), [0.2, 0.0, 0.5, -2.0], DT, active=True)
    assert abs(ctrl.observer.x[1]) > 1e-3  # the estimate moves under the commanded torque
    out = ctrl.step(Measurement((0.01, 0.02, 0.5), 0.0), [0.2, 0.0, 0.5, -2.0], DT, active=False)
    assert out.estimate.tolist() == [0.01, 0.0, 0.02, 0.0, 0.5, 0.0, 0.0, 0.0]
    assert out.thrust == 0.0 and out.rates.tolist() == [0.0, 0.0, 0.0]


def test_no_output_until_every_channel_has_a_sample(paper_config):
    c = dataclasses.replace(paper_config.controller, output="motors")
    ctrl = AttitudeController(paper_config.vehicle, c)
    out = ctrl.step(Measurement((0.0, 0.0, 0.0), None), [0, 0, 0, -2.0], DT, active=True)
    assert out.motors.tolist() == [0.0] * 4
    out = ctrl.step(Measurement(None, 0.0), [0, 0, 0, -2.0], DT, active=True)
    assert min(out.motors) > 0.5


def test_nominal_model_sees_the_applied_input_after_saturation(paper_config):
    c = dataclasses.replace(paper_config.controller, output="motors", tilt_compensation=False)
    ctrl = AttitudeController(paper_config.vehicle, c)
    ctrl.step(Measurement((0.0, 0.0, 0.0), 0.0), [0, 0, 0, 0.0], DT, active=True)
    out = ctrl.step(Measurement((0.0, 0.0, 0.0), 0.0), [0, 0, 0, -50.0], DT, active=True)  # 50 m up: saturates
    assert any(out.saturated)
    assert out.demand[0] > out.u[0]  # asked for more thrust than the rotors give
    v = ctrl.observer.x[7]
    ctrl.step(Measurement(None, None), [0, 0, 0, -50.0], DT, active=True)  # prediction only
    a = (ctrl.observer.x[7] - v) / DT
    expected = -(out.u[0] - paper_config.vehicle.mass * paper_config.vehicle.gravity) / paper_config.vehicle.mass
    assert a == pytest.approx(expected, rel=1e-9)


def _effective_gain_rates(config):
    """The rates output as flown before the delay model: one effective gain per axis, the paper's law."""
    c = config.controller
    comp = dataclasses.replace(c.rate_loop_model.compensation, roll="effective_gain", pitch="effective_gain",
                               yaw="effective_gain")
    return dataclasses.replace(c, output="rates", rate_loop_model=dataclasses.replace(c.rate_loop_model,
                                                                                      compensation=comp),
                               disturbance=dataclasses.replace(c.disturbance, rates="none"))


def test_rates_output_setpoint_and_implied_acceleration(paper_config):
    c = _effective_gain_rates(paper_config)
    ctrl = AttitudeController(paper_config.vehicle, c)
    m = Measurement((0.0, 0.0, 0.0), -2.0)
    ctrl.step(m, [0, 0, 0, -2.0], DT, active=True)
    hover = ctrl.step(m, [0, 0, 0, -2.0], DT, active=True)
    assert hover.thrust == pytest.approx(c.hover_thrust, rel=1e-6)
    assert np.allclose(hover.rates, 0.0, atol=1e-9)
    out = ctrl.step(m, [math.radians(10), 0, 0, -2.0], DT, active=True)
    k = c.rate_loop_model.gain.roll
    tau = c.rate_loop_model.delay.roll
    # ω_sp = ω̂ + a_cmd·(1/k + τ); here ω̂ ≈ 0 and a_cmd = U2/Ixx
    a_cmd = out.demand[1] / paper_config.vehicle.inertia.xx
    assert out.rates[0] == pytest.approx(ctrl.observer.x[1] + a_cmd * (1 / k + tau), rel=1e-6)
    assert out.u[1] == pytest.approx(out.demand[1], rel=1e-9)  # unclipped: implied equals demanded
    big = ctrl.step(m, [math.radians(10), 0, 0, -2.0], DT, active=True)
    assert not any(big.saturated)


def test_rates_output_clips_to_the_envelope(paper_config):
    c = _effective_gain_rates(paper_config)
    ctrl = AttitudeController(paper_config.vehicle, c)
    weight = paper_config.vehicle.mass * paper_config.vehicle.gravity
    # 8 N·m of roll torque asks for 133 rad/s², i.e. 133/k_eff rad/s of setpoint: beyond the limit
    limit = c.envelope.max_cmd_rate
    k_eff = 1.0 / (1.0 / c.rate_loop_model.gain.roll + c.rate_loop_model.delay.roll)
    assert 8.0 / (paper_config.vehicle.inertia.xx * k_eff) > 1.5 * limit
    sp = ctrl.rate_output.setpoint((4 * weight, 8.0, 0.0, 0.0), 0.0, 0.0, (0.0, 0.0, 0.0), c.hover_thrust)
    assert sp.saturated == (True, False, False, True)
    assert sp.rates[0] == pytest.approx(limit)
    assert sp.thrust == c.envelope.max_thrust
    assert sp.implied[1] == pytest.approx(paper_config.vehicle.inertia.xx * k_eff * limit)
    assert sp.implied[0] == pytest.approx(weight * c.envelope.max_thrust / c.hover_thrust)


def test_euler_and_body_rates_round_trip():
    from companion.core.rate_output import body_to_euler_rates, euler_rates_to_body

    for roll, pitch in ((0.0, 0.0), (0.3, -0.2), (-0.9, 0.7)):
        rates = (0.4, -1.1, 2.0)
        back = body_to_euler_rates(roll, pitch, euler_rates_to_body(roll, pitch, rates))
        assert back == pytest.approx(rates, abs=1e-12)
    # level: Euler rates are body rates
    assert euler_rates_to_body(0.0, 0.0, (1.0, 2.0, 3.0)) == (1.0, 2.0, 3.0)
