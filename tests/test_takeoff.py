"""The takeoff waits for liftoff (companion.core.takeoff): the detector on recorded real takeoffs, the
bounded collective, and the log judge taking the takeoff from liftoff.

The recordings (tests/data/real_sitl/README.md): ArduCopter 4.7-dev kept the vehicle on the ground
about 2.6 s after arming (its delay after arming and its spool-up), GLOBAL_POSITION_INT's relative_alt
quantized to 1 cm; PX4 v1.16 SIH lifted off at once, its EKF2 altitude drifting on the ground before.
"""

from __future__ import annotations

import csv
import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_config
from companion.core.takeoff import LiftoffDetector, detect_liftoff, takeoff_thrust
from companion.log_metrics import judge_flight

DATA = Path(__file__).resolve().parent / "data" / "real_sitl"


def _log(name: str) -> dict[str, list]:
    with gzip.open(DATA / f"{name}.csv.gz", "rt", newline="") as f:
        rows = list(csv.DictReader(f))
    return {k: [r[k] if k == "phase" else float(r[k]) for r in rows] for k in rows[0]}


def _altitude_after_arming(log: dict[str, list]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t from arming s, z m NED, thrust sent) of the fresh altitude samples after the preflight."""
    air = [k for k, p in enumerate(log["phase"]) if p != "preflight" and log["z_fresh"][k] > 0.5]
    t = np.array([log["t"][k] for k in air])
    return t - t[0], np.array([log["meas_z"][k] for k in air]), np.array([log["thrust"][k] for k in air])


def _preflight_altitude(log: dict[str, list]) -> tuple[np.ndarray, np.ndarray]:
    pre = [k for k, p in enumerate(log["phase"]) if p == "preflight" and log["z_fresh"][k] > 0.5]
    return np.array([log["t"][k] for k in pre]), np.array([log["meas_z"][k] for k in pre])


@pytest.mark.parametrize("name", ["arducopter_4.7dev_takeoff_a", "arducopter_4.7dev_takeoff_b"])
def test_liftoff_on_the_recorded_ardupilot_takeoffs_is_seen_when_the_vehicle_climbs(name):
    log = _log(name)
    t, z, thrust = _altitude_after_arming(log)
    first_move = t[np.argmax(np.abs(z - z[0]) > 0.005)]   # the first 1 cm step of relative_alt
    k = detect_liftoff(t, z)
    assert k is not None
    # not while ArduCopter held it on the ground (2.6 s, thrust at twice the hover meanwhile) ...
    assert t[k] >= first_move > 2.4
    assert np.all(thrust[t < 2.4] > 0.8)
    # ... and at once after: within 0.15 s and 0.15 m of the first rise
    assert t[k] - first_move <= 0.15
    assert z[0] - z[k] <= 0.15
    # the ground before arming is not a liftoff
    assert detect_liftoff(*_preflight_altitude(log)) is None


def test_liftoff_on_the_recorded_px4_takeoff_despite_the_estimators_drift_on_the_ground():
    log = _log("px4_v1.16_sih_identify")
    pre_t, pre_z = _preflight_altitude(log)
    drift = (pre_z[0] - pre_z[-1]) / (pre_t[-1] - pre_t[0])
    assert drift > 0.05                       # EKF2's altitude climbs 0.1 m/s with the vehicle on the ground
    assert detect_liftoff(pre_t, pre_z) is None
    t, z, _ = _altitude_after_arming(log)
    k = detect_liftoff(t, z)
    assert k is not None and t[k] <= 0.2      # PX4 lifted off at once, thrust 1.0
    assert z[0] - z[k] <= 0.08


def test_liftoff_needs_the_rise_on_consecutive_samples_and_ignores_noise():
    rng = np.random.default_rng(3)
    det = LiftoffDetector()
    t = np.arange(0.0, 20.0, 0.004)
    # 20 s on the ground at 5 mm of noise (the simulator's default), one 10 cm outlier
    z = rng.normal(0.0, 0.005, t.size)
    z[2000] = -0.1
    assert not any(det.update(a, b) for a, b in zip(t, z, strict=True))
    assert det.liftoff is None
    for a in np.arange(20.0, 21.0, 0.004):     # then a climb at 0.5 m/s
        if det.update(float(a), -0.5 * (float(a) - 20.0)):
            break
    assert det.liftoff is not None and 20.0 < det.liftoff[0] < 20.1


def test_the_collective_while_waiting_rises_from_the_spoolup_and_is_bounded():
    assert takeoff_thrust(0.0, 0.8, 0.25, 1.2) == pytest.approx(0.8)
    assert takeoff_thrust(0.8, 0.8, 0.25, 1.2) == pytest.approx(1.0)
    assert takeoff_thrust(100.0, 0.8, 0.25, 1.2) == pytest.approx(1.2)


@pytest.mark.parametrize("name", ["arducopter_4.7dev_takeoff_a", "arducopter_4.7dev_takeoff_b"])
def test_the_log_judge_takes_the_takeoff_from_liftoff(name):
    """Judged from the scenario's first row, the 2.6 s on the ground counted as the takeoff's deviation
    (1.82 m, the issue's figure); from liftoff what is left is the wound-up climb's overshoot."""
    log = _log(name)
    judged = judge_flight(log, load_config(None).controller)
    assert 2.4 < judged.liftoff_t < 2.8
    # the companion that did not wait climbed to 3 m for a 2 m step: an overshoot of about 1 m and more
    assert 0.9 < judged.max_deviation["z"] < 1.8
    # without the liftoff (the scenario taken to start in the air) the judge would see the wait too
    air = dict(log)
    air["meas_z"] = [z - 0.5 * max(0.0, t - log["t"][0]) for z, t in zip(log["meas_z"], log["t"], strict=True)]
    assert math.isnan(judge_flight(air, load_config(None).controller).liftoff_t)
