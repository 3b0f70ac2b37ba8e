"""The autopilot's rate loop on one axis, ω̇ = k·(ω_sp(t − τ) − ω), exactly discretized; its second order below.

The companion sends one setpoint per control period T, held until the next (zero-order hold). With
τ = (n + f)·T (n whole periods, 0 ≤ f < 1) the delayed setpoint over the period [t_j, t_j + T) is
u_{j−n−1} for the first f·T and u_{j−n} for the rest. Over a span h with a constant input v, the rate
and the angle (θ̇ = ω) move exactly as

    ω(h) = e^{−kh}·ω + (1 − e^{−kh})·v,    θ(h) = θ + v·h + (ω − v)·(1 − e^{−kh})/k.

:class:`RateLoopAxis` keeps the setpoints already sent and answers two questions:

- :meth:`predict`: the state [θ ω] at t + τ from the estimate at t and the setpoints already sent
  (a Smith predictor). With the delay-free model z driven by the same setpoints,
  x(t + τ) = Φ(τ)·(x(t) − z(t − τ)) + z(t), exact for this linear model, O(1) per step;
- :meth:`implied_acceleration`: the mean angular acceleration over the next period that the sent
  setpoints imply from the estimated rate (the observer's nominal-model input, DESIGN §3a).

And :meth:`setpoint_for` inverts one period: the setpoint that makes the rate, from ω at t + τ, gain
a·T over the period it acts in (a second-order axis: reach ω̇ = a over the delay's whole periods).
Pure floats: this runs every control step.

:class:`SecondOrderRateLoopAxis` answers the same questions for ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs),
the state [θ ω ω̇] discretized exactly under zero-order hold (matrix exponentials, computed once).
The HGO estimates θ and ω only; the third state, ω̇, is taken from the delay-free model z driven by
the setpoints sent, τ ago: for the linear model started at rest the plant is z shifted by the delay,
so z_ω̇(t − τ) *is* the plant's ω̇ as far as the model knows it, and what the estimate adds (the
mismatch in θ and ω) is carried forward by the model's own dynamics from ω̇ mismatch 0.
:func:`make_rate_loop_axis` builds the axis a configured form asks for.
"""

from __future__ import annotations

import math

import numpy as np

from companion.config import FirstOrderAxis, RateLoopAxisModel, SecondOrderAxis
from companion.core.design import zoh


def _segment(k: float, h: float) -> tuple[float, float, float, float, float]:
    """Coefficients of one span h with constant input: ω' = a·ω + b·v, θ' = θ + c·ω + d·v.

    Returns (a, b, c, d, h) with a = e^{−kh}, b = 1 − a, c = (1 − a)/k, d = h − c.
    """
    a = math.exp(-k * h)
    c = (1.0 - a) / k
    return a, 1.0 - a, c, h - c, h


class RateLoopAxis:
    """First-order-plus-delay model of one axis of the autopilot's rate loop, k/(s + k)·e^(−τs).

    Parameters
    ----------
    gain : float
        k, 1/s (> 0).
    delay : float
        τ, s (≥ 0).
    period : float
        Control period T, s: one setpoint per period.

    Attributes
    ----------
    n, f : int, float
        τ = (n + f)·T.
    """

    form = "first_order"

    def __init__(self, gain: float, delay: float, period: float) -> None:
        if not (gain > 0.0 and delay >= 0.0 and period > 0.0):
            raise ValueError(f"need gain > 0, delay >= 0, period > 0; got {gain}, {delay}, {period}")
        self.gain = gain
        self.delay = delay
        self.period = period
        whole = delay / period
        self.n = math.floor(whole + 1e-9)
        self.f = max(whole - self.n, 0.0)
        if self.f < 1e-9:
            self.f = 0.0
        k, T, f = gain, period, self.f
        self._full = _segment(k, T)
        self._head = _segment(k, f * T) if f > 0.0 else None  # the first f·T of a period
        self._tail = _segment(k, (1.0 - f) * T)                # the rest (the whole period if f = 0)
        e = math.exp(-k * delay)
        self._tau = (e, (1.0 - e) / k)  # Φ(τ) = [[1, (1 − e)/k], [0, e]]
        # per period, one step of the setpoint that acts in it (setpoint_for): ω' = a·ω + b·u
        self._inverse = period / self._full[1]
        self.reset()

    @property
    def setpoint_per_acceleration(self) -> float:
        """s: the setpoint per unit acceleration asked over a period (``setpoint_for``), T/(1 − e^{−kT})."""
        return self._inverse

    def reset(self) -> None:
        """Forget the setpoints: as if zero had been sent for ever (the vehicle at rest before arming)."""
        # ring of (z_θ, z_ω, u) at the start of each of the last n + 1 periods; _pos is the oldest
        self._hist: list[tuple[float, float, float]] = [(0.0, 0.0, 0.0)] * (self.n + 1)
        self._z = (0.0, 0.0)
        self._pos = 0
        self._last_dropped = 0.0

    # ------------------------------------------------------------------ history
    def _oldest(self) -> tuple[float, float, float]:
        """(z_θ, z_ω, u) of period j − n − 1, the one whose setpoint is partly in the delay window."""
        return self._hist[self._pos]

    def delayed_inputs(self) -> tuple[float, float]:
        """The setpoints acting over the next period: (u_{j−n−1} for f·T, u_{j−n} for the rest).

        Valid after :meth:`push` of u_j: the history then holds u_{j−n}..u_j, and u_{j−n−1} is the
        entry just overwritten (kept in ``_last_dropped``).
        """
        newest_first = self._hist[self._pos][2]  # u_{j−n}
        return self._last_dropped, newest_first

    def hold(self, periods: int) -> None:
        """The last setpoint stayed on for ``periods`` more periods (a late step on the wall clock)."""
        u = self._hist[(self._pos - 1) % len(self._hist)][2]
        for _ in range(periods):
            self.push(u)

    def push(self, u: float) -> None:
        """Record the setpoint u_j sent now (rad/s), advancing the delay-free model one period."""
        zt, zw = self._z
        self._last_dropped = self._hist[self._pos][2]
        self._hist[self._pos] = (zt, zw, u)
        self._pos = (self._pos + 1) % len(self._hist)
        a, b, c, d, _ = self._full
        self._z = (zt + c * zw + d * u, a * zw + b * u)

    # ------------------------------------------------------------------ questions
    def predict(self, theta: float, omega: float, sigma: float = 0.0) -> tuple[float, float]:
        """[θ ω] at t + τ from the estimate [θ ω] at t (before this period's setpoint is pushed).

        x(t + τ) = Φ(τ)·(x(t) − z(t − τ)) + z(t), z the delay-free model driven by the sent setpoints;
        a disturbance acceleration ``sigma`` (rad/s²) held over the delay adds
        σ·(1 − e^{−kτ})/k to the rate and σ·(τ − (1 − e^{−kτ})/k)/k to the angle.
        """
        if self.delay == 0.0:
            return theta, omega
        zt_old, zw_old, u_old = self._hist[self._pos]  # _oldest(): z at t_{j−n−1}, and u_{j−n−1}
        a, b, c, d, _ = self._tail                   # t − τ = t_{j−n−1} + (1 − f)·T
        zt_old, zw_old = zt_old + c * zw_old + d * u_old, a * zw_old + b * u_old
        e, g = self._tau
        dt_, dw = theta - zt_old, omega - zw_old
        zt, zw = self._z
        th, w = dt_ + g * dw + zt, e * dw + zw
        if sigma != 0.0:
            th += sigma * (self.delay - g) / self.gain
            w += sigma * g
        return th, w

    def setpoint_for(self, omega_ahead: float, acceleration: float) -> float:
        """Setpoint that raises the rate by ``acceleration``·T over the period it acts in (from ω at t + τ)."""
        return omega_ahead + acceleration * self._inverse

    def send(self, u: float, omega: float) -> tuple[float, tuple[float, float]]:
        """:meth:`push` of u, then (:meth:`implied_acceleration` from ω, :meth:`delayed_inputs`): the
        three a step asks in a row, in one call (the same arithmetic, written out)."""
        hist, pos = self._hist, self._pos
        zt, zw = self._z
        u_head = hist[pos][2]
        self._last_dropped = u_head
        hist[pos] = (zt, zw, u)
        pos = (pos + 1) % len(hist)
        self._pos = pos
        a, b, c, d, _ = self._full
        self._z = (zt + c * zw + d * u, a * zw + b * u)
        u_rest = hist[pos][2]
        return self._acceleration(omega, u_head, u_rest), (u_head, u_rest)

    def implied_acceleration(self, omega: float) -> float:
        """Mean acceleration over the next period (rad/s²) that the sent setpoints imply from rate ω.

        Call after :meth:`push` of this period's setpoint.
        """
        return self._acceleration(omega, *self.delayed_inputs())

    def _acceleration(self, omega: float, u_head: float, u_rest: float) -> float:
        """Mean acceleration (rad/s²) over the next period from rate ω, the delayed inputs acting in it."""
        w = omega
        if self._head is not None:
            a, b, _, _, _ = self._head
            w = a * w + b * u_head
        a, b, _, _, _ = self._tail
        w = a * w + b * u_rest
        return (w - omega) / self.period


#: One span of the second-order model with constant input: (Φ rows, Γ) as floats, x' = Φ·x + Γ·v.
_Span = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float],
              tuple[float, float, float]]


def second_order_matrices(natural_frequency: float, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, G) of the delay-free second-order loop, state [θ ω ω̇] (rad, rad/s, rad/s²), input ω_sp (rad/s).

    θ̇ = ω, ω̈ = ωn²·(ω_sp − ω) − 2ζωn·ω̇; F shape (3, 3), G shape (3, 1).
    """
    wn, zeta = natural_frequency, damping
    F = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -wn * wn, -2.0 * zeta * wn]])
    G = np.array([[0.0], [0.0], [wn * wn]])
    return F, G


def _span(F: np.ndarray, G: np.ndarray, h: float) -> _Span:
    """Exact zero-order-hold coefficients over ``h`` s (identity for h = 0), as Python floats."""
    if h <= 0.0:
        return ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    d = zoh(F, G, h)
    P, g = d.Phi.tolist(), d.Gamma[:, 0].tolist()
    return (tuple(P[0]), tuple(P[1]), tuple(P[2]), tuple(g))  # type: ignore[return-value]


def _advance(c: _Span, x: tuple[float, float, float], v: float) -> tuple[float, float, float]:
    """x' = Φ·x + Γ·v for one span ``c``."""
    (p0, p1, p2, g) = c
    a, b, w = x
    return (p0[0] * a + p0[1] * b + p0[2] * w + g[0] * v,
            p1[0] * a + p1[1] * b + p1[2] * w + g[1] * v,
            p2[0] * a + p2[1] * b + p2[2] * w + g[2] * v)


class SecondOrderRateLoopAxis:
    """Second-order-plus-delay model of one axis of the autopilot's rate loop.

    ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs): unit DC gain, as the first-order k/(s + k)·e^(−τs).
    Same questions as :class:`RateLoopAxis` (push, hold, predict, setpoint_for,
    implied_acceleration, delayed_inputs, reset); the state is [θ ω ω̇] with ω̇ from the delay-free
    model (module docstring).

    Parameters
    ----------
    natural_frequency : float
        ωn, rad/s (> 0).
    damping : float
        ζ (> 0).
    delay : float
        τ, s (≥ 0).
    period : float
        Control period T, s: one setpoint per period.

    Attributes
    ----------
    n, f : int, float
        τ = (n + f)·T.
    horizon : float
        h = max(1, n)·T, s: the span over which :meth:`setpoint_for` reaches the acceleration asked.
    """

    form = "second_order"

    def __init__(self, natural_frequency: float, damping: float, delay: float, period: float) -> None:
        if not (natural_frequency > 0.0 and damping > 0.0 and delay >= 0.0 and period > 0.0):
            raise ValueError("need natural_frequency > 0, damping > 0, delay >= 0, period > 0; got "
                             f"{natural_frequency}, {damping}, {delay}, {period}")
        self.natural_frequency = natural_frequency
        self.damping = damping
        self.delay = delay
        self.period = period
        whole = delay / period
        self.n = math.floor(whole + 1e-9)
        self.f = max(whole - self.n, 0.0)
        if self.f < 1e-9:
            self.f = 0.0
        F, G = second_order_matrices(natural_frequency, damping)
        T, f = period, self.f
        self._full = _span(F, G, T)
        self._head = _span(F, G, f * T) if f > 0.0 else None  # the first f·T of a period
        self._tail = _span(F, G, (1.0 - f) * T)                # the rest (the whole period if f = 0)
        self._tau = _span(F, G, delay)
        # a disturbance acceleration σ acts on the body at once (ω̇ += σ) and, through the loop's
        # damping, as the setpoint offset 2ζσ/ωn (the first-order form's σ/k with k ↔ ωn/2ζ)
        offset = 2.0 * damping / natural_frequency
        P, g = self._tau[:3], self._tau[3]
        self._sigma = tuple(P[i][2] + g[i] * offset for i in range(3))
        # The setpoint, inverted in ω̇ (the loop's input acts on ω̇ directly: relative degree 1) over
        # the horizon h = max(1, n)·T, the delay's whole periods and at least one: held over h from
        # the state at t + τ, ω̇(t + τ + h) = Φ_ω̇ω·ω + Φ_ω̇ω̇·ω̇ + Γ_ω̇·u with Φ_ω̇ω = −Γ_ω̇ (unit DC
        # gain), so the u that reaches ω̇ = a at the horizon is u = ω + (a − Φ_ω̇ω̇·ω̇)/Γ_ω̇(h). Over one
        # period Γ_ω̇ ≈ ωn²·T: on a slow loop (ωn 6 rad/s, T 4 ms) 1/Γ_ω̇ is 6.9 s per rad/s², a
        # setpoint that chatters and saturates, and it grows without bound as T → 0. No correction can
        # be seen sooner than τ (the law runs on the state τ ahead), so the demand is spread over the
        # delay's whole periods: the inverted loop gains a lag of about that span (≈ 0.86·h at
        # ωn 6, ζ 0.52), and the setpoint per rad/s² is bounded as T → 0 (0.87 s there); with less
        # than two periods of delay it is the one-period inversion, bit for bit. (Deadbeat in ω instead
        # would invert the sampling zero near −1 that a relative-degree-2 loop has: a setpoint ringing
        # at the Nyquist rate.)
        self.horizon = max(1, self.n) * period
        (_, _, p2, g) = self._full if self.n <= 1 else _span(F, G, self.horizon)
        self._inverse = 1.0 / g[2]
        self._carried = p2[2]
        self.reset()

    @property
    def setpoint_per_acceleration(self) -> float:
        """s: the setpoint per unit acceleration asked (``setpoint_for``), 1/Γ_ω̇(h), h = :attr:`horizon`
        (≈ 1/(ωn²·T) over one period)."""
        return self._inverse

    @property
    def acceleration_carried(self) -> float:
        """Φ_ω̇ω̇(h): the share of ω̇ at t + τ still there at the horizon (``setpoint_for`` subtracts it)."""
        return self._carried

    def reset(self) -> None:
        """Forget the setpoints: as if zero had been sent for ever (the vehicle at rest before arming)."""
        zero = (0.0, 0.0, 0.0)
        # ring of (z at the start of each of the last n + 1 periods, u); _pos is the oldest
        self._hist: list[tuple[tuple[float, float, float], float]] = [(zero, 0.0)] * (self.n + 1)
        self._z = zero
        self._pos = 0
        self._last_dropped = 0.0
        self._z_delayed = zero  # z(t − τ) at the last push: the plant's state as the model has it
        self._acceleration_ahead = 0.0  # ω̇ at t + τ of the last prediction, without σ (setpoint_for)

    # ------------------------------------------------------------------ history
    def _delayed_model(self) -> tuple[float, float, float]:
        """z(t_j − τ) from the oldest entry (period j − n − 1), before this period's push."""
        z_old, u_old = self._hist[self._pos]
        return _advance(self._tail, z_old, u_old)     # t − τ = t_{j−n−1} + (1 − f)·T

    def delayed_inputs(self) -> tuple[float, float]:
        """The setpoints acting over the next period: (u_{j−n−1} for f·T, u_{j−n} for the rest); after push."""
        return self._last_dropped, self._hist[self._pos][1]

    def hold(self, periods: int) -> None:
        """The last setpoint stayed on for ``periods`` more periods (a late step on the wall clock)."""
        u = self._hist[(self._pos - 1) % len(self._hist)][1]
        for _ in range(periods):
            self.push(u)

    def push(self, u: float) -> None:
        """Record the setpoint u_j sent now (rad/s), advancing the delay-free model one period."""
        self._z_delayed = self._delayed_model()
        self._last_dropped = self._hist[self._pos][1]
        self._hist[self._pos] = (self._z, u)
        self._pos = (self._pos + 1) % len(self._hist)
        self._z = _advance(self._full, self._z, u)

    # ------------------------------------------------------------------ questions
    def predict_state(self, theta: float, omega: float, sigma: float = 0.0) -> tuple[float, float, float]:
        """[θ ω ω̇] at t + τ from the estimate [θ ω] at t (before this period's setpoint is pushed).

        x(t + τ) = Φ(τ)·(x(t) − z(t − τ)) + z(t), with x(t) = [θ, ω, z_ω̇(t − τ)]; a disturbance
        acceleration ``sigma`` (rad/s²) held over the delay adds its forced response.
        """
        zd = self._delayed_model()
        dx = (theta - zd[0], omega - zd[1], 0.0)
        p0, p1, p2, _ = self._tau
        zt, zw, za = self._z
        th = p0[0] * dx[0] + p0[1] * dx[1] + zt
        w = p1[0] * dx[0] + p1[1] * dx[1] + zw
        acc = p2[0] * dx[0] + p2[1] * dx[1] + za
        self._acceleration_ahead = acc  # the law adds its own correction for σ to what it asks
        if sigma != 0.0:
            s0, s1, s2 = self._sigma
            th, w, acc = th + s0 * sigma, w + s1 * sigma, acc + s2 * sigma
        return th, w, acc

    def predict(self, theta: float, omega: float, sigma: float = 0.0) -> tuple[float, float]:
        """[θ ω] at t + τ from the estimate [θ ω] at t (before this period's setpoint is pushed); see
        :meth:`predict_state`."""
        th, w, _ = self.predict_state(theta, omega, sigma)
        return th, w

    def setpoint_for(self, omega_ahead: float, acceleration: float) -> float:
        """Setpoint that, held over the :attr:`horizon` h from t + τ, reaches ω̇ = ``acceleration`` at its
        end (from ω and ω̇ at t + τ); with h = T, the one period it acts in.

        The ω̇ at t + τ is the last :meth:`predict`'s: call it first in the step, as the Smith form does.
        """
        return omega_ahead + (acceleration - self._carried * self._acceleration_ahead) * self._inverse

    def send(self, u: float, omega: float) -> tuple[float, tuple[float, float]]:
        """:meth:`push` of u, then (:meth:`implied_acceleration` from ω, :meth:`delayed_inputs`)."""
        self.push(u)
        return self.implied_acceleration(omega), self.delayed_inputs()

    def implied_acceleration(self, omega: float) -> float:
        """Mean acceleration over the next period (rad/s²) that the sent setpoints imply from rate ω.

        From [ω, z_ω̇(t − τ)] through the delayed setpoints; call after :meth:`push` of this period's setpoint.
        """
        u_head, u_rest = self.delayed_inputs()
        x = (0.0, omega, self._z_delayed[2])
        if self._head is not None:
            x = _advance(self._head, x, u_head)
        x = _advance(self._tail, x, u_rest)
        return (x[1] - omega) / self.period


def make_rate_loop_axis(model: RateLoopAxisModel, period: float) -> RateLoopAxis | SecondOrderRateLoopAxis:
    """The rate-loop axis for one axis's configured model (:meth:`companion.config.RateLoopModel.axes`).

    Parameters
    ----------
    model : FirstOrderAxis or SecondOrderAxis
        k and τ, or ωn, ζ and τ.
    period : float
        Control period T, s.
    """
    if isinstance(model, SecondOrderAxis):
        return SecondOrderRateLoopAxis(model.natural_frequency, model.damping, model.delay, period)
    if isinstance(model, FirstOrderAxis):
        return RateLoopAxis(model.gain, model.delay, period)
    raise TypeError(f"not a rate-loop axis model: {model!r}")
