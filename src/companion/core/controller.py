"""The controller's one ``step()``: measurement, command and time in, an output for the vehicle out.

The same object runs in unit tests, in lockstep over a socket and on a real vehicle. Per step:

1. the observer advances with the model input applied over the last period and corrects each channel
   that has a fresh sample (DESIGN §1); in the rates output a ``smith`` axis's channel is the modelled
   rate loop itself, driven by the delayed setpoints (:mod:`companion.core.rate_output`);
2. the estimate is saturated to the configured compact set (the paper's anti-peaking remedy); in the
   rates output each ``smith`` axis is predicted one delay ahead (and saturated again);
3. the law u = −K_x·sat(x̂) + K_r·r gives δU1, U2, U3, U4 (the yaw error is wrapped), r the command or,
   with preview, each channel's command one delay ahead; disturbance rejection, where configured,
   adds its bounded correction (:mod:`companion.core.disturbance`);
4. the demand goes to the output stage every law shares (:class:`companion.core.output_stage.OutputStage`):
   hover trim m·g (and optionally tilt compensation) gives U1;
5. the stage's mixer, or rate setpoint, clips to what the vehicle can do, and what it actually
   applies is kept as the observer's next nominal-model input (``OutputStage.model_input``).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.config import ControllerConfig, RateLoopModel, VehicleConfig
from companion.core.design import build_design
from companion.core.disturbance import ModelFollowingIntegral, saturate
from companion.core.model import POSITION_STATES
from companion.core.observer import (
    ChannelObserver,
    HighGainObserver,
    bound_estimate,
    double_integrator_channel,
    rate_loop_channel,
)
from companion.core.output_stage import ControlOutput, OutputStage, StageOutputs
from companion.core.rate_output import RateOutput
from companion.core.reference_feedback import ReferenceFeedback, wrapped_command

#: observer steps kept for a heading reset known late (0.256 s at 250 Hz; ODOMETRY comes every 20 ms)
YAW_HISTORY = 64


@dataclass(frozen=True)
class Measurement:
    """What arrived since the previous step.

    Attributes
    ----------
    attitude : tuple of 3 float or None
        Fresh [roll, pitch, yaw] (rad, ZYX Euler, NED/FRD), or None if no new ATTITUDE; the yaw None
        alone where the sample's yaw is held back (a suspected heading reset,
        :mod:`companion.core.heading_reset`).
    z : float or None
        Fresh altitude as NED z (m, down), or None.
    body_rates : tuple of 3 float or None
        Measured body rates; not used by the HGO law (the paper's premise is that rates are
        unmeasured), carried for logging and comparison laws.
    """

    attitude: tuple[float, float, float | None] | None
    z: float | None
    body_rates: tuple[float, float, float] | None = None

    @classmethod
    def of(cls, attitude: tuple[float, float, float] | None, z: float | None,
           body_rates: tuple[float, float, float] | None = None) -> Measurement:
        """``Measurement(attitude, z, body_rates)``, its fields set at once in its ``__dict__`` (the
        frozen ``__init__`` sets each through ``object.__setattr__``; the runtime builds one a step)."""
        m = object.__new__(cls)
        m.__dict__.update(attitude=attitude, z=z, body_rates=body_rates)
        return m


class AttitudeController(StageOutputs):
    """HGO + reference-model state feedback for roll, pitch, yaw and altitude.

    Parameters
    ----------
    vehicle : VehicleConfig
    controller : ControllerConfig
    """

    def __init__(self, vehicle: VehicleConfig, controller: ControllerConfig) -> None:
        self.vehicle = vehicle
        self.controller = controller
        self.design = build_design(vehicle, controller)
        self.output = controller.output
        self.bounds = controller.estimate_bounds
        # hover trim, tilt compensation, mixer or rate setpoint: shared with the comparison laws; the
        # HGO's rate output carries the full rate-loop model (Smith axes), which only this law flies
        self.stage = OutputStage(vehicle, controller, RateOutput(vehicle, controller))
        dist = controller.disturbance
        #: disturbance rejection of this output: none, extended_observer or integral
        self.disturbance = dist.rates if self.output == "rates" else dist.motors
        self._extended = self.disturbance == "extended_observer"
        self.integral = ModelFollowingIntegral(controller) if self.disturbance == "integral" else None
        self._correction_bound = dist.bound.as_tuple()
        # each channel's B entry (acceleration per unit of its model input): 1/Ixx, 1/Iyy, 1/Izz, −1/m
        B = self.design.model.B
        self._b = [(float(B[i + 1, j]), j) for i in POSITION_STATES for j in range(B.shape[1]) if B[i + 1, j] != 0.0]
        self.observer = self._build_observer()
        self.feedback = ReferenceFeedback(self.design)
        self.reset()

    @property
    def rate_output(self) -> RateOutput:
        """The rates output's setpoint and rate-loop model (the output stage's)."""
        return self.stage.rate_output

    @rate_output.setter
    def rate_output(self, value: RateOutput) -> None:
        self.stage.rate_output = value

    @property
    def preview_horizons(self) -> tuple[float, float, float, float]:
        """How far ahead (s) each channel's command is wanted in ``command_ahead`` (roll, pitch, yaw, z)."""
        return self.rate_output.horizons  # type: ignore[return-value]

    def _build_observer(self) -> HighGainObserver | ChannelObserver:
        """The paper's HGO, or per-channel models: rate-loop channels for the first-order ``smith`` axes
        of the rates output (the setpoints through the modelled loop, exactly; ``RateOutput.rate_channels``),
        extended channels with disturbance rejection by the extended observer. A second-order axis keeps
        the paper's channel, its input the acceleration the model implies (the HGO has no ω̇ state)."""
        o = self.controller.observer
        smith = self.rate_output.rate_channels if self.output == "rates" and o.nominal_model else (False,) * 3
        if not self._extended and not any(smith):
            return HighGainObserver(self.design, o.nominal_model)
        poles = self.controller.disturbance.observer_pole.as_tuple()
        channels = []
        for ch, (b, _) in enumerate(self._b):
            pole = poles[ch] if self._extended else None
            if ch < 3 and smith[ch]:
                axis = self.rate_output.axes[ch]
                channels.append(rate_loop_channel(axis.gain, axis.f * axis.period, o.epsilon, o.alpha1, o.alpha2,
                                                  pole))
            else:
                channels.append(double_integrator_channel(b if o.nominal_model else 0.0, o.epsilon, o.alpha1,
                                                          o.alpha2, pole))
        return ChannelObserver(channels)

    def set_rate_loop_model(self, model: RateLoopModel) -> None:
        """Fly on with another model of the autopilot's rate loop (e.g. identified in the hover).

        The estimate is kept; the delay model starts from the last setpoint held (a steady hover).
        """
        self.controller = dataclasses.replace(self.controller, rate_loop_model=model)
        new = RateOutput(self.vehicle, self.controller)
        new.carry_over(self.rate_output)
        self.rate_output = new
        old = self.observer
        self.observer = self._build_observer()
        self.observer.x = list(old.x)
        self.observer.initialized = list(old.initialized)
        if isinstance(self.observer, ChannelObserver) and isinstance(old, ChannelObserver):
            self.observer.sigma = list(old.sigma)
        for ch in range(3):
            if self.rate_output.rate_channels[ch]:
                u = self.rate_output.last_sent[ch]
                self._inputs[ch] = (u, u)

    def continue_from(self, previous: AttitudeController) -> None:
        """Fly on, mid-flight, from ``previous`` (same vehicle; another rate-loop model or disturbance rejection).

        For a controller built (and discretized) elsewhere, e.g. in the identification's worker
        process: the estimate, the last inputs, the hover thrust and the setpoints held in the delay
        model carry over; a disturbance estimate is kept only where both estimate one. Exact in a
        steady hover, where a new model is taken after identification.
        """
        self.rate_output.carry_over(previous.rate_output)
        self.observer.x = list(previous.observer.x)
        self.observer.initialized = list(previous.observer.initialized)
        if (isinstance(self.observer, ChannelObserver) and isinstance(previous.observer, ChannelObserver)
                and self._extended and previous._extended):
            self.observer.sigma = list(previous.observer.sigma)
        self.hover_thrust = previous.hover_thrust
        self._phi0 = list(previous._phi0)
        self._latest_yaw, self._latest_z = previous._latest_yaw, previous._latest_z
        inputs = [(self._phi0[j], self._phi0[j]) for _, j in self._b]
        for ch in range(3):
            if self.rate_output.rate_channels[ch]:
                u = self.rate_output.last_sent[ch]
                inputs[ch] = (u, u)
        self._inputs = inputs

    def shift_heading(self, step: float, steps_ago: int = 0) -> None:
        """Follow an estimator's heading reset: the yaw estimate (and the integral action's yaw
        reference) moved by ``step`` (rad), as the measurement moves, so that the step is read neither
        as a yaw rate nor as a yaw error (:mod:`companion.core.heading_reset`).

        ``steps_ago``: the reset is known late, the stepped measurement having been taken in that many
        steps already (ODOMETRY, which signals it, comes at 50 Hz against ATTITUDE's 250 Hz). The
        per-channel observer is linear, so the estimate it would have had, had it been shifted before
        the first of those steps, is the one it has plus ``step`` times the yaw channel's homogeneous
        response to a unit position over those steps (its corrections having absorbed part of the
        step meanwhile, as a spurious yaw rate); the setpoints sent meanwhile stay in the rate-loop
        model, for the vehicle flies them. The paper's HGO is shifted as if the reset were known at once.

        The caller moves its yaw command by the same step. The rate-loop model's history is in body
        rates and holds no heading.
        """
        obs = self.observer
        if isinstance(obs, ChannelObserver) and steps_ago > 0:
            d = self._yaw_step_response(steps_ago)
            obs.x[4] += step * d[0]
            obs.x[5] += step * d[1]
            if len(d) == 3:
                obs.sigma[2] += step * d[2]
        else:
            obs.x[4] += step
        if self.integral is not None and self.integral.started:
            self.integral.ref[4] += step

    def _yaw_step_response(self, steps: int) -> list[float]:
        """The yaw channel's state after the last ``steps`` observer steps from the unit state
        [1, 0(, 0)], inputs and samples 0: each step corrected or predicted as it was."""
        obs = self.observer
        assert isinstance(obs, ChannelObserver)
        n = obs.channels[2].F.shape[0]
        d = [1.0] + [0.0] * (n - 1)
        history = list(self._yaw_steps)[-steps:] if steps <= len(self._yaw_steps) else None
        if history is None and self._yaw_held:
            return [0.0] * n     # held at a measurement (with the step) since: nothing left to shift
        for dt, fresh in history if history is not None else list(self._yaw_steps):
            corrected, predicted = obs._coefficients(dt)[2]
            rows = corrected if fresh else predicted
            d = [sum(r[j] * d[j] for j in range(n)) for r in rows]
        return d

    def reset(self) -> None:
        """Forget the estimate and the last applied input."""
        self.observer.reset()
        self.rate_output.reset()
        if self.integral is not None:
            self.integral.reset()
        self.stage.reset()
        self._phi0 = [0.0, 0.0, 0.0, 0.0]
        self._inputs = [(0.0, 0.0)] * 4  # per-channel observer inputs (ChannelObserver)
        self._latest_yaw: float | None = None
        self._latest_z: float | None = None
        # the yaw channel's last observer steps, (dt s, fresh sample), for a heading reset known late;
        # _yaw_held: the history began at a hold on a yaw sample
        self._yaw_steps: deque[tuple[float, bool]] = deque(maxlen=YAW_HISTORY)
        self._yaw_held = False

    def _neutral(self, dt: float) -> ControlOutput:
        return self.stage.neutral(dt, self.observer.x)

    def law(self, x_bounded: Sequence[float], command: Sequence[float]) -> list[float]:
        """u = −K_x·x + K_r·r on the model input [δU1 U2 U3 U4], the yaw error wrapped (:class:`ReferenceFeedback`)."""
        return self.feedback(x_bounded, command)

    def step(self, meas: Measurement, command: Sequence[float], dt: float, active: bool,
             command_ahead: Sequence[float] | None = None,
             rate_override: Sequence[float | None] | None = None) -> ControlOutput:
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
        command_ahead : sequence of 4 float, optional
            Each channel's command at t + :attr:`preview_horizons` (a known scenario), for the rates
            output's preview; None uses ``command``.
        rate_override : sequence of 3 (float or None), optional
            Rates output: body rates (rad/s) sent instead of the law's on the axes given (identification
            doublets, :mod:`companion.core.identification`); the observer and the delay model see them.
        """
        att = meas.attitude
        z = meas.z
        if att is not None:
            y = (att[0], att[1], att[2], z)
            if att[2] is not None:
                self._latest_yaw = att[2]
        else:
            y = (None, None, None, z)
        if z is not None:
            self._latest_z = z
        obs = self.observer
        stage = self.stage
        rate_output = stage.rate_output
        if not active:
            obs.hold(y)
            if att is not None and att[2] is not None:
                self._yaw_steps.clear()
                self._yaw_held = True
            self._phi0 = [0.0, 0.0, 0.0, 0.0]
            self._inputs = [(0.0, 0.0)] * 4
            rate_output.reset()  # on the ground the rate loop holds nothing we sent
            if self.integral is not None:
                self.integral.reset()
            return self._neutral(dt)
        initialized = obs.initialized
        if initialized[2]:
            yaw_steps = self._yaw_steps
            if len(yaw_steps) == YAW_HISTORY:
                self._yaw_held = False   # the hold has left the history
            yaw_steps.append((dt, att is not None and att[2] is not None))
        per_channel = isinstance(obs, ChannelObserver)
        obs.step(y, self._inputs if per_channel else self._phi0, dt)
        if not (initialized[0] and initialized[1] and initialized[2] and initialized[3]):
            return self._neutral(dt)
        latest_yaw, latest_z, bounds = self._latest_yaw, self._latest_z, self.bounds
        x = obs.x
        xb = bound_estimate(x, latest_yaw, latest_z, bounds)
        rates_out = self.output == "rates"
        sigma = saturate(obs.sigma, self._correction_bound) if self._extended else None  # type: ignore[union-attr]
        if rates_out:
            rate_output.advance(dt)
            x_law = bound_estimate(rate_output.predict(xb, sigma), latest_yaw, latest_z, bounds)
            r_law = command if command_ahead is None else command_ahead
        else:
            x_law = xb
            r_law = command
        u = self.feedback(x_law, r_law)
        correction = None
        if sigma is not None:
            correction = [-v for v in sigma]
        elif self.integral is not None:
            correction = self.integral.correction()
            self.integral.step(x_law, wrapped_command(x_law, r_law), dt)
        if correction is not None:
            for (b, j), a in zip(self._b, correction, strict=True):
                u[j] += a / b
        out = stage.apply_demand(u, xb[0], xb[2], (xb[1], xb[3], xb[5]), dt, x,
                                 law_rates=(x_law[1], x_law[3], x_law[5]), rate_override=rate_override,
                                 correction=correction)
        phi0 = stage.last_model_input()
        self._phi0 = phi0
        if per_channel:
            inputs = [(phi0[j], phi0[j]) for _, j in self._b]
            delayed = stage.last_delayed
            if delayed is not None:
                rate_channels = rate_output.rate_channels
                for ch in range(3):
                    if delayed[ch] is not None and rate_channels[ch]:
                        inputs[ch] = delayed[ch]  # type: ignore[assignment]
            self._inputs = inputs
        return out


def rates_output_design(vehicle: VehicleConfig, controller: ControllerConfig) -> dict:
    """The rates output's model, delay forms, observer channels and disturbance rejection, for reports.

    Returns
    -------
    dict
        ``axes``: per axis its form, k (1/s) or ωn (rad/s) and ζ, τ (s), compensation, preview
        horizon (s), the setpoint per acceleration (s): the mean lag (1/k + τ or 2ζ/ωn + τ), or the
        Smith form's inversion (T/(1 − e^{−kT}) first order, over one period; 1/Γ_ω̇(h) second order,
        with ``acceleration_carried`` Φ_ω̇ω̇(h) and ``inversion_horizon`` h, s); ``observer``: per channel its model
        (``double_integrator`` or ``rate_loop``, ``extended`` or not), gains H and poles (rad/s);
        ``disturbance``: the method of each output, and the correction bounds.
    """
    ctrl = AttitudeController(vehicle, dataclasses.replace(controller, output="rates"))
    ro = ctrl.rate_output
    model = controller.rate_loop_model
    axes = {}
    for i, name in enumerate(("roll", "pitch", "yaw")):
        axis = ro.axes[i]
        if axis.form == "first_order":
            entry = {"form": axis.form, "gain": axis.gain}
        else:
            entry = {"form": axis.form, "natural_frequency": axis.natural_frequency, "damping": axis.damping}
        entry.update({"delay": axis.delay, "compensation": ro.compensation[i],
                      "preview_horizon": ro.horizons[i] if model.preview else 0.0})
        if ro.smith[i]:
            entry["setpoint_per_acceleration"] = axis.setpoint_per_acceleration
            if axis.form == "second_order":
                entry["acceleration_carried"] = axis.acceleration_carried
                entry["inversion_horizon"] = axis.horizon
        else:
            entry["setpoint_per_acceleration"] = 1.0 / ro.effective_gain[i]
        axes[name] = entry
    observer = {}
    obs = ctrl.observer
    for ch, name in enumerate(("roll", "pitch", "yaw", "altitude")):
        if isinstance(obs, ChannelObserver):
            c = obs.channels[ch]
            kind = "rate_loop" if c.F.shape[0] >= 2 and c.F[1, 1] != 0.0 else "double_integrator"
            F, H = c.F, c.H
        else:
            kind = "double_integrator"
            i = POSITION_STATES[ch]
            F = np.array([[0.0, 1.0], [0.0, 0.0]])
            H = ctrl.design.H[i:i + 2, ch]
        C = np.zeros(F.shape[0])
        C[0] = 1.0
        poles = np.sort_complex(np.linalg.eigvals(F - np.outer(H, C)))
        observer[name] = {"model": kind, "extended": F.shape[0] == 3, "H": [float(v) for v in H],
                          "poles": [[float(p.real), float(p.imag)] for p in poles]}
    dist = controller.disturbance
    return {"axes": axes, "observer": observer,
            "disturbance": {"rates": dist.rates, "motors": dist.motors,
                            "observer_pole": dict(zip(("roll", "pitch", "yaw", "altitude"),
                                                      dist.observer_pole.as_tuple(), strict=True)),
                            "bound": dict(zip(("roll", "pitch", "yaw", "altitude"), dist.bound.as_tuple(),
                                              strict=True))}}
