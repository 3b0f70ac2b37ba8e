"""The paper's high-gain observer (Eq. 12–14), exactly discretized, with the anti-peaking bounds.

The observer is four decoupled two-state channels (roll, pitch, yaw, altitude), each

    x̂̇ = A·x̂ + B·φ0 + H·(y − C·x̂),

discretized exactly (zero-order hold on φ0 and on the sample) rather than by forward Euler, whose
error grows with the observer's fast poles (−α/ε up to 100 rad/s) times the period and which leaves
the unit circle altogether once that product exceeds 2. A channel is corrected only when it has a
fresh sample; without one it is propagated through the model alone. The hot path is written in plain
floats: at this size numpy's per-call overhead would cost more than the arithmetic.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.config import EstimateBounds
from companion.core.angles import wrap_pi
from companion.core.design import Design, observer_discretization
from companion.core.model import N_OUTPUTS, POSITION_STATES, YAW_STATE

# (Φ 2×2 row-major, Γ_u 2, Γ_y 2) for a corrected step and (Φ, Γ_u) for a predicted one, per channel
_Corrected = tuple[tuple[float, float, float, float], tuple[float, float], tuple[float, float]]
_Predicted = tuple[tuple[float, float, float, float], tuple[float, float]]


def _channel_input(design: Design) -> tuple[int, ...]:
    """Which model input drives each channel (roll → U2, pitch → U3, yaw → U4, altitude → δU1)."""
    inputs = []
    for i in POSITION_STATES:
        (nonzero,) = np.nonzero(design.model.B[i + 1])
        inputs.append(int(nonzero[0]))
    return tuple(inputs)


class HighGainObserver:
    """Discrete HGO for x = [φ φ̇ θ θ̇ ψ ψ̇ z ż].

    Parameters
    ----------
    design : Design
        Model (A, B, C) and observer gain H.
    nominal_model : bool
        True: φ0 = u (the applied model input); False: φ0 = 0, the linear HGO.

    Notes
    -----
    The yaw innovation is wrapped to (−π, π]; the yaw estimate itself stays continuous. Because the
    observer is invariant to a constant shift of a channel's position (A has no position column),
    correcting with ψ̂ + wrap(y − ψ̂) in place of y is exactly the wrapped innovation.
    """

    def __init__(self, design: Design, nominal_model: bool) -> None:
        self._design = design
        self._nominal_model = nominal_model
        self._inputs = _channel_input(design)
        self._cache: dict[int, tuple[list[_Corrected], list[_Predicted]]] = {}
        self.x: list[float] = [0.0] * 8
        self.initialized: list[bool] = [False] * N_OUTPUTS

    # -- discretization -------------------------------------------------------------------------
    def prepare(self, dt: float) -> None:
        """Discretize for period ``dt`` (s) now, so that a step with it costs no matrix exponential.

        A runtime calls this before flying for every period it may step with.
        """
        self._coefficients(dt)

    def _coefficients(self, dt: float) -> tuple[list[_Corrected], list[_Predicted]]:
        key = round(dt * 1e7)  # 0.1 µs resolution: the same period always hits the cache
        found = self._cache.get(key)
        if found is not None:
            return found
        corrected, predicted = observer_discretization(self._design, dt, self._nominal_model)
        m = self._design.model.B.shape[1]
        corr: list[_Corrected] = []
        pred: list[_Predicted] = []
        for ch, i in enumerate(POSITION_STATES):
            j = self._inputs[ch]
            P, G = corrected.Phi.tolist(), corrected.Gamma.tolist()  # plain floats for the hot path
            corr.append(((P[i][i], P[i][i + 1], P[i + 1][i], P[i + 1][i + 1]),
                         (G[i][j], G[i + 1][j]), (G[i][m + ch], G[i + 1][m + ch])))
            P, G = predicted.Phi.tolist(), predicted.Gamma.tolist()
            pred.append(((P[i][i], P[i][i + 1], P[i + 1][i], P[i + 1][i + 1]), (G[i][j], G[i + 1][j])))
        if len(self._cache) > 64:  # a wall-clock loop with jittery dt must not grow this forever
            self._cache.clear()
        self._cache[key] = (corr, pred)
        return corr, pred

    # -- state handling --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the estimate; the next sample of each channel starts it again."""
        self.x = [0.0] * 8
        self.initialized = [False] * N_OUTPUTS

    def hold(self, y: Sequence[float | None]) -> None:
        """Hold each channel with a sample at it: position = measurement, rate = 0.

        Used while disarmed or landed, and to start the observer from the first measurement.
        """
        for ch, value in enumerate(y):
            if value is not None:
                i = POSITION_STATES[ch]
                self.x[i] = float(value)
                self.x[i + 1] = 0.0
                self.initialized[ch] = True

    def step(self, y: Sequence[float | None], phi0: Sequence[float], dt: float) -> None:
        """Advance the estimate by ``dt`` seconds.

        Parameters
        ----------
        y : sequence of 4 float or None
            Fresh samples [φ, θ, ψ, z] (rad, rad, rad wrapped or not, m down); None where a channel
            has no fresh sample this step.
        phi0 : sequence of 4 float
            Model input applied over the last period, [δU1, U2, U3, U4] (N, N·m); ignored by the
            linear HGO.
        dt : float
            Period (s) since the previous step.
        """
        corr, pred = self._coefficients(dt)
        x = self.x
        for ch in range(N_OUTPUTS):
            i = POSITION_STATES[ch]
            value = y[ch]
            if not self.initialized[ch]:
                if value is not None:
                    x[i], x[i + 1] = float(value), 0.0
                    self.initialized[ch] = True
                continue
            v = phi0[self._inputs[ch]]
            p0, p1 = x[i], x[i + 1]
            if value is None:
                (a, b, c, d), (gu0, gu1) = pred[ch]
                x[i] = a * p0 + b * p1 + gu0 * v
                x[i + 1] = c * p0 + d * p1 + gu1 * v
            else:
                if i == YAW_STATE:
                    value = p0 + wrap_pi(value - p0)
                (a, b, c, d), (gu0, gu1), (gy0, gy1) = corr[ch]
                x[i] = a * p0 + b * p1 + gu0 * v + gy0 * value
                x[i + 1] = c * p0 + d * p1 + gu1 * v + gy1 * value


def bound_estimate(x: Sequence[float], latest_yaw: float | None, latest_z: float | None,
                   bounds: EstimateBounds) -> list[float]:
    """Saturate the estimate to the compact set of the paper's anti-peaking remedy.

    Roll and pitch to ±tilt, the angle rates to ±angle_rate, the climb rate to ±climb_rate; yaw and
    altitude to a window around their latest measurement (the yaw estimate is continuous, so it is
    bounded relative to the measurement, never absolutely).

    Parameters
    ----------
    x : sequence of 8 float
        Estimate [φ φ̇ θ θ̇ ψ ψ̇ z ż].
    latest_yaw, latest_z : float or None
        Latest measurements of ψ (rad) and z (m down); None leaves that channel's position unbounded.
    bounds : EstimateBounds

    Returns
    -------
    list of 8 float
    """
    tilt, rate = bounds.tilt, bounds.angle_rate
    out = [
        min(max(x[0], -tilt), tilt), min(max(x[1], -rate), rate),
        min(max(x[2], -tilt), tilt), min(max(x[3], -rate), rate),
        x[4], min(max(x[5], -rate), rate),
        x[6], min(max(x[7], -bounds.climb_rate), bounds.climb_rate),
    ]
    if latest_yaw is not None:
        err = wrap_pi(x[4] - latest_yaw)
        window = bounds.yaw_window
        if abs(err) > window:
            out[4] = x[4] - err + math.copysign(window, err)
    if latest_z is not None:
        w = bounds.altitude_window
        out[6] = min(max(x[6], latest_z - w), latest_z + w)
    return out
