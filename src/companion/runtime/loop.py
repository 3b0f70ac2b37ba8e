"""Clocks of the runtime: the wall-clock fixed-rate loop, vehicle-clock ticks, loop statistics.

Wall clock: :class:`FixedRateScheduler` schedules absolute deadlines ``start + k·period`` of a
monotonic clock (no drift from ``sleep(dt)``), drains the socket while it waits, and counts overruns
(deadlines missed entirely are skipped, not bunched) and the lateness of each wake-up (jitter).

Vehicle clock: :class:`TickSource` hands out one tick per SYSTEM_TIME end marker (DESIGN §3
"Lockstep"), with every message that arrived since the previous tick; a tick resent by a lockstep
simulator (same time) is reported as a duplicate so the caller re-sends its answer without stepping.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.runtime.telemetry import Inbox


@dataclass
class LoopStats:
    """Per-run loop statistics (wall clock): lateness of wake-ups, overruns, compute time."""

    steps: int = 0
    overruns: int = 0
    skipped_periods: int = 0
    late_attitude: int = 0
    missing_attitude: int = 0
    late_altitude: int = 0
    missing_altitude: int = 0
    duplicate_ticks: int = 0
    grace_waits: int = 0        # wall clock: deadlines at which the sample had not arrived yet
    predicted_steps: int = 0    # wall clock, timing sample: steps without a sample (max_gap passed)
    jitter: list[float] = field(default_factory=list)      # s, wake-up lateness (wall) / period error
    compute: list[float] = field(default_factory=list)     # s per step, controller + encode + send
    periods: list[float] = field(default_factory=list)     # s between step starts (wall)

    @staticmethod
    def _quantiles(values: list[float]) -> dict[str, float]:
        if not values:
            return {"median": math.nan, "p99": math.nan, "max": math.nan}
        s = sorted(values)
        n = len(s)

        def q(p: float) -> float:
            return s[min(n - 1, max(0, math.ceil(p * n) - 1))]

        return {"median": q(0.5), "p99": q(0.99), "max": s[-1]}

    def summary(self) -> dict[str, Any]:
        jit = {k + "_us": v * 1e6 for k, v in self._quantiles([abs(j) for j in self.jitter]).items()}
        comp = {k + "_us": v * 1e6 for k, v in self._quantiles(self.compute).items()}
        achieved = (len(self.periods) / sum(self.periods)) if self.periods and sum(self.periods) > 0 else math.nan
        return {"steps": self.steps, "overruns": self.overruns, "skipped_periods": self.skipped_periods,
                "late_attitude": self.late_attitude, "missing_attitude": self.missing_attitude,
                "late_altitude": self.late_altitude, "missing_altitude": self.missing_altitude,
                "duplicate_ticks": self.duplicate_ticks, "grace_waits": self.grace_waits,
                "predicted_steps": self.predicted_steps,
                "achieved_rate_hz": achieved,
                "period_jitter": jit, "compute": comp}


class FixedRateScheduler:
    """Absolute-deadline fixed-rate loop on a monotonic clock.

    Parameters
    ----------
    period : float
        Loop period, s.
    clock : callable
        Monotonic clock, s.
    """

    def __init__(self, period: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period = float(period)
        self.clock = clock
        self.start: float | None = None
        self.k = 0

    def align(self, arrival: float, margin: float | None = None, gain: float = 0.1) -> None:
        """Phase-lock the deadlines to just after the samples' arrival (wall time ``arrival``, s).

        A slow first-order loop on the schedule's phase (never on its period): each call moves the
        deadlines a fraction ``gain`` of the way towards ``arrival + margin``, by at most 5 % of a
        period, so a step computes from the samples that have just arrived instead of ones up to a
        period old. ``margin`` defaults to 0.2 ms + 10 % of the period (room for the samples' jitter).
        """
        if self.start is None:
            return
        p = self.period
        m = (0.0002 + 0.1 * p) if margin is None else margin
        last = self.start + (self.k - 1) * p  # the deadline just stepped at
        err = math.remainder(last - (arrival + m), p)  # > 0: the deadline came later than wanted
        self.start -= max(-0.05 * p, min(0.05 * p, gain * err))

    def next_deadline(self) -> float:
        if self.start is None:
            self.start = self.clock()
            self.k = 0
        return self.start + self.k * self.period

    def wait(self, inbox: Inbox, stats: LoopStats, fresh: Callable[[], bool] | None = None,
             grace: float = 0.0) -> tuple[float, int]:
        """Drain the socket until the next deadline; return (lateness s, periods elapsed since the last).

        The lateness is measured from the deadline of the period this step serves (the last one
        due); after an overrun the deadlines missed before it are skipped and counted, and the
        lateness returned is still the full delay from the first deadline missed (the jitter).

        With ``fresh`` and ``grace``: when the period's sample has not arrived by the deadline
        (``fresh()`` False), wait for it up to ``grace`` s longer rather than step on a prediction
        and answer a period late. The grid of deadlines does not move. Spins for the final 0.2 ms
        because select() on a busy machine wakes late.
        """
        deadline = self.next_deadline()
        link = inbox.link
        end = deadline
        while True:
            now = self.clock()
            remaining = end - now
            if remaining <= 0:
                if end == deadline and grace > 0 and fresh is not None and not fresh():
                    end = deadline + grace
                    stats.grace_waits += 1
                    continue
                break
            if end != deadline and fresh is not None and fresh():
                break
            if remaining > 0.0003:
                link.wait_readable(remaining - 0.0002)
            inbox.fill()
        inbox.fill()
        now = self.clock()
        lateness = now - deadline
        advance = 1
        if lateness >= self.period:
            # An overrun: skip the deadlines already missed rather than run them back to back.
            missed = int(lateness // self.period)
            stats.overruns += 1
            stats.skipped_periods += missed
            advance += missed
        self.k += advance
        return lateness, advance


class SampleScheduler:
    """Wall clock, one step per ATTITUDE sample as it arrives (timing ``sample``, :mod:`~companion.runtime.timing`).

    :meth:`wait` drains the socket until an ATTITUDE is queued, or until ``max_gap`` s (wall) have
    passed since the last step without one; it then keeps stepping once per ``period`` on the
    observer's prediction until samples come again (the sequence, the safety checks and the
    link-loss check go on).

    Parameters
    ----------
    period : float
        Loop period, s (the prediction steps' spacing).
    max_gap : float
        s of wall time without a sample before a step on the prediction.
    clock : callable
        Monotonic clock, s.
    """

    def __init__(self, period: float, max_gap: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.period = float(period)
        self.max_gap = float(max_gap)
        self.clock = clock
        self.last_step: float | None = None
        self.predicting = False   # the last step had no sample

    def wait(self, inbox: Inbox, stats: LoopStats) -> tuple[float, bool]:
        """Wait for the next sample; return (lateness s, True when a sample came).

        The lateness is the time from the sample's arrival to now (the reaction time), or from the
        deadline of a prediction step.
        """
        link = inbox.link
        start = self.clock()
        if self.last_step is None:
            self.last_step = start
        deadline = self.last_step + (self.period if self.predicting else self.max_gap)
        while True:
            inbox.fill()
            if inbox.has("ATTITUDE"):
                break
            now = self.clock()
            if now >= deadline:
                break
            link.wait_readable(deadline - now)
        now = self.clock()
        arrived = inbox.arrival_of("ATTITUDE")
        got = arrived is not None
        if got:
            lateness = now - arrived
            self.predicting = False
        else:
            lateness = now - deadline
            self.predicting = True
            stats.predicted_steps += 1
        self.last_step = now
        return lateness, got


#: Wall seconds without a new tick after which a lockstep companion sends its last answer again.
#: A lockstep simulator that gets the answer to the tick before its current one resends the current
#: tick at once (sim_bridge.clock.LockstepGate), so a tick or answer lost on the way costs this long,
#: not the simulator's 0.1 s resend; a healthy round trip on one machine is well under 1 ms.
QUIET_INTERVAL = 0.02


class TickSource:
    """Vehicle-clock ticks: wait for the next SYSTEM_TIME end marker (DESIGN §3 "Lockstep")."""

    def __init__(self, inbox: Inbox, clock: Callable[[], float] = time.monotonic) -> None:
        self.inbox = inbox
        self.clock = clock
        self.last_tick_ms: int | None = None
        self.catch_up = False   # True when the vehicle does not wait for answers (no lockstep)
        self.caught_up = 0      # ticks skipped to catch up

    def next_tick(self, timeout: float, service: Callable[[], None],
                  on_quiet: Callable[[], None] | None = None) -> tuple[int | None, bool]:
        """Wait up to ``timeout`` s of wall time for a tick.

        A wait that wakes past its deadline gives up without reading the socket again: what queued
        while this process was stopped (SIGSTOP) is old, and no setpoint is computed from it (DESIGN §7).
        ``on_quiet`` (lockstep: send the last answer again) is called every :data:`QUIET_INTERVAL` s
        of the wait without a tick.

        Returns
        -------
        (tick_ms, duplicate)
            ``tick_ms`` None on timeout; ``duplicate`` True for a resent tick already answered.
        """
        start = self.clock()
        give_up = start + timeout
        quiet_at = start + QUIET_INTERVAL
        while True:
            tick = self.inbox.process_until_tick()
            if tick is not None:
                if self.last_tick_ms is not None and tick <= self.last_tick_ms:
                    return tick, True
                # Not in lockstep the vehicle does not wait: when we fell behind, take in the ticks
                # already queued and step once at the newest (their samples are ingested in order).
                while self.catch_up and self.inbox.has("SYSTEM_TIME"):
                    newer = self.inbox.process_until_tick()
                    if newer is None or newer <= tick:
                        break
                    tick = newer
                    self.caught_up += 1
                self.last_tick_ms = tick
                return tick, False
            now = self.clock()
            if now >= give_up:
                return None, False
            if on_quiet is not None and now >= quiet_at:
                on_quiet()
                quiet_at = now + QUIET_INTERVAL
            service()
            wake = give_up if on_quiet is None else min(give_up, quiet_at)
            self.inbox.link.wait_readable(max(0.0, min(0.02, wake - now)))
            self.inbox.fill()
