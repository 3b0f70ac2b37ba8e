"""The controller's one ``step()``: measurement, command and time in, an output for the vehicle out.

The same object runs in unit tests, in lockstep over a socket and on a real vehicle. Per step:

1. the observer advances with the model input applied over the last period and corrects each channel
   that has a fresh sample (DESIGN §1);
2. the estimate is saturated to the configured compact set (the paper's anti-peaking remedy);
3. the law u = −K_x·sat(x̂) + K_r·r gives δU1, U2, U3, U4 (the yaw error is wrapped);
4. hover trim m·g (and optionally tilt compensation) gives U1;
5. the output stage (mixer, or rate setpoint) clips to what the vehicle can do, and what it actually
   applies is kept as the observer's next nominal-model input.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.config import ControllerConfig, VehicleConfig
from companion.core.angles import wrap_pi
from companion.core.design import build_design
from companion.core.mixer import Mixer
from companion.core.observer import HighGainObserver, bound_estimate
from companion.core.rate_output import RateOutput
from companion.core.yaw_reaction import RotorReactionCompensation

MOTOR_SATURATION_NAMES = ("sat1", "sat2", "sat3", "sat4")
RATE_SATURATION_NAMES = ("sat_p", "sat_q", "sat_r", "sat_thrust")
# tilt compensation never divides by less than this (cos 60°): beyond, more thrust would not help
MIN_TILT_COSINE = 0.5


@dataclass(frozen=True)
class Measurement:
    """What arrived since the previous step.

    Attributes
    ----------
    attitude : tuple of 3 float or None
        Fresh [roll, pitch, yaw] (rad, ZYX Euler, NED/FRD), or None if no new ATTITUDE.
    z : float or None
        Fresh altitude as NED z (m, down), or None.
    body_rates : tuple of 3 float or None
        Measured body rates; not used by the HGO law (the paper's premise is that rates are
        unmeasured), carried for logging and comparison laws.
    """

    attitude: tuple[float, float, float] | None
    z: float | None
    body_rates: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class ControlOutput:
    """One step's result.

    Attributes
    ----------
    u : ndarray, shape (4,)
        Applied [U1 (N), U2, U3, U4 (N·m)] after output saturation.
    motors : ndarray, shape (4,), or None
        Motor commands Ω/Ω_max ∈ [0, 1] in rotor order (motors output).
    rates : ndarray, shape (3,), or None
        Body-rate setpoint [p q r] (rad/s, FRD) (rates output).
    thrust : float or None
        Collective thrust fraction ∈ [0, 1] (rates output).
    saturated : tuple of 4 bool
        Saturation flags, named by ``saturation_names``.
    saturation_names : tuple of 4 str
    estimate : ndarray, shape (8,)
        The observer's estimate x̂ = [φ φ̇ θ θ̇ ψ ψ̇ z ż] (before the anti-peaking bounds).
    demand : ndarray, shape (4,)
        What the law asked for, [U1 (N), U2, U3, U4 (N·m)], before output saturation.
    """

    u: np.ndarray
    motors: np.ndarray | None
    rates: np.ndarray | None
    thrust: float | None
    saturated: tuple[bool, bool, bool, bool]
    saturation_names: tuple[str, str, str, str]
    estimate: np.ndarray
    demand: np.ndarray


class AttitudeController:
    """HGO + reference-model state feedback for roll, pitch, yaw and altitude.

    Parameters
    ----------
    vehicle : VehicleConfig
    controller : ControllerConfig
    """

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        self.design = build_design(vehicle, controller)
        self.output = controller.output
        self.bounds = controller.estimate_bounds
        self.tilt_compensation = controller.tilt_compensation
        self.weight = vehicle.mass * vehicle.gravity
        self.mixer = Mixer(vehicle)
        self.reaction = (RotorReactionCompensation(vehicle, self.mixer)
                         if controller.rotor_reaction_compensation and controller.output == "motors" else None)
        self.rate_output = RateOutput(vehicle, controller)
        self.hover_thrust = controller.hover_thrust
        self.observer = HighGainObserver(self.design, controller.observer.nominal_model)
        # K_x and K_r are sparse (each input sees its own channel): keep (gain, index) pairs only
        self._K = [[(float(k), j) for j, k in enumerate(row) if k != 0.0] for row in self.design.K_x]
        self._Kr = [[(float(k), j) for j, k in enumerate(row) if k != 0.0] for row in self.design.K_r]
        self.saturation_names = MOTOR_SATURATION_NAMES if self.output == "motors" else RATE_SATURATION_NAMES
        self.reset()

    def reset(self) -> None:
        """Forget the estimate and the last applied input."""
        self.observer.reset()
        if self.reaction is not None:
            self.reaction.reset()
        self._phi0 = [0.0, 0.0, 0.0, 0.0]
        self._latest_yaw: float | None = None
        self._latest_z: float | None = None

    def _neutral(self, dt: float) -> ControlOutput:
        if self.reaction is not None:
            self.reaction.advance((0.0, 0.0, 0.0, 0.0), dt)  # the motors are stopped
        x = np.array(self.observer.x)
        motors = self.output == "motors"
        return ControlOutput(u=np.zeros(4), motors=np.zeros(4) if motors else None,
                             rates=None if motors else np.zeros(3), thrust=None if motors else 0.0,
                             saturated=(False,) * 4, saturation_names=self.saturation_names,  # type: ignore[arg-type]
                             estimate=x, demand=np.zeros(4))

    def law(self, x_bounded: Sequence[float], command: Sequence[float]) -> list[float]:
        """u = −K_x·x + K_r·r on the model input [δU1 U2 U3 U4], with the yaw error wrapped.

        The yaw command is moved to the equivalent angle nearest the estimate, so a command from
        170° to −170° turns 20° the short way.
        """
        r = [command[0], command[1], x_bounded[4] + wrap_pi(command[2] - x_bounded[4]), command[3]]
        u = []
        for K_row, Kr_row in zip(self._K, self._Kr, strict=True):
            acc = 0.0
            for k, j in K_row:
                acc -= k * x_bounded[j]
            for k, j in Kr_row:
                acc += k * r[j]
            u.append(acc)
        return u

    def step(self, meas: Measurement, command: Sequence[float], dt: float, active: bool) -> ControlOutput:
        """Advance one control period.

        Parameters
        ----------
        meas : Measurement
            Fresh samples since the previous step (None where none arrived).
        command : sequence of 4 float
            [roll, pitch, yaw, z] (rad, rad, rad, m NED down).
        dt : float
            Seconds since the previous step.
        active : bool
            False while disarmed or landed: the observer is held at the measurement and the output is
            neutral (zero motors, or zero rates and thrust).
        """
        att = meas.attitude
        y = (att[0], att[1], att[2], meas.z) if att is not None else (None, None, None, meas.z)
        if att is not None:
            self._latest_yaw = att[2]
        if meas.z is not None:
            self._latest_z = meas.z
        obs = self.observer
        if not active:
            obs.hold(y)
            self._phi0 = [0.0, 0.0, 0.0, 0.0]
            return self._neutral(dt)
        obs.step(y, self._phi0, dt)
        if not all(obs.initialized):
            return self._neutral(dt)
        xb = bound_estimate(obs.x, self._latest_yaw, self._latest_z, self.bounds)
        du1, u2, u3, u4 = self.law(xb, command)
        tilt_cos = max(math.cos(xb[0]) * math.cos(xb[2]), MIN_TILT_COSINE)
        u1 = self.weight + du1
        if self.tilt_compensation:
            u1 /= tilt_cos
        demand = np.array((u1, u2, u3, u4))
        if self.output == "motors":
            if self.reaction is not None:
                mix, speeds, yaw_total = self.reaction.allocate((u1, u2, u3, u4), dt)
                self.reaction.advance(speeds, dt)
                applied = (mix.applied[0], mix.applied[1], mix.applied[2], yaw_total)
                omega_max = self.mixer.omega_max
                motors = np.array([v / omega_max for v in speeds])
            else:
                mix = self.mixer.allocate((u1, u2, u3, u4))
                applied = mix.applied
                motors = np.array(self.mixer.motor_commands(mix.omega_squared))
            out = ControlOutput(u=np.array(applied), motors=motors, rates=None, thrust=None, saturated=mix.saturated,
                                saturation_names=self.saturation_names, estimate=np.array(obs.x), demand=demand)
        else:
            sp = self.rate_output.setpoint((u1, u2, u3, u4), xb[0], xb[2], (xb[1], xb[3], xb[5]),
                                           self.hover_thrust)
            applied = sp.implied
            out = ControlOutput(u=np.array(applied), motors=None, rates=np.array(sp.rates), thrust=sp.thrust,
                                saturated=sp.saturated, saturation_names=self.saturation_names,
                                estimate=np.array(obs.x), demand=demand)
        # the vertical acceleration the applied thrust gives is g − U1·cos φ·cos θ / m
        self._phi0 = [applied[0] * tilt_cos - self.weight, applied[1], applied[2], applied[3]]
        return out
