"""The observer's ε for the measured angle noise: the HGO's speed traded against the noise it amplifies.

The high-gain observer's estimation error is bounded by about k1·ε·M + k2·σ/ε (the model error M it
must outrun, the measurement noise σ it differentiates; Khalil, *Nonlinear Systems*, §14.5, and
Freidovich and Khalil's HGO papers): least at ε ∝ √σ. A design whose ε was chosen for an angle noise
σ₀ (the configured ``controller.observer.design_noise``) is therefore flown, where the angles turn
out noisier, with ε·√(σ/σ₀), and with the configured ε where they are as quiet or quieter. The
noise is measured on the samples of a still vehicle (the preflight, on the ground): the spread of
consecutive differences, which a slow drift of the estimate hardly touches. Pure: samples in, numbers
out. Units: rad.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from companion.config import ControllerConfig

__all__ = ["angle_noise", "epsilon_for_noise", "fitted_to_noise"]

#: Fewest samples per axis for a noise estimate (with fewer, the configured ε is flown).
MIN_SAMPLES = 20


def angle_noise(roll: Sequence[float], pitch: Sequence[float]) -> float:
    """White-noise σ of the roll and pitch samples of a still vehicle, rad; NaN with too few samples.

    From the first differences of consecutive samples (σ of a difference is √2·σ), leaving out those
    beyond five robust standard deviations (the median absolute deviation ×1.4826), so that a single
    jump (an estimator reset) does not count; roll and pitch pooled.

    Parameters
    ----------
    roll, pitch : sequence of float
        Consecutive ATTITUDE angles, rad, in the order they came.
    """
    diffs = [np.diff(np.asarray(a, dtype=float)) for a in (roll, pitch)]
    diffs = [d[np.isfinite(d)] for d in diffs]
    if min(d.size for d in diffs) < MIN_SAMPLES - 1:
        return math.nan
    d = np.concatenate(diffs)
    centre = float(np.median(d))
    spread = 1.4826 * float(np.median(np.abs(d - centre)))
    # the standard deviation of the differences within 5 robust σ: as efficient as the plain one on
    # Gaussian noise (the MAD alone is 37 % efficient: ±11 % on 0.5 s of samples), blind to a jump
    kept = d[np.abs(d - centre) <= 5.0 * spread] if spread > 0.0 else d
    return float(np.std(kept)) / math.sqrt(2.0)


def epsilon_for_noise(epsilon: float, design_noise: float, measured: float) -> float:
    """ε to fly: the configured ``epsilon`` scaled by √(measured/design_noise) where that is above 1.

    ``design_noise`` ≤ 0 (the scaling off) or a ``measured`` NaN leave ``epsilon`` as configured.
    """
    if design_noise <= 0.0 or not math.isfinite(measured) or measured <= design_noise:
        return epsilon
    return epsilon * math.sqrt(measured / design_noise)


def fitted_to_noise(controller: ControllerConfig, roll: Sequence[float], pitch: Sequence[float]
                    ) -> tuple[ControllerConfig, float]:
    """``controller`` with the observer's ε for the noise of these still samples, and that noise.

    Returns
    -------
    controller : ControllerConfig
        ``controller`` itself where ε stays as configured (``design_noise`` 0, quiet angles, too few
        samples), else a copy with ``observer.epsilon`` from :func:`epsilon_for_noise`.
    noise : float
        :func:`angle_noise` of the samples, rad (NaN with too few).
    """
    o = controller.observer
    noise = angle_noise(roll, pitch)
    eps = epsilon_for_noise(o.epsilon, o.design_noise, noise)
    if eps == o.epsilon:
        return controller, noise
    return dataclasses.replace(controller, observer=dataclasses.replace(o, epsilon=eps)), noise
