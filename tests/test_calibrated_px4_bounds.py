"""The rates output on the calibrated PX4 (SIH airframe, EKF2's ATTITUDE) within issue 11's bounds.

Judged from the flight log alone, as issue 11 judges the real PX4 (:mod:`companion.log_metrics`): roll
and pitch within 0.8°, yaw within 1.0° of the reference model, the takeoff within 0.1 m, yaw held within
1° of its command while roll and pitch fly. The companion's model for this airframe (docs/usage.md):
rate loop 21 / 21 / 2.0 1/s, 40 / 40 / 120 ms, a 1 s spool-up at 80 % of the hover thrust, the
observer's ε for the measured angle noise (``rates_output_study.SIH_COMPANION``). Two of its choices are
shown to matter: the step fit of the yaw loop (3.2 1/s) holds yaw worse, and
without the spool-up the takeoff starts through the 50 ms motor lag from rest and cannot come within
0.1 m (docs/design.md, "The calibrated PX4"). In process (the runtime's lockstep sequence, its
preflight rows logged; ~4 s per flight).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_config
from companion.log_metrics import LogFigures, judge_flight

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

import rates_output_study as study  # noqa: E402
from inprocess_flight import fly, judged_figures  # noqa: E402


def _fly(yaw_gain: float, spoolup: bool = True) -> tuple[dict[str, float], LogFigures, float, float]:
    sim = load_config(study.SIH_FILE)
    overrides = {**study.SIH_COMPANION, study.M + "gain.yaw": yaw_gain}
    if not spoolup:
        # from rest: no spool-up and no wait for liftoff (the runtime's, issue 16), the scenario's step at once
        overrides["controller.spoolup.duration"] = 0.0
        overrides["controller.takeoff.timeout"] = 0.0
    comp = load_config(None, overrides=overrides)
    f = fly(sim, comp)
    judged = judge_flight(f.flight, comp.controller)
    doublet, step = study.yaw_parts(f.flight, judged.series)
    return judged_figures(judged), judged, doublet, step


@pytest.fixture(scope="module")
def tuned() -> tuple[dict[str, float], LogFigures, float, float]:
    return _fly(2.0)


def test_the_companion_tuned_for_the_airframe_flies_within_issue_11s_bounds(tuned):
    figures, _, _, _ = tuned
    print(f"\n[calibrated PX4] {figures}")
    assert figures["roll"] <= 0.8 and figures["pitch"] <= 0.8
    assert figures["yaw"] <= 1.0
    assert figures["z"] <= 0.1


def test_the_companion_tuned_for_the_airframe_holds_yaw_within_issue_11s_bound(tuned):
    figures, _, _, _ = tuned
    assert figures["yaw_hold"] <= 1.0


def test_the_step_fit_of_the_yaw_loop_holds_yaw_worse(tuned):
    figures, _, doublet, _ = _fly(3.2)
    # 0.90° against the tuned 2.0 1/s's 0.62° (seed 0; before EKF2's output was corrected at its fusion
    # horizon and ATTITUDE's own noise taken from the recordings, 1.16° against 0.84°)
    assert figures["yaw_hold"] > 1.2 * tuned[0]["yaw_hold"]
    assert doublet <= 1.0


def test_without_the_spoolup_the_takeoff_starts_through_the_motor_lag():
    figures, _, _, _ = _fly(2.0, spoolup=False)
    assert figures["z"] > 0.1


def test_the_takeoff_is_the_altitudes_step_and_the_heading_reset_is_followed_not_judged(tuned):
    """Yaw is judged over the yaw doublet: the takeoff, where EKF2 aligns its heading 1.5 m up (a jump of
    the measured yaw in one sample), is z's step. The companion follows the jump (its yaw command moves
    with it), and the judge takes it out of the measured yaw from the sample that showed it: the
    judged series has no such jump."""
    figures, judged, doublet, step = tuned
    assert figures["yaw"] == pytest.approx(doublet)
    assert step > 0.3            # EKF2's in-flight heading alignment, one 4 ms sample
    judged_yaw = judged.series["meas_yaw"]
    judged_yaw = judged_yaw[np.isfinite(judged_yaw)]
    assert math.degrees(np.max(np.abs(np.diff(judged_yaw)))) < 0.3 * step
