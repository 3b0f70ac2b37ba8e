"""The bundled companion flight against the calibrated PX4 reproduces the real PX4's figures (issue 11).

The companion exactly as it was flown on the real PX4 v1.16 with SIH (rates output, bundled
configuration: the paper's vehicle model and rate model, hover thrust from MPC_THR_HOVER) against
``sim-bridge --config sih_vehicle.yaml`` (the calibrated px4 profile), separate processes over UDP,
judged from the flight log alone as the real flights were (companion.log_metrics), seed 0.

Clock: lockstep (the simulator's ``--lockstep``, the companion on the vehicle clock). The real flights
were on the wall clock; lockstep reproduces their figures (benchmarks/real_px4_comparison.py flies
both) and is deterministic and immune to a busy machine, which a test must be.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from companion.config import load_config
from companion.log_metrics import figures_table, judge_flight
from companion.runtime.flight_log import read_csv

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import real_px4_comparison as rp

pytestmark = pytest.mark.e2e


def test_the_same_flight_reproduces_the_real_px4_figures(tmp_path):
    code, log, _ = rp.fly("calibrated", tmp_path, "lockstep", seed=0)
    assert code == 0
    figures = judge_flight(read_csv(log), load_config(None).controller)
    print("\n" + figures_table({"calibrated": figures}))
    values = rp.figure_values(figures)
    ok = rp.within_real(values)
    # roll, pitch, yaw from the reference model (each over its own steps), the yaw held while roll and
    # pitch fly their doublets, the takeoff step, ATTITUDE received: within ±30 % of the real PX4's four
    # flights. The wander is EKF2's heading, learnt from GNSS velocity as the vehicle tilts (ATTITUDE
    # carries PX4's estimate, sim_bridge.ekf2); without the estimator it was 0.65°.
    for name in ("roll", "pitch", "yaw", "yaw_wander", "z", "attitude_rate_hz"):
        assert ok[name], (name, values[name], rp.REAL_PX4[name])
    assert 0.7 * 0.15 <= figures.steps_without_attitude <= 1.3 * 0.26
    # the estimate moves the measured yaw, not the yaw loop: over the whole scenario the yaw deviates
    # from its restarted reference by about its wander
    assert math.degrees(figures.max_deviation_whole["yaw"]) >= 0.9 * values["yaw_wander"]
