"""The autopilot's rate loop on one axis, ω̇ = k·(ω_sp(t − τ) − ω), exactly discretized.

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
a·T over the period it acts in. Pure floats: this runs every control step.
"""

from __future__ import annotations

import math


def _segment(k: float, h: float) -> tuple[float, float, float, float, float]:
    """Coefficients of one span h with constant input: ω' = a·ω + b·v, θ' = θ + c·ω + d·v.

    Returns (a, b, c, d, h) with a = e^{−kh}, b = 1 − a, c = (1 − a)/k, d = h − c.
    """
    a = math.exp(-k * h)
    c = (1.0 - a) / k
    return a, 1.0 - a, c, h - c, h


class RateLoopAxis:
    """First-order-plus-delay model of one axis of the autopilot's rate loop.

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
        zt_old, zw_old, u_old = self._oldest()       # z at t_{j−n−1}, and u_{j−n−1}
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

    def implied_acceleration(self, omega: float) -> float:
        """Mean acceleration over the next period (rad/s²) that the sent setpoints imply from rate ω.

        Call after :meth:`push` of this period's setpoint.
        """
        u_head, u_rest = self.delayed_inputs()
        w = omega
        if self._head is not None:
            a, b, _, _, _ = self._head
            w = a * w + b * u_head
        a, b, _, _, _ = self._tail
        w = a * w + b * u_rest
        return (w - omega) / self.period
