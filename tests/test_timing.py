"""Timing against an autopilot that cannot deliver the asked rate (issue 11): the delivery's figures,
the choice of the wall-clock loop's timing, and the per-sample loop's time base (an injected clock,
scripted arrivals, no sleeping)."""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass, field

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from companion.runtime.loop import LoopStats, SampleScheduler
from companion.runtime.outcome import FlightAbort
from companion.runtime.telemetry import Inbox, Telemetry
from companion.runtime.timing import FIXED, SAMPLE, TimingChoice, choose_timing, delivery_from_arrivals

PERIOD = 0.004


def px4_like(n: int = 500, every: tuple[int, ...] = (1, 1, 1, 1, 2, 1, 1, 1, 1, 3, 1, 1)) -> list[tuple[float, float]]:
    """(wall, vehicle) arrival times on a 4 ms grid with 8 and 12 ms gaps, 0.9 ms late."""
    out, k = [], 0
    for i in range(n):
        k += every[i % len(every)]
        out.append((100.0 + k * PERIOD + 0.0009, k * PERIOD))
    return out


def test_the_delivery_of_a_px4_like_stream():
    d = delivery_from_arrivals(px4_like())
    # 12 samples per 15 grid steps of 4 ms: 200 Hz, gaps 4 (10 of 12), 8 and 12 ms
    assert d.rate_hz == pytest.approx(200.0, rel=0.01)
    assert d.gaps_text() == "4/8/12 ms"
    assert d.gap_median == pytest.approx(0.004) and d.gap_max == pytest.approx(0.012)
    assert d.delay_jitter_p99 == pytest.approx(0.0, abs=1e-9) and d.pace == pytest.approx(1.0)


def test_too_few_samples_are_no_figures():
    d = delivery_from_arrivals([(1.0, 0.0)])
    assert d.samples == 1 and math.isnan(d.rate_hz)
    assert choose_timing("fixed", 250.0, d).reason == "ATTITUDE's delivery not measured"


def test_the_timing_says_what_the_vehicle_delivers_and_what_it_means():
    px4 = delivery_from_arrivals(px4_like())
    full = delivery_from_arrivals(px4_like(every=(1,)))
    fixed = choose_timing("fixed", 250.0, px4)
    assert fixed.mode == FIXED
    assert fixed.reason.startswith("ATTITUDE at 200.2 Hz of the 250 Hz asked, gaps 4/8/12 ms: about 20% of the "
                                   "periods fly on the observer's prediction")
    assert "a fixed 250 Hz loop" in fixed.text(250.0)
    sample = choose_timing("sample", 250.0, px4)
    assert sample.mode == SAMPLE and "does not serve the asked rate" in sample.reason
    assert sample.max_gap == pytest.approx(2 * 0.012)   # twice its longest usual gap
    assert "one step per ATTITUDE sample" in sample.text(250.0)
    assert "serves the asked rate" in choose_timing("fixed", 250.0, full).reason
    # a 100 Hz loop is served by the same 200 Hz stream
    assert "serves the asked rate" in choose_timing("fixed", 100.0, px4).reason
    assert choose_timing("sample", 250.0, None).mode == SAMPLE


# --------------------------------------------------------------------------- the per-sample loop


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class ScriptedLink:
    """Delivers (wall time, message) pairs when the injected clock reaches them."""

    def __init__(self, clock: Clock, arrivals: list[tuple[float, object]]) -> None:
        self.clock = clock
        self.arrivals = sorted(arrivals, key=lambda a: a[0])
        self.last_rx: float | None = None

    def wait_readable(self, timeout: float) -> None:
        nxt = self.arrivals[0][0] if self.arrivals else math.inf
        self.clock.t = max(self.clock.t, min(self.clock.t + max(timeout, 0.0), nxt))

    def receive(self) -> list:
        self.clock.t += 1e-5  # a read costs time too (the fixed loop spins its last 0.2 ms on it)
        out = []
        while self.arrivals and self.arrivals[0][0] <= self.clock.t:
            out.append(self.arrivals.pop(0)[1])
        if out:
            self.last_rx = self.clock.t
        return out


def attitude(t: float) -> object:
    return mavlink.MAVLink_attitude_message(round(t * 1000), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_the_sample_scheduler_steps_at_each_arrival_and_predicts_after_max_gap():
    clock = Clock()
    link = ScriptedLink(clock, [(100.004, attitude(1.004)), (100.008, attitude(1.008)), (100.040, attitude(1.040))])
    tel = Telemetry()
    inbox = Inbox(link, tel, clock)  # type: ignore[arg-type]
    sched, stats = SampleScheduler(PERIOD, 0.012, clock), LoopStats()
    steps = []
    for _ in range(6):
        _lateness, got = sched.wait(inbox, stats)
        inbox.process_all()
        steps.append((round(clock.t, 3), got))
    # two samples, then nothing for 12 ms (max_gap): predictions once per period until the third comes
    assert steps == [(100.004, True), (100.008, True), (100.020, False), (100.024, False), (100.028, False),
                     (100.032, False)]
    assert stats.predicted_steps == 4


@dataclass
class StubFlight:
    """What run_wall_clock needs of a Flight: records (t, dt, fresh) per step, ends after ``steps``."""

    session: object
    clock: Clock
    steps: int
    period: float = PERIOD
    timing: TimingChoice = field(default_factory=lambda: TimingChoice(SAMPLE, "test", 0.012))
    stats: LoopStats = field(default_factory=LoopStats)
    time_offset: float = 0.0
    time_rebases: int = 0
    setpoint_ms: int | None = None
    rows: list = field(default_factory=list)

    class _S:
        link_loss_timeout = 10.0

    s = _S()

    class _Log:
        def timing_row(self, _row: list) -> None:
            pass

    log = _Log()

    def begin_step(self, t: float, now: float) -> None:
        pass

    def finish_step(self, t: float, dt: float, now: float, tick: object) -> None:
        tel = self.session.tel
        self.rows.append((round(t, 6), round(dt, 6), tel.attitude_new))
        tel.mark_consumed()
        if len(self.rows) >= self.steps:
            raise FlightAbort(0, "done")

    def after_step(self, t: float, now: float) -> None:
        pass


@dataclass
class StubSession:
    tel: Telemetry
    inbox: Inbox
    link: ScriptedLink
    loop_started: bool = True


def test_a_sample_behind_the_predictions_never_compresses_time():
    """The vehicle's clock falls behind ours (a busy simulator re-anchoring): the samples that come
    after the prediction steps are taken one period on, then at their own spacing (never at a
    compressed dt, which would fake fast motion and make the observer diverge)."""
    from companion.runtime.wall_clock import run_wall_clock

    clock = Clock()
    arrivals = [(100.0 + 0.004 * k, attitude(1.0 + 0.004 * k)) for k in range(1, 6)]      # 1.004 .. 1.020
    # the vehicle stalls 100 ms of our time and resumes at its own time 1.024 (it fell behind)
    arrivals += [(100.120 + 0.004 * k, attitude(1.024 + 0.004 * k)) for k in range(0, 40)]
    link = ScriptedLink(clock, arrivals)
    tel = Telemetry()
    inbox = Inbox(link, tel, clock)  # type: ignore[arg-type]
    flight = StubFlight(StubSession(tel, inbox, link), clock, steps=70)
    with pytest.raises(FlightAbort):
        run_wall_clock(flight)  # type: ignore[arg-type]
    ts = [r[0] for r in flight.rows]
    dts = [r[1] for r in flight.rows[1:]]
    assert all(b > a for a, b in itertools.pairwise(ts))
    assert min(dts) >= PERIOD - 1e-9                       # never compressed
    fresh = [r for r in flight.rows if r[2]]
    assert len(fresh) == 45
    # after the re-base the samples come at their own 4 ms spacing
    after = fresh[5:]
    assert [r[1] for r in after[1:]] == [pytest.approx(0.004)] * 39
    assert flight.time_rebases == 1 and flight.time_offset > 0.05
    # the log's time is the vehicle's: held while the vehicle's time catches up, then the samples' own
    assert fresh[-1][0] == pytest.approx(1.024 + 0.004 * 39)
    held = [r for r in fresh[5:] if abs(r[0] * 1e3 - round(r[0] * 1e3)) > 1e-4]  # t_prev + 1 µs, not a sample's ms
    assert held, "the time did not hold while the vehicle caught up"


@pytest.mark.e2e
def test_a_wall_clock_flight_against_the_calibrated_px4_steps_per_sample(tmp_path):
    """sim-bridge in real time with its calibrated PX4 (ATTITUDE at ~207 of the 250 Hz asked) and
    `companion run --clock wall --timing sample`, separate processes over UDP: the start-up measures
    the delivery and says so; the flight ends 0 with nearly every step on a fresh sample and a time base
    that only goes forward. The simulator's offboard-loss timeout and the
    companion's link-loss guard are widened so that a starved machine cannot end the flight."""
    import json
    import subprocess
    import sys

    from companion.runtime.flight_log import log_paths, read_csv
    from companion.testing import ManagedProcess, free_udp_port
    from test_e2e_runtime import ENV

    port = free_udp_port()
    log = tmp_path / "wall.csv"
    sim = ManagedProcess([sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{port}",
                          "--set", "autopilot.offboard_loss_timeout=3.0"], separate=True)
    try:
        comp = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                               "--arm", "--clock", "wall", "--timing", "sample", "--duration", "1.5",
                               "--log", str(log),
                               "--set", "controller.link.link_loss_timeout=2.0"],
                              env=ENV, capture_output=True, text=True, timeout=120)
    finally:
        sim.stop()
        sim.kill()
    assert comp.returncode == 0, comp.stderr
    assert "timing: one step per ATTITUDE sample as it arrives (ATTITUDE at " in comp.stderr
    summary = json.loads(log_paths(log)[2].read_text())
    timing = summary["loop"]["timing"]
    assert timing["mode"] == "sample" and "does not serve the asked rate" in timing["reason"]
    assert 150.0 < timing["delivery"]["rate_hz"] < 240.0
    flight = read_csv(log)
    t = flight["t"]
    assert all(b > a for a, b in itertools.pairwise(t))
    scenario = [i for i, p in enumerate(flight["phase"]) if p == "scenario"]
    fresh = sum(flight["att_fresh"][i] for i in scenario) / len(scenario)
    assert fresh > 0.9   # a fixed 250 Hz loop would have ~17 % of its steps without a sample


def test_the_fixed_loop_steps_once_per_period_on_the_vehicle_time():
    """Timing fixed against the same PX4-like stream: one step per 4 ms period, dt one period, the
    log's time the vehicle's (its newest sample advanced by the wall time since), never backwards."""
    from companion.runtime.wall_clock import run_wall_clock

    clock = Clock()
    arrivals = [(w, attitude(t)) for w, t in px4_like(n=60)]
    link = ScriptedLink(clock, arrivals)
    tel = Telemetry()
    inbox = Inbox(link, tel, clock)  # type: ignore[arg-type]
    flight = StubFlight(StubSession(tel, inbox, link), clock, steps=60,
                        timing=TimingChoice(FIXED, "test", 0.012))
    with pytest.raises(FlightAbort):
        run_wall_clock(flight)  # type: ignore[arg-type]
    ts = [r[0] for r in flight.rows]
    assert all(b > a for a, b in itertools.pairwise(ts))
    assert [r[1] for r in flight.rows] == [pytest.approx(PERIOD)] * len(flight.rows)
    # about one step in six has no sample (the stream's 8 and 12 ms gaps): the observer predicts there
    missing = sum(not r[2] for r in flight.rows[5:])
    assert 0.1 * 55 < missing < 0.35 * 55
