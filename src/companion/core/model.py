"""Linear hover model and reference model (paper Eq. 7–10, DESIGN §1).

State x = [φ φ̇ θ θ̇ ψ ψ̇ z ż] (rad, rad/s, m NED down, m/s), output y = [φ θ ψ z], input
u = [δU1 U2 U3 U4] with δU1 = U1 − m·g the collective thrust (N) about hover trim and U2..U4 the body
torques (N·m). Command r = [φ_cmd θ_cmd ψ_cmd z_cmd].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.config import Channels, VehicleConfig

N_STATES = 8
N_OUTPUTS = 4
N_INPUTS = 4
CHANNELS = ("roll", "pitch", "yaw", "altitude")
# index of each channel's position state (its rate state follows it)
POSITION_STATES = (0, 2, 4, 6)
YAW_STATE = 4


@dataclass(frozen=True)
class LinearModel:
    """ẋ = A·x + B·u, y = C·x. Shapes: A (8, 8), B (8, 4), C (4, 8)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray


def double_integrators() -> np.ndarray:
    """A: four double integrators, ones at (0,1), (2,3), (4,5), (6,7). Shape (8, 8)."""
    A = np.zeros((N_STATES, N_STATES))
    for i in POSITION_STATES:
        A[i, i + 1] = 1.0
    return A


def output_matrix() -> np.ndarray:
    """C: picks the measured positions [φ θ ψ z]. Shape (4, 8)."""
    C = np.zeros((N_OUTPUTS, N_STATES))
    for row, i in enumerate(POSITION_STATES):
        C[row, i] = 1.0
    return C


def hover_model(vehicle: VehicleConfig) -> LinearModel:
    """Linearized hover dynamics: φ̈ = U2/Ixx, θ̈ = U3/Iyy, ψ̈ = U4/Izz, z̈ = −δU1/m.

    Parameters
    ----------
    vehicle : VehicleConfig
        Mass (kg) and principal inertias (kg·m²).

    Returns
    -------
    LinearModel
        A (8, 8), B (8, 4), C (4, 8).
    """
    B = np.zeros((N_STATES, N_INPUTS))
    B[1, 1] = 1.0 / vehicle.inertia.xx
    B[3, 2] = 1.0 / vehicle.inertia.yy
    B[5, 3] = 1.0 / vehicle.inertia.zz
    B[7, 0] = -1.0 / vehicle.mass  # z is down: more thrust, more upward (negative) acceleration
    return LinearModel(A=double_integrators(), B=B, C=output_matrix())


def reference_model(damping: Channels, natural_frequency: Channels) -> tuple[np.ndarray, np.ndarray]:
    """Reference model ẋ = A_r·x + B_r·r (Eq. 10 plus the command input).

    Each channel is s² + 2ξωn·s + ωn² with unit DC gain from its command.

    Parameters
    ----------
    damping, natural_frequency : Channels
        ξ (dimensionless) and ωn (rad/s) per channel (roll, pitch, yaw, altitude).

    Returns
    -------
    A_r : ndarray, shape (8, 8)
    B_r : ndarray, shape (8, 4)
        ωn² in each channel's acceleration row.
    """
    A_r = double_integrators()
    B_r = np.zeros((N_STATES, N_OUTPUTS))
    for ch, (xi, wn) in enumerate(zip(damping.as_tuple(), natural_frequency.as_tuple(), strict=True)):
        i = POSITION_STATES[ch]
        A_r[i + 1, i] = -wn * wn
        A_r[i + 1, i + 1] = -2.0 * xi * wn
        B_r[i + 1, ch] = wn * wn
    return A_r, B_r
