"""Following an estimator's heading resets instead of flying them out (PX4 EKF2, DESIGN §5b).

PX4's EKF2 resets its heading once per flight about 1.5 m up (its in-flight magnetometer alignment):
ATTITUDE's yaw steps by up to ~1° in one sample. Read as a measurement, the step is a yaw rate to the
observer (+34 °/s seen) and a yaw error to the law (the yaw-rate setpoint spiked to −135 °/s): the
vehicle turns to bring the new estimate back onto the old command. PX4's own controllers shift their
yaw setpoint by the reset's step; the companion does the same with its yaw reference, its command and
the observer's yaw state (:meth:`companion.core.controller.AttitudeController.shift_heading`).

ODOMETRY (#331) signals a reset: its ``reset_counter`` (uint8, a sum of heading, velocity and position
resets, start value arbitrary) changes in the message whose quaternion shows the step. A *change* is
watched, never a value. The step taken is ATTITUDE's, of the same update: the last ATTITUDE sample
before the ODOMETRY's time and the first at or after it. That is the very step the controller's
measurement carries (shifting by anything else would leave the difference to be flown out), from
the stream the companion samples at its loop rate (4 ms apart at 250 Hz, where the vehicle's own
turn adds < 0.05° at 10 °/s; consecutive ODOMETRY messages are 20 ms apart at 50 Hz). A counter
change that is a velocity or position reset shows no heading step, and the shift is then the noise of
two samples. Messages may come in either order: an ATTITUDE already taken in when the ODOMETRY
arrives is looked up in the last few samples kept.
"""

from __future__ import annotations

from collections import deque

from companion.core.angles import wrap_pi

__all__ = ["HeadingResets"]

# ATTITUDE.time_boot_ms is truncated to the ms, ODOMETRY.time_usec is not: a sample up to 1 ms
# before the ODOMETRY's time may be of the same update
_MS = 1e-3


class HeadingResets:
    """The heading steps of an estimator's resets, to be followed by the controller.

    Feed every ATTITUDE (:meth:`attitude`) and ODOMETRY (:meth:`odometry`) in arrival order; take the
    accumulated step with :meth:`take` each control step, before the step's measurement is used.

    Parameters
    ----------
    history : int
        ATTITUDE samples kept for an ODOMETRY that arrives after the step's sample.

    Attributes
    ----------
    resets : list of (float, float)
        (vehicle time s, step rad) of each reset followed.
    counter : int or None
        The last ``reset_counter`` seen.
    """

    def __init__(self, history: int = 16) -> None:
        self._att: deque[tuple[float, float]] = deque(maxlen=history)
        self.counter: int | None = None
        self._waiting: float | None = None   # time of a reset whose step's sample has not come yet
        self._pending = 0.0
        self.resets: list[tuple[float, float]] = []

    def odometry(self, t: float, reset_counter: int) -> None:
        """An ODOMETRY at vehicle time ``t`` (s) with its ``reset_counter``."""
        changed = self.counter is not None and reset_counter != self.counter
        self.counter = reset_counter
        if not changed:
            return
        before = [s for s in self._att if s[0] < t - _MS]
        after = [s for s in self._att if s[0] >= t - _MS]
        if before and after:
            self._follow(after[0][0], wrap_pi(after[0][1] - before[-1][1]))
        elif before:
            self._waiting = t
        # else: no sample before the reset is known (none yet, or a gap longer than the history):
        # there is no step to take

    def attitude(self, t: float, yaw: float) -> None:
        """An ATTITUDE at vehicle time ``t`` (s) with its ``yaw`` (rad)."""
        if self._waiting is not None and t >= self._waiting - _MS and self._att:
            self._follow(t, wrap_pi(yaw - self._att[-1][1]))
            self._waiting = None
        self._att.append((t, yaw))

    def _follow(self, t: float, step: float) -> None:
        self._pending += step
        self.resets.append((t, step))

    def take(self) -> float:
        """The heading step (rad) accumulated since the last call, to be followed now; 0 without a reset."""
        step, self._pending = self._pending, 0.0
        return step
