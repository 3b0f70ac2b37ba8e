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

from collections.abc import Sequence
from dataclasses import dataclass

from companion.config import ControllerConfig, VehicleConfig
from companion.core.angles import wrap_pi
from companion.core.design import build_design
from companion.core.observer import HighGainObserver, bound_estimate
from companion.core.output_stage import (  # noqa: F401 - re-exported for the runtime and tests
    MIN_TILT_COSINE,
    MOTOR_SATURATION_NAMES,
    RATE_SATURATION_NAMES,
    ControlOutput,
    OutputStage,
)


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
        self.stage = OutputStage(vehicle, controller)
        self.weight = self.stage.weight
        self.mixer, self.reaction, self.rate_output = self.stage.mixer, self.stage.reaction, self.stage.rate_output
        self.observer = HighGainObserver(self.design, controller.observer.nominal_model)
        # K_x and K_r are sparse (each input sees its own channel): keep (gain, index) pairs only
        self._K = [[(float(k), j) for j, k in enumerate(row) if k != 0.0] for row in self.design.K_x]
        self._Kr = [[(float(k), j) for j, k in enumerate(row) if k != 0.0] for row in self.design.K_r]
        self.saturation_names = self.stage.saturation_names
        self.reset()

    @property
    def hover_thrust(self) -> float:
        """Thrust fraction that holds m·g (rates output); settable (MPC_THR_HOVER, measured)."""
        return self.stage.hover_thrust

    @hover_thrust.setter
    def hover_thrust(self, value: float) -> None:
        self.stage.hover_thrust = value

    def prepare(self, dt: float) -> None:
        """Discretize for period ``dt`` (s) now, outside the control loop."""
        self.observer.prepare(dt)

    def reset(self) -> None:
        """Forget the estimate and the last applied input."""
        self.observer.reset()
        self.stage.reset()
        self._phi0 = [0.0, 0.0, 0.0, 0.0]
        self._latest_yaw: float | None = None
        self._latest_z: float | None = None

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
            return self.stage.neutral(dt, obs.x)
        obs.step(y, self._phi0, dt)
        if not all(obs.initialized):
            return self.stage.neutral(dt, obs.x)
        xb = bound_estimate(obs.x, self._latest_yaw, self._latest_z, self.bounds)
        du1, u2, u3, u4 = self.law(xb, command)
        u1, tilt_cos = self.stage.collective(du1, xb[0], xb[2])
        out = self.stage.apply((u1, u2, u3, u4), xb[0], xb[2], (xb[1], xb[3], xb[5]), dt, obs.x)
        applied = out.u.tolist()
        # the vertical acceleration the applied thrust gives is g − U1·cos φ·cos θ / m
        self._phi0 = [applied[0] * tilt_cos - self.weight, applied[1], applied[2], applied[3]]
        return out
