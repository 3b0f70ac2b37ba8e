"""The reference model's response to the commands, exactly discretized (for logs and metrics)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.config import ControllerConfig
from companion.core.design import Discretization, zoh
from companion.core.model import reference_model

#: a channel's one-step update in plain floats: (Φ row 2k, Φ row 2k+1 over its two states, Γ over its command)
_ChannelStep = tuple[float, float, float, float, float, float]


def _channel_steps(d: Discretization) -> tuple[_ChannelStep, ...] | None:
    """Φ and Γ as four decoupled channels (states 2k, 2k+1 driven by command k), or None when not so."""
    phi, gamma = d.Phi, d.Gamma
    steps = []
    for k in range(4):
        i = 2 * k
        for row in (i, i + 1):
            if (np.count_nonzero(phi[row, :i]) or np.count_nonzero(phi[row, i + 2:])
                    or np.count_nonzero(gamma[row, :k]) or np.count_nonzero(gamma[row, k + 1:])):
                return None
        steps.append((float(phi[i, i]), float(phi[i, i + 1]), float(phi[i + 1, i]), float(phi[i + 1, i + 1]),
                      float(gamma[i, k]), float(gamma[i + 1, k])))
    return tuple(steps)


class ReferenceModel:
    """x_r⁺ = Φ_r·x_r + Γ_r·r: the response the controller is designed to give.

    The state is held as plain floats (:attr:`values`); :attr:`x` is it as an array (a copy). The
    model's channels are decoupled (Φ_r block diagonal, each command driving its own channel), so a
    step is each channel's two rows with the zero terms left out: the same floats as the matrix
    products (each row summed from 0 in column order, as numpy's product here), for finite states and
    commands; anything else goes through the matrix products themselves.

    Parameters
    ----------
    controller : ControllerConfig
        Damping and natural frequency per channel.
    """

    def __init__(self, controller: ControllerConfig) -> None:
        self.A_r, self.B_r = reference_model(controller.reference.damping,
                                             controller.reference.natural_frequency)
        self._cache: dict[int, tuple[Discretization, tuple[_ChannelStep, ...] | None]] = {}
        self.values: list[float] = [0.0] * 8

    @property
    def x(self) -> np.ndarray:
        """The state [φ φ̇ θ θ̇ ψ ψ̇ z ż], shape (8,): a copy (set it with :meth:`reset`)."""
        return np.array(self.values, dtype=float)

    def prepare(self, dt: float) -> None:
        """Discretize for period ``dt`` (s) now, outside the control loop."""
        self._discretization(dt)

    def _discretization(self, dt: float) -> tuple[Discretization, tuple[_ChannelStep, ...] | None]:
        key = round(dt * 1e7)
        d = self._cache.get(key)
        if d is None:
            z = zoh(self.A_r, self.B_r, dt)
            d = self._cache[key] = (z, _channel_steps(z))
        return d

    def reset(self, x0: Sequence[float]) -> None:
        """Start the reference at state x0 = [φ φ̇ θ θ̇ ψ ψ̇ z ż] (shape (8,))."""
        self.values = np.array(x0, dtype=float).tolist()

    def shift(self, index: int, amount: float) -> None:
        """Move one state by ``amount`` (a heading reset followed: the yaw, index 4, rad)."""
        self.values[index] += amount

    def step(self, command: Sequence[float], dt: float) -> list[float]:
        """Advance by dt (s) with command [φ θ ψ z] held; returns the new state (:attr:`values`, 8 floats:
        the list held, not a copy)."""
        d, channels = self._discretization(dt)
        x = self.values
        c = [float(v) for v in command]
        if channels is None or not math.isfinite(sum(x) + sum(c)):
            new = (d.Phi @ np.array(x) + d.Gamma @ np.array(c, dtype=float)).tolist()
        else:
            new = []
            for k, (p00, p01, p10, p11, g0, g1) in enumerate(channels):
                a, b, r = x[2 * k], x[2 * k + 1], c[k]
                new.append((0.0 + p00 * a + p01 * b) + (0.0 + g0 * r))
                new.append((0.0 + p10 * a + p11 * b) + (0.0 + g1 * r))
        self.values = new
        return new
