"""The discrete low-pass filters PX4 uses on its gyro and its controller outputs, as PX4 builds them.

* :class:`LowPass2p`: PX4's ``math::LowPassFilter2p``, a second-order Butterworth biquad (direct form
  II) for a sample rate ``fs`` and cutoff ``fc`` (Hz); IMU_GYRO_CUTOFF uses it.
* :class:`AlphaFilter`: PX4's ``AlphaFilter``, the first-order ``y += α·(x − y)`` with
  ``α = dt/(dt + 1/(2π·fc))``; IMU_DGYRO_CUTOFF and MC_YAW_TQ_CUTOFF use it.

Plain Python floats (they run at the autopilot's loop rate, per axis).
"""

from __future__ import annotations

import math

__all__ = ["AlphaFilter", "LowPass2p"]


class LowPass2p:
    """Second-order Butterworth low-pass, PX4's LowPassFilter2p.

    Parameters
    ----------
    sample_hz : float
        Sample rate, Hz.
    cutoff_hz : float
        Cutoff, Hz; at or above half the sample rate (or ≤ 0) the filter passes the input through.
    """

    def __init__(self, sample_hz: float, cutoff_hz: float) -> None:
        self.passthrough = not (0.0 < cutoff_hz < 0.5 * sample_hz)
        if self.passthrough:
            self.b0, self.b1, self.b2, self.a1, self.a2 = 1.0, 0.0, 0.0, 0.0, 0.0
        else:
            ohm = math.tan(math.pi * cutoff_hz / sample_hz)
            c = 1.0 + 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm
            self.b0 = ohm * ohm / c
            self.b1 = 2.0 * self.b0
            self.b2 = self.b0
            self.a1 = 2.0 * (ohm * ohm - 1.0) / c
            self.a2 = (1.0 - 2.0 * math.cos(math.pi / 4.0) * ohm + ohm * ohm) / c
        self._d1 = self._d2 = 0.0

    def reset(self, value: float) -> float:
        """Settle the filter at a constant input ``value``; returns it."""
        if self.passthrough:
            return value
        d = value / (self.b0 + self.b1 + self.b2)
        self._d1 = self._d2 = d
        return value

    def apply(self, x: float) -> float:
        """Filter one sample."""
        if self.passthrough:
            return x
        d0 = x - self._d1 * self.a1 - self._d2 * self.a2
        y = d0 * self.b0 + self._d1 * self.b1 + self._d2 * self.b2
        self._d2 = self._d1
        self._d1 = d0
        return y


class AlphaFilter:
    """First-order low-pass ``y += α·(x − y)``, PX4's AlphaFilter.

    Parameters
    ----------
    cutoff_hz : float
        Cutoff, Hz; ≤ 0 passes the input through.
    """

    def __init__(self, cutoff_hz: float) -> None:
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz) if cutoff_hz > 0.0 else 0.0
        self.state = 0.0

    def reset(self, value: float) -> float:
        self.state = value
        return value

    def apply(self, x: float, dt: float) -> float:
        """Filter one sample taken ``dt`` s after the previous one."""
        if self.tau == 0.0:
            self.state = x
        else:
            self.state += dt / (dt + self.tau) * (x - self.state)
        return self.state
