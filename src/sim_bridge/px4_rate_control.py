"""PX4 v1.16's multicopter rate controller, as the simulator's calibrated PX4 flies it (DESIGN §5b).

What PX4 builds (src/lib/rate_control/rate_control.cpp, src/modules/mc_rate_control), per axis:

* the controller runs on each new gyro sample (``vehicle_angular_velocity``: the IMU rate, 250 Hz in
  SITL with SIH), on the *filtered* gyro ω_f and its filtered derivative ω̇_f
  (:class:`sim_bridge.sensors.AngularVelocityFilter`);
* ``τ = K·P·e + ∫K·I·e dt − K·D·ω̇_f + FF·ω_sp`` with ``e = ω_sp − ω_f`` (derivative on the
  measurement), the integral limited to ±``i_limit``, not integrated while landed nor in the direction
  in which the allocator is saturated, and its gain reduced for large errors
  (``i_factor = max(0, 1 − (e/400°/s)²)``);
* the yaw torque passes MC_YAW_TQ_CUTOFF's first-order low-pass;
* τ is a torque *normalized* to the airframe's authority: PX4's allocator turns it into actuator
  outputs through the pseudo-inverse of the rotor effectiveness with its columns normalized
  (ControlAllocationPseudoInverse: roll and pitch by the larger of their column norms over
  √(rotors that act / 2), yaw by its largest entry). With thrust linear in the actuator output (PX4 SIH)
  a normalized torque of 1 is :func:`torque_authority` N·m; the simulator's :class:`Allocator` then
  realises that torque.

Between controller runs the rotor commands are held (PX4's actuator outputs change once per run), and
a setpoint that arrives at the instant of a run is used from the next run: PX4 ran its controller on
that step's gyro sample before the setpoint reached it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from companion.config import Config, VehicleConfig

from .filters import AlphaFilter

if TYPE_CHECKING:
    from .sensors import AngularVelocityFilter

__all__ = ["Px4RateControl", "torque_authority"]

#: PX4's I-term attenuation scale: 400 °/s of rate error (RateControl::updateIntegral).
_I_FACTOR_RATE = math.radians(400.0)


def torque_authority(vehicle: VehicleConfig) -> tuple[float, float, float]:
    """Body torque (N·m) per unit of PX4's normalized roll, pitch and yaw torque on this airframe.

    The actuator effectiveness with thrust linear in the output (each rotor ``T_max = b·Ω_max²`` at
    output 1, its drag torque ``(d/b)·T``), its pseudo-inverse normalized as PX4's allocator does; the
    authority of an axis is then the inverse of its normalization scale.

    For PX4 SIH's quadrotor X (arms 0.2 m, 5 N, 0.1 N·m per rotor): 2√2·0.2·5 = 2.83 N·m roll and
    pitch, 4·0.1 = 0.4 N·m yaw.
    """
    t_max = vehicle.thrust_coefficient * vehicle.omega_max ** 2
    q_per_t = vehicle.torque_coefficient / vehicle.thrust_coefficient
    eff = np.array([[-r.y * t_max for r in vehicle.rotors],
                    [r.x * t_max for r in vehicle.rotors],
                    [r.spin_sign * q_per_t * t_max for r in vehicle.rotors],
                    [-t_max for _ in vehicle.rotors]], dtype=float)
    mix = np.linalg.pinv(eff)                       # rotors × (roll, pitch, yaw, thrust)

    def rp_scale(col: np.ndarray) -> float:
        acting = int(np.sum(np.abs(col) > 1e-3 * np.max(np.abs(col))))
        return math.sqrt(float(np.sum(col * col)) / (acting / 2.0))

    s_rp = max(rp_scale(mix[:, 0]), rp_scale(mix[:, 1]))
    s_yaw = float(np.max(mix[:, 2]))
    return 1.0 / s_rp, 1.0 / s_rp, 1.0 / s_yaw


class Px4RateControl:
    """PX4 v1.16's rate PID on the filtered gyro, normalized torque → N·m (module docstring).

    Parameters
    ----------
    config : Config
        ``autopilot.rate_loop`` (``px4`` gains and cutoffs, ``max_rate``), the vehicle and the physics
        rate.
    dt : float
        Physics step, s; the controller runs every ``every`` steps (the IMU rate).

    Attributes
    ----------
    gyro : AngularVelocityFilter or None
        The filtered gyro the controller flies on (set by the vehicle); None flies on the true rates.
    authority : tuple of 3 float
        N·m per unit normalized torque, roll, pitch, yaw.
    torque : tuple of 3 float
        The latest normalized torque setpoint.
    """

    needs_rotor_torque = False
    runs_on_grid = True

    def __init__(self, config: Config, dt: float) -> None:
        rl = config.autopilot.rate_loop
        px4 = rl.px4
        imu_hz = min(px4.imu_rate_hz, px4.gyro_rate_max_hz)
        self.every = max(round(1.0 / (dt * imu_hz)), 1)
        self.dt = self.every * dt
        self.max_rate = rl.max_rate.as_tuple()
        axes = (px4.roll, px4.pitch, px4.yaw)
        self.kp = tuple(a.k * a.p for a in axes)
        self.ki = tuple(a.k * a.i for a in axes)
        self.kd = tuple(a.k * a.d for a in axes)
        self.kff = tuple(a.ff for a in axes)
        self.i_limit = tuple(a.i_limit for a in axes)
        self.authority = torque_authority(config.vehicle)
        self._yaw_lpf = AlphaFilter(px4.yaw_torque_cutoff)
        self.gyro: AngularVelocityFilter | None = None
        self.integral = [0.0, 0.0, 0.0]
        self.torque = (0.0, 0.0, 0.0)
        self._sat_pos = [False, False, False]
        self._sat_neg = [False, False, False]

    def reset(self, rates: Sequence[float] | None = None) -> None:
        """Clear the integrators and the yaw-torque filter (PX4 does so when landed or disarmed)."""
        self.integral = [0.0, 0.0, 0.0]
        self._yaw_lpf.reset(0.0)
        self.torque = (0.0, 0.0, 0.0)
        self._sat_pos = [False, False, False]
        self._sat_neg = [False, False, False]

    def saturation(self, rp_scale: float, yaw_scale: float) -> None:
        """The allocator's latest saturation (scale factors < 1 where it could not give the torque)."""
        t = self.torque
        for i, scale in ((0, rp_scale), (1, rp_scale), (2, yaw_scale)):
            cut = scale < 1.0
            self._sat_pos[i] = cut and t[i] > 0.0
            self._sat_neg[i] = cut and t[i] < 0.0

    def update(self, setpoint: Sequence[float], rates: Sequence[float], integrate: bool = True,
               rotor_torque: Sequence[float] | None = None) -> tuple[float, float, float]:
        """One controller run: body torques (N·m) for a rate setpoint (rad/s, FRD).

        Parameters
        ----------
        setpoint : sequence of 3 float
            Body-rate setpoint, rad/s (clipped to ``max_rate``).
        rates : sequence of 3 float
            The true body rates, rad/s: used only without a :attr:`gyro`.
        integrate : bool
            False holds the integrators (landed).
        rotor_torque : ignored
        """
        g = self.gyro
        if g is not None:
            w, acc = g.rates, g.acceleration
        else:
            w, acc = rates, (0.0, 0.0, 0.0)
        dt = self.dt
        out = [0.0, 0.0, 0.0]
        for i in range(3):
            lim = self.max_rate[i]
            sp = setpoint[i]
            sp = -lim if sp < -lim else (lim if sp > lim else sp)
            e = sp - w[i]
            out[i] = self.kp[i] * e + self.integral[i] - self.kd[i] * acc[i] + self.kff[i] * sp
            if integrate:
                ei = min(e, 0.0) if self._sat_pos[i] else (max(e, 0.0) if self._sat_neg[i] else e)
                f = ei / _I_FACTOR_RATE
                f = max(0.0, 1.0 - f * f)
                acc_i = self.integral[i] + f * self.ki[i] * ei * dt
                il = self.i_limit[i]
                self.integral[i] = -il if acc_i < -il else (il if acc_i > il else acc_i)
        out[2] = self._yaw_lpf.apply(out[2], dt)
        self.torque = (out[0], out[1], out[2])
        a = self.authority
        return out[0] * a[0], out[1] * a[1], out[2] * a[2]
