"""The simulator's ``autopilot.rate_loop.type: second_order``: a step test measures what is configured."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from companion.config import ConfigError, load_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import identify_rate_loop as irl

#: (axis, ωn rad/s, ζ, τ s, step rad/s): DESIGN §5b's PX4 roll and pitch, §5's ArduPilot yaw
CASES = [("roll", 20.8, 0.65, 0.007, 0.1), ("pitch", 21.3, 0.71, 0.002, 0.1), ("yaw", 6.0, 0.5, 0.028, 0.1)]


@pytest.mark.parametrize(("axis", "wn", "zeta", "delay", "step"), CASES, ids=[c[0] for c in CASES])
def test_second_order_rate_loop_realises_what_is_configured(axis, wn, zeta, delay, step):
    """A step test (noise off) fits the configured ωn and ζ within 3 % and the delay within 1 ms."""
    params = {"natural_frequency": {"roll": 20.0, "pitch": 20.0, "yaw": 20.0},
              "damping": {"roll": 0.7, "pitch": 0.7, "yaw": 0.7}, "delay": {"roll": 0.01, "pitch": 0.01, "yaw": 0.01}}
    for key, value in (("natural_frequency", wn), ("damping", zeta), ("delay", delay)):
        params[key][axis] = value
    cfg = load_config(None, autopilot_profile="px4_ideal", overrides={
        **dict(irl.NOISE_FREE), "autopilot.rate_loop.type": "second_order", "autopilot.rate_loop.second_order": params})
    r = irl.step_response(cfg, irl.AXES.index(axis), step, 1.5 if axis == "yaw" else 0.5)
    got_wn, got_zeta, got_delay, rms = irl.fit_second_order(r.t, r.w, step)
    assert got_wn == pytest.approx(wn, rel=0.03)
    assert got_zeta == pytest.approx(zeta, rel=0.03)
    assert got_delay == pytest.approx(delay, abs=0.001)
    assert rms < 0.01


def test_type_second_order_needs_its_section():
    with pytest.raises(ConfigError, match=r"autopilot\.rate_loop\.second_order: missing key"):
        load_config(None, overrides={"autopilot.rate_loop.type": "second_order"})
