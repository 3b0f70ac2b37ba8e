"""The paper's reference-model state feedback u = −K_x·x + K_r·r, fed by a state from elsewhere.

The HGO law (:class:`companion.core.controller.AttitudeController`) feeds K_x with the observer's
estimate. The comparison laws ``true_rates`` and ``finite_difference`` keep the same K_x, K_r, the
same anti-peaking bounds and the same output stage, and change only where the angle rates and the
climb rate come from; this base class holds what they share.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from companion.config import ControllerConfig, VehicleConfig
from companion.core.design import build_design
from companion.core.observer import bound_estimate
from companion.core.output_stage import ControlOutput, OutputStage, StageOutputs
from companion.core.reference_feedback import ReferenceFeedback


class StateFeedbackLaw(StageOutputs):
    """K_x·x + K_r·r with the HGO's gains, on a state x = [φ φ̇ θ θ̇ ψ ψ̇ z ż] given by a subclass.

    Parameters
    ----------
    vehicle : VehicleConfig
    controller : ControllerConfig

    Attributes
    ----------
    estimates : tuple of 4 bool
        Per channel (roll, pitch, yaw, altitude), whether the law *estimates* that channel's rate
        (True) or is given it (False); the comparison reports a rate-estimate error only for the former.
    """

    name = "state_feedback"
    estimates: tuple[bool, bool, bool, bool] = (True, True, True, True)

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        self.design = build_design(vehicle, controller)
        self.output = controller.output
        self.bounds = controller.estimate_bounds
        self.stage = OutputStage(vehicle, controller)
        self.feedback = ReferenceFeedback(self.design)
        # latest measurement per channel [φ, θ, ψ (continuous), z] (None before the first)
        self.latest: list[float | None] = [None, None, None, None]

    def prepare(self, dt: float) -> None:
        """Nothing to discretize ahead: the laws' filters are closed-form."""

    def reset(self) -> None:
        """Forget the measurements (a subclass forgets its rates too)."""
        self.stage.reset()
        self.latest = [None, None, None, None]

    def _take(self, meas_attitude: Sequence[float | None] | None, meas_z: float | None) -> list[bool]:
        """Store the fresh samples (a yaw held back is None); returns which channels had one."""
        fresh = [False, False, False, False]
        if meas_attitude is not None:
            for ch in range(3):
                v = meas_attitude[ch]
                if v is not None:
                    self.latest[ch] = float(v)
                    fresh[ch] = True
        if meas_z is not None:
            self.latest[3] = float(meas_z)
            fresh[3] = True
        return fresh

    def _state(self, rates: Sequence[float]) -> list[float]:
        """x from the latest measurements and the given rates [φ̇ θ̇ ψ̇ ż] (all channels measured)."""
        p = self.latest
        return [p[0], rates[0], p[1], rates[1], p[2], rates[2], p[3], rates[3]]  # type: ignore[list-item]

    def law(self, x: Sequence[float], command: Sequence[float]) -> list[float]:
        """u = −K_x·x + K_r·r on [δU1 U2 U3 U4], the yaw error wrapped (:class:`ReferenceFeedback`)."""
        return self.feedback(x, command)

    def fly(self, x: Sequence[float], command: Sequence[float], dt: float) -> ControlOutput:
        """Bound x to the compact set, apply the law, trim and the output stage."""
        xb = bound_estimate(x, self.latest[2], self.latest[3], self.bounds)
        return self.stage.apply_demand(self.law(xb, command), xb[0], xb[2], (xb[1], xb[3], xb[5]), dt, x)

    def held(self) -> list[float]:
        """The state shown while not flying: the latest measurements, rates zero (NaN before any)."""
        p = [math.nan if v is None else v for v in self.latest]
        return [p[0], 0.0, p[1], 0.0, p[2], 0.0, p[3], 0.0]

    def ready(self) -> bool:
        """Every channel has been measured at least once."""
        return all(v is not None for v in self.latest)
