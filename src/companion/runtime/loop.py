"""Clocks of the runtime: telemetry bookkeeping, the wall-clock fixed-rate loop, vehicle-clock ticks.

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
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from companion.runtime.link import MavLink, px4_mode_name

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_LANDED_STATE_ON_GROUND = 1

ALTITUDE_MESSAGES = {"local_position_ned": "LOCAL_POSITION_NED", "altitude": "ALTITUDE",
                     "global_position_int": "GLOBAL_POSITION_INT"}
ALTITUDE_MESSAGE_IDS = {"local_position_ned": 32, "altitude": 141, "global_position_int": 33}


@dataclass
class Sample:
    """One received sample: vehicle time (s, from the message), values, wall receive time (s)."""

    t: float
    values: tuple[float, ...]
    received: float


@dataclass
class Telemetry:
    """The newest of everything received from the vehicle.

    ``attitude`` values: (roll, pitch, yaw, p, q, r), rad and rad/s (the rates only for logs).
    ``altitude`` values: (z,), m NED (down), whatever the configured source message.
    The ``*_new`` flags say a sample arrived since :meth:`mark_consumed`.
    """

    altitude_source: str = "local_position_ned"
    attitude: Sample | None = None
    altitude: Sample | None = None
    attitude_new: bool = False
    altitude_new: bool = False
    base_mode: int | None = None
    custom_mode: int | None = None
    heartbeats: int = 0
    heartbeat_received: float = -1.0    # wall time the newest heartbeat arrived, s
    signed: bool = False                # the newest heartbeat came MAVLink 2 signed
    landed_state: int | None = None
    vehicle_time: float | None = None   # newest vehicle time seen, s
    vehicle_time_received: float = 0.0  # wall time it was received, s
    statustext: list[tuple[float | None, int, str]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    message_counts: dict[str, int] = field(default_factory=dict)

    @property
    def armed(self) -> bool:
        return self.base_mode is not None and bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def lockstep(self) -> bool:
        return self.base_mode is not None and bool(self.base_mode & MAV_MODE_FLAG_HIL_ENABLED)

    @property
    def mode_name(self) -> str:
        return px4_mode_name(self.custom_mode) if self.custom_mode is not None else "UNKNOWN"

    @property
    def main_mode(self) -> int | None:
        return None if self.custom_mode is None else (self.custom_mode >> 16) & 0xFF

    @property
    def landed(self) -> bool:
        return self.landed_state == MAV_LANDED_STATE_ON_GROUND

    def mark_consumed(self) -> None:
        self.attitude_new = False
        self.altitude_new = False

    def _time(self, ms: int, now: float) -> float:
        t = ms / 1000.0
        if self.vehicle_time is None or t >= self.vehicle_time:
            self.vehicle_time = t
            self.vehicle_time_received = now
        return t

    def ingest(self, msg: Any, now: float) -> None:
        """Record one accepted vehicle message received at wall time ``now`` (s)."""
        kind = msg.get_type()
        self.message_counts[kind] = self.message_counts.get(kind, 0) + 1
        if kind == "ATTITUDE":
            t = self._time(msg.time_boot_ms, now)
            values = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
            # a sample is new only if it is newer than the one we have: a lockstep simulator resends
            # an unanswered tick, and its samples must not correct the observer a second time
            if all(math.isfinite(v) for v in values) and (self.attitude is None or t > self.attitude.t):
                self.attitude = Sample(t, values, now)
                self.attitude_new = True
        elif kind == ALTITUDE_MESSAGES[self.altitude_source]:
            if kind == "LOCAL_POSITION_NED":
                z = float(msg.z)
                t = self._time(msg.time_boot_ms, now)
            elif kind == "ALTITUDE":
                z = -float(msg.altitude_local)
                t = self._time(msg.time_usec // 1000, now)
            else:
                z = -msg.relative_alt / 1000.0
                t = self._time(msg.time_boot_ms, now)
            if math.isfinite(z) and (self.altitude is None or t > self.altitude.t):
                self.altitude = Sample(t, (z,), now)
                self.altitude_new = True
        elif kind == "HEARTBEAT":
            self.base_mode = int(msg.base_mode)
            self.custom_mode = int(msg.custom_mode)
            self.heartbeats += 1
            self.heartbeat_received = now
            self.signed = bool(getattr(msg._header, "incompat_flags", 0) & 1)  # MAVLINK_IFLAG_SIGNED
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif kind == "SYSTEM_TIME":
            self._time(msg.time_boot_ms, now)
        elif kind == "STATUSTEXT":
            text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
            self.statustext.append((self.vehicle_time, int(msg.severity), text.rstrip("\x00")))
        elif kind == "PARAM_VALUE":
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
            self.params[name.rstrip("\x00")] = float(msg.param_value)

    def vehicle_time_now(self, now: float) -> float | None:
        """Estimate of the vehicle clock at wall time ``now`` (s), from the newest message time."""
        if self.vehicle_time is None:
            return None
        return self.vehicle_time + (now - self.vehicle_time_received)


class Inbox:
    """Messages received but not yet processed, so a tick's messages stop at its SYSTEM_TIME."""

    def __init__(self, link: MavLink, telemetry: Telemetry, clock: Callable[[], float] = time.monotonic):
        self.link = link
        self.telemetry = telemetry
        self.clock = clock
        self.queue: deque[tuple[float, Any]] = deque()

    def fill(self) -> None:
        now = self.clock()
        for msg in self.link.receive():
            self.queue.append((now, msg))

    def has(self, kind: str) -> bool:
        """True when a message of this type waits in the queue."""
        return any(m.get_type() == kind for _, m in self.queue)

    def process_all(self) -> None:
        """Ingest everything queued (wall-clock loop)."""
        while self.queue:
            now, msg = self.queue.popleft()
            self.telemetry.ingest(msg, now)

    def process_until_tick(self) -> int | None:
        """Ingest queued messages up to and including the next SYSTEM_TIME; return its time_boot_ms."""
        while self.queue:
            now, msg = self.queue.popleft()
            self.telemetry.ingest(msg, now)
            if msg.get_type() == "SYSTEM_TIME":
                return int(msg.time_boot_ms)
        return None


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


class TickSource:
    """Vehicle-clock ticks: wait for the next SYSTEM_TIME end marker (DESIGN §3 "Lockstep")."""

    def __init__(self, inbox: Inbox, clock: Callable[[], float] = time.monotonic) -> None:
        self.inbox = inbox
        self.clock = clock
        self.last_tick_ms: int | None = None
        self.catch_up = False   # True when the vehicle does not wait for answers (no lockstep)
        self.caught_up = 0      # ticks skipped to catch up

    def next_tick(self, timeout: float, service: Callable[[], None]) -> tuple[int | None, bool]:
        """Wait up to ``timeout`` s of wall time for a tick.

        Returns
        -------
        (tick_ms, duplicate)
            ``tick_ms`` None on timeout; ``duplicate`` True for a resent tick already answered.
        """
        give_up = self.clock() + timeout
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
            service()
            self.inbox.link.wait_readable(min(0.02, give_up - now))
            self.inbox.fill()
