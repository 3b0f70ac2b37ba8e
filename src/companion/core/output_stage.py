"""The output stage every control law shares: thrust and torques in, what the vehicle is sent out.

A law decides the total thrust U1 (N) and the body torques U2, U3, U4 (N·m); this stage turns them
into the configured output, clipped to what the vehicle can do:

* motors: the mixer (Eq. 5–6, optionally the rotor-reaction yaw allocation) gives Ω/Ω_max per rotor;
* rates: the rate setpoint through the model of the autopilot's rate loop, and the thrust fraction.

It also owns the hover trim (m·g) and the optional tilt compensation of U1, so that every law flies
the same collective. What it actually applied comes back with the output, for a nominal-model
observer.

It is the HGO's output stage (:class:`companion.core.controller.AttitudeController`, steps 4–5) as a
class of its own, for the comparison laws; the HGO keeps its inline copy for now, so that the HGO's
own changes (rate-loop model with delay) merge without touching this module. The same arithmetic in
the same order: a test checks that both give the same output.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from companion.config import ControllerConfig, VehicleConfig
from companion.core.controller import MIN_TILT_COSINE, MOTOR_SATURATION_NAMES, RATE_SATURATION_NAMES, ControlOutput
from companion.core.mixer import Mixer
from companion.core.rate_output import RateOutput
from companion.core.yaw_reaction import RotorReactionCompensation


class OutputStage:
    """Hover trim, tilt compensation and the configured output (mixer or rate setpoint).

    Parameters
    ----------
    vehicle : VehicleConfig
    controller : ControllerConfig
        ``output``, ``tilt_compensation``, ``rotor_reaction_compensation``, ``hover_thrust``, the
        rate-loop model and the envelope.

    Attributes
    ----------
    hover_thrust : float
        Thrust fraction that holds m·g (rates output); the runtime may replace it with the
        vehicle's MPC_THR_HOVER or a measured value.
    """

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        self.output = controller.output
        self.tilt_compensation = controller.tilt_compensation
        self.weight = vehicle.mass * vehicle.gravity
        self.mixer = Mixer(vehicle)
        self.reaction = (RotorReactionCompensation(vehicle, self.mixer)
                         if controller.rotor_reaction_compensation and controller.output == "motors" else None)
        # the comparison laws have no delay model: their torque goes through one effective gain per axis
        # (the Smith form needs the law run on the predicted state, which only the HGO law does)
        model = controller.rate_loop_model
        lag_only = dataclasses.replace(model, compensation=dataclasses.replace(
            model.compensation, roll="effective_gain", pitch="effective_gain", yaw="effective_gain"))
        self.rate_output = RateOutput(vehicle, dataclasses.replace(controller, rate_loop_model=lag_only))
        self.hover_thrust = controller.hover_thrust
        self.saturation_names = MOTOR_SATURATION_NAMES if self.output == "motors" else RATE_SATURATION_NAMES

    def reset(self) -> None:
        """Forget the modelled rotor speeds (rotor-reaction allocation)."""
        if self.reaction is not None:
            self.reaction.reset()

    def neutral(self, dt: float, estimate: Sequence[float]) -> ControlOutput:
        """Zero motors, or zero rates and thrust: what is sent while disarmed or not yet estimating."""
        if self.reaction is not None:
            self.reaction.advance((0.0, 0.0, 0.0, 0.0), dt)  # the motors are stopped
        motors = self.output == "motors"
        return ControlOutput(u=np.zeros(4), motors=np.zeros(4) if motors else None,
                             rates=None if motors else np.zeros(3), thrust=None if motors else 0.0,
                             saturated=(False,) * 4, saturation_names=self.saturation_names,  # type: ignore[arg-type]
                             estimate=np.array(estimate, dtype=float), demand=np.zeros(4))

    def collective(self, du1: float, roll: float, pitch: float) -> tuple[float, float]:
        """U1 (N) for a collective δU1 about hover trim, with the tilt compensation when configured.

        Returns
        -------
        u1 : float
            m·g + δU1, divided by cos φ·cos θ (floored at ``MIN_TILT_COSINE``) with tilt compensation.
        tilt_cos : float
            The floored cos φ·cos θ.
        """
        tilt_cos = max(math.cos(roll) * math.cos(pitch), MIN_TILT_COSINE)
        u1 = self.weight + du1
        if self.tilt_compensation:
            u1 /= tilt_cos
        return u1, tilt_cos

    def apply(self, U: Sequence[float], roll: float, pitch: float, euler_rates: Sequence[float], dt: float,
              estimate: Sequence[float]) -> ControlOutput:
        """The output for U = [U1 (N), U2, U3, U4 (N·m)].

        Parameters
        ----------
        U : sequence of 4 float
            What the law asks for.
        roll, pitch : float
            The law's attitude (rad), for the Euler kinematics of the rate setpoint.
        euler_rates : sequence of 3 float
            The law's [φ̇ θ̇ ψ̇] (rad/s), the base of the rate setpoint.
        dt : float
            Control period (s), for the modelled rotor speeds.
        estimate : sequence of 8 float
            The state the law used, carried in the output.
        """
        u1, u2, u3, u4 = U
        demand = np.array((u1, u2, u3, u4))
        x = np.array(estimate, dtype=float)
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
            return ControlOutput(u=np.array(applied), motors=motors, rates=None, thrust=None, saturated=mix.saturated,
                                 saturation_names=self.saturation_names, estimate=x, demand=demand)
        sp = self.rate_output.setpoint((u1, u2, u3, u4), roll, pitch, euler_rates, self.hover_thrust)
        return ControlOutput(u=np.array(sp.implied), motors=None, rates=np.array(sp.rates), thrust=sp.thrust,
                             saturated=sp.saturated, saturation_names=self.saturation_names,
                             estimate=x, demand=demand)
