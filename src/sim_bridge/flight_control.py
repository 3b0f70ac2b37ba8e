"""The simulated autopilot's own low-level flight control: allocation, body-rate loop, stabilizer.

This is the part of the simulator that plays PX4's inner loops. It knows nothing of the companion's
control law; it derives its allocation from the rotor geometry in the ``vehicle`` section.

* :class:`Allocator` maps a desired collective thrust and body torques to per-rotor Ω² and clips
  them with a fixed priority: collective thrust, then roll/pitch, then yaw (yaw is given up first).
  The flight controller uses its reaction-aware form: the yaw torque asked for includes the
  reaction of the rotors speeding up and down (J_z·Ω̇), which for the paper's rotors is many times
  the drag-torque change and would otherwise make yaw jump and then crawl.
* the rate loop turns a body-rate setpoint into body torques (``autopilot.rate_loop``):
  :class:`PidRateLoop` and :class:`FirstOrderRateLoop` (:mod:`sim_bridge.rate_loops`), or PX4 v1.16's
  rate controller :class:`Px4RateControl` (:mod:`sim_bridge.px4_rate_control`). On the ArduPilot
  personality with ``autopilot.ardupilot.attitude_control``, rates setpoints first pass ArduCopter's
  attitude-target path (:mod:`sim_bridge.ardupilot_attitude`).
* :class:`Stabilizer` flies AUTO.LOITER (level, hold altitude and heading) and AUTO.LAND (level,
  descend at ``autopilot.land_speed``), PX4-like cascades on top of the rate loop.
* :class:`FlightController` ties them together and produces rotor-speed commands each physics step.

Units SI, body frame FRD, earth frame NED (DESIGN §2). Plain Python floats: this runs every physics
step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from companion.config import Config, VehicleConfig

from .ardupilot_attitude import make_rate_input
from .physics import QuadrotorPhysics
from .px4_rate_control import Px4RateControl
from .rate_loops import FirstOrderRateLoop, PidRateLoop, SecondOrderRateLoop

__all__ = [
    "Allocator",
    "FirstOrderRateLoop",
    "FlightController",
    "PidRateLoop",
    "Px4RateControl",
    "Stabilizer",
    "make_rate_loop",
]


def effectiveness_matrix(vehicle: VehicleConfig) -> np.ndarray:
    """Control effectiveness ``[T, M_x, M_y, M_z]ᵀ = A·Ω̄`` of the rotor geometry, shape (4, n_rotors).

    Column ``i``: thrust ``b``, roll moment ``−y_i·b``, pitch moment ``x_i·b`` (``r × F`` for a thrust
    along −z body), yaw moment ``s_i·d`` (spin sign ``s_i`` = +1 for ccw rotors, DESIGN §2).
    For the paper's "+" layout this is ``diag(b, l·b, l·b, d)·G`` of Eq. 5–6.
    """
    b, d = vehicle.thrust_coefficient, vehicle.torque_coefficient
    return np.array([[b for _ in vehicle.rotors],
                     [-r.y * b for r in vehicle.rotors],
                     [r.x * b for r in vehicle.rotors],
                     [r.spin_sign * d for r in vehicle.rotors]], dtype=float)


def _fit4(b0: float, b1: float, b2: float, b3: float, s0: float, s1: float, s2: float, s3: float,
          lo: float, hi: float) -> float:
    """Largest k in [0, 1] with ``lo ≤ b_i + k·s_i ≤ hi`` for the four rotors (0 if none fits)."""
    # Unrolled (hot path: up to 7 calls per physics step); the same comparisons in the same order.
    k = 1.0
    if s0 > 0.0:
        lim = (hi - b0) / s0
        if lim < k:
            k = lim
    elif s0 < 0.0:
        lim = (lo - b0) / s0
        if lim < k:
            k = lim
    if s1 > 0.0:
        lim = (hi - b1) / s1
        if lim < k:
            k = lim
    elif s1 < 0.0:
        lim = (lo - b1) / s1
        if lim < k:
            k = lim
    if s2 > 0.0:
        lim = (hi - b2) / s2
        if lim < k:
            k = lim
    elif s2 < 0.0:
        lim = (lo - b2) / s2
        if lim < k:
            k = lim
    if s3 > 0.0:
        lim = (hi - b3) / s3
        if lim < k:
            k = lim
    elif s3 < 0.0:
        lim = (lo - b3) / s3
        if lim < k:
            k = lim
    return k if k > 0.0 else 0.0


class Allocator:
    """Desired collective thrust and body torques → per-rotor Ω², from the rotor geometry.

    Parameters
    ----------
    vehicle : VehicleConfig
        Four rotors (positions, spin directions), b, d, Ω_min, Ω_max, J_z, motor time constant.

    Notes
    -----
    ``Ω̄ = A⁺·[T, M_x, M_y, M_z]`` with ``A`` from :func:`effectiveness_matrix`. Clipping policy (it
    never makes things worse than the unconstrained solution clipped per rotor):

    1. The collective thrust is limited to what the rotors can give with zero torque.
    2. Roll and pitch torque are scaled down together (their direction kept) by the largest factor
       that keeps every Ω² within ``[Ω_min², Ω_max²]`` around that collective.
    3. Yaw torque gets what room is left (scaled down likewise): yaw is given up first.

    The latest scale factors are kept in ``rp_scale`` and ``yaw_scale`` (1 = unsaturated).
    """

    def __init__(self, vehicle: VehicleConfig) -> None:
        if len(vehicle.rotors) != 4:
            raise ValueError(f"the allocator handles 4 rotors, got {len(vehicle.rotors)}")
        self.matrix = effectiveness_matrix(vehicle)
        self._mom = tuple(tuple(float(v) for v in self.matrix[row]) for row in (1, 2, 3))
        pinv = np.linalg.pinv(self.matrix)
        self._cols = tuple(tuple(float(v) for v in pinv[:, j]) for j in range(4))
        self.lo = vehicle.omega_min ** 2
        self.hi = vehicle.omega_max ** 2
        # Collective range: with zero torque Ω̄ = T·c_T, so T is bounded by each rotor's limits.
        c_t = self._cols[0]
        self.thrust_min = max(self.lo / c for c in c_t if c > 0.0) if self.lo > 0.0 else 0.0
        self.thrust_max = min(self.hi / c for c in c_t if c > 0.0)
        # Rotor-acceleration reaction on yaw: J_z/τ per rad/s of commanded speed change, sign s_i.
        tau = vehicle.motor_time_constant
        self._spin = tuple(float(r.spin_sign) for r in vehicle.rotors)
        self._kz = tuple(r.spin_sign * vehicle.torque_coefficient for r in vehicle.rotors)
        self._kj = vehicle.rotor_inertia / tau if tau > 0.0 else 0.0
        self._speed_floor = 0.05 * vehicle.omega_max
        self.rp_scale = 1.0
        self.yaw_scale = 1.0

    def _base(self, thrust: float, mx: float, my: float) -> tuple[float, float, float, float]:
        """Ω² for the collective (clipped) plus the largest feasible share of the roll/pitch torque."""
        thrust = min(max(thrust, self.thrust_min), self.thrust_max)
        c_t, c_x, c_y, _ = self._cols
        b0, b1, b2, b3 = thrust * c_t[0], thrust * c_t[1], thrust * c_t[2], thrust * c_t[3]
        r0 = mx * c_x[0] + my * c_y[0]
        r1 = mx * c_x[1] + my * c_y[1]
        r2 = mx * c_x[2] + my * c_y[2]
        r3 = mx * c_x[3] + my * c_y[3]
        k = _fit4(b0, b1, b2, b3, r0, r1, r2, r3, self.lo, self.hi)
        self.rp_scale = k
        return b0 + k * r0, b1 + k * r1, b2 + k * r2, b3 + k * r3

    def _with_yaw(self, base: tuple[float, float, float, float], mz: float) -> list[float]:
        """Ω² of ``base`` plus the largest feasible share of the yaw torque ``mz``, clipped."""
        c_z = self._cols[3]
        y0, y1, y2, y3 = mz * c_z[0], mz * c_z[1], mz * c_z[2], mz * c_z[3]
        b0, b1, b2, b3 = base
        lo, hi = self.lo, self.hi
        k = _fit4(b0, b1, b2, b3, y0, y1, y2, y3, lo, hi)
        self.yaw_scale = k
        w0, w1, w2, w3 = b0 + k * y0, b1 + k * y1, b2 + k * y2, b3 + k * y3
        return [lo if w0 < lo else (hi if w0 > hi else w0), lo if w1 < lo else (hi if w1 > hi else w1),
                lo if w2 < lo else (hi if w2 > hi else w2), lo if w3 < lo else (hi if w3 > hi else w3)]

    def allocate(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """Per-rotor Ω² (rad²/s²) for thrust (N) and body torques (N·m), clipped by the policy above."""
        return self._with_yaw(self._base(thrust, mx, my), mz)

    def rotor_speeds(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """Per-rotor speed commands Ω (rad/s): the square root of :meth:`allocate`."""
        sqrt = math.sqrt
        return [sqrt(w2) for w2 in self.allocate(thrust, mx, my, mz)]

    def rotor_speeds_compensated(self, thrust: float, mx: float, my: float, mz: float,
                                 omega: Sequence[float]) -> list[float]:
        """Rotor speed commands (rad/s) whose yaw torque *including the rotors' acceleration reaction*
        is ``mz`` now.

        Speeding a rotor up takes motor torque whose reaction yaws the body (``−ḣ_r``, DESIGN §1); with
        a motor lag τ the rotors accelerate at ``(Ω_cmd − Ω)/τ``, so the instantaneous yaw torque is
        ``Σ s_i·(d·Ω_i² + J_z·(Ω_cmd,i − Ω_i)/τ)``. For the paper's rotors the reaction term is about
        17 times the drag term for the same speed change: uncompensated, a yaw command would jump
        the body's yaw rate at once and then crawl. Two Newton steps on the yaw torque that is
        allocated (analytic slope, starting from the one that keeps the current speed split) make the
        total match ``mz``; thrust, roll and pitch are allocated as in :meth:`allocate`, and the yaw
        is clipped the same way. Without rotor inertia or motor lag this is :meth:`rotor_speeds`.

        Parameters
        ----------
        thrust, mx, my, mz : float
            Collective thrust (N) and the body torques wanted now (N·m).
        omega : sequence of 4 float
            Current rotor speeds, rad/s.
        """
        kj = self._kj
        if kj == 0.0:
            return self.rotor_speeds(thrust, mx, my, mz)
        sqrt = math.sqrt
        base = self._base(thrust, mx, my)
        s0, s1, s2, s3 = self._spin
        k0, k1, k2, k3 = self._kz
        c0, c1, c2, c3 = self._cols[3]
        w0, w1, w2, w3 = omega
        drag_now = k0 * w0 * w0 + k1 * w1 * w1 + k2 * w2 * w2 + k3 * w3 * w3
        floor = self._speed_floor
        x = drag_now
        with_yaw = self._with_yaw
        for _ in range(3):
            sq = with_yaw(base, x)
            o0, o1, o2, o3 = sqrt(sq[0]), sqrt(sq[1]), sqrt(sq[2]), sqrt(sq[3])
            err = drag_now + kj * (s0 * (o0 - w0) + s1 * (o1 - w1) + s2 * (o2 - w2) + s3 * (o3 - w3)) - mz
            if _ == 2:
                break
            # d(total)/dx = kj·Σ s_i·c_z,i/(2·Ω_cmd,i) (unsaturated), speeds floored.
            slope = 0.5 * kj * (s0 * c0 / max(o0, floor) + s1 * c1 / max(o1, floor)
                                + s2 * c2 / max(o2, floor) + s3 * c3 / max(o3, floor))
            if slope <= 0.0:
                break
            x -= err / slope
        return [o0, o1, o2, o3]

    def moments(self, omega: Sequence[float]) -> tuple[float, float, float]:
        """Body torques (N·m) the rotors give at speeds ``omega`` (rad/s): roll, pitch, yaw."""
        w0, w1, w2, w3 = omega
        s0, s1, s2, s3 = w0 * w0, w1 * w1, w2 * w2, w3 * w3
        mx, my, mz = self._mom
        return (mx[0] * s0 + mx[1] * s1 + mx[2] * s2 + mx[3] * s3,
                my[0] * s0 + my[1] * s1 + my[2] * s2 + my[3] * s3,
                mz[0] * s0 + mz[1] * s1 + mz[2] * s2 + mz[3] * s3)

    def wrench(self, omega_sq: Sequence[float]) -> tuple[float, float, float, float]:
        """Thrust (N) and body torques (N·m) that the rotors give at ``omega_sq`` (Ω², rad²/s²)."""
        t, mx, my, mz = (float(v) for v in self.matrix @ np.asarray(omega_sq, dtype=float))
        return t, mx, my, mz


def make_rate_loop(config: Config, dt: float) -> PidRateLoop | FirstOrderRateLoop | Px4RateControl:
    """The rate loop ``autopilot.rate_loop.type`` selects (``pid``, ``first_order``, ``second_order`` or ``px4``)."""
    kind = config.autopilot.rate_loop.type
    if kind == "first_order":
        return FirstOrderRateLoop(config, dt)
    if kind == "second_order":
        return SecondOrderRateLoop(config, dt)
    if kind == "px4":
        return Px4RateControl(config, dt)
    return PidRateLoop(config, dt)


class Stabilizer:
    """AUTO.LOITER and AUTO.LAND of the simulated autopilot (PX4-like cascade, no position loop).

    Attitude: the error between the attitude and the level attitude at the held heading, as a body
    rotation vector from the quaternion error, times ``attitude_gain`` (roll, pitch) or ``yaw_gain``
    gives the body-rate setpoint. Altitude: ``climb_sp = altitude_gain·(h_sp − h)`` (clipped to
    ``max_climb_rate`` / ``max_descent_rate``; in land mode ``climb_sp = −land_speed``), then
    ``a_up = climb_rate_gain·(climb_sp − climb) + climb_rate_integral·∫(…)``, and the collective thrust
    ``m·(g + a_up) / (cos φ·cos θ)`` (tilt compensation, the cosine floored at ``cos max_tilt``).
    On ground contact in land mode, and in hold started on the ground, the thrust goes to zero so that
    the vehicle settles and reports landed.

    Parameters
    ----------
    config : Config
        ``autopilot.stabilizer``, ``autopilot.land_speed`` and the vehicle (mass, gravity).
    dt : float
        Update period, s.
    """

    def __init__(self, config: Config, dt: float) -> None:
        s = config.autopilot.stabilizer
        self.cfg = s
        self.dt = dt
        self.land_speed = config.autopilot.land_speed
        self.mass = config.vehicle.mass
        self.g = config.vehicle.gravity
        self.min_tilt_cos = math.cos(s.max_tilt)
        self.mode: Literal["hold", "land"] = "hold"
        self.altitude_sp = 0.0
        self.yaw_sp = 0.0
        self.on_ground = False
        self.integral = 0.0
        self.climb_sp = 0.0

    def start(self, mode: Literal["hold", "land"], physics: QuadrotorPhysics, *,
              keep_integral: bool = False) -> None:
        """Engage ``mode`` with the targets taken from the vehicle now (altitude, heading)."""
        self.mode = mode
        self.altitude_sp = -physics.z
        _, _, self.yaw_sp = physics.euler()
        # Hold engaged while resting on the ground keeps the vehicle landed (PX4's land detector).
        self.on_ground = physics.resting
        # Land's descent-rate setpoint starts at the climb rate of the moment (a smooth trajectory).
        self.climb_sp = -physics.vz
        if not keep_integral:
            self.integral = 0.0

    def update(self, physics: QuadrotorPhysics) -> tuple[tuple[float, float, float], float]:
        """Body-rate setpoint (rad/s, FRD) and collective thrust (N) for this physics step."""
        ph = physics
        if self.mode == "land" and ph.contact:
            self.on_ground = True
        if self.on_ground:
            self.integral = 0.0
            return (0.0, 0.0, 0.0), 0.0
        s = self.cfg
        # Attitude error as a body rotation vector: q_e = q⁻¹ ⊗ q_sp with q_sp level at yaw_sp.
        cy, sy = math.cos(0.5 * self.yaw_sp), math.sin(0.5 * self.yaw_sp)
        qw, qx, qy, qz = ph.qw, ph.qx, ph.qy, ph.qz
        # q⁻¹ = (qw, −qx, −qy, −qz); q_sp = (cy, 0, 0, sy).
        ew = qw * cy + qz * sy
        ex = -qx * cy - qy * sy
        ey = qx * sy - qy * cy
        ez = -qz * cy + qw * sy
        sign = 2.0 if ew >= 0.0 else -2.0
        rate_sp = (s.attitude_gain * sign * ex, s.attitude_gain * sign * ey, s.yaw_gain * sign * ez)
        # Altitude / climb-rate cascade (climb = −vz).
        h = -ph.z
        climb = -ph.vz
        if self.mode == "land":
            # The setpoint approaches −land_speed as a first-order trajectory (time constant
            # 1/climb_rate_gain) whose acceleration is fed forward, as PX4's trajectory generator
            # does: the PI then has nothing to catch up and the descent settles at land_speed
            # without the overshoot a stepped setpoint gives.
            a_ff = s.climb_rate_gain * (-self.land_speed - self.climb_sp)
            self.climb_sp += a_ff * self.dt
            climb_sp = self.climb_sp
        else:
            a_ff = 0.0
            climb_sp = s.altitude_gain * (self.altitude_sp - h)
            climb_sp = min(max(climb_sp, -s.max_descent_rate), s.max_climb_rate)
        e = climb_sp - climb
        self.integral += s.climb_rate_integral * e * self.dt
        # Integral bounded to ±g: beyond that it only winds up.
        self.integral = min(max(self.integral, -self.g), self.g)
        a_up = s.climb_rate_gain * e + self.integral + a_ff
        tilt_cos = 1.0 - 2.0 * (qx * qx + qy * qy)
        tilt_cos = max(tilt_cos, self.min_tilt_cos)
        thrust = self.mass * max(self.g + a_up, 0.0) / tilt_cos
        return rate_sp, thrust


Mode = Literal["idle", "motors", "rates", "hold", "land"]


class FlightController:
    """The autopilot's low-level control, run once per physics step.

    Modes: ``idle`` (motors stopped), ``motors`` (direct rotor commands u ∈ 0..1 → Ω = u·Ω_max),
    ``rates`` (body-rate setpoint + collective thrust fraction through the rate loop and allocator),
    ``hold`` and ``land`` (the :class:`Stabilizer` feeding the same rate loop).

    A rate loop that runs on a grid (PX4's, at the IMU rate) computes and allocates only every
    ``every`` physics steps and the rotor commands are held in between; a rates setpoint reaches it at
    the first run strictly after the setpoint arrived (PX4 ran its controller on that step's gyro
    sample before the setpoint came in).

    Parameters
    ----------
    config : Config
        ``vehicle`` and ``autopilot`` sections.
    dt : float
        Physics step, s.
    seed : int
        Seeds the autopilot's own randomness (ArduCopter's tilt-estimate wander).
    """

    def __init__(self, config: Config, dt: float, seed: int = 0) -> None:
        v = config.vehicle
        self.omega_max = v.omega_max
        self.max_thrust = 4.0 * v.thrust_coefficient * v.omega_max ** 2
        self.allocator = Allocator(v)
        self.rate_loop = make_rate_loop(config, dt)
        self.every = int(getattr(self.rate_loop, "every", 1))
        # ArduCopter's attitude-target path in front of the rate loop, for rates setpoints only
        # (autopilot.ardupilot.attitude_control; None: the rate loop is the whole path)
        self.rate_input = make_rate_input(config, dt * self.every, seed)
        self.stabilizer = Stabilizer(config, dt)
        self.mode: Mode = "idle"
        self.rate_sp: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.thrust_sp = 0.0           # N, collective
        self.motor_u: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        # Rates setpoints not yet seen by a grid-run loop: (physics step of arrival, rates, thrust N).
        self._pending: list[tuple[int, tuple[float, float, float], float]] = []

    def set_idle(self, physics: QuadrotorPhysics) -> None:
        """Disarmed: motors stopped."""
        self.mode = "idle"
        self._pending.clear()
        physics.stop_rotors()

    def set_motors(self, physics: QuadrotorPhysics, u: Sequence[float]) -> None:
        """Direct motor commands, 4 values 0..1 (clipped), Ω_cmd = u·Ω_max."""
        if len(u) != 4 or not all(math.isfinite(x) for x in u):
            raise ValueError(f"expected 4 finite motor commands, got {list(u)!r}")
        uc = tuple(0.0 if not (x > 0.0) else (1.0 if x > 1.0 else float(x)) for x in u)
        self.mode = "motors"
        self._pending.clear()
        self.motor_u = uc
        physics.set_rotor_commands([x * self.omega_max for x in uc])

    def set_rates(self, physics: QuadrotorPhysics, rates: Sequence[float], thrust: float) -> None:
        """Body-rate setpoint (rad/s, FRD) and thrust fraction t ∈ 0..1 (collective t·4·b·Ω_max²)."""
        if len(rates) != 3 or not all(math.isfinite(x) for x in rates) or not math.isfinite(thrust):
            raise ValueError(f"expected 3 finite body rates and a finite thrust, got {list(rates)!r}, {thrust!r}")
        sp = (float(rates[0]), float(rates[1]), float(rates[2]))
        t = 0.0 if not (thrust > 0.0) else (1.0 if thrust > 1.0 else float(thrust))
        entering = self.mode != "rates"
        if self.mode not in ("rates", "hold", "land"):
            self.rate_loop.reset((physics.p, physics.q, physics.r))
        if entering and self.rate_input is not None:
            self.rate_input.reset((physics.qw, physics.qx, physics.qy, physics.qz), (physics.p, physics.q, physics.r))
        self.mode = "rates"
        if entering or not self.rate_loop.runs_on_grid:
            self._pending.clear()
            self.rate_sp, self.thrust_sp = sp, t * self.max_thrust
        else:
            pending = self._pending
            if pending and pending[-1][0] == physics.steps:
                pending[-1] = (physics.steps, sp, t * self.max_thrust)
            else:
                pending.append((physics.steps, sp, t * self.max_thrust))
                if len(pending) > 2:
                    del pending[0]

    def set_hold(self, physics: QuadrotorPhysics) -> None:
        """AUTO.LOITER: level, hold the altitude and heading of this moment."""
        self._engage("hold", physics)

    def set_land(self, physics: QuadrotorPhysics) -> None:
        """AUTO.LAND: level, hold heading, descend at land_speed until on the ground."""
        self._engage("land", physics)

    def _engage(self, mode: Literal["hold", "land"], physics: QuadrotorPhysics) -> None:
        was = self.mode
        self._pending.clear()
        if was not in ("rates", "hold", "land"):
            self.rate_loop.reset((physics.p, physics.q, physics.r))
        # From hold to land (or back) the climb-rate integrator carries over (bumpless). Taking over
        # from the companion it starts at zero (hover feed-forward m·g), not from the thrust it was
        # flying, which may be what went wrong.
        self.stabilizer.start(mode, physics, keep_integral=was in ("hold", "land"))
        self.mode = mode

    def _take_pending(self, step: int) -> None:
        """Make the newest setpoint that arrived before ``step`` the current one."""
        pending = self._pending
        while pending and pending[0][0] < step:
            _, self.rate_sp, self.thrust_sp = pending.pop(0)

    def control(self, physics: QuadrotorPhysics) -> None:
        """Compute and apply this step's rotor commands (no-op in idle and motors modes)."""
        mode = self.mode
        if mode == "idle" or mode == "motors":
            return
        if mode == "rates":
            rate_sp = thrust = None
        else:
            rate_sp, thrust = self.stabilizer.update(physics)
        step = physics.steps
        if self.every > 1 and step % self.every != 0:
            return                      # between runs of a grid loop the commands are held
        if mode == "rates":
            if self._pending:
                self._take_pending(step)
            rate_sp, thrust = self.rate_sp, self.thrust_sp
        rates = (physics.p, physics.q, physics.r)
        resting = physics.resting
        loop = self.rate_loop
        if mode == "rates" and self.rate_input is not None:
            attitude = (physics.qw, physics.qx, physics.qy, physics.qz)
            if resting:
                # on the ground ArduCopter relaxes its targets (mode_guided.cpp angle_control_run:
                # make_safe_ground_handling, zero_throttle_and_relax_ac)
                self.rate_input.reset(attitude, rates)
            else:
                rate_sp = self.rate_input.update(rate_sp, attitude, rates)
        if resting:
            # On the ground the rate loop would only wind up (PX4 resets it when landed).
            loop.reset(rates)
        torque_now = self.allocator.moments(physics.omega) if loop.needs_rotor_torque else None
        mx, my, mz = loop.update(rate_sp, rates, not resting, torque_now)
        alloc = self.allocator
        physics.set_rotor_commands(alloc.rotor_speeds_compensated(thrust, mx, my, mz, physics.omega))
        if loop.runs_on_grid:
            loop.saturation(alloc.rp_scale, alloc.yaw_scale)
