"""The identification phase's record: every ATTITUDE sample at its own time (runtime/identify.py, issue 16).

On ArduPilot 10 % of the samples arrive two within 2 ms; the companion used to keep only the newer one
per step. Now every new sample is taken (telemetry → measurements → the phase's record) and put at its
own time_boot_ms on the loop's clock.
"""

from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from companion.runtime.identify import flight_record
from companion.runtime.loop import LoopStats
from companion.runtime.measurements import MeasurementTracker
from companion.runtime.telemetry import Telemetry

T = 0.004


def _attitude(ms: int, roll: float, yaw: float = 0.0) -> mavlink.MAVLink_attitude_message:
    return mavlink.MAVLink_attitude_message(ms, roll, 0.0, yaw, 0.0, 0.0, 0.0)


def test_two_samples_in_one_step_are_both_taken_in_order_with_continuous_yaw():
    tel = Telemetry()
    meas = MeasurementTracker(T, T, vehicle_clock=True)
    stats = LoopStats()
    tel.ingest(_attitude(1000, 0.01, yaw=3.14), now=5.0)
    meas.take(tel, 1.0, 5.0, stats)
    tel.ingest(_attitude(1003, 0.02, yaw=-3.14), now=5.003)     # across ±π
    tel.ingest(_attitude(1004, 0.03, yaw=-3.13), now=5.0035)    # 1 ms later, the same step
    tel.ingest(_attitude(1004, 0.99), now=5.0036)               # a resend: not new
    measurement, fresh, _ = meas.take(tel, 1.004, 5.004, stats)
    assert fresh and measurement.attitude == meas.last_att
    assert [s[:2] for s in meas.new_samples] == [(1.003, 0.02), (1.004, 0.03)]
    yaws = [s[3] for s in meas.new_samples]
    assert yaws[0] == pytest.approx(3.14 + (2 * np.pi - 6.28), abs=1e-9)   # continued, not wrapped
    assert yaws[1] - yaws[0] == pytest.approx(0.01, abs=1e-9)
    assert meas.last_att[2] == yaws[1]
    meas.take(tel, 1.008, 5.008, stats)                          # nothing new: nothing recorded
    assert meas.new_samples == []


def test_the_record_puts_each_sample_at_its_own_time_on_the_loop_clock():
    rng = np.random.default_rng(2)
    steps = 12.5 + T * np.arange(200) + rng.uniform(0.0, 0.001, 200)   # a wall clock's steps
    sent = rng.normal(size=(200, 3))
    own = np.sort(rng.uniform(10.0, 10.8, 250))                  # vehicle time, 250 samples
    lag = 2.5                                                    # the loop clock runs 2.5 s ahead
    taken = steps[np.minimum(np.searchsorted(steps, own + lag + 0.0005), 199)]
    angles = rng.normal(size=(250, 3))
    rec = flight_record(steps, sent, np.column_stack((taken, own, angles)))
    offset = float(np.min(taken - own))
    assert np.allclose(rec.sample_t, own + offset)               # their own spacing, pairs kept apart
    assert len(np.unique(rec.sample_t)) == 250
    assert np.all(rec.sample_t <= taken + 1e-12)                 # never after the step that took them
    assert np.array_equal(rec.angles, angles)
    assert np.array_equal(rec.send_t, steps) and np.array_equal(rec.sent, sent)


def test_an_empty_record_is_empty():
    rec = flight_record(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 5)))
    assert rec.sample_t.shape == (0,) and rec.angles.shape == (0, 3)


def test_the_vehicle_clock_keeps_a_lockstep_simulator_waiting_while_the_fit_runs():
    """sim-bridge falls back to real time after 0.5 s (wall) of an unanswered tick unless it handles a
    command: while the fit runs the flight asks for EXTENDED_SYS_STATE every FIT_KEEPALIVE s, and stops
    asking once the fit is done."""
    from types import SimpleNamespace

    from companion.runtime.flight import FIT_KEEPALIVE, MAV_CMD_REQUEST_MESSAGE, MSG_EXTENDED_SYS_STATE, Flight

    now = [0.0]
    sent = []

    class FakeLink:
        def command(self, command, params=(), label=""):
            sent.append((now[0], command, params))

    def wait(done, timeout):
        while not done():          # the session's pump: one 20 ms poll per call
            now[0] += 0.02
        return True

    fit_done_at = 1.3
    session = SimpleNamespace(link=FakeLink(), clock=lambda: now[0], wait=wait)
    Flight._wait_for_fit(SimpleNamespace(session=session), lambda: now[0] >= fit_done_at)
    assert all(c == MAV_CMD_REQUEST_MESSAGE and p == (MSG_EXTENDED_SYS_STATE,) for _, c, p in sent)
    times = np.array([t for t, _, _ in sent])
    assert times[0] == 0.0 and times[-1] < fit_done_at
    assert np.all(np.diff(times) < 0.5)                      # the simulator's fallback never comes
    assert len(sent) == pytest.approx(fit_done_at / FIT_KEEPALIVE, abs=1.5)
