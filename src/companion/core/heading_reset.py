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
"""

from __future__ import annotations

import math
from collections import deque

from companion.core.angles import wrap_pi

__all__ = ["HeadingResets"]

# ATTITUDE.time_boot_ms is truncated to the ms, ODOMETRY.time_usec is not: a sample up to 1 ms
# before a time may be at it
_MS = 1e-3


class HeadingResets:
    """The heading steps of an estimator's resets, to be followed by the controller.

    Feed every ATTITUDE (:meth:`attitude`) and ODOMETRY (:meth:`odometry`) in arrival order; take the
    accumulated step with :meth:`take` each control step, before the step's measurement is used.

    Parameters
    ----------
    history : int
        ATTITUDE samples kept (at 250 Hz, 32 cover ODOMETRY's 30 Hz default with room to spare).

    Attributes
    ----------
    resets : list of (float, float)
        (vehicle time s of the ATTITUDE sample that showed it, step rad) of each reset followed.
    counter : int or None
        The last ``reset_counter`` seen.
    """

    def __init__(self, history: int = 32) -> None:
        self._att: deque[tuple[float, float]] = deque(maxlen=history)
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

    def attitude(self, t: float, yaw: float) -> None:
        """An ATTITUDE at vehicle time ``t`` (s) with its ``yaw`` (rad)."""
        self._att.append((t, yaw))
        if self._waiting is not None:
            self._resolve()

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
