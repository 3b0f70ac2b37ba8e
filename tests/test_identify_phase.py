"""The identification phase's record put on the fit's uniform grid (runtime/identify.py, issue 7)."""

from __future__ import annotations

import numpy as np

from companion.runtime.identify import uniform_steps

T = 0.004


def _record(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return 12.5 + T * np.arange(n), rng.normal(size=(n, 3)), rng.normal(size=(n, 3))


def test_the_vehicle_clock_record_is_left_as_it_is():
    t, angles, sent = _record(500, 1)
    grid, a, s = uniform_steps(t, angles, sent, T)
    assert grid is t and a is angles and s is sent


def test_a_late_wall_clock_step_holds_the_setpoint_and_has_no_angle():
    t, angles, sent = _record(500, 2)
    keep = np.ones(500, dtype=bool)
    keep[[100, 101, 102, 300]] = False                      # a 16 ms stall and a 8 ms one
    jitter = np.random.default_rng(3).uniform(0.0, 0.4 * T, keep.sum())   # steps late, never early
    jitter[0] = 0.0
    grid, a, s = uniform_steps(t[keep] + jitter, angles[keep], sent[keep], T)
    assert len(grid) == 500
    assert np.allclose(np.diff(grid), T)
    missing = np.flatnonzero(np.isnan(a[:, 0]))
    assert missing.tolist() == [100, 101, 102, 300]
    assert np.array_equal(s[100:103], np.repeat(sent[99:100], 3, axis=0))   # held through the stall
    assert np.array_equal(s[300], sent[299])
    on = np.flatnonzero(keep)
    assert np.array_equal(a[on], angles[on]) and np.array_equal(s[on], sent[on])
