"""Idealized body-rate loops of the simulated autopilot: a PID on the true rates, and a first-order loop.

Both turn a body-rate setpoint (rad/s, FRD) into body torques (N·m) once per physics step; the
:class:`sim_bridge.flight_control.Allocator` turns the torques into rotor speeds.

* :class:`PidRateLoop` (``autopilot.rate_loop.type: pid``): a PID on the true body rates whose output
  is an angular acceleration. Simple and fast; the motor lag lies in series with it.
* :class:`FirstOrderRateLoop` (``type: first_order``): makes the body's rate follow
  ``ω̇ = k·(ω_sp(t − delay) − ω)`` per axis, with the configured gain and delay, *as measured by a step
  test*: the motor lag is cancelled rather than left in series (benchmarks/identify_rate_loop.py).

* :class:`SecondOrderRateLoop` (``type: second_order``): the same, the model
  ``ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs)`` per axis (DESIGN §5b: PX4's roll and pitch).

PX4 v1.16's own rate controller (``type: px4``) is :mod:`sim_bridge.px4_rate_control`.
Plain Python floats: this runs every physics step.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
import scipy.linalg

from companion.config import Config, ConfigError
from companion.config import FirstOrderRateLoop as FirstOrderModel

__all__ = ["FirstOrderRateLoop", "PidRateLoop", "SecondOrderRateLoop", "rigid_body_torques"]


def rigid_body_torques(inertia: Sequence[float], alpha: Sequence[float], w: Sequence[float]
                       ) -> tuple[float, float, float]:
    """``I·α + ω × I·ω`` for a diagonal inertia (kg·m²), α (rad/s²), ω (rad/s): torques in N·m."""
    ixx, iyy, izz = inertia
    p, q, r = w
    return (ixx * alpha[0] + (izz - iyy) * q * r,
            iyy * alpha[1] + (ixx - izz) * r * p,
            izz * alpha[2] + (iyy - ixx) * p * q)


class PidRateLoop:
    """Body-rate PID on the true rates: rate error (rad/s) → angular acceleration (rad/s²) → torque (N·m).

    ``α = P·e + I·∫e dt − D·ω̇`` per axis (derivative on the measurement, as PX4), the integral term
    clipped to ``±i_limit`` (rad/s², anti-windup), setpoints clipped to ``±max_rate``. The torque is
    ``I·α + ω × I·ω`` (the rigid-body coupling fed forward; the rotor gyroscopic terms are not).

    Parameters
    ----------
    config : Config
        ``autopilot.rate_loop`` (``max_rate``, ``pid``) and the vehicle's inertia.
    dt : float
        Update period, s (the physics step).
    """

    #: The loop does not need the torque the rotors give now.
    needs_rotor_torque = False
    #: A setpoint is used from the physics step it arrives in.
    runs_on_grid = False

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

    def update(self, setpoint: Sequence[float], rates: Sequence[float], integrate: bool = True,
               rotor_torque: Sequence[float] | None = None) -> tuple[float, float, float]:
        """Body torques (N·m) for a rate setpoint and the measured body rates (rad/s, FRD).

        ``integrate=False`` holds the integrators (e.g. while the vehicle rests on the ground);
        ``rotor_torque`` is not used.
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
        return rigid_body_torques(self.inertia, alpha, rates)


class FirstOrderRateLoop:
    """Per-axis first-order rate loop ``ω̇ = k·(ω_sp(t − delay) − ω)``, realised through the motors.

    The loop runs a model of itself and makes the body follow it:

    * model rate ``ω_m``: ``ω̇_m = k·(ω_sp(t − delay) − ω_m)``, exact per step (the setpoint held over
      the step, the delay a whole number of steps);
    * the model's acceleration is the torque fed forward, ``I·α_m + ω × I·ω``, and the PID of
      ``autopilot.rate_loop.pid`` acts on ``ω_m − ω`` to correct what the model does not know;
    * **the motor lag is cancelled**: where the torque reaches the body through the rotors' lag τ
      (roll and pitch; yaw too on a vehicle without rotor inertia), the torque asked for is the one the
      body should have at the *end* of the step, and the command is the lag's exact discrete inverse,
      ``u = (M_want − e·M_now)/(1 − e)``, ``e = exp(−dt/τ)``, with ``M_now`` the torque the rotors
      give now. The model's acceleration at the end of the step is taken as the mean of its two sides
      when the delayed setpoint changes there, so that the torque ramps symmetrically about the change.
      Where the allocator already gives the asked torque at once (yaw, with the rotors' acceleration
      reaction counted, :meth:`Allocator.rotor_speeds_compensated`), the torque is the model's average
      acceleration over the step.

    The realised loop is then the configured one as a step test measures it (gain within a few per
    cent, delay within a millisecond) as long as the motors can follow: a step of A rad/s asks for a
    torque step ``I·k·A``, which the rotors must build within about ``1/k``. Beyond that the allocator
    clips and the response is slower (benchmarks/identify_rate_loop.py reports the clipped steps).
    Setpoints are clipped to ``±max_rate``; the collective thrust keeps the motors' lag. On an airframe
    with slow, weak motors (PX4 SIH's: 50 ms, 0.4 N·m of yaw) the inversion saturates at once; the loop
    needs the exact motor lag (``sim.motor_update_interval: 0``).

    Parameters
    ----------
    config : Config
        ``autopilot.rate_loop`` (``max_rate``, ``first_order``, ``pid``) and the vehicle.
    dt : float
        Update period, s (the physics step).
    """

    needs_rotor_torque = True
    runs_on_grid = False

    def __init__(self, config: Config, dt: float) -> None:
        rl = config.autopilot.rate_loop
        v = config.vehicle
        if config.sim.motor_update_interval > 0.0:
            raise ConfigError(config.source_of("sim.motor_update_interval"), "sim.motor_update_interval",
                              "autopilot.rate_loop.type first_order inverts the exact motor lag: it needs 0 here, "
                              f"got {config.sim.motor_update_interval:g} s")
        self.dt = dt
        self.max_rate = rl.max_rate.as_tuple()
        self.gain = rl.first_order.gain.as_tuple()
        self._decay = tuple(math.exp(-k * dt) for k in self.gain)
        self.n_delay = tuple(max(round(d / dt), 0) for d in rl.first_order.delay.as_tuple())
        tau = v.motor_time_constant
        # The allocator counts the rotors' acceleration reaction on yaw when it exists: yaw torque is
        # then immediate and must not be inverted a second time.
        yaw_immediate = v.rotor_inertia > 0.0
        self.inverted = (tau > 0.0, tau > 0.0, tau > 0.0 and not yaw_immediate)
        self._e = math.exp(-dt / tau) if tau > 0.0 else 0.0
        self.inertia = (v.inertia.xx, v.inertia.yy, v.inertia.zz)
        self._track = PidRateLoop(config, dt)
        self.reset()

    def reset(self, rates: Sequence[float] | None = None) -> None:
        """Start the model at the current rates (rad/s; zero if None), at rest."""
        r = (0.0, 0.0, 0.0) if rates is None else (float(rates[0]), float(rates[1]), float(rates[2]))
        self._lines = [[r[i]] * n for i, n in enumerate(self.n_delay)]
        self._pos = [0, 0, 0]
        self.model = list(r)
        self._track.reset(rates)

    def update(self, setpoint: Sequence[float], rates: Sequence[float], integrate: bool = True,
               rotor_torque: Sequence[float] | None = None) -> tuple[float, float, float]:
        """Body torques (N·m) to command now for a rate setpoint and the body rates (rad/s, FRD).

        Parameters
        ----------
        setpoint, rates : sequence of 3 float
            Body-rate setpoint and the true body rates, rad/s.
        integrate : bool
            False holds the tracking PID's integrators.
        rotor_torque : sequence of 3 float, optional
            The torque the rotors give now (N·m); without it the lag is not inverted.
        """
        alpha = [0.0, 0.0, 0.0]
        # The PID compares the body with the model at the same instant: the start of the step.
        now = (self.model[0], self.model[1], self.model[2])
        for i in range(3):
            lim = self.max_rate[i]
            sp = setpoint[i]
            sp = -lim if sp < -lim else (lim if sp > lim else sp)
            n = self.n_delay[i]
            if n > 0:
                line = self._lines[i]
                j = self._pos[i]
                s_now = line[j]
                line[j] = sp
                j = j + 1 if j + 1 < n else 0
                self._pos[i] = j
                s_next = line[j]          # the delayed setpoint of the next step
            else:
                s_now = s_next = sp
            alpha[i] = self._advance_model(i, s_now, s_next)
        tx, ty, tz = self._track.update(now, rates, integrate)
        ixx, iyy, izz = self.inertia
        want = [tx + ixx * alpha[0], ty + iyy * alpha[1], tz + izz * alpha[2]]
        if rotor_torque is not None:
            e = self._e
            gain = 1.0 / (1.0 - e) if e > 0.0 else 1.0
            for i in range(3):
                if self.inverted[i]:
                    want[i] = (want[i] - e * rotor_torque[i]) * gain
        return want[0], want[1], want[2]

    def _advance_model(self, i: int, s_now: float, s_next: float) -> float:
        """Advance axis ``i``'s model one step on the delayed setpoint ``s_now`` (``s_next`` the next
        step's); return the acceleration to feed forward (rad/s²): the model's at the end of the step
        where the motor lag is inverted, else its mean over the step."""
        old = self.model[i]
        new = s_now + (old - s_now) * self._decay[i]
        self.model[i] = new
        if self.inverted[i]:
            return self.gain[i] * (0.5 * (s_now + s_next) - new)
        return (new - old) / self.dt


class SecondOrderRateLoop(FirstOrderRateLoop):
    """Per-axis rate loop ``ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs)``, realised through the motors.

    As :class:`FirstOrderRateLoop` (a model of itself fed forward as torque, a PID on the model's rate
    minus the body's, the motor lag inverted), the model being [ω_m, ω̇_m] per axis, exact per step
    under a held setpoint. Its acceleration is continuous (the setpoint acts on ω̈), so the torque fed
    forward is the model's ω̇ at the end of the step where the lag is inverted, else its mean.

    Parameters
    ----------
    config : Config
        ``autopilot.rate_loop`` (``max_rate``, ``second_order``, ``pid``) and the vehicle.
    dt : float
        Update period, s (the physics step).
    """

    def __init__(self, config: Config, dt: float) -> None:
        so = config.autopilot.rate_loop.second_order
        if so is None:  # the loader refuses this first; kept for configs built in code
            raise ConfigError(config.source_of("autopilot.rate_loop.second_order"), "autopilot.rate_loop.second_order",
                              "missing key (needed where type is second_order)")
        self._steps = []
        for wn, zeta in zip(so.natural_frequency.as_tuple(), so.damping.as_tuple(), strict=True):
            # exact zero-order-hold step of [ω, ω̇]: ω̈ = ωn²·(v − ω) − 2ζωn·ω̇ (matrix exponential)
            aug = np.zeros((3, 3))
            aug[0, 1] = dt
            aug[1, 0], aug[1, 1], aug[1, 2] = -wn * wn * dt, -2.0 * zeta * wn * dt, wn * wn * dt
            e = scipy.linalg.expm(aug)
            self._steps.append(tuple(float(v) for v in (e[0, 0], e[0, 1], e[0, 2], e[1, 0], e[1, 1], e[1, 2])))
        # the first-order loop's machinery (delay lines, the tracking PID, the lag inversion) with the
        # second-order section's delays; its gain and decay are not used
        super().__init__(dataclasses.replace(config, autopilot=dataclasses.replace(
            config.autopilot, rate_loop=dataclasses.replace(config.autopilot.rate_loop, first_order=FirstOrderModel(
                gain=config.autopilot.rate_loop.first_order.gain, delay=so.delay)))), dt)

    def reset(self, rates: Sequence[float] | None = None) -> None:
        """Start the model at the current rates (rad/s; zero if None), at rest (ω̇ = 0)."""
        super().reset(rates)
        self.model_acceleration = [0.0, 0.0, 0.0]

    def _advance_model(self, i: int, s_now: float, s_next: float) -> float:
        a, b, c, d, e, f = self._steps[i]
        old, acc = self.model[i], self.model_acceleration[i]
        new = a * old + b * acc + c * s_now
        self.model[i] = new
        self.model_acceleration[i] = d * old + e * acc + f * s_now
        if self.inverted[i]:
            return self.model_acceleration[i]
        return (new - old) / self.dt
