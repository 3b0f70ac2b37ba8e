"""``finite_difference``: the HGO's K_x fed with differenced angles and altitude (a naive estimator).

Per channel, at each fresh sample y_k taken Δt after the previous one (Δt spans any dropped samples):

    d_k = (y_k − y_{k−1}) / Δt                    (yaw difference wrapped to (−π, π])
    ṙ_k = a·ṙ_{k−1} + (1 − a)·d_k,  a = exp(−ω_c·Δt)

the backward difference through a first-order low-pass of corner ω_c (``controller.finite_difference.
corner``, default 30 rad/s, the order of the HGO's poles at −60 and −100 rad/s), discretized exactly for
a held input. Between samples the rate is held. The angles and the altitude fed to K_x are the latest
measurements themselves.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from companion.config import ControllerConfig, VehicleConfig
from companion.core.angles import wrap_pi
from companion.core.controller import Measurement
from companion.core.laws.state_feedback import StateFeedbackLaw
from companion.core.output_stage import ControlOutput


class DifferenceFilter:
    """Backward difference of a sampled signal through a first-order low-pass (one channel).

    Parameters
    ----------
    corner : float
        Low-pass corner ω_c, rad/s.
    wrap : bool
        Wrap the difference to (−π, π] (a yaw angle).
    """

    def __init__(self, corner: float, wrap: bool = False) -> None:
        self.corner = corner
        self.wrap = wrap
        self.reset()

    def reset(self) -> None:
        """Forget the previous sample and the filtered rate."""
        self.previous: float | None = None
        self.elapsed = 0.0
        self.rate = 0.0

    def update(self, value: float | None, dt: float) -> float:
        """Advance by ``dt`` (s) with a fresh sample ``value`` (or None); returns the filtered rate."""
        self.elapsed += dt
        if value is None:
            return self.rate
        if self.previous is not None and self.elapsed > 0.0:
            diff = value - self.previous
            if self.wrap:
                diff = wrap_pi(diff)
            raw = diff / self.elapsed
            a = math.exp(-self.corner * self.elapsed)
            self.rate = a * self.rate + (1.0 - a) * raw
        self.previous = value
        self.elapsed = 0.0
        return self.rate


class FiniteDifferenceLaw(StateFeedbackLaw):
    """K_x·[measured angles and altitude, filtered backward differences] + K_r·r.

    Parameters
    ----------
    vehicle : VehicleConfig
    controller : ControllerConfig
        ``finite_difference.corner`` sets the low-pass corner (rad/s).
    """

    name = "finite_difference"

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        super().__init__(vehicle, controller)
        self.corner = controller.finite_difference.corner
        self.filters = [DifferenceFilter(self.corner, wrap=(ch == 2)) for ch in range(4)]

    def reset(self) -> None:
        """Forget the measurements and the filtered rates."""
        super().reset()
        for f in self.filters:
            f.reset()

    def step(self, meas: Measurement, command: Sequence[float], dt: float, active: bool) -> ControlOutput:
        """One control period; the same contract as :meth:`AttitudeController.step`.

        While not active the filters keep the latest sample but hold their rate at zero, so the first
        difference in flight is taken against the last sample on the ground.
        """
        att = meas.attitude
        y = (att[0], att[1], att[2], meas.z) if att is not None else (None, None, None, meas.z)
        self._take(att, meas.z)
        rates = [f.update(v, dt) for f, v in zip(self.filters, y, strict=True)]
        if not active or not self.ready():
            for f in self.filters:
                f.rate = 0.0
            return self.stage.neutral(dt, self.held())
        return self.fly(self._state(rates), command, dt)
