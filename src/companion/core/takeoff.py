"""The takeoff: when the vehicle has left the ground, and the thrust that lifts it meanwhile.

Pure functions and a small class (no clocks: times are given). An autopilot may keep an armed vehicle
on the ground for a while whatever it is sent (ArduCopter: its 2 s delay after arming and its
spool-up, 2.6 s in all, DESIGN §5), and a controller whose altitude channel integrates meanwhile
winds up and overshoots. So the companion's altitude channel waits for liftoff: until the measured
altitude shows it, the z reference and the integrating states are held, and the thrust rises open
loop along :func:`takeoff_thrust`, bounded.

Liftoff is seen in the measured climb: the vehicle has risen by at least ``height`` within the last
``window`` s, on ``confirm`` consecutive samples. A rise over a window (not a height above the
ground at arming) is robust to an estimator that drifts on the ground (PX4 EKF2 after boot: up to
0.1 m/s, i.e. 2 cm in 0.2 s) and to ArduPilot's 1 cm quantization of ``relative_alt``; ``confirm``
makes one outlier harmless.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

__all__ = ["LiftoffDetector", "detect_liftoff", "takeoff_thrust"]


class LiftoffDetector:
    """Says when the vehicle has left the ground, from the measured altitude.

    Parameters
    ----------
    height : float
        m the vehicle must rise within ``window`` (0.03 m: 3 of ArduPilot's 1 cm steps, 4σ of the
        difference of two samples at the default 5 mm altitude noise).
    window : float
        s.
    confirm : int
        Consecutive samples that must show the rise.

    Attributes
    ----------
    liftoff : tuple of 2 float or None
        (t s, z m NED) of the sample that confirmed the liftoff; None before.
    """

    def __init__(self, height: float = 0.03, window: float = 0.2, confirm: int = 2) -> None:
        if height <= 0.0 or window <= 0.0 or confirm < 1:
            raise ValueError("height and window must be positive, confirm at least 1")
        self.height = height
        self.window = window
        self.confirm = confirm
        self.reset()

    def reset(self) -> None:
        """Forget the samples: the vehicle is on the ground."""
        self._samples: deque[tuple[float, float]] = deque()
        self._run = 0
        self.liftoff: tuple[float, float] | None = None

    def update(self, t: float, z: float) -> bool:
        """Take one altitude sample (``t`` s, ``z`` m NED, down); True once liftoff is seen (and after).

        Non-finite samples are ignored.
        """
        if self.liftoff is not None:
            return True
        if not (math.isfinite(t) and math.isfinite(z)):
            return False
        samples = self._samples
        samples.append((t, z))
        # keep the oldest sample inside the window (and nothing older)
        while len(samples) > 1 and samples[1][0] <= t - self.window + 1e-9:
            samples.popleft()
        # a window not yet full counts too: the rise since the first sample
        rise = samples[0][1] - z     # NED: up is negative z
        self._run = self._run + 1 if rise >= self.height else 0
        if self._run >= self.confirm:
            self.liftoff = (t, z)
            return True
        return False


def detect_liftoff(t: Sequence[float], z: Sequence[float], height: float = 0.03, window: float = 0.2,
                   confirm: int = 2) -> int | None:
    """Index of the sample at which :class:`LiftoffDetector` sees liftoff in a recorded series, or None.

    Parameters
    ----------
    t, z : sequences of float, same length
        Sample times (s) and altitudes (m NED, down); NaN entries are skipped.
    """
    det = LiftoffDetector(height, window, confirm)
    for k, (tk, zk) in enumerate(zip(t, z, strict=True)):
        if det.update(float(tk), float(zk)):
            return k
    return None


def takeoff_thrust(elapsed: float, start: float, rate: float, maximum: float) -> float:
    """The open-loop collective while waiting for liftoff, as a fraction of the hover collective (m·g).

    It rises from ``start`` (the spool-up's fraction) at ``rate`` per s and stops at ``maximum``: the
    bound. Above the hover (1.0) the vehicle lifts off at once on an autopilot that lets it; at
    ``maximum`` it then accelerates at most at (maximum − 1)·g, so that the climb at liftoff is gentle.

    Parameters
    ----------
    elapsed : float
        s since the wait began.
    start, rate, maximum : float
        Fraction, fraction per s, fraction.
    """
    return min(start + rate * max(elapsed, 0.0), maximum)
