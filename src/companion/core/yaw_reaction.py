"""Motors output: allocation that counts the rotors' acceleration reaction in the yaw torque.

Speeding a rotor up takes motor torque, whose reaction turns the body (Eq. 2's J_z·Ω̇_r in ṙ):
the yaw torque over a control period T is

    Σ s_i·d·Ω_i²  +  J_z·Σ s_i·(Ω_i(T) − Ω_i(0))/T,

the drag torque the paper's mixer assumes plus the reaction. With a first-order motor lag τ,
Ω_i(T) − Ω_i(0) = (1 − e^{−T/τ})·(Ω_cmd,i − Ω_i(0)). For the paper's rotors the reaction is about 17
times the drag change for the same speed change, so a mixer that ignores it kicks the yaw rate at
once and then crawls (about 0.5° from the reference in a 10° yaw step). The companion does not
measure rotor speeds; it models them from its own commands through the same lag, and asks the mixer
for the yaw drag torque x whose commands make the total equal U4 (two Newton steps, analytic slope).
Thrust, roll and pitch are allocated exactly as by the plain mixer, and the mixer's clipping policy
applies to x. Not in the paper: ``controller.rotor_reaction_compensation`` switches it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from companion.config import VehicleConfig
from companion.core.mixer import Mixer, MixResult

NEWTON_STEPS = 2


class RotorReactionCompensation:
    """Yaw allocation with the modelled rotor speeds.

    Parameters
    ----------
    vehicle : VehicleConfig
        Rotor inertia J_z, motor time constant τ, spin directions, d.
    mixer : Mixer
        The allocation U → Ω̄ and its clipping policy.
    """

    def __init__(self, vehicle: VehicleConfig, mixer: Mixer) -> None:
        self.mixer = mixer
        self.rotor_inertia = vehicle.rotor_inertia
        self.tau = vehicle.motor_time_constant
        self._spin = tuple(float(r.spin_sign) for r in vehicle.rotors)
        self._drag = tuple(r.spin_sign * vehicle.torque_coefficient for r in vehicle.rotors)
        self._yaw_column = tuple(float(v) for v in np.linalg.inv(mixer.matrix)[:, 3])
        self._floor = 0.05 * vehicle.omega_max  # keeps the slope finite near stopped rotors
        self.omega = [0.0, 0.0, 0.0, 0.0]

    def reset(self) -> None:
        """Rotors stopped (as on the ground before arming)."""
        self.omega = [0.0, 0.0, 0.0, 0.0]

    def _lag(self, dt: float) -> float:
        """1 − e^{−dt/τ}: the share of a speed change that happens within one period."""
        return 1.0 - math.exp(-dt / self.tau) if self.tau > 0.0 else 1.0

    def allocate(self, U: Sequence[float], dt: float) -> tuple[MixResult, tuple[float, ...], float]:
        """Allocate U = [U1, U2, U3, U4] for the next period of ``dt`` s.

        Returns
        -------
        mix : MixResult
            The plain mixer's result for the yaw drag torque chosen.
        speeds : tuple of 4 float
            Rotor speed commands (rad/s).
        yaw_total : float
            Yaw torque (N·m) the commands give over the period, drag plus reaction: what the
            observer's nominal model must see.
        """
        k = self.rotor_inertia * self._lag(dt) / dt
        mixer = self.mixer
        w = self.omega
        spin = self._spin
        drag_now = sum(c * v * v for c, v in zip(self._drag, w, strict=True))
        u1, u2, u3, u4 = U
        x = drag_now  # start from the yaw torque that keeps the current speed split
        for step in range(NEWTON_STEPS + 1):
            mix = mixer.allocate((u1, u2, u3, x))
            speeds = tuple(math.sqrt(max(v, 0.0)) for v in mix.omega_squared)
            total = drag_now + k * sum(s * (o - v) for s, o, v in zip(spin, speeds, w, strict=True))
            if step == NEWTON_STEPS or k == 0.0:
                break
            slope = 0.5 * k * sum(s * c / max(o, self._floor)
                                  for s, c, o in zip(spin, self._yaw_column, speeds, strict=True))
            if slope <= 0.0:
                break
            x -= (total - u4) / slope
        return mix, speeds, total

    def advance(self, commands: Sequence[float], dt: float) -> None:
        """Move the modelled rotor speeds toward ``commands`` (rad/s) over ``dt`` s."""
        lag = self._lag(dt)
        self.omega = [v + lag * (c - v) for v, c in zip(self.omega, commands, strict=True)]
