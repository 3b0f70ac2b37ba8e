"""Controller and observer design (paper Eq. 11–14) and its sampled-data checks.

K_x = B†(A − A_r) places the closed loop A − B·K_x exactly at the reference model A_r when the
matching condition (I − B·B†)(A − A_r) = 0 holds (it does for the hover model); K_r = B†·B_r adds the
command feedforward that the paper's figures imply. The observer gain H has α1/ε and α2/ε² in each
channel's two rows, so each channel's observer poles are the roots of s² + α1·s + α2 divided by ε.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg

from companion.config import Config, ConfigError, ControllerConfig, VehicleConfig
from companion.core.model import N_OUTPUTS, N_STATES, POSITION_STATES, LinearModel, hover_model, reference_model

# The discrete observer is accurate while the fastest observer pole moves less than this per sample.
OBSERVER_POLE_STEP_LIMIT = 0.5
MATCHING_TOLERANCE = 1e-9
# Highest loop rate a design is computed for, Hz. No loop can fly faster than 1 kHz (ATTITUDE's
# time_boot_ms counts whole milliseconds, see FLIGHT_PERIOD_QUANTUM_US); ten times that still shows
# how the sampled loop approaches the continuous design, and keeps the discrete poles (1 − ρ ≈ 1 rad/s
# × T) far enough from 1 for the stability verdict to mean something in double precision.
MAX_DESIGN_RATE_HZ = 10_000.0
# A control period that can be flown is a whole number of milliseconds: ATTITUDE carries the sample
# time in whole ms (time_boot_ms), the vehicle-clock loop takes dt from those times, and sim-bridge
# refuses (DENIED) any other ATTITUDE interval; it must also be a whole number of physics steps.
FLIGHT_PERIOD_QUANTUM_US = 1000
MAX_FLIGHT_PERIOD_US = 1_000_000   # sim-bridge's longest control period (1 s)
# The step-response checks evaluate the sampled loop at most this many times (every sample up to
# 1 kHz over their 8 s; above, every k-th sample), so they cost the same at any rate.
MAX_STEP_EVALUATIONS = 8000


class DesignError(ValueError):
    """The design cannot be built (matching condition violated, singular B)."""


@dataclass(frozen=True)
class Discretization:
    """Exact zero-order-hold form of ẋ = F·x + G·v over one period: x⁺ = Φ·x + Γ·v."""

    Phi: np.ndarray
    Gamma: np.ndarray


@dataclass(frozen=True)
class Design:
    """Everything the controller needs, derived from the vehicle and controller sections.

    Shapes: K_x (4, 8) rows δU1..U4, columns in state order; K_r (4, 4); H (8, 4); A_r (8, 8);
    B_r (8, 4). ``sample_period`` in s.
    """

    model: LinearModel
    A_r: np.ndarray
    B_r: np.ndarray
    K_x: np.ndarray
    K_r: np.ndarray
    H: np.ndarray
    sample_period: float

    @property
    def closed_loop_poles(self) -> np.ndarray:
        """Eigenvalues of A − B·K_x (rad/s), complex, sorted."""
        return np.sort_complex(np.linalg.eigvals(self.model.A - self.model.B @ self.K_x))

    @property
    def observer_poles(self) -> np.ndarray:
        """Eigenvalues of A − H·C (rad/s), complex, sorted."""
        return np.sort_complex(np.linalg.eigvals(self.model.A - self.H @ self.model.C))


def left_pseudo_inverse(B: np.ndarray) -> np.ndarray:
    """B† = (BᵀB)⁻¹Bᵀ for a full-column-rank B, shape (m, n) for B of shape (n, m)."""
    gram = B.T @ B
    if np.linalg.matrix_rank(gram) < gram.shape[0]:
        raise DesignError("B does not have full column rank")
    return np.linalg.solve(gram, B.T)


def state_feedback_gains(model: LinearModel, A_r: np.ndarray, B_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """K_x = B†(A − A_r) (Eq. 11) and K_r = B†·B_r, after checking the matching condition.

    Raises
    ------
    DesignError
        If (I − B·B†)(A − A_r) ≠ 0, i.e. no state feedback can make A − B·K_x equal A_r.
    """
    B_pinv = left_pseudo_inverse(model.B)
    residual = (np.eye(model.A.shape[0]) - model.B @ B_pinv) @ (model.A - A_r)
    if np.max(np.abs(residual)) > MATCHING_TOLERANCE * max(1.0, np.max(np.abs(A_r))):
        raise DesignError("matching condition (I − B·B†)(A − A_r) = 0 does not hold")
    return B_pinv @ (model.A - A_r), B_pinv @ B_r


def observer_gain(epsilon: float, alpha1: float, alpha2: float) -> np.ndarray:
    """HGO gain of Eq. 13: α1/ε and α2/ε² in each channel's two rows. Shape (8, 4)."""
    H = np.zeros((N_STATES, N_OUTPUTS))
    for ch, i in enumerate(POSITION_STATES):
        H[i, ch] = alpha1 / epsilon
        H[i + 1, ch] = alpha2 / epsilon**2
    return H


def zoh(F: np.ndarray, G: np.ndarray, period: float) -> Discretization:
    """Exact discretization of ẋ = F·x + G·v with v held over ``period`` seconds.

    Uses the matrix exponential of the augmented matrix [[F, G], [0, 0]]·T, whose top blocks are
    Φ = e^{F·T} and Γ = ∫₀ᵀ e^{F·s} ds · G. Exact for any T, unlike forward Euler, whose
    Φ = I + F·T leaves the unit circle once the observer's fastest pole times T exceeds 2 (here
    100 rad/s × T: unstable below 50 Hz, and inaccurate long before).
    """
    n, m = G.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = F * period
    aug[:n, n:] = G * period
    e = scipy.linalg.expm(aug)
    return Discretization(Phi=e[:n, :n], Gamma=e[:n, n:])


def build_design(vehicle: VehicleConfig, controller: ControllerConfig) -> Design:
    """Assemble model, reference model, gains and observer gain for the configured loop rate."""
    model = hover_model(vehicle)
    A_r, B_r = reference_model(controller.reference.damping, controller.reference.natural_frequency)
    K_x, K_r = state_feedback_gains(model, A_r, B_r)
    o = controller.observer
    H = observer_gain(o.epsilon, o.alpha1, o.alpha2)
    return Design(model=model, A_r=A_r, B_r=B_r, K_x=K_x, K_r=K_r, H=H,
                  sample_period=1.0 / controller.loop_rate_hz)


def observer_discretization(design: Design, period: float, nominal_model: bool) -> tuple[
        Discretization, Discretization]:
    """Corrected and predict-only discretizations of the observer (Eq. 12).

    Corrected: x̂̇ = (A − H·C)·x̂ + B·φ0 + H·y, inputs v = [φ0; y]. Predict-only (no fresh sample):
    x̂̇ = A·x̂ + B·φ0, inputs v = φ0. φ0 = u (nominal model) or 0 (linear HGO), in which case the
    φ0 columns are zero.
    """
    A, B, C, H = design.model.A, design.model.B, design.model.C, design.H
    Bu = B if nominal_model else np.zeros_like(B)
    corrected = zoh(A - H @ C, np.hstack([Bu, H]), period)
    predicted = zoh(A, Bu, period)
    return corrected, predicted


def sampled_loop(design: Design, period: float, nominal_model: bool,
                 correction: str = "current") -> tuple[np.ndarray, np.ndarray]:
    """Linear plant + discrete observer + law at ``period``: z⁺ = M·z + N·r with z = [x; x̂].

    Plant x⁺ = A_d·x + B_d·u (exact ZOH); law u = −K_x·x̂ + K_r·r; observer
    x̂⁺ = Φ·x̂ + Γ_u·u + Γ_y·y with

    - ``correction="current"`` (as the controller runs): y = C·x⁺, the newest sample corrects the
      estimate before the law uses it;
    - ``correction="previous"``: y = C·x, the textbook ZOH predictor whose estimate has seen only the
      samples before the current one (one period of extra delay; DESIGN §1's sampled-loop check value
      uses this convention).

    Returns
    -------
    M : ndarray, shape (16, 16)
    N : ndarray, shape (16, 4)
    """
    A, B, C = design.model.A, design.model.B, design.model.C
    plant = zoh(A, B, period)
    corrected, _ = observer_discretization(design, period, nominal_model)
    m = B.shape[1]
    Gu, Gy = corrected.Gamma[:, :m], corrected.Gamma[:, m:]
    K, Kr = design.K_x, design.K_r
    Ad, Bd = plant.Phi, plant.Gamma
    if correction == "current":
        bottom = np.hstack([Gy @ C @ Ad, corrected.Phi - Gu @ K - Gy @ C @ Bd @ K])
        bottom_r = (Gu + Gy @ C @ Bd) @ Kr
    elif correction == "previous":
        bottom = np.hstack([Gy @ C, corrected.Phi - Gu @ K])
        bottom_r = Gu @ Kr
    else:
        raise ValueError(f"correction must be 'current' or 'previous', got {correction!r}")
    M = np.vstack([np.hstack([Ad, -Bd @ K]), bottom])
    N = np.vstack([Bd @ Kr, bottom_r])
    return M, N


def sampled_loop_matrix(design: Design, period: float, nominal_model: bool,
                        correction: str = "current") -> np.ndarray:
    """Transition matrix of the sampled loop (see :func:`sampled_loop`). Shape (16, 16)."""
    return sampled_loop(design, period, nominal_model, correction)[0]


def power_and_sum(M: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """M^count and Σ_{j<count} M^j by binary doubling (about 2·log2(count) products).

    Parameters
    ----------
    M : ndarray, shape (n, n)
    count : int
        At least 1.

    Returns
    -------
    power, total : ndarray, shape (n, n)
        With them, ``count`` steps of z⁺ = M·z + v (v constant) are z ← power·z + total·v.
    """
    if count < 1:
        raise ValueError(f"count must be at least 1, got {count}")
    n = M.shape[0]
    power, total = np.eye(n), np.zeros((n, n))          # the accumulated block: 0 steps so far
    base_power, base_total = M.copy(), np.eye(n)        # a block of 1 step, doubled each round
    while True:
        if count & 1:
            # the accumulated steps, then the base block's: P_b·P_a and P_b·S_a + S_b
            power, total = base_power @ power, base_power @ total + base_total
        count >>= 1
        if not count:
            return power, total
        base_power, base_total = base_power @ base_power, base_power @ base_total + base_total


def sampled_step_deviations(design: Design, amplitudes: np.ndarray, period: float, nominal_model: bool,
                            correction: str = "current", duration: float = 8.0) -> np.ndarray:
    """Largest deviation of each channel's sampled step response from the continuous reference model.

    For each channel separately: noise-free linear plant, observer and plant starting at rest and
    agreeing, a step of ``amplitudes[channel]`` (rad, or m for altitude) at t = 0, compared with the
    exactly discretized reference model for ``duration`` s.

    The loop is evaluated at every sample when the run has at most :data:`MAX_STEP_EVALUATIONS`
    samples (every rate up to 1 kHz for 8 s) and at every k-th sample otherwise,
    k = ⌈samples / MAX_STEP_EVALUATIONS⌉ (a grid of 1 ms at most: the responses are smooth on that
    scale, their fastest poles being 100 rad/s). Each evaluation is exact: k samples at once are
    z ← M^k·z + (Σ_{j<k} M^j)·N·r. The cost is therefore the same at any rate.

    Parameters
    ----------
    amplitudes : ndarray, shape (4,)
        Step per channel (roll, pitch, yaw in rad; altitude in m).

    Returns
    -------
    ndarray, shape (4,)
        max |x_channel − x_ref,channel| over the evaluated samples (rad, or m).
    """
    amplitudes = np.asarray(amplitudes, dtype=float)
    M, N = sampled_loop(design, period, nominal_model, correction)
    samples = round(duration / period)
    stride = max(1, math.ceil(samples / MAX_STEP_EVALUATIONS))
    M_k, S_k = power_and_sum(M, stride)
    ref = zoh(design.A_r, design.B_r, period * stride)
    R = np.diag(amplitudes)                      # one column per channel's step experiment
    rows, cols = np.array(POSITION_STATES), np.arange(4)
    loop = _BlockStepper(M_k, S_k @ (N @ R))
    reference = _BlockStepper(ref.Phi, ref.Gamma @ R)
    worst = np.zeros(4)
    left = samples // stride
    while left > 0:
        count = min(left, _BLOCK)
        Z, X = loop.advance(count), reference.advance(count)   # (count, n, 4): the next `count` evaluations
        worst = np.maximum(worst, np.max(np.abs(Z[:, rows, cols] - X[:, rows, cols]), axis=0))
        left -= count
    return worst


_BLOCK = 64   # evaluations per vectorized block


class _BlockStepper:
    """z⁺ = F·z + d (d constant, z from 0), ``count`` steps at a time: all of them in one product.

    With F^j and Σ_{i<j} F^i precomputed for j = 1.._BLOCK, the states after the next j steps are
    F^j·z + (Σ_{i<j} F^i)·d, which numpy evaluates for every j at once.
    """

    def __init__(self, F: np.ndarray, d: np.ndarray) -> None:
        n = F.shape[0]
        powers = np.empty((_BLOCK + 1, n, n))
        powers[0] = np.eye(n)
        for j in range(1, _BLOCK + 1):
            powers[j] = F @ powers[j - 1]
        self.powers = powers[1:]                           # F^j, j = 1.._BLOCK
        self.drives = np.cumsum(powers[:-1], axis=0) @ d   # (Σ_{i<j} F^i)·d, j = 1.._BLOCK
        self.z = np.zeros_like(d)

    def advance(self, count: int) -> np.ndarray:
        states = self.powers[:count] @ self.z + self.drives[:count]
        self.z = states[-1]
        return states


def sampled_step_deviation(design: Design, channel: int, amplitude: float, period: float,
                           nominal_model: bool, correction: str = "current", duration: float = 8.0) -> float:
    """Largest deviation of one channel's sampled step response (see :func:`sampled_step_deviations`).

    Returns
    -------
    float
        max |x_channel − x_ref,channel| over the samples (rad or m).
    """
    amplitudes = np.zeros(4)
    amplitudes[channel] = amplitude
    return float(sampled_step_deviations(design, amplitudes, period, nominal_model, correction, duration)[channel])


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue modulus."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def fastest_observer_pole_step(design: Design) -> float:
    """|fastest observer pole| × sample period (dimensionless)."""
    return float(np.max(np.abs(design.observer_poles))) * design.sample_period


def mixer_matrix(vehicle: VehicleConfig) -> np.ndarray:
    """M with U = M·Ω̄, from rotor positions and spin directions. Shape (4, 4).

    Rows: U1 = Σ b·Ω², U2 (roll) = Σ −y·b·Ω², U3 (pitch) = Σ x·b·Ω², U4 (yaw) = Σ s·d·Ω²
    with s = +1 for counter-clockwise rotors (FRD; thrust along −z gives r × F = (−y·T, x·T, 0)).
    For the "+" layout of DESIGN §2 this is the paper's diag(b, l·b, l·b, d)·G.
    """
    b, d = vehicle.thrust_coefficient, vehicle.torque_coefficient
    M = np.zeros((4, len(vehicle.rotors)))
    for i, rotor in enumerate(vehicle.rotors):
        M[0, i] = b
        M[1, i] = -rotor.y * b
        M[2, i] = rotor.x * b
        M[3, i] = rotor.spin_sign * d
    return M


def flight_period_step_ms(physics_rate_hz: float) -> int:
    """Smallest flyable control period, ms: whole milliseconds that are whole physics steps.

    Parameters
    ----------
    physics_rate_hz : float
        The simulator's physics rate (a whole number of Hz; the configuration enforces it).
    """
    return 1000 // math.gcd(1000, int(physics_rate_hz))


def _typable(rate: float) -> bool:
    """True when ``rate`` has a short exact decimal form (its period in µs then comes out whole)."""
    return abs(float(f"{rate:.6g}") - rate) < 1e-9 * rate


def flyable_rates(physics_rate_hz: float) -> list[float]:
    """The flyable loop rates that are short decimals (so a user can type them), fastest first, Hz.

    1000/n Hz for periods of n whole ms that are whole physics steps, up to 1 s, keeping those whose
    period in µs comes out whole from the decimal (1000, 500, 250, 200, 125, 100, 62.5, 50, ...);
    333.33… Hz flies too but cannot be typed exactly.
    """
    quantum = flight_period_step_ms(physics_rate_hz) * FLIGHT_PERIOD_QUANTUM_US
    candidates = (1e6 / (k * quantum) for k in range(1, MAX_FLIGHT_PERIOD_US // quantum + 1))
    return [r for r in candidates if _typable(r)]


def flight_rate_problem(rate_hz: float, physics_rate_hz: float) -> str | None:
    """Why a loop rate cannot be flown, in words, or None when it can.

    A flyable rate has a period of a whole number of milliseconds (ATTITUDE's time_boot_ms counts
    whole ms and the vehicle-clock loop takes dt from it; sim-bridge DENIES any other ATTITUDE
    interval) that is also a whole number of physics steps, and at most 1 s (DESIGN §3).

    Parameters
    ----------
    rate_hz : float
        The loop rate asked for, Hz.
    physics_rate_hz : float
        The simulator's physics rate, Hz (``sim.physics_rate_hz``).
    """
    step_ms = flight_period_step_ms(physics_rate_hz)
    period_us = 1e6 / rate_hz
    whole_us = round(period_us)
    quantum = step_ms * FLIGHT_PERIOD_QUANTUM_US
    if abs(period_us - whole_us) <= 1e-6 and whole_us % quantum == 0 and 0 < whole_us <= MAX_FLIGHT_PERIOD_US:
        return None
    typable = flyable_rates(physics_rate_hz)
    faster = [r for r in typable if r > rate_hz]
    slower = [r for r in typable if r < rate_hz]
    nearest = ([min(faster)] if faster else []) + ([max(slower)] if slower else [])
    rule = ("a whole number of milliseconds" if step_ms == 1 else
            f"a whole number of milliseconds and of physics steps ({1e3 / physics_rate_hz:g} ms): "
            f"a multiple of {step_ms} ms")
    if period_us > MAX_FLIGHT_PERIOD_US:
        what = f"a period of {period_us / 1e6:g} s, longer than the longest (1 s)"
    else:
        what = (f"a period of {period_us:.6g} microseconds, not {rule}" if step_ms == 1
                else f"a period of {period_us:.6g} microseconds; it must be {rule}")
    return (f"{rate_hz:g} Hz is {what} (ATTITUDE time stamps count whole ms and sim-bridge refuses "
            f"other intervals); possible: {1000 / step_ms:g}/n Hz for a whole n, e.g. "
            + ", ".join(f"{r:g}" for r in typable[:8])
            + (f"; nearest {' and '.join(f'{r:g}' for r in sorted(nearest))} Hz" if nearest else ""))


def validate(config: Config, *, flight: bool = True) -> list[str]:
    """Check what the schema alone cannot: loop rate in bounds, mixer invertible, sampled loop stable.

    Parameters
    ----------
    config : Config
        The loaded configuration (its vehicle and controller sections are checked, and the sim
        section's physics rate for the loop rate).
    flight : bool
        True for a rate that is to be flown (``companion run``, ``companion demo``): a rate that
        :func:`flight_rate_problem` refuses is an error. False for ``companion design``: a warning.

    Returns
    -------
    list of str
        Warnings (the configuration is usable).

    Raises
    ------
    ConfigError
        A loop rate above :data:`MAX_DESIGN_RATE_HZ` (or not flyable, with ``flight``), a singular rotor
        layout, or a loop rate at which the sampled closed loop is unstable.
    """
    vehicle, controller = config.vehicle, config.controller
    source = config.source_of("controller.loop_rate_hz")
    rate = controller.loop_rate_hz
    if rate > MAX_DESIGN_RATE_HZ:
        raise ConfigError(source, "controller.loop_rate_hz",
                          f"must be at most {MAX_DESIGN_RATE_HZ:g} Hz, got {rate:g} (no loop flies faster "
                          f"than 1000 Hz: ATTITUDE time stamps count whole milliseconds)")
    warnings = []
    problem = flight_rate_problem(rate, config.sim.physics_rate_hz)
    if problem is not None:
        if flight:
            raise ConfigError(source, "controller.loop_rate_hz", problem)
        warnings.append(f"{source}: controller.loop_rate_hz: cannot be flown: {problem}")
    M = mixer_matrix(vehicle)
    row_norms = np.linalg.norm(M, axis=1)
    # rows have very different scales (b vs l·b vs d): compare them after normalising each
    if np.any(row_norms == 0.0) or np.linalg.cond(M / row_norms[:, None]) > 1e9:
        raise ConfigError(config.source_of("vehicle.rotors"), "vehicle.rotors",
                          "the rotor layout gives a singular mixer: thrust, roll, pitch and yaw "
                          "cannot be set independently")
    design = build_design(vehicle, controller)
    rho = spectral_radius(sampled_loop_matrix(design, design.sample_period, controller.observer.nominal_model))
    if not rho < 1.0:
        raise ConfigError(source, "controller.loop_rate_hz",
                          f"at {controller.loop_rate_hz:g} Hz the sampled closed loop (observer + law) is "
                          f"unstable (spectral radius {rho:.3f}); raise the rate or increase epsilon")
    step = fastest_observer_pole_step(design)
    if step > OBSERVER_POLE_STEP_LIMIT:
        warnings.append(
            f"{source}: controller.loop_rate_hz: at {controller.loop_rate_hz:g} Hz the fastest observer "
            f"pole moves {step:.2f} per sample (> {OBSERVER_POLE_STEP_LIMIT}): the loop is stable "
            f"(spectral radius {rho:.3f}) but tracks the reference model less accurately; "
            f"{math.ceil(np.max(np.abs(design.observer_poles)) / OBSERVER_POLE_STEP_LIMIT - 1e-9)} Hz or more "
            f"keeps the design's accuracy")
    return warnings
