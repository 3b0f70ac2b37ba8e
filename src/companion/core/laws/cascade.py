"""``cascade``: PX4's multicopter structure with PX4's default gains, scaled to this airframe.

Structure (PX4 ``mc_att_control``, ``mc_rate_control``, ``mc_pos_control`` in altitude only):

* the commands are shaped by the same reference model as the HGO's (DESIGN §6): its state gives the
  attitude and altitude setpoints and, as feed-forward, their rates and the vertical acceleration;
* attitude P: the body rotation vector e of the quaternion error q⁻¹ ⊗ q_sp (PX4's form, without its
  reduced yaw priority), ω_sp = K_att ⊙ e + ω_ff, clipped to the envelope's max rate;
* body-rate PID on the gyro rates (ATTITUDE's, DESIGN §3's exception), derivative on the measurement:
  τ_n = P·(ω_sp − ω_f) + I·∫(ω_sp − ω_f) − D·ω̇_f, the integral within ±MC_RR_INT_LIM; ω_f is the gyro
  through a first-order low-pass at IMU_GYRO_CUTOFF, ω̇_f its difference through one at IMU_DGYRO_CUTOFF;
* altitude P to a climb-rate PI: v_sp = ż_r + MPC_Z_P·(z_r − z) within the climb/descent limits,
  a = z̈_r + MPC_Z_VEL_P_ACC·(v_sp − ż) + MPC_Z_VEL_I_ACC·∫(v_sp − ż), δU1 = −m·a. The climb rate ż is
  the backward difference of z through the ``finite_difference`` low-pass (PX4 takes it from its
  EKF, which fuses an accelerometer this simulator does not give).

PX4's rate gains act on torque normalized to the airframe's authority; DESIGN §6's rule turns them into
physical gains by multiplying by that authority: roll and pitch l·b·Ω_max² (one rotor at full speed
on its arm, the opposite one stopped), yaw 2·d·Ω_max² (the drag torque of the two same-spin rotors at
full speed, the other two stopped). :meth:`CascadeLaw.describe` prints the rule and the gains.

Outputs, both through the shared output stage: motors, the rate PID's torques and the thrust; rates,
the attitude loop's rate setpoint and the thrust fraction (``OutputStage.apply_body_rates``), leaving
the rate loop to the autopilot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.config import ControllerConfig, VehicleConfig
from companion.core.angles import wrap_pi
from companion.core.controller import Measurement
from companion.core.laws.finite_difference import DifferenceFilter
from companion.core.output_stage import ControlOutput, OutputStage, StageOutputs
from companion.core.rate_output import body_to_euler_rates, clip_rates, euler_rates_to_body
from companion.core.reference import ReferenceModel

# PX4 defaults (v1.14–v1.16 parameter reference)
MC_ROLL_P = 6.5
MC_PITCH_P = 6.5
MC_YAW_P = 2.8
MC_ROLLRATE = (0.15, 0.2, 0.003)     # P, I, D (normalized torque per rad/s, per rad, per rad/s²)
MC_PITCHRATE = (0.15, 0.2, 0.003)
MC_YAWRATE = (0.2, 0.1, 0.0)
MC_RATE_INT_LIM = (0.3, 0.3, 0.3)    # MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM (normalized torque)
IMU_GYRO_CUTOFF_HZ = 40.0
IMU_DGYRO_CUTOFF_HZ = 30.0
MPC_Z_P = 1.0                        # 1/s
MPC_Z_VEL_P_ACC = 4.0                # 1/s
MPC_Z_VEL_I_ACC = 2.0                # 1/s²
MPC_Z_VEL_MAX_UP = 3.0               # m/s
MPC_Z_VEL_MAX_DN = 1.0               # m/s


@dataclass(frozen=True)
class CascadeGains:
    """The physical gains of the cascade.

    Attributes
    ----------
    attitude : tuple of 3 float
        Attitude P per axis (1/s).
    rate_p, rate_i, rate_d : tuple of 3 float
        Rate PID per axis: N·m per rad/s, N·m per rad, N·m per rad/s².
    rate_i_limit : tuple of 3 float
        Bound of the integral term, N·m.
    authority : tuple of 3 float
        Torque authority per axis (N·m) that turned PX4's normalized gains into these.
    """

    attitude: tuple[float, float, float]
    rate_p: tuple[float, float, float]
    rate_i: tuple[float, float, float]
    rate_d: tuple[float, float, float]
    rate_i_limit: tuple[float, float, float]
    authority: tuple[float, float, float]


def torque_authority(vehicle: VehicleConfig) -> tuple[float, float, float]:
    """Roll, pitch authority l·b·Ω_max² and yaw authority 2·d·Ω_max², N·m (DESIGN §6)."""
    w2 = vehicle.omega_max ** 2
    rp = vehicle.arm_length * vehicle.thrust_coefficient * w2
    return (rp, rp, 2.0 * vehicle.torque_coefficient * w2)


def cascade_gains(vehicle: VehicleConfig) -> CascadeGains:
    """PX4's default gains times this airframe's torque authority."""
    a = torque_authority(vehicle)
    pid = (MC_ROLLRATE, MC_PITCHRATE, MC_YAWRATE)
    return CascadeGains(
        attitude=(MC_ROLL_P, MC_PITCH_P, MC_YAW_P),
        rate_p=tuple(a[i] * pid[i][0] for i in range(3)),  # type: ignore[arg-type]
        rate_i=tuple(a[i] * pid[i][1] for i in range(3)),  # type: ignore[arg-type]
        rate_d=tuple(a[i] * pid[i][2] for i in range(3)),  # type: ignore[arg-type]
        rate_i_limit=tuple(a[i] * MC_RATE_INT_LIM[i] for i in range(3)),  # type: ignore[arg-type]
        authority=a,
    )


def _quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles (rad) → unit quaternion (w, x, y, z), body to NED."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def attitude_error(attitude: Sequence[float], setpoint: Sequence[float]) -> tuple[float, float, float]:
    """Body rotation vector (rad, FRD) from the attitude to the setpoint: 2·sign(w)·vec(q⁻¹ ⊗ q_sp)."""
    w1, x1, y1, z1 = _quaternion(*attitude)
    w2, x2, y2, z2 = _quaternion(*setpoint)
    # q⁻¹ = (w1, −x1, −y1, −z1)
    ew = w1 * w2 + x1 * x2 + y1 * y2 + z1 * z2
    ex = w1 * x2 - x1 * w2 - y1 * z2 + z1 * y2
    ey = w1 * y2 + x1 * z2 - y1 * w2 - z1 * x2
    ez = w1 * z2 - x1 * y2 + y1 * x2 - z1 * w2
    s = 2.0 if ew >= 0.0 else -2.0
    return (s * ex, s * ey, s * ez)


def _lowpass_gain(corner_rad_s: float, dt: float) -> float:
    return 1.0 - math.exp(-corner_rad_s * dt)


class CascadeLaw(StageOutputs):
    """PX4-style cascade (see the module docstring); the same ``step()`` as the HGO's.

    Parameters
    ----------
    vehicle : VehicleConfig
        The controller's model of the airframe (mass, authority).
    controller : ControllerConfig
        Reference model, envelope, output, hover thrust, ``finite_difference.corner`` (climb rate).
    """

    name = "cascade"
    # it measures the angle rates (gyro) and estimates only the climb rate
    estimates = (False, False, False, True)

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        self.gains = cascade_gains(vehicle)
        self.output = controller.output
        self.stage = OutputStage(vehicle, controller)
        self.mass = vehicle.mass
        self.max_rate = controller.envelope.max_cmd_rate
        self.reference = ReferenceModel(controller)
        self.climb = DifferenceFilter(controller.finite_difference.corner)
        self.reset()

    def prepare(self, dt: float) -> None:
        """Discretize the reference model for period ``dt`` (s) now."""
        self.reference.prepare(dt)

    def reset(self) -> None:
        """Forget measurements, filters, integrators and the reference."""
        self.stage.reset()
        self.climb.reset()
        self.attitude: tuple[float, float, float] | None = None
        self.z: float | None = None
        self.gyro: list[float] | None = None       # filtered body rates, rad/s
        self.gyro_dot = [0.0, 0.0, 0.0]           # filtered derivative, rad/s²
        self.rate_integral = [0.0, 0.0, 0.0]      # N·m
        self.climb_integral = 0.0                 # m/s², NED
        self.started = False

    def describe(self) -> list[str]:
        """The scaling rule and the resulting gains, one line each, for people."""
        g = self.gains
        a = g.authority
        return [
            "cascade: PX4 default gains (normalized torque) × this airframe's torque authority (DESIGN §6)",
            f"  authority: roll, pitch l·b·Ω_max² = {a[0]:.4g} N·m; yaw 2·d·Ω_max² = {a[2]:.4g} N·m",
            f"  attitude P (1/s): roll {g.attitude[0]:g}, pitch {g.attitude[1]:g}, yaw {g.attitude[2]:g} "
            "(MC_ROLL_P, MC_PITCH_P, MC_YAW_P)",
            *(f"  {ax} rate: P {g.rate_p[i]:.4g} N·m/(rad/s), I {g.rate_i[i]:.4g} N·m/rad, "
              f"D {g.rate_d[i]:.4g} N·m/(rad/s²), |I term| ≤ {g.rate_i_limit[i]:.4g} N·m "
              f"(PX4 {pid[0]:g}, {pid[1]:g}, {pid[2]:g}; int. limit {MC_RATE_INT_LIM[i]:g})"
              for i, (ax, pid) in enumerate((("roll", MC_ROLLRATE), ("pitch", MC_PITCHRATE), ("yaw", MC_YAWRATE)))),
            f"  gyro low-pass {IMU_GYRO_CUTOFF_HZ:g} Hz, D-term low-pass {IMU_DGYRO_CUTOFF_HZ:g} Hz "
            "(IMU_GYRO_CUTOFF, IMU_DGYRO_CUTOFF; first order here)",
            f"  altitude: P {MPC_Z_P:g} 1/s → climb rate within +{MPC_Z_VEL_MAX_UP:g}/−{MPC_Z_VEL_MAX_DN:g} m/s, "
            f"PI {MPC_Z_VEL_P_ACC:g} 1/s, {MPC_Z_VEL_I_ACC:g} 1/s² (MPC_Z_P, MPC_Z_VEL_P_ACC, MPC_Z_VEL_I_ACC); "
            f"thrust m·(g + a), m = {self.mass:g} kg",
            f"  climb rate: backward difference of z, low-pass {self.climb.corner:g} rad/s",
        ]

    def _estimate(self) -> list[float]:
        att = self.attitude if self.attitude is not None else (math.nan, math.nan, math.nan)
        if self.gyro is not None and self.attitude is not None:
            er = body_to_euler_rates(att[0], att[1], self.gyro)
        else:
            er = (0.0, 0.0, 0.0)
        z = self.z if self.z is not None else math.nan
        return [att[0], er[0], att[1], er[1], att[2], er[2], z, self.climb.rate]

    def _take(self, meas: Measurement, dt: float) -> None:
        if meas.attitude is not None:
            yaw = meas.attitude[2]
            if yaw is None:   # held back (a suspected heading reset): the last one stays
                yaw = self.attitude[2] if self.attitude is not None else math.nan
            self.attitude = (float(meas.attitude[0]), float(meas.attitude[1]), float(yaw))
        if meas.z is not None:
            self.z = float(meas.z)
        self.climb.update(meas.z, dt)
        if meas.body_rates is not None:
            raw = [float(v) for v in meas.body_rates]
            if self.gyro is None:
                self.gyro = raw
                return
            kg = _lowpass_gain(2.0 * math.pi * IMU_GYRO_CUTOFF_HZ, dt)
            kd = _lowpass_gain(2.0 * math.pi * IMU_DGYRO_CUTOFF_HZ, dt)
            for i in range(3):
                new = self.gyro[i] + kg * (raw[i] - self.gyro[i])
                self.gyro_dot[i] += kd * ((new - self.gyro[i]) / dt - self.gyro_dot[i])
                self.gyro[i] = new

    def step(self, meas: Measurement, command: Sequence[float], dt: float, active: bool) -> ControlOutput:
        """One control period; the same contract as :meth:`AttitudeController.step`.

        Needs ``meas.body_rates`` (ATTITUDE's gyro rates): without any, the output stays neutral.
        """
        self._take(meas, dt)
        ready = self.attitude is not None and self.z is not None and self.gyro is not None
        if not active or not ready:
            self.started = False
            self.rate_integral = [0.0, 0.0, 0.0]
            self.climb_integral = 0.0
            self.climb.rate = 0.0
            return self.stage.neutral(dt, self._estimate())
        att = self.attitude
        z = self.z
        gyro = self.gyro
        assert att is not None and z is not None and gyro is not None
        ref = self.reference
        if not self.started:
            # the reference starts where the vehicle is, at rest (as the HGO's closed loop does)
            ref.reset(np.array([att[0], 0.0, att[1], 0.0, att[2], 0.0, z, 0.0]))
            self.started = True
        xr = ref.x
        r = [float(command[0]), float(command[1]), float(xr[4]) + wrap_pi(float(command[2]) - float(xr[4])),
             float(command[3])]
        # the reference's vertical acceleration now, from its own dynamics (feed-forward)
        a_ff = float(ref.A_r[7] @ xr + ref.B_r[7] @ np.asarray(r))
        sp_att = (float(xr[0]), float(xr[2]), float(xr[4]))
        ff = euler_rates_to_body(att[0], att[1], (float(xr[1]), float(xr[3]), float(xr[5])))
        z_sp, vz_ff = float(xr[6]), float(xr[7])
        ref.step(r, dt)
        g = self.gains
        e = attitude_error(att, sp_att)
        wanted = [g.attitude[i] * e[i] + ff[i] for i in range(3)]
        # altitude P → climb-rate PI (NED: z down, climbing is negative vz)
        vz = self.climb.rate
        vz_sp = min(max(vz_ff + MPC_Z_P * (z_sp - z), -MPC_Z_VEL_MAX_UP), MPC_Z_VEL_MAX_DN)
        ev = vz_sp - vz
        self.climb_integral = min(max(self.climb_integral + MPC_Z_VEL_I_ACC * ev * dt, -9.81), 9.81)
        a_down = a_ff + MPC_Z_VEL_P_ACC * ev + self.climb_integral
        du1 = -self.mass * a_down
        estimate = self._estimate()
        if self.output == "rates":
            # the autopilot flies the rate loop: the stage clips the rates to the envelope and adds the thrust
            return self.stage.apply_body_rates(wanted, du1, att[0], att[1], gyro, estimate)
        rate_sp, _ = clip_rates(self.max_rate, wanted)
        torques = []
        for i in range(3):
            err = rate_sp[i] - gyro[i]
            lim = g.rate_i_limit[i]
            self.rate_integral[i] = min(max(self.rate_integral[i] + g.rate_i[i] * err * dt, -lim), lim)
            torques.append(g.rate_p[i] * err + self.rate_integral[i] - g.rate_d[i] * self.gyro_dot[i])
        return self.stage.apply_demand((du1, torques[0], torques[1], torques[2]), att[0], att[1],
                                       (estimate[1], estimate[3], estimate[5]), dt, estimate)
