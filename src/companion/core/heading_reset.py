"""Following an estimator's heading resets instead of flying them out (PX4 EKF2, DESIGN §5b).

PX4's EKF2 resets its heading once per flight about 1.5 m up (its in-flight magnetometer alignment):
ATTITUDE's yaw steps by up to ~1° in one sample. Read as a measurement, the step is a yaw rate to the
observer (+34 °/s seen) and a yaw error to the law (the yaw-rate setpoint spiked to −135 °/s): the
vehicle turns to bring the new estimate back onto the old command. PX4's own controllers shift their
yaw setpoint by the reset's step; the companion does the same with its yaw reference, its command and
the observer's yaw state (:meth:`companion.core.controller.AttitudeController.shift_heading`).

ODOMETRY (#331) signals a reset: its ``reset_counter`` (uint8, a sum of heading, velocity and position
resets, start value arbitrary) changes in the message whose quaternion shows the step. A *change* is
watched, never a value. ODOMETRY comes slower than ATTITUDE (50 Hz asked against 250 Hz), so the reset
happened after the previous ODOMETRY and at the latest in the ATTITUDE of this one's update (up to
4 ms after the ODOMETRY's time, DESIGN §5b). The step taken is ATTITUDE's: the largest change between
consecutive ATTITUDE samples over that span. That is the very step the controller's measurement
carries (shifting by anything else would leave the difference to be flown out), between samples 4 ms
apart at 250 Hz, where the vehicle's own turn adds < 0.05° at 10 °/s; ODOMETRY's own quaternion step
spans 20 ms or more and carries the turn. A counter change that is a velocity or position reset shows
no heading step: the shift is then the largest sample-to-sample change of the angle's noise. Messages
may come in either order: the ATTITUDE samples are kept for a few periods.

Until the ODOMETRY comes, the step is already in ATTITUDE (up to 20 ms, five samples at 250 Hz): read
then, it is a yaw rate to the observer and the law answers it with a yaw-rate setpoint, which the
vehicle flies before the shift can follow (on the calibrated PX4, 0.36 rad/s for 12 ms after a 2.2°
reset). So a yaw sample that departs from the line through the two before it by more than the gate
(a 0.26° reset departs by 0.26°) is *held*: :attr:`HeadingResets.holding` says that the yaw samples
since it are not to be used, until the ODOMETRY of that update or a later one tells whether the
counter changed (the step is then followed, and the stepped samples are used shifted) or not (they
are used as they are, a few steps late), or ``max_hold`` s have passed. The gate is ``gate`` or
:data:`GATE_SIGMAS` times the RMS of the departures so far, whichever is larger: an estimator's output
is smooth (departures in flight RMS 0.007–0.02°, at most 0.11° outside the reset, on the recorded
real PX4; RMS 0.02°, at most 0.36°, on the simulator's EKF2), a white-noise angle is not (σ 0.001 rad
departs with an RMS of 0.14°: a 0.2° gate would hold one sample in seven). Departures are watched
from the first ODOMETRY on, and nothing is held before :data:`WARMUP` of them have been seen: a
vehicle that does not signal resets is never held, and its samples are only kept.
"""

from __future__ import annotations

import math
from collections import deque

from companion.core.angles import wrap_pi

__all__ = ["HeadingResets"]

# ATTITUDE.time_boot_ms is truncated to the ms, ODOMETRY.time_usec is not: a sample up to 1 ms
# before a time may be at it
_MS = 1e-3
#: rad (0.2°): below the smallest recorded reset (0.26°), above the angle's own departures in flight
DEFAULT_GATE = math.radians(0.2)
#: s: ODOMETRY comes every 20 ms at the 50 Hz asked, every 33 ms at PX4's 30 Hz default
DEFAULT_MAX_HOLD = 0.1
#: the gate in RMS departures (a Gaussian departs this far once in 5e8 samples)
GATE_SIGMAS = 6.0
#: departures seen before any sample is held; and the running RMS's span (samples, 4 s at 250 Hz)
WARMUP = 50
RMS_SPAN = 1000


class HeadingResets:
    """The heading steps of an estimator's resets, to be followed by the controller.

    Feed every ATTITUDE (:meth:`attitude`) and ODOMETRY (:meth:`odometry`) in arrival order; take the
    accumulated step with :meth:`take` each control step, before the step's measurement is used.

    Parameters
    ----------
    history : int
        ATTITUDE samples kept (at 250 Hz, 32 cover ODOMETRY's 30 Hz default with room to spare).
    gate : float
        rad: the least departure from the line through the two samples before that holds a yaw sample
        (module docstring).
    max_hold : float
        s (vehicle time) after which a held sample is let go without an ODOMETRY's answer.

    Attributes
    ----------
    resets : list of (float, float)
        (vehicle time s of the ATTITUDE sample that showed it, step rad) of each reset followed.
    counter : int or None
        The last ``reset_counter`` seen.
    holds : int
        Yaw samples held so far (each a suspected reset, answered by the ODOMETRY that followed).
    """

    def __init__(self, history: int = 32, gate: float = DEFAULT_GATE, max_hold: float = DEFAULT_MAX_HOLD) -> None:
        self._att: deque[tuple[float, float]] = deque(maxlen=history)
        self.gate = gate
        self.max_hold = max_hold
        self._held_since: float | None = None   # vehicle time of the held sample
        self._jump_t: float | None = None       # the last held sample's time: no line through it
        self._var = 0.0                         # running mean square of the departures, rad²
        self._departures = 0
        self.holds = 0
        self.counter: int | None = None
        self._odo_t: float | None = None      # time of the last ODOMETRY
        # (after, until): a reset after ``after`` s, shown at the latest by the first ATTITUDE at ``until``
        self._waiting: tuple[float, float] | None = None
        self._pending = 0.0
        self._pending_t: float | None = None
        self.resets: list[tuple[float, float]] = []

    def odometry(self, t: float, reset_counter: int) -> None:
        """An ODOMETRY at vehicle time ``t`` (s) with its ``reset_counter``."""
        changed = self.counter is not None and reset_counter != self.counter
        self.counter = reset_counter
        after = self._odo_t if self._odo_t is not None else -math.inf
        self._odo_t = t
        if changed:
            self._waiting = (after, t)
            self._resolve()
        elif self._held_since is not None and t >= self._held_since - _MS:
            self._held_since = None   # the update of the held sample, or a later one: no reset

    def attitude(self, t: float, yaw: float) -> None:
        """An ATTITUDE at vehicle time ``t`` (s) with its ``yaw`` (rad)."""
        att = self._att
        if self.counter is None:   # no ODOMETRY yet: nothing to hold for, nothing waiting
            att.append((t, yaw))
            return
        if self._held_since is not None and t - self._held_since > self.max_hold:
            self._held_since = None
        elif self._held_since is None and len(att) >= 2:
            (t0, y0), (t1, y1) = att[-2], att[-1]
            if t1 > t0 and t > t1 and t1 != self._jump_t:
                off_line = wrap_pi(yaw - y1) - wrap_pi(y1 - y0) * (t - t1) / (t1 - t0)
                gate = max(self.gate, GATE_SIGMAS * math.sqrt(self._var))
                if self._departures >= WARMUP and abs(off_line) > gate:
                    self._held_since = self._jump_t = t
                    self.holds += 1
                else:
                    self._departures += 1
                    self._var += (off_line * off_line - self._var) / min(self._departures, RMS_SPAN)
        att.append((t, yaw))
        if self._waiting is not None:
            self._resolve()

    @property
    def holding(self) -> bool:
        """Whether the yaw samples since a suspected reset are to be held (not used) for now."""
        return self._held_since is not None

    def _resolve(self) -> None:
        """Take the waiting reset's step once the ATTITUDE of the ODOMETRY's update has come."""
        assert self._waiting is not None
        after, until = self._waiting
        samples = list(self._att)
        last = next((k for k, (ts, _) in enumerate(samples) if ts >= until - _MS), None)
        if last is None:
            return
        best: tuple[float, float] | None = None
        for k in range(last, 0, -1):
            if samples[k][0] <= after - _MS:
                break
            step = wrap_pi(samples[k][1] - samples[k - 1][1])
            if best is None or abs(step) > abs(best[1]):
                best = (samples[k][0], step)
        self._waiting = None
        self._held_since = None   # answered: a reset, followed from now on
        if best is not None:   # else no sample before the reset is known: no step to take
            self._pending += best[1]
            if self._pending_t is None:
                self._pending_t = best[0]
            self.resets.append(best)

    def take(self) -> float:
        """The heading step (rad) accumulated since the last call, to be followed now; 0 without a reset."""
        return self.take_timed()[0]

    def take_timed(self) -> tuple[float, float | None]:
        """(:meth:`take`'s step rad, vehicle time s of the first ATTITUDE sample that showed it, or None
        without a reset): from that time on the measurement already carries the step."""
        step, self._pending = self._pending, 0.0
        since, self._pending_t = self._pending_t, None
        return step, since
