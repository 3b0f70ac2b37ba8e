"""The core at 250 Hz driving an exactly discretized linear plant, with the default sensor noise.

The reference model starts from the true state at the step; the response must follow it at every
sample within the bounds of the control-core issue. Figures are printed (pytest -s) for the record.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.config import EstimateBounds
from companion.core.angles import wrap_pi
from linear_loop import linear_controller, run_loop

HOVER_Z = -2.0
STEP_AT = 1.0
DURATION = 8.0
TEN_DEG = math.radians(10.0)


def _step_deviation(config, channel: int, amplitude: float, nominal_model: bool) -> float:
    ctrl = linear_controller(config, nominal_model)
    base = np.array([0.0, 0.0, 0.0, HOVER_Z])
    stepped = base.copy()
    stepped[channel] += amplitude
    x0 = np.zeros(8)
    x0[6] = HOVER_Z
    trace = run_loop(ctrl, config, lambda t: stepped if t >= STEP_AT else base, DURATION, x0, step_time=STEP_AT)
    k = round(STEP_AT / ctrl.design.sample_period)
    i = 2 * channel
    return float(np.max(np.abs(trace.x[k:, i] - trace.ref[k:, i])))


@pytest.mark.parametrize("channel", [0, 1, 2], ids=["roll", "pitch", "yaw"])
@pytest.mark.parametrize(("nominal_model", "bound_deg"), [(True, 0.15), (False, 0.35)], ids=["phi0=u", "phi0=0"])
def test_attitude_step_follows_reference_model(paper_config, channel, nominal_model, bound_deg):
    dev = math.degrees(_step_deviation(paper_config, channel, TEN_DEG, nominal_model))
    print(f"10° step, channel {channel}, nominal_model={nominal_model}: max deviation {dev:.4f}°")
    assert dev < bound_deg


def test_altitude_step_follows_reference_model(paper_config):
    dev = _step_deviation(paper_config, 3, -1.0, True)  # 1 m up: z is down
    print(f"1 m altitude step: max deviation {dev * 100:.3f} cm")
    assert dev < 0.015


def _peaking(config, bounds: EstimateBounds | None):
    changes = {"estimate_bounds": bounds} if bounds is not None else {}
    ctrl = linear_controller(config, True, **changes)
    x0 = np.zeros(8)
    x0[6] = HOVER_Z
    command = np.array([0.0, 0.0, 0.0, HOVER_Z])

    def start_wrong(c):
        # observer started 30° off in roll and 5 m off in altitude, rates zero
        c.observer.x = [math.radians(30.0), 0.0, 0.0, 0.0, 0.0, 0.0, HOVER_Z + 5.0, 0.0]
        c.observer.initialized = [True] * 4
        c._latest_yaw, c._latest_z = 0.0, HOVER_Z

    trace = run_loop(ctrl, config, lambda t: command, 1.0, x0, before_first_step=start_wrong)
    weight = config.vehicle.mass * config.vehicle.gravity
    return np.max(np.abs(trace.demand[:, 1])), np.max(np.abs(trace.demand[:, 0] - weight)), trace


def test_estimate_saturation_bounds_the_peaking(paper_config):
    c = paper_config.controller
    b = c.estimate_bounds
    K = linear_controller(paper_config).design.K_x
    roll_peak, thrust_peak, trace = _peaking(paper_config, None)
    huge = EstimateBounds(tilt=1e6, angle_rate=1e9, climb_rate=1e9, yaw_window=math.pi, altitude_window=1e9)
    roll_free, thrust_free, free = _peaking(paper_config, huge)
    # what the bounds imply for the law's output (command zero in roll, measured altitude = command)
    roll_limit = K[1, 0] * b.tilt + K[1, 1] * b.angle_rate
    thrust_limit = abs(K[0, 6]) * b.altitude_window + abs(K[0, 7]) * b.climb_rate
    print(f"peak |U2| {roll_peak:.2f} N·m with bounds (limit {roll_limit:.2f}), {roll_free:.1f} without; "
          f"peak |δU1| {thrust_peak:.0f} N (limit {thrust_limit:.0f}), {thrust_free:.0f} without")
    assert roll_peak <= roll_limit * 1.001
    assert thrust_peak <= thrust_limit * 1.01  # the altitude window is around a noisy measurement
    # ε = 0.05 makes the roll-rate estimate peak near 28 rad/s per rad of initial error (14.6 rad/s here)
    assert np.max(np.abs(free.estimate[:, 1])) > 2 * b.angle_rate
    assert roll_free > 2 * roll_peak
    assert thrust_free > 10 * thrust_peak
    # the estimate converges all the same: after 0.3 s it is within a degree of the truth
    k = round(0.3 / 0.004)
    assert np.max(np.abs(trace.estimate[k:, 0] - trace.x[k:, 0])) < math.radians(1.0)


def test_yaw_command_across_pi_turns_the_short_way(paper_config):
    ctrl = linear_controller(paper_config)
    x0 = np.zeros(8)
    x0[4] = math.radians(170.0)
    x0[6] = HOVER_Z

    def command(t):
        yaw = math.radians(170.0) if t < 0.5 else math.radians(-170.0)
        return np.array([0.0, 0.0, yaw, HOVER_Z])

    trace = run_loop(ctrl, paper_config, command, 8.0, x0)
    yaw = trace.x[:, 4]
    final = math.degrees(wrap_pi(yaw[-1]))
    print(f"yaw 170° → −170°: final {final:.2f}°, continuous {math.degrees(yaw[-1]):.2f}°, "
          f"min {math.degrees(yaw.min()):.2f}°")
    assert abs(final + 170.0) < 0.5
    assert math.degrees(yaw.min()) > 169.5          # never turned the long way through 0°
    assert abs(math.degrees(yaw[-1]) - 190.0) < 0.5  # 20° clockwise, through 180°


def test_observer_estimates_rates_in_the_loop(paper_config):
    ctrl = linear_controller(paper_config)
    x0 = np.zeros(8)
    x0[6] = HOVER_Z
    cmd = np.array([TEN_DEG, 0.0, 0.0, HOVER_Z])
    trace = run_loop(ctrl, paper_config, lambda t: cmd, 4.0, x0)
    k = round(0.5 / 0.004)
    rms = float(np.sqrt(np.mean((trace.estimate[k:, 1] - trace.x[k:, 1]) ** 2)))
    print(f"roll-rate estimate RMS error {rms:.4f} rad/s")
    assert rms < 0.05


def test_controller_is_deterministic(paper_config):
    a = _step_deviation(paper_config, 0, TEN_DEG, True)
    b = _step_deviation(dataclasses.replace(paper_config), 0, TEN_DEG, True)
    assert a == b
