"""Clocks of the simulator: real-time pacing and the lockstep gate (DESIGN §3 "Lockstep").

Both classes are pure bookkeeping over wall-clock times that the caller passes in (from
``time.monotonic()``), so they can be tested without sleeping; the MAVLink server does the waiting.

- :class:`RealTimePacer` schedules control periods on absolute monotonic deadlines
  ``start + k·period / speed``, so that time never drifts with sleep and processing jitter. When it
  falls far behind (the machine was busy) it re-anchors rather than running a burst of catch-up
  ticks, and counts that as a slip.
- :class:`LockstepGate` tracks the current tick of a lockstep run: when it was sent, when to resend
  it, whether it has been answered, and when a silent controller makes the run fall back to real-time
  pacing (only while armed).
"""

from __future__ import annotations

import math


class RealTimePacer:
    """Absolute-deadline pacing of control periods against a monotonic wall clock.

    Parameters
    ----------
    period : float
        Control period in simulation seconds.
    speed : float
        Simulation seconds per wall second (1 = real time, 2 = twice as fast).
    max_lag : float
        Wall seconds behind schedule beyond which the schedule is re-anchored to now.
    """

    def __init__(self, period: float, speed: float = 1.0, max_lag: float = 0.25) -> None:
        if not (speed > 0 and math.isfinite(speed)):
            raise ValueError(f"speed must be a positive finite number, got {speed!r}")
        self.speed = speed
        self.max_lag = max_lag
        self._wall_period = period / speed
        self._anchor = 0.0
        self._k = 0
        self.overruns = 0   # periods that started after their deadline
        self.slips = 0      # re-anchors after falling more than max_lag behind

    @property
    def wall_period(self) -> float:
        """Wall seconds per control period."""
        return self._wall_period

    def start(self, now: float) -> None:
        """Anchor the schedule: the first deadline is one period after ``now`` (wall s)."""
        self._anchor = now
        self._k = 0

    def set_period(self, period: float, now: float) -> None:
        """Change the control period (simulation s) from ``now`` on."""
        self._wall_period = period / self.speed
        self.start(now)

    def deadline(self) -> float:
        """Wall time at which the next period is due."""
        return self._anchor + (self._k + 1) * self._wall_period

    def due(self, now: float) -> bool:
        """Whether the next period is due at wall time ``now``."""
        return now >= self.deadline()

    def consume(self, now: float) -> None:
        """Mark the next period as run at wall time ``now`` (call when :meth:`due`)."""
        late = now - self.deadline()
        self._k += 1
        if late > self._wall_period:
            self.overruns += 1
        if late > self.max_lag:
            self.slips += 1
            self.start(now)


class LockstepGate:
    """State of the current tick in lockstep: answered, resend and fallback timing (wall s).

    Parameters
    ----------
    resend_interval : float
        Wall seconds between resends of an unanswered tick (0.1 s by default).
    fallback_timeout : float
        Wall seconds without an answer, while armed, before falling back to real-time pacing.
    prompt_interval : float
        Least wall seconds between sends of the current tick when the companion asks for it again
        (:meth:`prompt_due`).

    Notes
    -----
    The fallback timer counts only time spent armed and waiting: it restarts when a tick is sent,
    when the vehicle arms and whenever a command is handled, because a companion on the vehicle clock
    sends a command and waits for its acknowledgement before it answers the current tick.

    A companion that answered tick k and hears no tick k+1 sends its answer to k again; arriving
    while k+1 waits for its answer, that repeat says k+1 was lost on the way (or its answer was), and
    the tick is resent at once rather than at the next 0.1 s resend. Under 20 % loss each way a
    round trip fails 36 % of the time, so five tries in the 0.5 s to the fallback are too few (about
    one fallback per 160 ticks); at one try per prompt interval there are about twenty.
    """

    def __init__(self, resend_interval: float, fallback_timeout: float,
                 prompt_interval: float = 0.01) -> None:
        self.resend_interval = resend_interval
        self.fallback_timeout = fallback_timeout
        self.prompt_interval = prompt_interval
        self.tick_ms: int | None = None
        self.answered = False
        self.in_fallback = False
        self.fallbacks = 0
        self.resends = 0
        self.prompted_resends = 0
        self.answers = 0
        self._previous_ms: int | None = None
        self._sent_at = 0.0
        self._first_sent_at = 0.0
        self._waiting_since = 0.0

    def tick_sent(self, tick_ms: int, now: float) -> None:
        """A new tick with time ``tick_ms`` (simulation ms) went out at wall time ``now``."""
        # (a clock that went back, a restart, has no previous tick)
        self._previous_ms = self.tick_ms if self.tick_ms is not None and self.tick_ms < tick_ms else None
        self.tick_ms = tick_ms
        self.answered = False
        self._sent_at = now
        self._first_sent_at = now
        self._waiting_since = now

    def unanswered_for(self, now: float) -> float:
        """Wall seconds since the current tick first went out, while it is unanswered (0 once answered)."""
        return 0.0 if self.answered else now - self._first_sent_at

    def resend_due(self, now: float) -> bool:
        """Whether the unanswered current tick should be sent again now."""
        return not self.answered and now - self._sent_at >= self.resend_interval - 1e-9

    def resent(self, now: float) -> None:
        """The current tick was sent again at ``now``."""
        self.resends += 1
        self._sent_at = now

    def is_repeat_of_previous(self, tick_ms: int) -> bool:
        """Whether an answer carrying ``tick_ms`` repeats the answer to the tick before the current one."""
        return self._previous_ms is not None and tick_ms == self._previous_ms and not self.answered

    def prompt_due(self, now: float) -> bool:
        """Whether a repeated answer to the previous tick should make the current tick go out now."""
        return not self.answered and now - self._sent_at >= self.prompt_interval - 1e-9

    def prompted(self, now: float) -> None:
        """The current tick was sent again at ``now`` because the companion repeated its last answer."""
        self.prompted_resends += 1
        self._sent_at = now

    def next_resend(self) -> float:
        """Wall time of the next resend."""
        return self._sent_at + self.resend_interval

    def activity(self, now: float) -> None:
        """Restart the fallback timer (a command was handled, or the vehicle armed)."""
        self._waiting_since = now

    def answer(self, tick_ms: int) -> bool:
        """An answer carrying ``tick_ms`` arrived; returns True if it answers the current tick."""
        if self.tick_ms is not None and tick_ms == self.tick_ms:
            if not self.answered:
                self.answers += 1
            self.answered = True
            return True
        return False

    def fallback_due(self, now: float, armed: bool) -> bool:
        """Whether to fall back to real-time pacing now (armed, unanswered for fallback_timeout)."""
        return (armed and not self.in_fallback and not self.answered
                and now - self._waiting_since >= self.fallback_timeout - 1e-9)

    def next_fallback(self) -> float:
        """Wall time at which the fallback would fire if still unanswered."""
        return self._waiting_since + self.fallback_timeout

    def enter_fallback(self) -> None:
        """Start real-time pacing; counted."""
        self.in_fallback = True
        self.fallbacks += 1

    def leave_fallback(self) -> None:
        """Answers are back: lockstep again."""
        self.in_fallback = False
