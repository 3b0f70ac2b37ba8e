"""The reference model's response to the commands, exactly discretized (for logs and metrics)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.config import ControllerConfig
from companion.core.design import Discretization, zoh
from companion.core.model import reference_model


class ReferenceModel:
    """x_r⁺ = Φ_r·x_r + Γ_r·r: the response the controller is designed to give.

    Parameters
    ----------
    controller : ControllerConfig
        Damping and natural frequency per channel.
    """

    def __init__(self, controller: ControllerConfig) -> None:
        self.A_r, self.B_r = reference_model(controller.reference.damping,
                                             controller.reference.natural_frequency)
        self._cache: dict[int, Discretization] = {}
        self.x = np.zeros(8)

    def prepare(self, dt: float) -> None:
        """Discretize for period ``dt`` (s) now, outside the control loop."""
        self._discretization(dt)

    def _discretization(self, dt: float) -> Discretization:
        key = round(dt * 1e7)
        d = self._cache.get(key)
        if d is None:
            d = self._cache[key] = zoh(self.A_r, self.B_r, dt)
        return d

    def reset(self, x0: Sequence[float]) -> None:
        """Start the reference at state x0 = [φ φ̇ θ θ̇ ψ ψ̇ z ż] (shape (8,))."""
        self.x = np.array(x0, dtype=float)

    def step(self, command: Sequence[float], dt: float) -> np.ndarray:
        """Advance by dt (s) with command [φ θ ψ z] held; returns the new state, shape (8,)."""
        d = self._discretization(dt)
        self.x = d.Phi @ self.x + d.Gamma @ np.asarray(command, dtype=float)
        return self.x.copy()
