"""Figures of a flight from its log alone (companion.log_metrics), on synthetic logs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.config import load_config
from companion.core.reference import ReferenceModel
from companion.log_metrics import judge_flight

DT = 0.004


def _log(n: int, cmd: np.ndarray, meas: np.ndarray, att_fresh: np.ndarray | None = None) -> dict[str, list]:
    t = np.arange(n) * DT
    fresh = np.ones(n) if att_fresh is None else att_fresh
    log: dict[str, list] = {"t": list(t), "phase": ["scenario"] * n, "att_fresh": list(fresh),
                            "z_fresh": [1.0] * n}
    for i, ch in enumerate(("roll", "pitch", "yaw", "z")):
        log[f"cmd_{ch}"] = list(cmd[:, i])
        log[f"meas_{ch}"] = list(meas[:, i])
    return log


def _reference(cmd: np.ndarray, x0: np.ndarray) -> np.ndarray:
    ref = ReferenceModel(load_config(None).controller)
    ref.reset(x0)
    out = np.empty((len(cmd), 8))
    for k in range(len(cmd)):
        out[k] = ref.x
        ref.step(cmd[k], DT)
    return out


def test_a_flight_on_its_reference_deviates_by_nothing():
    n = 2000
    cmd = np.zeros((n, 4))
    cmd[:, 3] = -2.0
    cmd[500:, 0] = math.radians(10.0)
    # the reference restarted at the change at the measured value with zero rate: a measured trajectory
    # that is the reference itself
    first = _reference(cmd[:500], np.zeros(8))
    second = _reference(cmd[500:], np.concatenate([[first[-1, 0] + 0.0, 0.0], [0.0, 0.0], [0.0, 0.0],
                                                    [first[-1, 6], 0.0]]))
    xr = np.vstack([first, second])
    meas = xr[:, [0, 2, 4, 6]]
    f = judge_flight(_log(n, cmd, meas), load_config(None).controller)
    assert f.max_deviation["roll"] < 1e-9 and f.max_deviation["z"] == pytest.approx(
        float(np.max(np.abs(first[:, 6] - xr[:500, 6]))), abs=1e-9)
    assert f.attitude_rate_hz == pytest.approx(n / ((n - 1) * DT)) and f.steps_without_attitude == 0.0


def test_deviation_yaw_wander_and_attitude_rate():
    n = 5000
    cmd = np.zeros((n, 4))
    cmd[2000:3000, 0] = math.radians(10.0)          # a roll step and back: the doublet window
    cmd[4000:, 2] = math.radians(10.0)              # then a yaw step ends the window
    meas = np.zeros((n, 4))
    meas[:, 2] = np.where(np.arange(n) < 4000, math.radians(3.0), math.radians(10.0))   # yaw off by 3°
    meas[:, 2] += 2.0 * math.pi                     # on another branch: still 3°
    fresh = np.ones(n)
    fresh[::5] = 0.0                                # a fifth of the steps without a fresh attitude
    fresh[[0, 2000, 3000, 4000]] = 1.0              # but fresh where the commands change
    f = judge_flight(_log(n, cmd, meas, fresh), load_config(None).controller)
    assert math.degrees(f.yaw_wander) == pytest.approx(3.0, abs=1e-6)
    assert f.wander_window == pytest.approx((2000 * DT, 3999 * DT))
    # the yaw reference restarts at the measured 3° at each change and heads for the command (0°): the
    # deviation is its travel within a segment, under 3°; after the yaw step it restarts at 10°: none
    assert 2.0 < math.degrees(f.max_deviation["yaw"]) < 3.0
    assert np.nanmax(np.abs(f.series["dev_yaw"][4000:])) < 1e-9
    assert f.steps_without_attitude == pytest.approx((n // 5 - 4) / n)
    assert f.attitude_rate_hz == pytest.approx((n - n // 5 + 4) / ((n - 1) * DT))
    # roll measured at 0 while the reference goes to 10°: the deviation is the reference's travel
    assert 5.0 < math.degrees(f.max_deviation["roll"]) <= 10.0


def test_preflight_and_land_rows_are_left_out():
    n = 300
    cmd = np.zeros((n, 4))
    log = _log(n, cmd, np.zeros((n, 4)))
    log["phase"] = ["preflight"] * 100 + ["scenario"] * 150 + ["land"] * 50
    log["meas_roll"] = [1.0] * 100 + [0.0] * 150 + [1.0] * 50
    f = judge_flight(log, load_config(None).controller)
    assert f.steps == 150 and f.max_deviation["roll"] < 1e-12


def test_each_channel_is_judged_over_its_own_steps():
    # preflight rows, then: the takeoff (z), a roll step, a yaw step; the yaw measured 3° off its
    # command only while roll flies its step
    n_pre, n = 100, 6000
    cmd = np.zeros((n_pre + n, 4))
    cmd[n_pre:, 3] = -2.0                           # takeoff at the first scenario row
    cmd[n_pre + 2000:, 0] = math.radians(10.0)      # roll step
    cmd[n_pre + 4000:, 2] = math.radians(10.0)      # yaw step
    meas = np.zeros((n_pre + n, 4))
    meas[n_pre + 2000:, 3] = -2.0                   # on the ground until the roll step
    meas[n_pre + 2500:n_pre + 4000, 2] = math.radians(3.0)
    meas[n_pre + 4000:, 2] = math.radians(10.0)
    log = _log(n_pre + n, cmd, meas)
    log["phase"] = ["preflight"] * n_pre + ["scenario"] * n
    f = judge_flight(log, load_config(None).controller)
    # yaw's own steps start at its step, where it follows its reference: the 3° while roll flew are
    # not counted in its figure, only over the whole scenario
    assert math.degrees(f.max_deviation["yaw"]) < 1e-6
    assert math.degrees(f.max_deviation_whole["yaw"]) == pytest.approx(3.0, abs=1e-6)
    assert math.degrees(f.yaw_wander) == pytest.approx(3.0, abs=1e-6)
    # roll measured at 0 while its reference goes to 10°: the reference's travel, in its own steps
    assert 5.0 < math.degrees(f.max_deviation["roll"]) <= 10.0
    # z is judged from the takeoff (its own change at the first scenario row) to the roll step
    assert f.max_deviation["z"] > 1.0 and f.max_deviation["z"] == f.max_deviation_whole["z"]


def test_a_log_without_an_altitude_before_the_takeoff_starts_the_reference_at_the_first_sample():
    """The first scenario row without a fresh altitude (nothing measured before it): the reference
    restarts at the first altitude that comes, not at the 2 m command (which judged the takeoff 2 m)."""
    n = 1500
    cmd = np.zeros((n, 4))
    cmd[:, 3] = -2.0
    xr = _reference(cmd, np.zeros(8))
    meas = xr[:, [0, 2, 4, 6]]
    log = _log(n, cmd, meas)
    log["z_fresh"][0] = 0.0
    log["meas_z"][0] = math.nan
    f = judge_flight(log, load_config(None).controller)
    assert f.max_deviation["z"] < 0.01   # the first sample, 4 ms in, is within a hair of the ground


@pytest.mark.parametrize("late", [0, 1, 4])
def test_a_followed_heading_reset_is_neither_a_deviation_nor_in_the_yaw_held_even_logged_late(late):
    """The companion logs a reset's shift from the step it learnt of it (ODOMETRY, up to 20 ms after
    ATTITUDE showed it), its yaw command moved from then: the judge takes the step out of the measured
    yaw from the sample that showed it, and out of the command from the row that logged it."""
    n = 3000
    step = math.radians(2.2)
    cmd = np.zeros((n, 4))
    cmd[:, 2] = 0.1
    cmd[:, 3] = -2.0
    meas = cmd.copy()
    meas[:, 2] += 1e-5 * np.sin(np.arange(n))      # an estimator's smooth noise
    meas[1000:, 2] += step                          # the reset, in the sample of row 1000
    shift = np.where(np.arange(n) >= 1000 + late, step, 0.0)
    cmd[:, 2] += shift                              # the command moved with it, once known
    log = _log(n, cmd, meas)
    log["heading_shift"] = list(shift)
    f = judge_flight(log, load_config(None).controller)
    assert math.degrees(f.yaw_held) < 0.01
    assert math.degrees(f.max_deviation["yaw"]) < 0.01
    # a step in the measurement that is no logged shift (a turn the vehicle made) stays a deviation
    log["heading_shift"] = [0.0] * n
    log["cmd_yaw"] = list(np.full(n, 0.1))
    assert math.degrees(judge_flight(log, load_config(None).controller).yaw_held) == pytest.approx(2.2, abs=0.01)
