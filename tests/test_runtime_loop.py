"""Clocks and bookkeeping of the runtime, with an injected clock (no sleeping, no sockets)."""

from __future__ import annotations

import itertools
import math
import os

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from companion.core.angles import wrap_pi
from companion.runtime.autopilots.px4 import Px4
from companion.runtime.flight_log import CsvWriter, flight_columns, log_paths, read_csv
from companion.runtime.loop import QUIET_INTERVAL, FixedRateScheduler, LoopStats, TickSource
from companion.runtime.telemetry import Inbox, Telemetry


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class FakeLink:
    """wait_readable advances the fake clock (plus an injected extra delay), receive returns queued msgs."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.extra: list[float] = []
        self.queue: list = []

    def wait_readable(self, timeout: float) -> None:
        self.clock.t += timeout + (self.extra.pop(0) if self.extra else 0.0)

    def receive(self) -> list:
        self.clock.t += 1e-5  # the final spin before a deadline costs time too
        out, self.queue = self.queue, []
        return out


def make(period: float = 0.004):
    clock = FakeClock()
    link = FakeLink(clock)
    tel = Telemetry()
    inbox = Inbox(link, tel, clock)  # type: ignore[arg-type]
    return clock, link, inbox, FixedRateScheduler(period, clock), LoopStats()


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(0.0, 0.0035), min_size=5, max_size=60))
def test_deadlines_are_absolute_and_do_not_drift(delays):
    clock, link, inbox, sched, stats = make()
    start = sched.next_deadline()
    for k, d in enumerate(delays, start=1):
        link.extra.append(d)
        lateness, periods = sched.wait(inbox, stats)
        assert periods == 1
        assert lateness >= 0.0
        # the k-th deadline is start + k·P exactly, however late the previous wake-ups were
        assert sched.next_deadline() == pytest.approx(start + k * sched.period, abs=1e-12)
        clock.t += 0.0005  # the step's own compute time
    assert stats.overruns == 0


def test_overrun_skips_missed_deadlines_instead_of_bunching():
    clock, _link, inbox, sched, stats = make()
    start = sched.next_deadline()
    sched.wait(inbox, stats)
    clock.t += 0.0105  # the step at deadline 0 took 2.6 periods: deadlines 4 and 8 ms went by
    lateness, periods = sched.wait(inbox, stats)
    # one deadline skipped; this step serves the 8 ms deadline, 2 periods after the last one
    assert stats.overruns == 1 and stats.skipped_periods == 1
    assert periods == 2
    assert lateness == pytest.approx(0.0105 + 1e-5 - sched.period, abs=1e-4)  # the full delay: jitter
    assert sched.next_deadline() == pytest.approx(start + 3 * sched.period)


def test_align_locks_the_phase_to_the_arrivals_and_keeps_the_period():
    _clock, _link, inbox, sched, stats = make()
    origin = sched.next_deadline()
    p = sched.period
    phase = 0.0017  # the vehicle's samples arrive 1.7 ms after our original grid, every period

    def latest_arrival(before: float) -> float:
        return origin + math.floor((before - origin - phase) / p) * p + phase

    for _ in range(400):
        sched.wait(inbox, stats)
        last = sched.start + (sched.k - 1) * p
        sched.align(latest_arrival(last), margin=0.0005)
    last = sched.start + (sched.k - 1) * p
    # the deadlines now fall 0.5 ms after the arrivals, and the period is untouched
    assert last - latest_arrival(last) == pytest.approx(0.0005, abs=2e-5)
    assert sched.period == p


def test_align_moves_the_phase_slowly():
    clock, _link, inbox, sched, stats = make()
    sched.next_deadline()
    sched.wait(inbox, stats)
    before = sched.start
    sched.align(clock.t - 0.0019, margin=0.0)  # arrival far from the deadline
    assert abs(sched.start - before) <= 0.05 * sched.period + 1e-15


def msg(kind: str, **fields):
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    m = getattr(enc, kind.lower() + "_encode")(**fields)
    return m


def test_telemetry_altitude_sources_are_z_down():
    for source, m, z in (
        ("local_position_ned", msg("LOCAL_POSITION_NED", time_boot_ms=10, x=0, y=0, z=-2.5, vx=0, vy=0, vz=0), -2.5),
        ("altitude", msg("ALTITUDE", time_usec=10000, altitude_monotonic=0, altitude_amsl=0, altitude_local=2.5,
                         altitude_relative=0, altitude_terrain=0, bottom_clearance=0), -2.5),
        ("global_position_int", msg("GLOBAL_POSITION_INT", time_boot_ms=10, lat=0, lon=0, alt=0, relative_alt=2500,
                                    vx=0, vy=0, vz=0, hdg=0), -2.5),
    ):
        tel = Telemetry(altitude_source=source)
        tel.ingest(m, 1.0)
        assert tel.altitude is not None and tel.altitude.values[0] == pytest.approx(z), source
        assert tel.altitude.t == pytest.approx(0.010)
        assert tel.altitude_new


def test_telemetry_heartbeat_flags_and_mode():
    tel = Telemetry(dialect=Px4())
    tel.ingest(msg("HEARTBEAT", type=2, autopilot=12, base_mode=1 | 128 | 32, custom_mode=6 << 16,
                   system_status=4), 5.0)
    assert tel.armed and tel.lockstep and tel.mode_name == "OFFBOARD" and tel.in_control
    assert tel.autopilot == 12 and tel.vehicle_type == 2
    assert tel.heartbeat_received == 5.0
    tel.ingest(msg("HEARTBEAT", type=2, autopilot=12, base_mode=1, custom_mode=(4 << 16) | (6 << 24),
                   system_status=4), 6.0)
    assert not tel.armed and not tel.lockstep and tel.mode_name == "AUTO.LAND" and not tel.in_control


def test_nan_attitude_is_not_a_sample():
    tel = Telemetry()
    tel.ingest(msg("ATTITUDE", time_boot_ms=4, roll=float("nan"), pitch=0, yaw=0, rollspeed=0, pitchspeed=0,
                   yawspeed=0), 1.0)
    assert tel.attitude is None and not tel.attitude_new


def test_ticks_stop_at_system_time_and_flag_resends():
    clock = FakeClock()
    link = FakeLink(clock)
    tel = Telemetry()
    inbox = Inbox(link, tel, clock)  # type: ignore[arg-type]
    ticks = TickSource(inbox, clock)
    link.queue = [msg("ATTITUDE", time_boot_ms=4, roll=0.1, pitch=0, yaw=0, rollspeed=0, pitchspeed=0, yawspeed=0),
                  msg("SYSTEM_TIME", time_unix_usec=0, time_boot_ms=4),
                  msg("ATTITUDE", time_boot_ms=8, roll=0.2, pitch=0, yaw=0, rollspeed=0, pitchspeed=0, yawspeed=0),
                  msg("SYSTEM_TIME", time_unix_usec=0, time_boot_ms=8),
                  msg("SYSTEM_TIME", time_unix_usec=0, time_boot_ms=8)]
    inbox.fill()
    assert ticks.next_tick(1.0, lambda: None) == (4, False)
    assert tel.attitude.values[0] == pytest.approx(0.1)  # the next tick's sample is not consumed yet
    assert ticks.next_tick(1.0, lambda: None) == (8, False)
    assert tel.attitude.values[0] == pytest.approx(0.2)
    assert ticks.next_tick(1.0, lambda: None) == (8, True)  # a resend of the answered tick
    assert ticks.next_tick(0.05, lambda: None) == (None, False)  # timeout (wall)


def test_a_quiet_wait_repeats_the_last_answer_until_a_tick_comes():
    """In lockstep, no tick for QUIET_INTERVAL after an answer: the answer goes again, every interval."""
    clock = FakeClock()
    link = FakeLink(clock)
    inbox = Inbox(link, Telemetry(), clock)  # type: ignore[arg-type]
    ticks = TickSource(inbox, clock)
    nudges: list[float] = []
    start = clock.t
    assert ticks.next_tick(0.1, lambda: None, lambda: nudges.append(clock.t - start)) == (None, False)
    assert len(nudges) == 4                                # at 0.02, 0.04, 0.06, 0.08 s of the 0.1 s wait
    assert nudges[0] == pytest.approx(QUIET_INTERVAL, abs=1e-3)
    assert all(b - a == pytest.approx(QUIET_INTERVAL, abs=1e-3) for a, b in itertools.pairwise(nudges))
    link.queue = [msg("SYSTEM_TIME", time_unix_usec=0, time_boot_ms=4)]
    nudges.clear()
    assert ticks.next_tick(0.1, lambda: None, lambda: nudges.append(clock.t)) == (4, False)
    assert nudges == []                                    # a tick at once: nothing repeated


def test_wrap_pi():
    assert wrap_pi(math.pi) == pytest.approx(math.pi)
    assert wrap_pi(-math.pi) == pytest.approx(math.pi)
    assert wrap_pi(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_pi(0.3) == pytest.approx(0.3)


def test_loop_stats_quantiles():
    stats = LoopStats(jitter=[i * 1e-6 for i in range(1, 101)], compute=[5e-6] * 10, periods=[0.004] * 10)
    s = stats.summary()
    assert s["period_jitter"]["median_us"] == pytest.approx(50)
    assert s["period_jitter"]["p99_us"] == pytest.approx(99)
    assert s["period_jitter"]["max_us"] == pytest.approx(100)
    assert s["achieved_rate_hz"] == pytest.approx(250)


def test_log_files_and_round_trip(tmp_path):
    flight, timing, summary = log_paths(tmp_path / "FLIGHT.csv")
    assert (flight.name, timing.name, summary.name) == ("FLIGHT.csv", "FLIGHT.timing.csv", "FLIGHT.summary.json")
    cols = flight_columns("rates", ("sat_p", "sat_q", "sat_r", "sat_thrust"))
    for name in ("t", "phase", "cmd_z", "meas_yaw", "est_z_rate", "ref_roll", "u4", "rate_p", "thrust", "sat_thrust"):
        assert name in cols
    w = CsvWriter(flight, ("t", "phase", "x", "flag"))
    w.write([0.1, "scenario", float("nan"), True])
    w.write([1 / 3, "land", 2.0, False])
    w.close()
    with open(flight, "a") as f:
        f.write("0.5,scen")  # a line cut short by a crash
    data = read_csv(flight)
    assert data["t"] == [0.1, 1 / 3]  # full precision round trip
    assert data["phase"] == ["scenario", "land"]
    assert math.isnan(data["x"][0]) and data["flag"] == [1.0, 0.0]


def test_period_stats_are_empty_safe():
    s = LoopStats().summary()
    assert math.isnan(s["period_jitter"]["p99_us"]) and s["steps"] == 0


def test_a_resent_sample_is_not_new_again():
    """A lockstep simulator resends an unanswered tick: its samples must not count as fresh twice."""
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tel = Telemetry()
    att = mav.attitude_encode(1000, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0)
    pos = mav.local_position_ned_encode(1000, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0)
    tel.ingest(att, 1.0)
    tel.ingest(pos, 1.0)
    assert tel.attitude_new and tel.altitude_new
    tel.mark_consumed()
    tel.ingest(att, 1.1)  # the same tick again
    tel.ingest(pos, 1.1)
    assert not tel.attitude_new and not tel.altitude_new
    tel.ingest(mav.attitude_encode(1004, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0), 1.2)
    assert tel.attitude_new and tel.attitude.values[0] == pytest.approx(0.2)
