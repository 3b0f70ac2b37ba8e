"""The rates output's yaw on the calibrated PX4 (SIH airframe, EKF2's ATTITUDE): issue 11's yaw bounds.

The log judge's yaw figure counts the takeoff as yaw's own step, and there EKF2's in-flight heading
alignment at 1.5 m steps the measured yaw by more than a degree in one sample: no controller can keep
that figure within 1°. Over the yaw doublet itself, and for the yaw held while roll and pitch fly, the
companion's yaw model decides: the step fit of the yaw loop (3.2 1/s, 120 ms, DESIGN §5b) holds yaw
1.11° off its command, a model gain of 2.0 1/s (more of the angle error in the setpoint, through a/k)
0.83° (docs/design.md, "Rates output: measurements"; ``--study yaw-gain``). In process (the runtime's
lockstep sequence, ~4 s per flight).
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from companion.config import load_config
from companion.log_metrics import judge_flight

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT / "tests"))

import rates_output_study as study  # noqa: E402
from inprocess_flight import fly, judged_figures  # noqa: E402

SIH = ROOT / "src" / "companion" / "data" / "sih_vehicle.yaml"


def _fly(yaw_gain: float) -> tuple[dict[str, float], float, float]:
    sim = load_config(SIH)
    comp = load_config(None, overrides=study.companion_model((21.0, 21.0, yaw_gain), (0.04, 0.04, 0.12)))
    f = fly(sim, comp)
    judged = judge_flight(f.flight, comp.controller)
    doublet, step = study.yaw_parts(f.flight, judged.series)
    return judged_figures(judged), doublet, step


@pytest.fixture(scope="module")
def tuned() -> tuple[dict[str, float], float, float]:
    return _fly(2.0)


def test_yaw_model_for_the_control_holds_yaw_within_issue_11s_bounds(tuned):
    figures, doublet, _ = tuned
    assert figures["roll"] <= 0.8 and figures["pitch"] <= 0.8
    assert doublet <= 1.0            # the yaw doublet, judged as the issue judges it
    assert figures["yaw_hold"] <= 1.0


def test_the_step_fit_of_the_yaw_loop_holds_yaw_worse():
    figures, doublet, _ = _fly(3.2)
    assert figures["yaw_hold"] > 1.0
    assert doublet <= 1.0


def test_the_takeoff_heading_step_sets_the_yaw_figure(tuned):
    """The judge's yaw figure (takeoff included) is at least EKF2's one-sample heading step, over 1°."""
    figures, doublet, step = tuned
    assert step > 1.0
    assert figures["yaw"] >= step > doublet
