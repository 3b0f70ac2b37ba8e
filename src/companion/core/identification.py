"""Identification of the autopilot's rate loop in flight (issue 7): doublets in the hover, then a fit.

Per axis the vehicle, hovering under the controller, gets a rate doublet: +A for L seconds, −A for L,
then the controller again (:func:`doublet_schedule`, :func:`doublet_rates`). From the ATTITUDE angles
and the setpoints sent (the measured rates stay unused: the paper's premise is that there are none),
:func:`fit_axis` fits the first-order-plus-delay model of :mod:`companion.core.rate_loop`,

    ω̇ = k·(ω_sp(t − τ) − ω),   θ̇ = ω,

by least squares on the angle: for each (k, τ) the angle response to the setpoints is computed
exactly (zero-order hold, fractional delay), the unknown initial angle and rate enter linearly and
are solved for, and (k, τ) minimize the residual (a grid, then a local refinement). A fit is refused
(and the caller keeps the configured model, saying so) when its residual is large against the
response, when it lies on the edge of the sane bounds, or when the response is too small to tell.
:func:`rate_loop_model_yaml` writes the result as a ``controller.rate_loop_model`` snippet.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.optimize
import scipy.signal

from companion.config import ControllerConfig, IdentificationConfig

AXES = ("roll", "pitch", "yaw")


# --------------------------------------------------------------------------- doublets


@dataclass(frozen=True)
class Doublet:
    """One rate doublet: on ``axis`` (0 roll, 1 pitch, 2 yaw), +amplitude from ``start`` for ``length``
    seconds, then −amplitude for ``length``; times in s of the caller's clock, rates in rad/s."""

    axis: int
    start: float
    amplitude: float
    length: float

    @property
    def end(self) -> float:
        """When the doublet hands the axis back to the controller, s."""
        return self.start + 2.0 * self.length

    def rate(self, t: float) -> float | None:
        """The doublet's rate setpoint at ``t`` (rad/s), or None outside it."""
        if self.start <= t < self.start + self.length:
            return self.amplitude
        if self.start + self.length <= t < self.end:
            return -self.amplitude
        return None


def doublet_schedule(config: IdentificationConfig, start: float) -> tuple[Doublet, ...]:
    """Per axis (roll, pitch, yaw) a train of ``cycles`` doublets back to back, from ``start`` (s).

    After each axis's train the controller flies that axis again for ``settle`` s before the next
    axis; the fit window of an axis runs from ``lead`` s before its train to ``settle`` s after it.
    """
    amp, length, cycles = config.amplitude.as_tuple(), config.length.as_tuple(), config.cycles.as_tuple()
    out = []
    t = start
    for axis in range(3):
        for _ in range(round(cycles[axis])):
            out.append(Doublet(axis=axis, start=t, amplitude=amp[axis], length=length[axis]))
            t += 2.0 * length[axis]
        t += config.settle
    return tuple(out)


def schedule_end(schedule: Sequence[Doublet], config: IdentificationConfig) -> float:
    """When the last axis's fit window ends (s): the identification is done."""
    return max(d.end for d in schedule) + config.settle


def doublet_rates(schedule: Sequence[Doublet], t: float) -> tuple[float | None, float | None, float | None]:
    """Per axis the doublet's body-rate setpoint at ``t`` (rad/s), or None where the controller flies it."""
    out: list[float | None] = [None, None, None]
    for d in schedule:
        r = d.rate(t)
        if r is not None:
            out[d.axis] = r
    return (out[0], out[1], out[2])


def axis_window(schedule: Sequence[Doublet], config: IdentificationConfig, axis: int) -> tuple[float, float] | None:
    """Fit window (start, end) in s of ``axis``: ``lead`` s before its train to ``settle`` s after it."""
    mine = [d for d in schedule if d.axis == axis]
    if not mine:
        return None
    return (min(d.start for d in mine) - config.lead, max(d.end for d in mine) + config.settle)


# --------------------------------------------------------------------------- the model's response


def angle_response(gain: float, delay: float, period: float, setpoints: np.ndarray, history: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Angle of ω̇ = k·(u(t − τ) − ω), θ̇ = ω, at the sample times, from θ = ω = 0, and the free response.

    Parameters
    ----------
    gain, delay, period : float
        k (1/s), τ (s) and the setpoint period T (s).
    setpoints : ndarray, shape (history + n,)
        The setpoints, one per period (held), the first ``history`` of them before the first sample.
    history : int
        How many setpoints precede the first sample; must cover the delay (history ≥ τ/T + 1).

    Returns
    -------
    forced : ndarray, shape (n,)
        θ at samples 0..n−1 driven by the setpoints from rest at sample 0 (rad).
    free : ndarray, shape (n,)
        θ at the samples for a unit initial rate and no input (s).
    """
    k, T = gain, period
    whole = delay / T
    m = math.floor(whole + 1e-9)
    f = max(whole - m, 0.0)
    if m + 1 > history:
        raise ValueError(f"history {history} does not cover the delay {delay} s at {T} s")
    n = len(setpoints) - history
    # setpoints acting over period j: u[j − m − 1] for f·T, u[j − m] for (1 − f)·T (indices from sample 0)
    u_rest = setpoints[history - m: history - m + n]
    u_head = setpoints[history - m - 1: history - m - 1 + n]
    a_h = math.exp(-k * f * T)
    a_t = math.exp(-k * (1.0 - f) * T)
    c_h, c_t = (1.0 - a_h) / k, (1.0 - a_t) / k
    d_h, d_t = f * T - c_h, (1.0 - f) * T - c_t
    a = a_h * a_t
    b1, b2 = a_t * (1.0 - a_h), 1.0 - a_t
    gamma = c_h + c_t * a_h
    e1, e2 = d_h + c_t * (1.0 - a_h), d_t
    drive = b1 * u_head + b2 * u_rest
    omega = scipy.signal.lfilter([0.0, 1.0], [1.0, -a], drive)  # ω_j from ω_0 = 0
    increments = gamma * omega + e1 * u_head + e2 * u_rest
    forced = np.concatenate(([0.0], np.cumsum(increments[:-1])))
    free_omega = a ** np.arange(n)
    free = np.concatenate(([0.0], np.cumsum(gamma * free_omega[:-1])))
    return forced, free


# --------------------------------------------------------------------------- the fit


@dataclass(frozen=True)
class AxisFit:
    """The fit of one axis.

    Attributes
    ----------
    axis : str
        roll, pitch or yaw.
    gain, delay : float
        k (1/s) and τ (s) of the best fit (also when refused).
    residual : float
        RMS of measured − modelled angle, rad.
    noise : float
        The angle sensor's noise σ estimated from the same samples (rad), model-free.
    relative_residual : float
        The residual beyond the noise, √(residual² − noise²), over the RMS of the measured angle's
        excursion in the windows: the share of the response the model does not explain.
    samples : int
        Angle samples used.
    accepted : bool
    reason : str
        Why it was refused ('' when accepted).
    """

    axis: str
    gain: float
    delay: float
    residual: float
    noise: float
    relative_residual: float
    samples: int
    accepted: bool
    reason: str = ""


@dataclass(frozen=True)
class FitWindow:
    """One window's data: angle samples (rad) at the step times, and the setpoints sent (rad/s).

    ``setpoints[i]`` was sent at step ``i − history`` (held for one period); ``angles[j]`` is the
    sample at step j (NaN where none arrived).
    """

    angles: np.ndarray
    setpoints: np.ndarray
    history: int


def window_from_log(t: np.ndarray, angle: np.ndarray, sent: np.ndarray, start: float, end: float,
                    period: float, max_delay: float) -> FitWindow:
    """Cut one fit window out of per-step logs.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Step times, s (one step per period; the setpoint of step i is held until step i + 1).
    angle : ndarray, shape (N,)
        The measured angle at each step (rad; NaN where no fresh sample); yaw unwrapped.
    sent : ndarray, shape (N,)
        The rate setpoint sent at each step on this axis (rad/s).
    start, end : float
        The window, s.
    period : float
        T, s.
    max_delay : float
        The largest delay the fit may try, s (the window keeps that much setpoint history before it).
    """
    history = math.ceil(max_delay / period) + 2
    i0 = int(np.searchsorted(t, start - 1e-9))
    i1 = int(np.searchsorted(t, end - 1e-9))
    h0 = i0 - history
    if h0 < 0:
        pad = np.full(-h0, sent[0])
        u = np.concatenate((pad, sent[:i1]))
    else:
        u = sent[h0:i1]
    return FitWindow(angles=np.asarray(angle[i0:i1], dtype=float), setpoints=np.asarray(u, dtype=float),
                     history=history)


def _residuals(gain: float, delay: float, period: float, windows: Sequence[FitWindow]) -> np.ndarray:
    """Measured − modelled angle over all windows, each with its own best initial angle and rate."""
    out = []
    for w in windows:
        forced, free = angle_response(gain, delay, period, w.setpoints, w.history)
        ok = np.isfinite(w.angles)
        y = w.angles[ok] - forced[ok]
        basis = np.column_stack((np.ones(ok.sum()), free[ok]))
        coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
        out.append(y - basis @ coef)
    return np.concatenate(out) if out else np.zeros(0)


def sensor_noise(windows: Sequence[FitWindow]) -> float:
    """Angle noise σ (rad) from second differences of consecutive samples.

    For white noise the second difference has variance 6σ²; the motion's own second difference is
    small except at a few transitions, which are left out (beyond 4σ of a first, median-based
    estimate) before the RMS is taken.
    """
    parts = []
    for w in windows:
        a = w.angles
        d2 = a[2:] - 2.0 * a[1:-1] + a[:-2]
        parts.append(d2[np.isfinite(d2)])
    d = np.concatenate(parts) if parts else np.zeros(0)
    if d.size < 10:
        return math.nan
    rough = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    kept = d[np.abs(d) <= 4.0 * rough] if rough > 0.0 else d
    return math.sqrt(float(np.mean(kept * kept)) / 6.0)


def fit_axis(axis: str, windows: Sequence[FitWindow], period: float, config: IdentificationConfig) -> AxisFit:
    """Least-squares (k, τ) of one axis from its windows, accepted or refused with the reason.

    Parameters
    ----------
    axis : str
        roll, pitch or yaw (for the result's name).
    windows : sequence of FitWindow
        Each doublet's data (:func:`window_from_log`).
    period : float
        Setpoint period T, s.
    config : IdentificationConfig
        Sane bounds (``min_gain``, ``max_gain``, ``max_delay``) and ``max_residual``.
    """
    k_lo, k_hi = config.min_gain, config.max_gain
    tau_hi = config.max_delay
    samples = int(sum(np.isfinite(w.angles).sum() for w in windows))
    excursion = np.concatenate([w.angles[np.isfinite(w.angles)] - np.nanmean(w.angles) for w in windows]) \
        if windows else np.zeros(0)
    scale = float(np.sqrt(np.mean(excursion ** 2))) if excursion.size else 0.0

    def cost(k: float, tau: float) -> float:
        r = _residuals(k, tau, period, windows)
        return float(np.mean(r * r))

    noise = sensor_noise(windows)
    if samples < 10 or not scale > 3.0 * noise:
        return AxisFit(axis, math.nan, math.nan, math.nan, noise, math.nan, samples, False,
                       f"no response to fit: {samples} samples, excursion {scale:.2g} rad against "
                       f"sensor noise {noise:.2g} rad")
    # a coarse grid finds the basin (the cost is smooth in both), the local refinement the minimum
    gains = np.geomspace(k_lo, k_hi, 16)
    delays = np.arange(0.0, tau_hi + 1e-12, max(period, tau_hi / 40.0))
    grid = np.array([[cost(k, d) for d in delays] for k in gains])
    ik, idl = np.unravel_index(int(np.argmin(grid)), grid.shape)

    def vector(p: np.ndarray) -> np.ndarray:
        return _residuals(math.exp(p[0]), p[1], period, windows)

    sol = scipy.optimize.least_squares(
        vector, x0=[math.log(gains[ik]), delays[idl]],
        bounds=([math.log(k_lo), 0.0], [math.log(k_hi), tau_hi]), x_scale=[0.1, period], diff_step=[1e-4, 1e-3])
    k, tau = math.exp(float(sol.x[0])), float(sol.x[1])
    residual = math.sqrt(cost(k, tau))
    relative = math.sqrt(max(residual * residual - noise * noise, 0.0)) / scale
    reason = ""
    if k <= k_lo * 1.02 or k >= k_hi / 1.02:
        reason = f"gain {k:.3g} 1/s at the edge of the sane range [{k_lo:g}, {k_hi:g}]"
    elif tau >= tau_hi * 0.98:
        reason = f"delay {tau * 1e3:.0f} ms at the edge of the sane range (max {tau_hi * 1e3:.0f} ms)"
    elif relative > config.max_residual:
        reason = (f"poor fit: {relative:.1%} of the response unexplained beyond the sensor noise "
                  f"(limit {config.max_residual:.0%}); the loop is not first order with a delay")
    return AxisFit(axis, k, tau, residual, noise, relative, samples, reason == "", reason)


@dataclass(frozen=True)
class RateLoopFit:
    """The three axes' fits and the model to fly: each refused axis keeps the configured values."""

    axes: tuple[AxisFit, AxisFit, AxisFit]
    gain: tuple[float, float, float]
    delay: tuple[float, float, float]

    @property
    def accepted(self) -> tuple[bool, bool, bool]:
        return (self.axes[0].accepted, self.axes[1].accepted, self.axes[2].accepted)


def fit_rate_loop(t: np.ndarray, angles: np.ndarray, sent: np.ndarray, schedule: Sequence[Doublet],
                  controller: ControllerConfig) -> RateLoopFit:
    """Fit every axis from one flight's per-step logs and merge with the configured model.

    Parameters
    ----------
    t : ndarray, shape (N,)
        Step times, s.
    angles : ndarray, shape (N, 3)
        Measured roll, pitch, yaw (rad; yaw unwrapped; NaN where no fresh attitude).
    sent : ndarray, shape (N, 3)
        Body-rate setpoints sent, p q r (rad/s); near hover they are the Euler-angle rates.
    schedule : sequence of Doublet
        The doublets flown (:func:`doublet_schedule`).
    controller : ControllerConfig
        ``identification`` (bounds, windows), ``loop_rate_hz`` and the configured ``rate_loop_model``.
    """
    cfg = controller.identification
    period = 1.0 / controller.loop_rate_hz
    fits = []
    for i, name in enumerate(AXES):
        span = axis_window(schedule, cfg, i)
        windows = [] if span is None else [window_from_log(t, angles[:, i], sent[:, i], span[0], span[1],
                                                           period, cfg.max_delay)]
        fits.append(fit_axis(name, windows, period, cfg))
    model = controller.rate_loop_model
    gain = tuple(f.gain if f.accepted else g for f, g in zip(fits, model.gain.as_tuple(), strict=True))
    delay = tuple(f.delay if f.accepted else d for f, d in zip(fits, model.delay.as_tuple(), strict=True))
    return RateLoopFit(axes=(fits[0], fits[1], fits[2]), gain=gain, delay=delay)  # type: ignore[arg-type]


def fit_report(fit: RateLoopFit) -> list[str]:
    """One line per axis for people: the fit, its residual, and whether it is used."""
    lines = []
    for f, k, d in zip(fit.axes, fit.gain, fit.delay, strict=True):
        if math.isnan(f.gain):
            lines.append(f"{f.axis}: no fit ({f.reason}); keeping the configured k {k:.3g} 1/s, τ {d * 1e3:.1f} ms")
        elif f.accepted:
            lines.append(f"{f.axis}: k {f.gain:.3g} 1/s, τ {f.delay * 1e3:.1f} ms, residual {f.residual:.2e} rad "
                         f"(noise {f.noise:.2e} rad; {f.relative_residual:.1%} of the response unexplained; "
                         f"{f.samples} samples)")
        else:
            lines.append(f"{f.axis}: fit refused ({f.reason}): k {f.gain:.3g} 1/s, τ {f.delay * 1e3:.1f} ms; "
                         f"keeping the configured k {k:.3g} 1/s, τ {d * 1e3:.1f} ms")
    return lines


def rate_loop_model_yaml(fit: RateLoopFit, controller: ControllerConfig) -> str:
    """A ``controller.rate_loop_model`` snippet to paste into a configuration file."""
    model = controller.rate_loop_model
    comp = model.compensation.as_tuple()
    g = ", ".join(f"{a}: {v:.4g}" for a, v in zip(AXES, fit.gain, strict=True))
    d = ", ".join(f"{a}: {v:.4f}" for a, v in zip(AXES, fit.delay, strict=True))
    c = comp[0] if len(set(comp)) == 1 else "{" + ", ".join(f"{a}: {v}" for a, v in zip(AXES, comp, strict=True)) + "}"
    notes = "; ".join(f"{f.axis} {'identified' if f.accepted else 'configured (fit refused)'}" for f in fit.axes)
    return ("  # identified in flight: " + notes + "\n"
            "  rate_loop_model:\n"
            f"    gain: {{{g}}}   # 1/s\n"
            f"    delay: {{{d}}}   # s\n"
            f"    compensation: {c}\n"
            f"    preview: {'true' if model.preview else 'false'}\n")
