"""Rates output: body-rate setpoint and collective thrust for an autopilot's own rate loop.

A real PX4 or ArduPilot takes body rates and a collective thrust (SET_ATTITUDE_TARGET), not torques.
The controller's commanded angular accelerations η̈ = [U2/Ixx, U3/Iyy, U4/Izz] go through its model of
the autopilot's rate loop, ω̇ = k·(ω_sp(t − τ) − ω) per axis. For frequencies well below k that is
a first-order lag of time constant 1/k + τ, so the setpoint that yields η̈ now is

    η̇_sp = η̇̂ + η̈ · (1/k + τ),

converted from Euler-angle rates to body rates with the Euler kinematics (ZYX). Thrust is the
fraction of full thrust: t = t_hover · U1 / (m·g). What the clipped setpoints imply through the same
model is what the observer's nominal model sees (DESIGN §3a).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from companion.config import ControllerConfig, VehicleConfig


def euler_rates_to_body(roll: float, pitch: float, rates: Sequence[float]) -> tuple[float, float, float]:
    """[φ̇ θ̇ ψ̇] (rad/s) → body rates [p q r] (rad/s, FRD), ZYX Euler angles."""
    sr, cr = math.sin(roll), math.cos(roll)
    sp, cp = math.sin(pitch), math.cos(pitch)
    dr, dp, dy = rates
    return (dr - sp * dy, cr * dp + sr * cp * dy, -sr * dp + cr * cp * dy)


def body_to_euler_rates(roll: float, pitch: float, rates: Sequence[float]) -> tuple[float, float, float]:
    """Body rates [p q r] → [φ̇ θ̇ ψ̇] (rad/s), ZYX Euler angles (singular at pitch ±90°)."""
    sr, cr = math.sin(roll), math.cos(roll)
    cp, tp = math.cos(pitch), math.tan(pitch)
    p, q, r = rates
    return (p + (sr * q + cr * r) * tp, cr * q - sr * r, (sr * q + cr * r) / cp)


@dataclass(frozen=True)
class RateSetpoint:
    """One rates-output command.

    Attributes
    ----------
    rates : tuple of 3 float
        Body-rate setpoint [p q r] (rad/s, FRD), clipped to the envelope.
    thrust : float
        Collective thrust as a fraction of full thrust, clipped to [0, max_thrust].
    implied : tuple of 4 float
        [U1 (N), U2, U3, U4 (N·m)] that the clipped setpoint implies through the rate-loop model.
    saturated : tuple of 4 bool
        sat_p, sat_q, sat_r, sat_thrust.
    """

    rates: tuple[float, float, float]
    thrust: float
    implied: tuple[float, float, float, float]
    saturated: tuple[bool, bool, bool, bool]


class RateOutput:
    """Turns commanded thrust and torques into a rate setpoint, and back into what it implies."""

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        model = controller.rate_loop_model
        self.effective_gain = tuple(1.0 / (1.0 / k + tau) for k, tau in
                                    zip(model.gain.as_tuple(), model.delay.as_tuple(), strict=True))
        self.inertia = (vehicle.inertia.xx, vehicle.inertia.yy, vehicle.inertia.zz)
        self.max_rate = controller.envelope.max_cmd_rate
        self.max_thrust = controller.envelope.max_thrust
        self.weight = vehicle.mass * vehicle.gravity

    def setpoint(self, U: Sequence[float], roll: float, pitch: float, euler_rates: Sequence[float],
                 hover_thrust: float) -> RateSetpoint:
        """Rate setpoint for U = [U1 (N), U2, U3, U4 (N·m)].

        Parameters
        ----------
        U : sequence of 4 float
            Total thrust and torques the law asks for.
        roll, pitch : float
            Estimated attitude (rad), for the Euler kinematics.
        euler_rates : sequence of 3 float
            Estimated [φ̇ θ̇ ψ̇] (rad/s).
        hover_thrust : float
            Thrust fraction that holds m·g.
        """
        k = self.effective_gain
        inertia = self.inertia
        wanted = [euler_rates[i] + U[i + 1] / (inertia[i] * k[i]) for i in range(3)]
        body = euler_rates_to_body(roll, pitch, wanted)
        limit = self.max_rate
        clipped = tuple(min(max(w, -limit), limit) for w in body)
        rate_sat = tuple(abs(w) > limit for w in body)
        if any(rate_sat):
            achieved = body_to_euler_rates(roll, pitch, clipped)
        else:
            achieved = wanted
        torques = tuple(inertia[i] * k[i] * (achieved[i] - euler_rates[i]) for i in range(3))
        thrust_wanted = hover_thrust * U[0] / self.weight
        thrust = min(max(thrust_wanted, 0.0), self.max_thrust)
        implied_u1 = thrust * self.weight / hover_thrust
        return RateSetpoint(
            rates=clipped,  # type: ignore[arg-type]
            thrust=thrust,
            implied=(implied_u1, torques[0], torques[1], torques[2]),
            saturated=(rate_sat[0], rate_sat[1], rate_sat[2], thrust != thrust_wanted),
        )
