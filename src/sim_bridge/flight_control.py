"""The simulated autopilot's own low-level flight control: allocation, body-rate loop, stabilizer.

This is the part of the simulator that plays PX4's inner loops. It knows nothing of the companion's
control law; it derives its allocation from the rotor geometry in the ``vehicle`` section.

* :class:`Allocator` maps a desired collective thrust and body torques to per-rotor Ω² and clips
  them with a fixed priority: collective thrust, then roll/pitch, then yaw (yaw is given up first).
* :class:`PidRateLoop` / :class:`FirstOrderRateLoop` turn a body-rate setpoint into body torques
  (``autopilot.rate_loop``).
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

from .physics import QuadrotorPhysics

__all__ = [
    "Allocator",
    "FirstOrderRateLoop",
    "FlightController",
    "PidRateLoop",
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


def _fit(base: Sequence[float], step: Sequence[float], lo: float, hi: float) -> float:
    """Largest k in [0, 1] with ``lo ≤ base_i + k·step_i ≤ hi`` for every i (0 if none fits)."""
    k = 1.0
    for b0, s in zip(base, step, strict=True):
        if s > 0.0:
            lim = (hi - b0) / s
        elif s < 0.0:
            lim = (lo - b0) / s
        else:
            continue
        if lim < k:
            k = lim
    return k if k > 0.0 else 0.0


class Allocator:
    """Desired collective thrust and body torques → per-rotor Ω², from the rotor geometry.

    Parameters
    ----------
    vehicle : VehicleConfig
        Rotor positions, spin directions, b, d, Ω_min, Ω_max.

    Notes
    -----
    Clipping policy (it never makes things worse than the unconstrained solution clipped per rotor):

    1. The collective thrust is limited to what the rotors can give with zero torque.
    2. Roll and pitch torque are scaled down together (their direction kept) by the largest factor
       that keeps every Ω² within ``[Ω_min², Ω_max²]`` around that collective.
    3. Yaw torque gets what room is left (scaled down likewise): yaw is given up first.

    The latest scale factors are kept in ``rp_scale`` and ``yaw_scale`` (1 = unsaturated).
    """

    def __init__(self, vehicle: VehicleConfig) -> None:
        self.matrix = effectiveness_matrix(vehicle)
        pinv = np.linalg.pinv(self.matrix)
        self._cols = tuple(tuple(float(v) for v in pinv[:, j]) for j in range(4))
        self.lo = vehicle.omega_min ** 2
        self.hi = vehicle.omega_max ** 2
        n = len(vehicle.rotors)
        # Collective range: with zero torque Ω̄ = T·c_T, so T is bounded by each rotor's limits.
        c_t = self._cols[0]
        self.thrust_min = max(self.lo / c for c in c_t if c > 0.0) if self.lo > 0.0 else 0.0
        self.thrust_max = min(self.hi / c for c in c_t if c > 0.0)
        self.n_rotors = n
        self.rp_scale = 1.0
        self.yaw_scale = 1.0

    def allocate(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """Per-rotor Ω² (rad²/s²) for thrust (N) and body torques (N·m), clipped by the policy above."""
        thrust = min(max(thrust, self.thrust_min), self.thrust_max)
        c_t, c_x, c_y, c_z = self._cols
        base = [thrust * c for c in c_t]
        rp = [mx * a + my * b for a, b in zip(c_x, c_y, strict=True)]
        k = _fit(base, rp, self.lo, self.hi)
        base = [b0 + k * s for b0, s in zip(base, rp, strict=True)]
        yaw = [mz * c for c in c_z]
        ky = _fit(base, yaw, self.lo, self.hi)
        self.rp_scale, self.yaw_scale = k, ky
        lo, hi = self.lo, self.hi
        out = []
        for b0, s in zip(base, yaw, strict=True):
            w2 = b0 + ky * s
            out.append(lo if w2 < lo else (hi if w2 > hi else w2))
        return out

    def rotor_speeds(self, thrust: float, mx: float, my: float, mz: float) -> list[float]:
        """Per-rotor speed commands Ω (rad/s): the square root of :meth:`allocate`."""
        return [math.sqrt(w2) for w2 in self.allocate(thrust, mx, my, mz)]

    def wrench(self, omega_sq: Sequence[float]) -> tuple[float, float, float, float]:
        """Thrust (N) and body torques (N·m) that the rotors give at ``omega_sq`` (Ω², rad²/s²)."""
        t, mx, my, mz = (float(v) for v in self.matrix @ np.asarray(omega_sq, dtype=float))
        return t, mx, my, mz


class PidRateLoop:
    """PX4-like body-rate PID: rate error (rad/s) → angular acceleration (rad/s²) → torque (N·m).

    ``α = P·e + I·∫e dt − D·ω̇`` per axis (derivative on the measurement, as PX4), the integral term
    clipped to ``±i_limit`` (rad/s², anti-windup), setpoints clipped to ``±max_rate``. The torque is
    ``I·α + ω × I·ω`` (the rigid-body coupling fed forward; the rotor gyroscopic terms are not).

    Parameters
    ----------
    config : Config
        ``autopilot.rate_loop`` and the vehicle's inertia.
    dt : float
        Update period, s (the physics step).
    """

    def __init__(self, config: Config, dt: float) -> None:
        rl = config.autopilot.rate_loop
        self.dt = dt
        self.max_rate = rl.max_rate.as_tuple()
        g = (rl.pid.roll, rl.pid.pitch, rl.pid.yaw)
        self.kp = tuple(a.p for a in g)
        self.ki = tuple(a.i for a in g)
        self.kd = tuple(a.d for a in g)
        self.i_limit = tuple(a.i_limit for a in g)
        inertia = config.vehicle.inertia
        self.inertia = (inertia.xx, inertia.yy, inertia.zz)
        self.integral = [0.0, 0.0, 0.0]
        self._prev: tuple[float, float, float] | None = None

    def reset(self, rates: Sequence[float] | None = None) -> None:
        """Clear the integrators (and the derivative memory; ``rates`` is the current ω, rad/s)."""
        self.integral = [0.0, 0.0, 0.0]
        self._prev = None if rates is None else (float(rates[0]), float(rates[1]), float(rates[2]))

    def update(self, setpoint: Sequence[float], rates: Sequence[float], integrate: bool = True
               ) -> tuple[float, float, float]:
        """Body torques (N·m) for a rate setpoint and the measured body rates (rad/s, FRD).

        ``integrate=False`` holds the integrators (e.g. while the vehicle rests on the ground).
        """
        dt = self.dt
        prev = self._prev if self._prev is not None else rates
        alpha = [0.0, 0.0, 0.0]
        for i in range(3):
            lim = self.max_rate[i]
            sp = setpoint[i]
            sp = -lim if sp < -lim else (lim if sp > lim else sp)
            e = sp - rates[i]
            if integrate:
                acc = self.integral[i] + self.ki[i] * e * dt
                il = self.i_limit[i]
                self.integral[i] = -il if acc < -il else (il if acc > il else acc)
            alpha[i] = self.kp[i] * e + self.integral[i] - self.kd[i] * (rates[i] - prev[i]) / dt
        self._prev = (rates[0], rates[1], rates[2])
        return _torques(self.inertia, alpha, rates)


class FirstOrderRateLoop:
    """Per-axis first-order rate loop ``ω̇ = k·(ω_sp(t − delay) − ω)`` realised as a torque command.

    Torque ``I·α + ω × I·ω`` with ``α = k·(ω_sp(t − delay) − ω)``; the delay is a line of
    ``round(delay/dt)`` physics steps. Setpoints are clipped to ``±max_rate``. The motor lag of the
    physics still lies between this torque command and the body.

    Parameters
    ----------
    config : Config
        ``autopilot.rate_loop`` (``max_rate``, ``first_order.gain``, ``first_order.delay``).
    dt : float
        Update period, s.
    """

    def __init__(self, config: Config, dt: float) -> None:
        rl = config.autopilot.rate_loop
        self.dt = dt
        self.max_rate = rl.max_rate.as_tuple()
        self.gain = rl.first_order.gain.as_tuple()
        self.n_delay = tuple(round(d / dt) for d in rl.first_order.delay.as_tuple())
        inertia = config.vehicle.inertia
        self.inertia = (inertia.xx, inertia.yy, inertia.zz)
        self.reset()

    def reset(self, rates: Sequence[float] | None = None) -> None:
        """Fill the delay lines with the current rates (rad/s; zero if None)."""
        r = (0.0, 0.0, 0.0) if rates is None else tuple(float(v) for v in rates)
        self._lines = [[r[i]] * max(n, 1) for i, n in enumerate(self.n_delay)]
        self._pos = [0, 0, 0]

    def update(self, setpoint: Sequence[float], rates: Sequence[float], integrate: bool = True
               ) -> tuple[float, float, float]:
        """Body torques (N·m) for a rate setpoint and the measured body rates (rad/s, FRD)."""
        alpha = [0.0, 0.0, 0.0]
        for i in range(3):
            lim = self.max_rate[i]
            sp = setpoint[i]
            sp = -lim if sp < -lim else (lim if sp > lim else sp)
            if self.n_delay[i] > 0:
                line = self._lines[i]
                j = self._pos[i]
                delayed = line[j]
                line[j] = sp
                self._pos[i] = (j + 1) % len(line)
            else:
                delayed = sp
            alpha[i] = self.gain[i] * (delayed - rates[i])
        return _torques(self.inertia, alpha, rates)


def _torques(inertia: Sequence[float], alpha: Sequence[float], w: Sequence[float]
             ) -> tuple[float, float, float]:
    """``I·α + ω × I·ω`` for a diagonal inertia (kg·m²), α (rad/s²), ω (rad/s)."""
    ixx, iyy, izz = inertia
    p, q, r = w
    return (ixx * alpha[0] + (izz - iyy) * q * r,
            iyy * alpha[1] + (ixx - izz) * r * p,
            izz * alpha[2] + (iyy - ixx) * p * q)


def make_rate_loop(config: Config, dt: float) -> PidRateLoop | FirstOrderRateLoop:
    """The rate loop ``autopilot.rate_loop.type`` selects."""
    if config.autopilot.rate_loop.type == "first_order":
        return FirstOrderRateLoop(config, dt)
    return PidRateLoop(config, dt)


def _wrap(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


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

    def start(self, mode: Literal["hold", "land"], physics: QuadrotorPhysics, *,
              keep_integral: bool = False) -> None:
        """Engage ``mode`` with the targets taken from the vehicle now (altitude, heading)."""
        self.mode = mode
        self.altitude_sp = -physics.z
        _, _, self.yaw_sp = physics.euler()
        # Hold engaged while resting on the ground keeps the vehicle landed (PX4's land detector).
        self.on_ground = physics.resting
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
        ex = -qx * cy + qy * sy
        ey = -qy * cy - qx * sy
        ez = -qz * cy + qw * sy
        sign = 2.0 if ew >= 0.0 else -2.0
        rate_sp = (s.attitude_gain * sign * ex, s.attitude_gain * sign * ey, s.yaw_gain * sign * ez)
        # Altitude / climb-rate cascade (climb = −vz).
        h = -ph.z
        climb = -ph.vz
        if self.mode == "land":
            climb_sp = -self.land_speed
        else:
            climb_sp = s.altitude_gain * (self.altitude_sp - h)
            climb_sp = min(max(climb_sp, -s.max_descent_rate), s.max_climb_rate)
        e = climb_sp - climb
        self.integral += s.climb_rate_integral * e * self.dt
        # Integral bounded to ±g: beyond that it only winds up.
        self.integral = min(max(self.integral, -self.g), self.g)
        a_up = s.climb_rate_gain * e + self.integral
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

    Parameters
    ----------
    config : Config
        ``vehicle`` and ``autopilot`` sections.
    dt : float
        Physics step, s.
    """

    def __init__(self, config: Config, dt: float) -> None:
        v = config.vehicle
        self.omega_max = v.omega_max
        self.max_thrust = 4.0 * v.thrust_coefficient * v.omega_max ** 2
        self.allocator = Allocator(v)
        self.rate_loop = make_rate_loop(config, dt)
        self.stabilizer = Stabilizer(config, dt)
        self.mode: Mode = "idle"
        self.rate_sp: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.thrust_sp = 0.0           # N, collective
        self.motor_u: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)

    def set_idle(self, physics: QuadrotorPhysics) -> None:
        """Disarmed: motors stopped."""
        self.mode = "idle"
        physics.stop_rotors()

    def set_motors(self, physics: QuadrotorPhysics, u: Sequence[float]) -> None:
        """Direct motor commands, 4 values 0..1 (clipped), Ω_cmd = u·Ω_max."""
        if len(u) != 4:
            raise ValueError(f"expected 4 motor commands, got {len(u)}")
        uc = tuple(0.0 if not (x > 0.0) else (1.0 if x > 1.0 else float(x)) for x in u)
        self.mode = "motors"
        self.motor_u = uc
        physics.set_rotor_commands([x * self.omega_max for x in uc])

    def set_rates(self, physics: QuadrotorPhysics, rates: Sequence[float], thrust: float) -> None:
        """Body-rate setpoint (rad/s, FRD) and thrust fraction t ∈ 0..1 (collective t·4·b·Ω_max²)."""
        if len(rates) != 3:
            raise ValueError(f"expected 3 body rates, got {len(rates)}")
        if self.mode not in ("rates", "hold", "land"):
            self.rate_loop.reset((physics.p, physics.q, physics.r))
        self.mode = "rates"
        self.rate_sp = (float(rates[0]), float(rates[1]), float(rates[2]))
        t = 0.0 if not (thrust > 0.0) else (1.0 if thrust > 1.0 else float(thrust))
        self.thrust_sp = t * self.max_thrust

    def set_hold(self, physics: QuadrotorPhysics) -> None:
        """AUTO.LOITER: level, hold the altitude and heading of this moment."""
        self._engage("hold", physics)

    def set_land(self, physics: QuadrotorPhysics) -> None:
        """AUTO.LAND: level, hold heading, descend at land_speed until on the ground."""
        self._engage("land", physics)

    def _engage(self, mode: Literal["hold", "land"], physics: QuadrotorPhysics) -> None:
        was = self.mode
        if was not in ("rates", "hold", "land"):
            self.rate_loop.reset((physics.p, physics.q, physics.r))
        # From hold to land (or back) the climb-rate integrator carries over (bumpless).
        self.stabilizer.start(mode, physics, keep_integral=was in ("hold", "land"))
        if was == "rates" and not physics.resting:
            # Start the integrator from the thrust being flown, so the hand-over does not jolt.
            s = self.stabilizer
            s.integral = min(max(self.thrust_sp / s.mass - s.g, -s.g), s.g)
        self.mode = mode

    def control(self, physics: QuadrotorPhysics) -> None:
        """Compute and apply this step's rotor commands (no-op in idle and motors modes)."""
        mode = self.mode
        if mode == "idle" or mode == "motors":
            return
        if mode == "rates":
            rate_sp, thrust = self.rate_sp, self.thrust_sp
        else:
            rate_sp, thrust = self.stabilizer.update(physics)
        rates = (physics.p, physics.q, physics.r)
        resting = physics.resting
        if resting:
            # On the ground the rate loop would only wind up (PX4 resets it when landed).
            self.rate_loop.reset(rates)
        mx, my, mz = self.rate_loop.update(rate_sp, rates, integrate=not resting)
        physics.set_rotor_commands(self.allocator.rotor_speeds(thrust, mx, my, mz))
