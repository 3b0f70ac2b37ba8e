"""Configuration schema and loader for both programs.

The configuration is YAML in four sections (DESIGN §3a): ``vehicle`` (read by both programs),
``autopilot`` (the simulator; the companion reads only ``personality``), ``controller`` (the
companion) and ``sim`` (the simulator). Each program loads the sections it needs; a section the file
leaves out comes from the bundled paper vehicle, while a section that is present must be complete and
may hold no unknown key.

All values are SI: metres, seconds, kilograms, radians, rad/s, Hz. The scenario file (not this
module) is the one place where people write degrees.

This module imports nothing else of ``companion`` or ``sim_bridge``: it is the only part of
``companion`` that ``sim_bridge`` may import.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Union

import yaml

SECTIONS: tuple[str, ...] = ("vehicle", "autopilot", "controller", "sim")
BUNDLED_CONFIG = "paper_vehicle.yaml"
#: Folder of the bundled autopilot profiles: ``autopilot: NAME`` in a file, or ``sim-bridge --autopilot NAME``.
AUTOPILOT_PROFILE_DIR = "autopilots"


class ConfigError(ValueError):
    """A configuration problem, reported as ``SOURCE: KEY: PROBLEM`` on one line.

    Parameters
    ----------
    source : str
        The file (or command-line flag) the value came from.
    key : str
        Dotted path of the offending key, e.g. ``controller.observer.epsilon``.
    problem : str
        What is wrong, in words a user can act on.
    """

    def __init__(self, source: str, key: str, problem: str) -> None:
        self.source = source
        self.key = key
        self.problem = problem
        super().__init__(f"{source}: {key}: {problem}")


def _num(*, gt: float | None = None, ge: float | None = None, lt: float | None = None,
         le: float | None = None, default: Any = dataclasses.MISSING) -> Any:
    """Field with numeric bounds, checked by the loader."""
    return field(default=default, metadata={"gt": gt, "ge": ge, "lt": lt, "le": le})


def _positive(default: Any = dataclasses.MISSING) -> Any:
    return _num(gt=0.0, default=default)


def _nonnegative(default: Any = dataclasses.MISSING) -> Any:
    return _num(ge=0.0, default=default)


# --------------------------------------------------------------------------- shared shapes


@dataclass(frozen=True)
class Axes:
    """One value per body axis; a plain number in the file sets all three."""

    roll: float
    pitch: float
    yaw: float

    def as_tuple(self) -> tuple[float, float, float]:
        return (self.roll, self.pitch, self.yaw)


@dataclass(frozen=True)
class PositiveAxes(Axes):
    roll: float = _positive()
    pitch: float = _positive()
    yaw: float = _positive()


@dataclass(frozen=True)
class NonnegativeAxes(Axes):
    roll: float = _nonnegative()
    pitch: float = _nonnegative()
    yaw: float = _nonnegative()


@dataclass(frozen=True)
class Channels:
    """One positive value per controlled channel; a plain number in the file sets all four."""

    roll: float = _positive()
    pitch: float = _positive()
    yaw: float = _positive()
    altitude: float = _positive()

    def as_tuple(self) -> tuple[float, float, float, float]:
        return (self.roll, self.pitch, self.yaw, self.altitude)


# --------------------------------------------------------------------------- vehicle


@dataclass(frozen=True)
class Inertia:
    """Principal moments of inertia about the body axes, kg·m²."""

    xx: float = _positive()
    yy: float = _positive()
    zz: float = _positive()


@dataclass(frozen=True)
class Rotor:
    """One rotor: position in the body frame (FRD, metres) and spin direction seen from above.

    A rotor spinning counter-clockwise seen from above pushes the body clockwise, which is +yaw
    in FRD (DESIGN §2).
    """

    x: float
    y: float
    spin: Literal["cw", "ccw"]

    @property
    def spin_sign(self) -> int:
        """+1 for a counter-clockwise rotor (reaction torque +yaw), −1 for a clockwise one."""
        return 1 if self.spin == "ccw" else -1


@dataclass(frozen=True)
class VehicleConfig:
    """Airframe, rotors and motors (shared by the controller's model and the simulator's physics)."""

    mass: float = _positive()
    inertia: Inertia = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    rotor_inertia: float = _nonnegative()
    arm_length: float = _positive()
    thrust_coefficient: float = _positive()
    torque_coefficient: float = _positive()
    gravity: float = _positive()
    rotors: tuple[Rotor, ...] = field(default=dataclasses.MISSING,
                                      metadata={"length": 4})  # type: ignore[assignment]
    omega_min: float = _nonnegative()
    omega_max: float = _positive()
    motor_time_constant: float = _nonnegative()


# --------------------------------------------------------------------------- autopilot


@dataclass(frozen=True)
class StreamRates:
    """Default telemetry rates in Hz, as PX4's onboard link (0 switches a stream off)."""

    attitude: float = _nonnegative()
    local_position_ned: float = _nonnegative()
    altitude: float = _nonnegative()
    global_position_int: float = _nonnegative()
    heartbeat: float = _positive()
    # ODOMETRY (#331), the estimate with its reset counter (PX4: 30 Hz); optional, so that files
    # written before it stay valid; an autopilot that has no such stream (ArduPilot) ignores it
    odometry: float = _nonnegative(0.0)


@dataclass(frozen=True)
class PidGains:
    """Body-rate PID on one axis; output is an angular acceleration (rad/s²) per rate error (rad/s)."""

    p: float = _nonnegative()
    i: float = _nonnegative()
    d: float = _nonnegative()
    i_limit: float = _nonnegative()


@dataclass(frozen=True)
class PidRateLoop:
    roll: PidGains
    pitch: PidGains
    yaw: PidGains


@dataclass(frozen=True)
class FirstOrderRateLoop:
    """ω̇ = k·(ω_sp(t − delay) − ω) per axis: gain k in 1/s, pure delay in s."""

    gain: PositiveAxes
    delay: NonnegativeAxes


@dataclass(frozen=True)
class SecondOrderRateLoop:
    """ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs) per axis: ωn in rad/s, ζ, pure delay in s."""

    natural_frequency: PositiveAxes
    damping: PositiveAxes
    delay: NonnegativeAxes


@dataclass(frozen=True)
class Px4AxisGains:
    """PX4's rate PID on one axis (MC_ROLLRATE_P/_I/_D/_K/_FF, MC_RR_INT_LIM), on normalized torque.

    The output is a torque normalized to the airframe's authority (−1..1 of what the allocator can
    give), per rad/s of rate error; PX4's defaults for roll.
    """

    p: float = _nonnegative(0.15)
    i: float = _nonnegative(0.2)
    d: float = _nonnegative(0.003)
    k: float = _positive(1.0)
    ff: float = _nonnegative(0.0)
    i_limit: float = _nonnegative(0.3)


@dataclass(frozen=True)
class Px4RateControl:
    """PX4 v1.16's multicopter rate controller and the gyro filtering in front of it (defaults PX4's).

    ``imu_rate_hz`` is the rate the gyro is sampled and the controller runs (the SIH lockstep step:
    min(IMU_GYRO_RATEMAX, IMU_INTEG_RATE) = 250 Hz in PX4 SITL); cutoffs in Hz.
    """

    roll: Px4AxisGains = Px4AxisGains()
    pitch: Px4AxisGains = Px4AxisGains()
    yaw: Px4AxisGains = Px4AxisGains(p=0.2, i=0.1, d=0.0)
    imu_rate_hz: float = _positive(250.0)
    gyro_rate_max_hz: float = _positive(800.0)     # IMU_GYRO_RATEMAX
    gyro_cutoff: float = _positive(40.0)           # IMU_GYRO_CUTOFF, 2nd-order Butterworth
    dgyro_cutoff: float = _nonnegative(30.0)       # IMU_DGYRO_CUTOFF, 1st order on the D term (0: off)
    yaw_torque_cutoff: float = _nonnegative(2.0)   # MC_YAW_TQ_CUTOFF, 1st order on yaw torque (0: off)


@dataclass(frozen=True)
class RateLoopConfig:
    """The autopilot's inner body-rate loop that flies SET_ATTITUDE_TARGET rate setpoints.

    ``type``: ``pid`` (an idealized PID on the true rates, per physics step), ``first_order`` (the
    per-axis first-order loop with delay, realised through the motors), ``second_order`` (the same
    with the second-order loop of ``second_order``) or ``px4`` (PX4 v1.16's rate controller with its
    gyro filters, on the airframe's normalized torque).
    """

    type: Literal["pid", "first_order", "second_order", "px4"]
    max_rate: PositiveAxes
    pid: PidRateLoop
    first_order: FirstOrderRateLoop
    px4: Px4RateControl = Px4RateControl()
    second_order: SecondOrderRateLoop | None = None


@dataclass(frozen=True)
class StabilizerConfig:
    """The simulator's own attitude and altitude hold, flown in AUTO.LOITER and AUTO.LAND."""

    attitude_gain: float = _positive()
    yaw_gain: float = _positive()
    max_tilt: float = _num(gt=0.0, lt=math.pi / 2)
    altitude_gain: float = _positive()
    climb_rate_gain: float = _positive()
    climb_rate_integral: float = _nonnegative()
    max_climb_rate: float = _positive()
    max_descent_rate: float = _positive()


@dataclass(frozen=True)
class SourceId:
    """A MAVLink source, system and component id."""

    system: int = _num(ge=1, le=255)
    component: int = _num(ge=0, le=255)


@dataclass(frozen=True)
class StreamDelivery:
    """How an autopilot's MAVLink streams really go out (PX4 SITL, DESIGN §5b); None: at the asked rate.

    The autopilot publishes its estimates on a grid (attitude every ``attitude_publish`` s, position
    every ``position_publish`` s) and its MAVLink loop runs once per scheduler ``step`` (s); in a step it
    does not run with probability ``skip_probability``, and runs before that step's publications with
    ``late_probability``. A stream is sent by PX4's rule: when its interval, less 0.3·``main_loop_delay``,
    has passed and its topic has a sample it has not sent.
    """

    step: float = _positive()
    attitude_publish: float = _positive()
    position_publish: float = _positive()
    skip_probability: float = _num(ge=0.0, lt=1.0)
    late_probability: float = _num(ge=0.0, lt=1.0)
    main_loop_delay: float = _nonnegative()


#: autopilot.stream_rates' names of the streams SET_MESSAGE_INTERVAL sets (autopilot.denied_streams)
StreamName = Literal["attitude", "local_position_ned", "altitude", "global_position_int", "odometry"]


@dataclass(frozen=True)
class ArduCopterAttitudeControl:
    """ArduCopter's body-rate input path in front of ``autopilot.rate_loop`` (``autopilot.ardupilot.attitude_control``).

    ArduPilot's parameter names in lower case and ArduPilot's units (sim_bridge.ardupilot_attitude):
    the input slewed at ATC_ACCEL_*_MAX (cdeg/s², 0 = none) with ACRO_RP_RATE_TC / PILOT_Y_RATE_TC
    (s), integrated into an attitude target that the angle P gains ATC_ANG_*_P (1/s) hold, plus the
    input as feed-forward when ATC_RATE_FF_ENAB is 1.
    """

    atc_rate_ff_enab: int = _num(ge=0, le=1)
    atc_accel_r_max: float = _nonnegative()
    atc_accel_p_max: float = _nonnegative()
    atc_accel_y_max: float = _nonnegative()
    atc_ang_rll_p: float = _positive()
    atc_ang_pit_p: float = _positive()
    atc_ang_yaw_p: float = _positive()
    acro_rp_rate_tc: float = _nonnegative()
    pilot_y_rate_tc: float = _nonnegative()
    # ArduCopter flies its EKF3's attitude: without GPS its tilt estimate wanders as it is corrected.
    # Modelled as a Gauss–Markov error (σ rad, correlation time s) on the roll and pitch the angle P
    # holds; 0: none (sim_bridge.ardupilot_attitude)
    tilt_wander_std: float = _nonnegative(0.0)
    tilt_wander_time: float = _nonnegative(0.0)


@dataclass(frozen=True)
class ArduPilotConfig:
    """What the ArduPilot Copter personality boots with (``autopilot.ardupilot``; DESIGN §5).

    The parameters keep ArduPilot's names in lower case; GUID_TIMEOUT is ``offboard_loss_timeout``
    and LAND_SPEED ``land_speed`` (shared with PX4).
    """

    gps: bool                                     # False: no position, altitude in GLOBAL_POSITION_INT only
    guid_options: int = _num(ge=0)                # GUID_OPTIONS bitmask; bit 3 (8): thrust is thrust
    atc_angle_boost: int = _num(ge=0, le=1)       # ATC_ANGLE_BOOST: thrust divided by cos(tilt)
    mot_thst_hover: float | None = _num(gt=0.0, lt=1.0)  # MOT_THST_HOVER; null: the vehicle's own, as learned
    arming_check: int = _num(ge=0)                # ARMING_CHECK bitmask; 1 (all) or 64 (RC) refuse without RC
    disarm_delay: int = _num(ge=0, le=127)        # DISARM_DELAY, s armed on the ground before auto-disarm
    climb_rate_up: float = _positive()            # WPNAV_SPEED_UP, m/s: thrust 1 as a climb rate
    climb_rate_down: float = _positive()          # WPNAV_SPEED_DN, m/s: thrust 0 as a climb rate
    # ArduCopter's main loop, SCHED_LOOP_RATE (Hz): a setpoint is flown from the first loop at or after
    # its arrival (0: at once)
    sched_loop_rate: float = _nonnegative(0.0)
    # after arming on the ground the motors stay stopped for ArduCopter's ARMING_DELAY_SEC (s; 2 s, a
    # build constant, not a parameter), then thrust ramps up over MOT_SPOOL_TIME (s); 0, 0: at once
    arming_delay: float = _nonnegative(0.0)
    mot_spool_time: float = _nonnegative(0.0)
    # null: rate_loop is the whole path from SET_ATTITUDE_TARGET to the body rate (DESIGN §5's figures);
    # a mapping: ArduCopter's attitude-target path modelled in front of a rate_loop that is the rate
    # controller alone
    attitude_control: ArduCopterAttitudeControl | None = None


@dataclass(frozen=True)
class AutopilotConfig:
    """The flight controller the simulator plays (PX4-like by default)."""

    personality: Literal["px4", "ardupilot"]
    stream_rates: StreamRates
    offboard_loss_timeout: float = _positive()
    offboard_loss_action: Literal["hold", "land"] = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    motor_setpoint_timeout: float = _positive()
    land_speed: float = _positive()
    land_disarm_delay: float = _nonnegative()
    lockstep_resend_interval: float = _positive()
    lockstep_fallback_timeout: float = _positive()
    rate_loop: RateLoopConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    stabilizer: StabilizerConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    setpoint_source: SourceId | None = None
    stream_delivery: StreamDelivery | None = None
    #: Sources whose commands, mode changes and parameter messages count (None: anyone's, as PX4).
    command_sources: tuple[SourceId, ...] | None = None
    #: The ArduPilot personality's boot parameters (required when personality is ardupilot).
    ardupilot: ArduPilotConfig | None = None
    # Bench-check rehearsals (`companion preflight`): streams whose SET_MESSAGE_INTERVAL is DENIED, and
    # parameters the autopilot stays silent about (as about a name it does not have).
    denied_streams: tuple[StreamName, ...] = ()
    missing_params: tuple[str, ...] = ()


# --------------------------------------------------------------------------- controller


@dataclass(frozen=True)
class ReferenceModelConfig:
    """Second-order reference model per channel: damping ξ and natural frequency ωn (rad/s)."""

    damping: Channels
    natural_frequency: Channels


@dataclass(frozen=True)
class ObserverConfig:
    """High-gain observer (Eq. 12–14): H rows α1/ε, α2/ε²; ``nominal_model`` selects φ0 = u."""

    epsilon: float = _positive()
    alpha1: float = _positive()
    alpha2: float = _positive()
    nominal_model: bool = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    # rad: the angle noise ε was chosen for; where the preflight measures noisier angles, ε·√(σ/this) is
    # flown (companion.core.observer_noise). 0 (the default when the key is left out): ε as configured
    design_noise: float = _nonnegative(0.0)


@dataclass(frozen=True)
class EstimateBounds:
    """The compact set the estimate is saturated to before it reaches the law (anti-peaking)."""

    tilt: float = _num(gt=0.0, lt=math.pi / 2)
    angle_rate: float = _positive()
    climb_rate: float = _positive()
    yaw_window: float = _num(gt=0.0, le=math.pi)
    altitude_window: float = _positive()


@dataclass(frozen=True)
class Envelope:
    """Flight envelope of the companion: command limits and the measured tilt that aborts."""

    max_cmd_tilt: float = _num(gt=0.0, lt=math.pi / 2)
    max_cmd_rate: float = _positive()
    max_thrust: float = _num(gt=0.0, le=1.0)
    max_meas_tilt: float = _num(gt=0.0, lt=math.pi / 2)
    # m up from the takeoff point a scenario may command (optional: 120 m, the usual ceiling for small
    # drones, when the key is left out); scenarios beyond it are refused before anything flies
    max_altitude: float = _positive(default=120.0)


#: How the rates output accounts for the rate loop's delay (DESIGN §3a, docs/design.md).
RATE_LOOP_COMPENSATIONS: tuple[str, ...] = ("effective_gain", "smith")
RateLoopCompensation = Literal["effective_gain", "smith"]


@dataclass(frozen=True)
class CompensationAxes:
    """One delay-compensation form per body axis; a plain name in the file sets all three."""

    roll: RateLoopCompensation
    pitch: RateLoopCompensation
    yaw: RateLoopCompensation

    def as_tuple(self) -> tuple[str, str, str]:
        return (self.roll, self.pitch, self.yaw)


#: The forms of the rate-loop model per axis (``controller.rate_loop_model.form``).
RATE_LOOP_FORMS: tuple[str, ...] = ("first_order", "second_order")
RateLoopForm = Literal["first_order", "second_order"]


@dataclass(frozen=True)
class FormAxes:
    """One rate-loop model form per body axis; a plain name sets all three, an axis left out is first order."""

    roll: RateLoopForm = "first_order"
    pitch: RateLoopForm = "first_order"
    yaw: RateLoopForm = "first_order"

    def as_tuple(self) -> tuple[str, str, str]:
        return (self.roll, self.pitch, self.yaw)


@dataclass(frozen=True)
class OptionalPositiveAxes:
    """One positive value per body axis, or none where the axis does not need it.

    A plain number in the file sets all three; a mapping may leave axes out.
    """

    roll: float | None = _positive(default=None)
    pitch: float | None = _positive(default=None)
    yaw: float | None = _positive(default=None)

    def as_tuple(self) -> tuple[float | None, float | None, float | None]:
        return (self.roll, self.pitch, self.yaw)


_NO_AXES = OptionalPositiveAxes()
_ALL_FIRST_ORDER = FormAxes()


@dataclass(frozen=True)
class FirstOrderAxis:
    """One axis of the rate loop as ω/ω_sp = k/(s + k)·e^(−τs).

    Attributes
    ----------
    gain : float
        k, 1/s.
    delay : float
        τ, s.
    """

    gain: float
    delay: float
    form: typing.ClassVar[str] = "first_order"

    @property
    def lag(self) -> float:
        """Mean lag of the step response, s: 1/k + τ (the first moment of the impulse response)."""
        return 1.0 / self.gain + self.delay


@dataclass(frozen=True)
class SecondOrderAxis:
    """One axis of the rate loop as ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs) (unit DC gain).

    Attributes
    ----------
    natural_frequency : float
        ωn, rad/s.
    damping : float
        ζ (> 0).
    delay : float
        τ, s.
    """

    natural_frequency: float
    damping: float
    delay: float
    form: typing.ClassVar[str] = "second_order"

    @property
    def lag(self) -> float:
        """Mean lag of the step response, s: 2ζ/ωn + τ (the first moment of the impulse response)."""
        return 2.0 * self.damping / self.natural_frequency + self.delay


#: The model of one axis of the rate loop, as :meth:`RateLoopModel.axes` gives it.
RateLoopAxisModel = FirstOrderAxis | SecondOrderAxis


@dataclass(frozen=True)
class RateLoopModel:
    """The controller's model of the autopilot's rate loop, per axis.

    ``form`` per axis: ``first_order``, ω/ω_sp = k/(s + k)·e^(−τs) (``gain`` k, ``delay`` τ), or
    ``second_order``, ω/ω_sp = ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs) (``natural_frequency`` ωn,
    ``damping`` ζ, ``delay`` τ); absent, every axis is first order. A value given for an axis of the
    other form is not used. Read the per-axis choice through :meth:`axes`.

    ``compensation`` per axis: ``effective_gain`` (the setpoint through one gain 1/lag, the lag
    1/k + τ or 2ζ/ωn + τ) or ``smith`` (the law on the state predicted τ ahead from the setpoints
    already sent). ``preview``: the law takes each axis's command τ ahead where the runtime knows it
    (a scenario).
    """

    gain: OptionalPositiveAxes
    delay: NonnegativeAxes
    compensation: CompensationAxes
    preview: bool = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    form: FormAxes = _ALL_FIRST_ORDER
    natural_frequency: OptionalPositiveAxes = _NO_AXES
    damping: OptionalPositiveAxes = _NO_AXES

    def axes(self) -> tuple[RateLoopAxisModel, RateLoopAxisModel, RateLoopAxisModel]:
        """Each axis's model (roll, pitch, yaw) in its form: the one place the per-axis choice is read.

        Raises
        ------
        ValueError
            A parameter the axis's form needs is missing (the loader refuses such files first).
        """
        out: list[RateLoopAxisModel] = []
        for axis, form in zip(("roll", "pitch", "yaw"), self.form.as_tuple(), strict=True):
            missing = self.missing_for(axis)
            if missing:
                raise ValueError(f"rate_loop_model.{missing[0]}.{axis}: needed where form.{axis} is {form}")
            delay = getattr(self.delay, axis)
            if form == "first_order":
                out.append(FirstOrderAxis(getattr(self.gain, axis), delay))
            else:
                out.append(SecondOrderAxis(getattr(self.natural_frequency, axis), getattr(self.damping, axis),
                                           delay))
        return out[0], out[1], out[2]

    def missing_for(self, axis: str) -> tuple[str, ...]:
        """The keys (``gain``, ``natural_frequency``, ``damping``) that ``axis``'s form needs and lacks."""
        needed = ("gain",) if getattr(self.form, axis) == "first_order" else ("natural_frequency", "damping")
        return tuple(k for k in needed if getattr(getattr(self, k), axis) is None)

    @classmethod
    def from_axes(cls, axes: typing.Sequence[RateLoopAxisModel], compensation: CompensationAxes,
                  preview: bool) -> RateLoopModel:
        """The model with these three axis models (roll, pitch, yaw), e.g. from an identification."""
        if len(axes) != 3:
            raise ValueError(f"need 3 axis models, got {len(axes)}")

        def triple(name: str) -> OptionalPositiveAxes:
            return OptionalPositiveAxes(*(getattr(a, name, None) for a in axes))

        return cls(gain=triple("gain"), delay=NonnegativeAxes(*(a.delay for a in axes)),
                   compensation=compensation, preview=preview,
                   form=FormAxes(*(a.form for a in axes)),  # type: ignore[arg-type]
                   natural_frequency=triple("natural_frequency"), damping=triple("damping"))


#: Disturbance rejection in the law, beyond the paper (``controller.disturbance``).
DISTURBANCE_METHODS: tuple[str, ...] = ("none", "extended_observer", "integral")
DisturbanceMethod = Literal["none", "extended_observer", "integral"]


@dataclass(frozen=True)
class DisturbanceConfig:
    """Disturbance rejection per output: ``none`` (the paper's law), ``extended_observer`` or ``integral``.

    ``extended_observer``: the HGO gets a disturbance state per channel (Freidovich and Khalil's
    extended HGO) with its own pole ``observer_pole`` (rad/s) beside the paper's two, and the law
    cancels the estimate. ``integral``: the law adds −``integral_gain``·∫(x̂ − x_ref) dt (1/s³), the
    error from a reference model the controller runs from the commands. Either correction is
    saturated to ``bound`` (rad/s² for roll, pitch, yaw; m/s² for altitude) before the law: the
    anti-peaking bounds cover the new state.
    """

    rates: DisturbanceMethod
    motors: DisturbanceMethod
    observer_pole: Channels
    integral_gain: Channels
    bound: Channels


@dataclass(frozen=True)
class IdentificationConfig:
    """Rate doublets in the hover and the fit of the rate-loop model to them (``companion identify``).

    Per axis a train of ``cycles`` doublets (+``amplitude`` rad/s for ``length`` s, then −amplitude
    for ``length``), back to back, then ``settle`` s of closed-loop hover before the next axis; the
    fit window runs from ``lead`` s before a train to ``settle`` s after it. An amplitude of 0 leaves
    the axis unidentified. Each axis is fitted as first and as second order with a delay and judged
    on held-out doublets (:mod:`companion.core.identification`): a fit is refused when the response
    is too small to tell from the hover, on the edge of [``min_gain``, ``max_gain``] (1/s; ωn in
    rad/s) or of [0, ``max_delay``] (s), when its parameters vary over the held-out groups by more
    than ``max_spread`` (relative) or ``max_delay_spread`` (s), when it predicts the held-out doublets
    no better than the configured model, or when its held-out error exceeds both ``max_error_ratio``
    × the angle's noise in the hover and ``max_unexplained`` × the response (RMS).
    """

    amplitude: NonnegativeAxes
    length: PositiveAxes
    cycles: PositiveAxes
    settle: float = _positive()
    lead: float = _nonnegative()
    min_gain: float = _positive()
    max_gain: float = _positive()
    max_delay: float = _num(gt=0.0, le=1.0)
    max_error_ratio: float = _num(gt=0.0, default=3.0)
    max_unexplained: float = _num(gt=0.0, le=1.0, default=0.35)
    max_spread: float = _num(gt=0.0, default=0.25)
    max_delay_spread: float = _num(gt=0.0, default=0.015)


@dataclass(frozen=True)
class FiniteDifferenceConfig:
    """The ``finite_difference`` law: backward difference, then a first-order low-pass at ``corner`` (rad/s)."""

    corner: float = _positive(default=30.0)


@dataclass(frozen=True)
class SpoolUpConfig:
    """The spool-up between arming and the first airborne phase (PX4's COM_SPOOLUP_TIME, ArduPilot's
    spool-up): the rotors brought open loop to a thrust that leaves the vehicle on the ground, so that
    the takeoff starts from spinning rotors instead of from rest through the motor lag."""

    duration: float = _num(ge=0.0, le=10.0, default=1.0)   # s; 0: none (the takeoff waits from arming)
    thrust: float = _num(gt=0.0, lt=1.0, default=0.8)      # fraction of the hover collective (m·g)
    # read the length from the vehicle (PX4 COM_SPOOLUP_TIME, ArduPilot MOT_SPOOL_TIME) where it can be;
    # ``duration`` where it cannot, or with false
    from_vehicle: bool = True


@dataclass(frozen=True)
class TakeoffConfig:
    """The wait for liftoff after the spool-up (:mod:`companion.core.takeoff`): the z reference and the
    altitude channel's integrating states held, the collective rising open loop from the spool-up's
    ``thrust`` at ``thrust_rate`` up to ``max_thrust`` (fractions of the hover collective m·g) until the
    vehicle has risen ``liftoff_height`` m within ``liftoff_window`` s; after ``timeout`` s without
    liftoff the next phase starts anyway (said). ``timeout`` 0: no wait."""

    liftoff_height: float = _num(gt=0.0, le=1.0, default=0.03)   # m
    liftoff_window: float = _num(gt=0.0, le=2.0, default=0.2)    # s
    thrust_rate: float = _num(gt=0.0, default=0.25)              # per s
    max_thrust: float = _num(ge=1.0, le=2.0, default=1.2)        # fraction of the hover collective
    timeout: float = _num(ge=0.0, le=60.0, default=10.0)         # s


@dataclass(frozen=True)
class LinkConfig:
    """MAVLink ids and timeouts of the companion's link."""

    system_id: int = _num(ge=1, le=255)
    component_id: int = _num(ge=1, le=255)
    vehicle_system_id: int = _num(ge=1, le=255)
    vehicle_component_id: int = _num(ge=1, le=255)
    # auto: LOCAL_POSITION_NED where it comes, else GLOBAL_POSITION_INT (the autopilot dialect's order)
    altitude_source: Literal["auto", "local_position_ned", "altitude", "global_position_int"] = field(
        default=dataclasses.MISSING)  # type: ignore[assignment]
    heartbeat_timeout: float = _positive()
    link_loss_timeout: float = _positive()
    # Hz of fresh attitude under which a flight ends (hold, exit 3) once it lasts 1 s (DESIGN §7)
    min_sample_rate: float = _positive()
    command_timeout: float = _positive()
    command_retries: int = _num(ge=0)


@dataclass(frozen=True)
class ControllerConfig:
    """The companion's controller: reference model, observer, bounds, output and link."""

    loop_rate_hz: float = _positive()
    reference: ReferenceModelConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    observer: ObserverConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    estimate_bounds: EstimateBounds = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    envelope: Envelope = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    output: Literal["rates", "motors"] = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    # the paper's law, or one of the comparison laws of DESIGN §6 (companion.core.laws)
    law: Literal["hgo", "true_rates", "finite_difference", "cascade"] = field(
        default=dataclasses.MISSING)  # type: ignore[assignment]
    rate_loop_model: RateLoopModel = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    identification: IdentificationConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    disturbance: DisturbanceConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    hover_thrust: float = _num(gt=0.0, lt=1.0)
    tilt_compensation: bool = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    # motors output: count the rotors' acceleration reaction (J_z·Ω̇) in the yaw allocation
    rotor_reaction_compensation: bool = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    link: LinkConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    # parameters of the finite_difference law (optional: the default when the key is left out)
    finite_difference: FiniteDifferenceConfig = FiniteDifferenceConfig()  # the loader fills in a missing key
    # the spool-up after arming (optional: the default when the key is left out)
    spoolup: SpoolUpConfig = SpoolUpConfig()
    # the wait for liftoff after it (optional: the default when the key is left out)
    takeoff: TakeoffConfig = TakeoffConfig()


# --------------------------------------------------------------------------- sim


@dataclass(frozen=True)
class AttitudeSensor:
    """Angles in ATTITUDE: Gaussian noise σ (rad), bias (rad), latency (s), dropout probability.

    ``estimate_time_constant`` T (s): 0 gives the true attitude plus that noise; T > 0 (with PX4's
    rate controller) gives the attitude the autopilot integrates from the IMU gyro it flies on, pulled
    toward the truth with time constant T, as an estimator's output is.
    """

    noise_std: float = _nonnegative()
    bias: Axes = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    latency: float = _nonnegative()
    dropout: float = _num(ge=0.0, lt=1.0)
    estimate_time_constant: float = _nonnegative(0.0)


@dataclass(frozen=True)
class GyroSensor:
    """Body rates in ATTITUDE: Gaussian noise σ (rad/s) and bias (rad/s).

    ``flying_noise_std``: σ per axis while the rotors give thrust, as PX4's SIH raises its gyro noise
    once armed (0.14, 0.07, 0.03 rad/s); None keeps ``noise_std`` throughout.
    """

    noise_std: float = _nonnegative()
    bias: Axes = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    flying_noise_std: NonnegativeAxes | None = None


@dataclass(frozen=True)
class AltitudeSensor:
    """Position and altitude messages: noise σ (m), bias (m, up), latency (s), dropout probability."""

    noise_std: float = _nonnegative()
    bias: float = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    latency: float = _nonnegative()
    dropout: float = _num(ge=0.0, lt=1.0)


@dataclass(frozen=True)
class Sensors:
    attitude: AttitudeSensor
    rates: GyroSensor
    altitude: AltitudeSensor


@dataclass(frozen=True)
class DragConfig:
    """Body drag: Eq. 1's F = ½·ρ·S·C·V² along each body axis (C_X for x and y, C_Z for z), plus the
    first-order force −linear·v_air and torque −angular·ω that PX4's SIH applies (both 0 by default).
    ``enabled: false`` switches all of them off."""

    enabled: bool
    air_density: float = _positive()
    area: float = _positive()
    cx: float = _nonnegative()
    cz: float = _nonnegative()
    linear: float = _nonnegative(0.0)    # N·s/m: first-order drag −k·v_air (PX4 SIH's SIH_KDV)
    angular: float = _nonnegative(0.0)   # N·m·s/rad: angular damping −k·ω (SIH_KDW)


@dataclass(frozen=True)
class InitialState:
    """Where the vehicle starts: altitude in metres up (0 = landed) and heading in rad."""

    altitude: float = _nonnegative()
    yaw: float = _num(ge=-math.pi, le=math.pi)


@dataclass(frozen=True)
class PhysicsLimits:
    """Beyond these the simulation terminates with exit status 5."""

    flyaway_distance: float = _positive()
    max_speed: float = _positive()
    max_body_rate: float = _positive()


@dataclass(frozen=True)
class Ekf2Params:
    """The PX4 EKF2 parameters the simulated estimator uses (``sim_bridge.ekf2``); PX4 v1.16 defaults.

    Named as PX4 names them without the ``EKF2_`` prefix, in PX4's units.
    """

    predict_us: int = _num(ge=1000, le=20000, default=10000)   # EKF2_PREDICT_US, µs
    gyr_noise: float = _positive(0.015)        # EKF2_GYR_NOISE, rad/s
    acc_noise: float = _positive(0.35)         # EKF2_ACC_NOISE, m/s²
    gyr_b_noise: float = _nonnegative(0.001)   # EKF2_GYR_B_NOISE, rad/s²
    acc_b_noise: float = _nonnegative(0.003)   # EKF2_ACC_B_NOISE, m/s³
    mag_noise: float = _positive(0.05)         # EKF2_MAG_NOISE, gauss
    mag_e_noise: float = _nonnegative(0.001)   # EKF2_MAG_E_NOISE, gauss/s
    mag_b_noise: float = _nonnegative(0.0001)  # EKF2_MAG_B_NOISE, gauss/s
    mag_gate: float = _positive(3.0)           # EKF2_MAG_GATE, SD
    head_noise: float = _positive(0.3)         # EKF2_HEAD_NOISE, rad
    gps_v_noise: float = _positive(0.3)        # EKF2_GPS_V_NOISE, m/s
    gps_p_noise: float = _positive(0.5)        # EKF2_GPS_P_NOISE, m
    gps_v_gate: float = _positive(5.0)         # EKF2_GPS_V_GATE, SD
    gps_p_gate: float = _positive(5.0)         # EKF2_GPS_P_GATE, SD
    angerr_init: float = _positive(0.1)        # EKF2_ANGERR_INIT, rad
    gbias_init: float = _positive(0.1)         # EKF2_GBIAS_INIT, rad/s
    abias_init: float = _positive(0.2)         # EKF2_ABIAS_INIT, m/s²


@dataclass(frozen=True)
class NavSensors:
    """The simulated sensors that feed the estimator, as PX4 SIH SITL makes them (defaults: PX4 v1.16).

    Accelerometer (sih.cpp): specific force plus Gaussian noise σ ``accel_noise_std`` (m/s²), per axis
    ``accel_flying_noise_std`` while the rotors give thrust. Magnetometer (SensorMagSim): the WMM field
    at the home position (``declination``, ``inclination`` in rad, ``field_strength`` in gauss) in body
    axes plus noise σ ``mag_noise_std`` (gauss) at ``mag_rate_hz``. GNSS (SensorGpsSim): true position
    and velocity plus noise σ ``gnss_position_noise`` (m) and ``gnss_velocity_noise`` (m/s), NED, at
    ``gnss_rate_hz``, reporting the accuracies ``gnss_eph``, ``gnss_epv`` (m) and ``gnss_sacc`` (m/s).
    """

    accel_noise_std: float = _nonnegative(0.1)
    accel_flying_noise_std: tuple[float, ...] = field(default=(0.5, 1.7, 1.4), metadata={"length": 3})
    mag_rate_hz: float = _positive(50.0)
    mag_noise_std: tuple[float, ...] = field(default=(0.02, 0.02, 0.03), metadata={"length": 3})
    # WMM at SIH's default home (SIH_LOC_LAT0 47.397742°, SIH_LOC_LON0 8.545594°), rounded
    declination: float = _num(ge=-math.pi, le=math.pi, default=0.0593)    # rad (3.4°)
    inclination: float = _num(ge=-0.5 * math.pi, le=0.5 * math.pi, default=1.1153)   # rad (63.9°)
    field_strength: float = _positive(0.48)                                # gauss
    gnss_rate_hz: float = _positive(8.0)
    gnss_position_noise: tuple[float, ...] = field(default=(0.2, 0.2, 0.5), metadata={"length": 3})
    gnss_velocity_noise: tuple[float, ...] = field(default=(0.06, 0.077, 0.158), metadata={"length": 3})
    gnss_eph: float = _positive(0.9)
    gnss_epv: float = _positive(1.78)
    gnss_sacc: float = _positive(0.4)


@dataclass(frozen=True)
class EstimatorConfig:
    """The autopilot's attitude estimator whose output ATTITUDE carries (``sim_bridge.ekf2``).

    ``type: ekf2``: PX4 EKF2 fed by SIH's IMU, magnetometer and GNSS; ``sens_mag_rate`` (Hz) is PX4's
    SENS_MAG_RATE, the magnetometer hub's averaging rate. ``ground_time`` (s): how long the
    autopilot sat on the ground, disarmed, before the simulation starts (PX4 boots, aligns and waits for
    its GNSS checks before anyone arms it); the filter is run over that much stationary data first.
    """

    type: Literal["ekf2"]
    ground_time: float = _nonnegative(30.0)
    sens_mag_rate: float = _positive(15.0)     # SENS_MAG_RATE, Hz: vehicle_magnetometer's rate
    ekf2: Ekf2Params = Ekf2Params()
    sensors: NavSensors = NavSensors()


@dataclass(frozen=True)
class SimConfig:
    """The simulator's physics, sensors and environment."""

    physics_rate_hz: float = _positive()
    seed: int = _num(ge=0)
    sensors: Sensors = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    drag: DragConfig = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    wind: tuple[float, ...] = field(default=dataclasses.MISSING,
                                    metadata={"length": 3})  # type: ignore[assignment]
    disturbance_torque: tuple[float, ...] = field(default=dataclasses.MISSING,
                                                  metadata={"length": 3})  # type: ignore[assignment]
    initial: InitialState = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    limits: PhysicsLimits = field(default=dataclasses.MISSING)  # type: ignore[assignment]
    # s: 0 integrates the motor lag exactly; h > 0 integrates it as PX4's SIH does, one forward-Euler
    # step Ω += (h/τ)·(Ω_cmd − Ω) every h seconds with the speeds held in between (a whole number of
    # physics steps; no rotor-acceleration reaction then, which SIH does not model either).
    motor_update_interval: float = _nonnegative(0.0)
    # The hover thrust the autopilot reports (PX4 MPC_THR_HOVER), a tuned parameter of the airframe;
    # None: the physics' exact m·g/(4·b·Ω_max²).
    hover_thrust_param: float | None = _num(gt=0.0, lt=1.0, default=None)
    # The autopilot's attitude estimator (PX4 EKF2 on SIH's sensors); None: ATTITUDE's angles are the
    # (delayed, noisy) truth, or the gyro-integrated estimate of sensors.attitude.estimate_time_constant.
    estimator: EstimatorConfig | None = None


@dataclass(frozen=True)
class Config:
    """A whole configuration; ``source`` names the file each loaded section came from."""

    vehicle: VehicleConfig
    autopilot: AutopilotConfig
    controller: ControllerConfig
    sim: SimConfig
    source: str
    overridden: typing.Mapping[str, str] = field(default_factory=dict)

    def source_of(self, key: str) -> str:
        """Where the value at dotted ``key`` came from: a flag that overrode it, or the file."""
        return self.overridden.get(key, self.source)


_SECTION_TYPES: dict[str, type] = {
    "vehicle": VehicleConfig,
    "autopilot": AutopilotConfig,
    "controller": ControllerConfig,
    "sim": SimConfig,
}


# --------------------------------------------------------------------------- loader

_BROADCAST_NAME_TYPES: tuple[type, ...] = (CompensationAxes, FormAxes)
_BROADCAST_TYPES: tuple[type, ...] = (Axes, Channels, OptionalPositiveAxes)


def _type_name(tp: Any) -> str:
    if tp is float:
        return "a number"
    if tp is int:
        return "an integer"
    if tp is bool:
        return "true or false"
    if typing.get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return str(tp)


def _check_bounds(value: float, meta: typing.Mapping[str, Any], source: str, key: str) -> None:
    for name, test, words in (
        ("gt", lambda v, b: v > b, "greater than"),
        ("ge", lambda v, b: v >= b, "at least"),
        ("lt", lambda v, b: v < b, "less than"),
        ("le", lambda v, b: v <= b, "at most"),
    ):
        bound = meta.get(name)
        if bound is not None and not test(value, bound):
            if name == "gt" and bound == 0:
                raise ConfigError(source, key, f"must be positive, got {value!r}")
            raise ConfigError(source, key, f"must be {words} {bound:g}, got {value!r}")


def _build(tp: Any, raw: Any, source: str, key: str, meta: typing.Mapping[str, Any]) -> Any:
    """Turn the YAML value ``raw`` into a value of type ``tp``, or raise ConfigError."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if raw is None:
            return None
        return _build(args[0], raw, source, key, meta)
    if origin is Literal:
        choices = typing.get_args(tp)
        if raw not in choices:
            raise ConfigError(source, key, f"must be {_type_name(tp)}, got {raw!r}")
        return raw
    if tp is str:
        if not isinstance(raw, str) or not raw:
            raise ConfigError(source, key, f"must be a name, got {raw!r}")
        return raw
    if tp is bool:
        if not isinstance(raw, bool):
            raise ConfigError(source, key, f"must be true or false, got {raw!r}")
        return raw
    if tp is int:
        if isinstance(raw, float) and raw.is_integer():
            raw = int(raw)   # 1e3 is what a person writes for 1000
        if isinstance(raw, bool) or not isinstance(raw, int):
            raise ConfigError(source, key, f"must be an integer, got {raw!r}")
        _check_bounds(raw, meta, source, key)
        return raw
    if tp is float:
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            raise ConfigError(source, key, f"must be a number, got {raw!r}")
        value = float(raw)
        if not math.isfinite(value):
            raise ConfigError(source, key, f"must be a finite number, got {raw!r}")
        _check_bounds(value, meta, source, key)
        return value
    if origin is tuple:
        (item_tp, _ellipsis) = typing.get_args(tp)
        if not isinstance(raw, list):
            raise ConfigError(source, key, f"must be a list, got {raw!r}")
        length = meta.get("length")
        if length is not None and len(raw) != length:
            raise ConfigError(source, key, f"must have {length} entries, got {len(raw)}")
        return tuple(_build(item_tp, item, source, f"{key}[{i}]", {}) for i, item in enumerate(raw))
    if dataclasses.is_dataclass(tp):
        if issubclass(tp, _BROADCAST_TYPES) and isinstance(raw, (int, float)) and not isinstance(raw, bool):
            raw = {f.name: raw for f in dataclasses.fields(tp)}
        if issubclass(tp, _BROADCAST_NAME_TYPES) and isinstance(raw, str):
            raw = {f.name: raw for f in dataclasses.fields(tp)}
        if not isinstance(raw, dict):
            raise ConfigError(source, key, f"must be a mapping, got {raw!r}")
        hints = typing.get_type_hints(tp)
        known = {f.name for f in dataclasses.fields(tp)}
        for name in raw:
            if name not in known:
                raise ConfigError(source, f"{key}.{name}", "unknown key (expected one of "
                                  + ", ".join(sorted(known)) + ")")
        values = {}
        for f in dataclasses.fields(tp):
            sub = f"{key}.{f.name}"
            if f.name not in raw:
                if f.default is not dataclasses.MISSING:
                    values[f.name] = f.default
                    continue
                raise ConfigError(source, sub, "missing key")
            values[f.name] = _build(hints[f.name], raw[f.name], source, sub, f.metadata)
        return tp(**values)
    raise TypeError(f"unsupported schema type {tp!r} at {key}")  # a bug in the schema, not the file


def _check_vehicle(v: VehicleConfig, source: str) -> None:
    if v.omega_min >= v.omega_max:
        raise ConfigError(source, "vehicle.omega_min", f"must be below omega_max ({v.omega_max:g}), "
                          f"got {v.omega_min:g}")
    max_thrust = 4 * v.thrust_coefficient * v.omega_max**2
    if max_thrust <= v.mass * v.gravity:
        raise ConfigError(source, "vehicle.omega_max", f"the rotors cannot lift the vehicle: "
                          f"4·b·omega_max² = {max_thrust:.3g} N <= m·g = {v.mass * v.gravity:.3g} N")


def _check_controller(c: ControllerConfig, source: str) -> None:
    o = c.observer
    # s² + α1·s + α2 is Hurwitz iff both coefficients are positive; the schema already demands
    # that, so this can only fail if the schema is loosened; keep the check where the paper states it.
    if not (o.alpha1 > 0 and o.alpha2 > 0):
        raise ConfigError(source, "controller.observer.alpha1",
                          "s² + alpha1·s + alpha2 must have its roots in the left half plane")
    rc = c.reference
    for ch in ("roll", "pitch", "yaw", "altitude"):
        xi, wn = getattr(rc.damping, ch), getattr(rc.natural_frequency, ch)
        ki = getattr(c.disturbance.integral_gain, ch)
        # s³ + 2ξωn·s² + ωn²·s + K_i (the model-following error with integral action) is Hurwitz iff
        # K_i < 2ξωn·ωn² (Routh)
        if ki >= 2.0 * xi * wn**3:
            raise ConfigError(source, f"controller.disturbance.integral_gain.{ch}",
                              f"must be below 2·ξ·ωn³ = {2.0 * xi * wn**3:.3g} for a stable error loop, got {ki:g}")
    model = c.rate_loop_model
    for axis in ("roll", "pitch", "yaw"):
        missing = model.missing_for(axis)
        if missing:
            raise ConfigError(source, f"controller.rate_loop_model.{missing[0]}.{axis}",
                              f"needed where form.{axis} is {getattr(model.form, axis)}")
    ident, env = c.identification, c.envelope
    if ident.min_gain >= ident.max_gain:
        raise ConfigError(source, "controller.identification.min_gain",
                          f"must be below max_gain ({ident.max_gain:g}), got {ident.min_gain:g}")
    for axis in ("roll", "pitch", "yaw"):
        amp, length = getattr(ident.amplitude, axis), getattr(ident.length, axis)
        cycles = getattr(ident.cycles, axis)
        if cycles != round(cycles):
            raise ConfigError(source, f"controller.identification.cycles.{axis}",
                              f"must be a whole number of doublets, got {cycles:g}")
        if amp > env.max_cmd_rate:
            raise ConfigError(source, f"controller.identification.amplitude.{axis}",
                              f"{amp:g} rad/s is beyond the envelope's max_cmd_rate ({env.max_cmd_rate:g} rad/s)")
        # a doublet tilts the vehicle by at most amplitude·length (the rate loop only lags it)
        if axis != "yaw" and amp * length > env.max_cmd_tilt:
            raise ConfigError(source, f"controller.identification.length.{axis}",
                              f"a doublet of {amp:g} rad/s for {length:g} s tilts up to {amp * length:.3g} rad, "
                              f"beyond the envelope's max_cmd_tilt ({env.max_cmd_tilt:g} rad)")


def _check_sim(s: SimConfig, source: str) -> None:
    if s.physics_rate_hz != int(s.physics_rate_hz):
        raise ConfigError(source, "sim.physics_rate_hz",
                          f"must be a whole number of Hz, got {s.physics_rate_hz:g}")
    if s.estimator is not None and s.sensors.attitude.estimate_time_constant > 0.0:
        raise ConfigError(source, "sim.sensors.attitude.estimate_time_constant",
                          "must be 0 with sim.estimator (the estimator gives the attitude estimate), "
                          f"got {s.sensors.attitude.estimate_time_constant:g}")
    steps = s.motor_update_interval * s.physics_rate_hz
    if s.motor_update_interval > 0.0 and (round(steps) < 1 or abs(steps - round(steps)) > 1e-6):
        raise ConfigError(source, "sim.motor_update_interval",
                          f"must be a whole number of physics steps ({1e3 / s.physics_rate_hz:g} ms), "
                          f"got {s.motor_update_interval:g} s")


def _check_autopilot(a: AutopilotConfig, source: str) -> None:
    if a.rate_loop.type == "second_order" and a.rate_loop.second_order is None:
        raise ConfigError(source, "autopilot.rate_loop.second_order", "missing key (needed where type is "
                          "second_order: natural_frequency, damping, delay per axis)")
    if a.personality == "ardupilot":
        if a.ardupilot is None:
            raise ConfigError(source, "autopilot.ardupilot", "missing key (the ardupilot personality needs "
                              "its boot parameters; copy the section from the bundled profile ardupilot)")
        if a.offboard_loss_action != "hold":
            raise ConfigError(source, "autopilot.offboard_loss_action", "must be 'hold' for ardupilot (after "
                              "GUID_TIMEOUT ArduPilot levels and holds altitude by itself)")
    if a.command_sources is not None and not a.command_sources:
        raise ConfigError(source, "autopilot.command_sources", "must list at least one source, or be null "
                          "(commands from anyone)")


_SECTION_CHECKS = {"vehicle": _check_vehicle, "autopilot": _check_autopilot, "controller": _check_controller,
                   "sim": _check_sim}


def bundled_config_path() -> Path:
    """Path of the bundled configuration (the paper's vehicle, all four sections)."""
    return Path(str(resources.files("companion") / "data" / BUNDLED_CONFIG))


def autopilot_profiles() -> tuple[str, ...]:
    """Names of the bundled autopilot profiles (``data/autopilots/NAME.yaml``), sorted."""
    folder = resources.files("companion") / "data" / AUTOPILOT_PROFILE_DIR
    return tuple(sorted(Path(str(f)).stem for f in folder.iterdir() if str(f).endswith(".yaml")))


def autopilot_profile_path(name: str) -> Path:
    """Path of the bundled autopilot profile ``name`` (it need not exist)."""
    return Path(str(resources.files("companion") / "data" / AUTOPILOT_PROFILE_DIR / f"{name}.yaml"))


#: Bundled files in data/ that are not configurations (every other data/*.yaml is one), by kind.
_BUNDLED_OTHER = {"scenario": ("default_scenario",), "campaign spec": ("campaign_default",)}


def bundled_files() -> dict[str, dict[str, Path]]:
    """Every bundled file a flag takes by name, per kind and name (``companion config list``).

    Returns
    -------
    dict
        ``{"configuration": {"paper_vehicle": Path, "sih_vehicle": Path}, "autopilot profile": {"px4": ...},
        "scenario": {...}, "campaign spec": {...}}``, names sorted.
    """
    data = Path(str(resources.files("companion") / "data"))
    files: dict[str, dict[str, Path]] = {"configuration": {}, **{kind: {} for kind in _BUNDLED_OTHER}}
    for f in sorted(data.glob("*.yaml")):
        kind = next((k for k, names in _BUNDLED_OTHER.items() if f.stem in names), "configuration")
        files[kind][f.stem] = f
    files["autopilot profile"] = {name: autopilot_profile_path(name) for name in autopilot_profiles()}
    return files


def resolve_input_file(value: str | Path, kind: str = "configuration") -> Path:
    """The file a flag names: the path as given, or for a bare name that is no file here the bundled file.

    ``--config sih_vehicle`` reads the bundled ``sih_vehicle.yaml`` unless a file ``sih_vehicle`` exists
    in the current folder (a path, or a name with a suffix, is always a path).

    Parameters
    ----------
    value : str or Path
        What the flag was given.
    kind : str
        Which bundled files a name may mean: a key of :func:`bundled_files`.

    Raises
    ------
    ConfigError
        No such file (naming the bundled files of that kind).
    """
    p = Path(value)
    if p.exists():
        return p
    names = bundled_files()[kind]
    if p.name == str(value) and not p.suffix and p.name in names:
        return names[p.name]
    hint = (f"; the bundled {p.name} is named {p.stem}, without {p.suffix}" if p.name == str(value) and
            p.stem in names else f"; bundled {kind} files by name: {', '.join(names)} (companion config list)")
    raise ConfigError(str(value), "file", "no such file" + hint)


def read_config_tree(path: str | Path | None = None) -> dict[str, Any]:
    """A configuration file as plain data, its ``autopilot: NAME`` reference expanded.

    For tools and tests that write an edited copy of a file (None reads the bundled one; a bundled
    file's name reads it, as :func:`resolve_input_file`).
    """
    file = resolve_input_file(path) if path is not None else bundled_config_path()
    tree = _read_yaml(file, str(file))
    if "autopilot" in tree:
        tree["autopilot"], _ = resolve_autopilot_section(tree["autopilot"], str(file))
    return tree


def resolve_autopilot_section(raw: Any, label: str, key: str = "autopilot") -> tuple[Any, str]:
    """Expand an ``autopilot: NAME`` reference into the bundled profile's section.

    Parameters
    ----------
    raw : object
        The section as written: a mapping (returned as it is) or the name of a bundled profile.
    label : str
        The file (or flag) the section came from, for errors.
    key : str
        The dotted key to name in errors.

    Returns
    -------
    section, origin : mapping or object, str
        The section's content and the file it now comes from.

    Raises
    ------
    ConfigError
        ``raw`` names no bundled profile.
    """
    if not isinstance(raw, str):
        return raw, label
    names = autopilot_profiles()
    if raw not in names:
        raise ConfigError(label, key, f"unknown autopilot profile {raw!r} (expected a mapping or one of "
                          + ", ".join(names) + ")")
    path = autopilot_profile_path(raw)
    data = _read_yaml(path, str(path))
    if set(data) != {"autopilot"}:
        raise ConfigError(str(path), "file", "an autopilot profile holds one section, autopilot")
    return data["autopilot"], str(path)


class NumberLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading numbers as a person writes them: ``1e9``, ``2E-3``, ``+5e3`` are floats.

    PyYAML follows YAML 1.1, whose floats need a dot in the mantissa and a sign in the exponent, so it
    reads ``1e9`` as the string ``'1e9'``; YAML 1.2 (and every other reader) takes it as 1e9. Every YAML
    file the project reads (configuration, scenario, campaign spec, ``--set`` values) goes through it.
    """


# the float rule of YAML 1.2 (the exponent's sign and the mantissa's dot optional); 1.1's others kept
_YAML_FLOAT = re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
    |[-+]?\.[0-9_]+(?:[eE][-+]?[0-9]+)?
    |[-+]?[0-9][0-9_]*(?::[0-5]?[0-9])+\.[0-9_]*
    |[-+]?\.(?:inf|Inf|INF)
    |\.(?:nan|NaN|NAN))$""", re.X)
# a copy of the resolver lists (PyYAML's add_implicit_resolver would append to SafeLoader's own lists)
NumberLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in rules if tag != "tag:yaml.org,2002:float"]
    for first, rules in yaml.SafeLoader.yaml_implicit_resolvers.items()}
NumberLoader.add_implicit_resolver("tag:yaml.org,2002:float", _YAML_FLOAT, list("-+0123456789."))


def parse_yaml(text: str) -> Any:
    """One YAML document from ``text``, numbers read as :class:`NumberLoader` reads them.

    Raises
    ------
    yaml.YAMLError
        Not valid YAML.
    """
    return yaml.load(text, Loader=NumberLoader)   # a SafeLoader: no arbitrary objects


def read_yaml_document(path: Path, label: str) -> Any:
    """Parse one YAML file; unreadable files and invalid YAML raise ConfigError naming ``label``."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(label, "file", "no such file") from None
    except OSError as exc:
        raise ConfigError(label, "file", f"cannot read: {exc.strerror or exc}") from None
    try:
        return parse_yaml(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "file"
        problem = getattr(exc, "problem", None) or "not valid YAML"
        raise ConfigError(label, where, f"not valid YAML: {problem}") from None


def _read_yaml(path: Path, label: str) -> dict[str, Any]:
    data = read_yaml_document(path, label)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(label, "file", "must be a mapping of sections "
                          "(vehicle, autopilot, controller, sim)")
    return data


def parse_override_items(items: typing.Iterable[str], flag: str = "--set") -> dict[str, Any]:
    """``KEY=VALUE`` strings (a repeatable ``--set`` flag) to dotted keys and YAML-parsed values.

    Raises
    ------
    ConfigError
        An item without ``=`` or a key, or a value that is not valid YAML; names ``flag``.
    """
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(flag, item, "expected KEY=VALUE")
        try:
            out[key.strip()] = parse_yaml(value)
        except yaml.YAMLError:
            raise ConfigError(flag, key, f"value {value!r} is not valid YAML") from None
    return out


def _set_dotted(tree: dict[str, Any], dotted: str, value: Any) -> None:
    node = tree
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError("override", dotted, f"{part} is not a mapping")
    node[parts[-1]] = value


def load_config(path: str | Path | None = None, *, sections: typing.Iterable[str] = SECTIONS,
                overrides: typing.Mapping[str, Any] | None = None,
                override_labels: typing.Mapping[str, str] | None = None,
                autopilot_profile: str | None = None, autopilot_profile_label: str = "--autopilot") -> Config:
    """Load and validate a configuration.

    Parameters
    ----------
    path : str or Path, optional
        YAML file to read, or a bundled configuration's name (``sih_vehicle``, see
        :func:`resolve_input_file`). None reads the bundled paper vehicle.
    sections : iterable of str
        The sections this program needs. They are taken from the file when it has them and
        validated strictly; the others (and sections the file leaves out) come from the bundled file.
    overrides : mapping of str to value, optional
        Dotted keys (``controller.loop_rate_hz``) set after reading, as command-line flags do;
        validated like the file's own values.
    override_labels : mapping of str to str, optional
        For an overridden key, what to name in error messages instead of the file (e.g. ``--rate``).
    autopilot_profile : str, optional
        Name of a bundled autopilot profile that replaces the ``autopilot`` section (as
        ``sim-bridge --autopilot NAME``); overrides still apply on top of it.
    autopilot_profile_label : str
        What to name in errors about ``autopilot_profile``.

    Returns
    -------
    Config
        The validated configuration.

    Raises
    ------
    ConfigError
        On any problem, with the file and the key it concerns.
    """
    wanted = list(sections)
    for name in wanted:
        if name not in SECTIONS:
            raise ValueError(f"unknown section {name!r}")
    bundled_path = bundled_config_path()
    bundled = _read_yaml(bundled_path, str(bundled_path))
    if path is not None:
        path = resolve_input_file(path)
    label = str(path) if path is not None else str(bundled_path)
    user = _read_yaml(Path(path), label) if path is not None else bundled
    for name in user:
        if name not in SECTIONS:
            raise ConfigError(label, str(name), "unknown section (expected one of "
                              + ", ".join(SECTIONS) + ")")
    raw: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for name in SECTIONS:
        if name in wanted and name in user:
            raw[name], origin[name] = copy.deepcopy(user[name]), label
        else:
            raw[name], origin[name] = copy.deepcopy(bundled[name]), str(bundled_path)
    if autopilot_profile is not None:
        raw["autopilot"], origin["autopilot"] = autopilot_profile, autopilot_profile_label
    # ``autopilot: NAME`` names a bundled profile: expand it before overrides reach into it
    raw["autopilot"], origin["autopilot"] = resolve_autopilot_section(raw["autopilot"], origin["autopilot"])
    given_labels = override_labels or {}
    labels: dict[str, str] = {}
    for dotted, value in (overrides or {}).items():
        section = dotted.split(".", 1)[0]
        where = given_labels.get(dotted, "override")
        if section not in SECTIONS:
            raise ConfigError(where, dotted, "unknown section (expected one of " + ", ".join(SECTIONS) + ")")
        if section not in wanted:
            raise ConfigError(where, dotted, f"this program does not read the {section} section "
                              "(it reads " + ", ".join(wanted) + ")")
        try:
            _set_dotted(raw, dotted, value)
        except ConfigError as exc:
            raise ConfigError(where, exc.key, exc.problem) from None
        labels[dotted] = where
    if isinstance(raw["autopilot"], str):  # an override named a profile (--set autopilot=NAME)
        where = labels.get("autopilot", origin["autopilot"])
        raw["autopilot"], origin["autopilot"] = resolve_autopilot_section(raw["autopilot"], where)
    built: dict[str, Any] = {}
    for name in SECTIONS:
        source = origin[name]
        try:
            built[name] = _build(_SECTION_TYPES[name], raw[name], source, name, {})
            check = _SECTION_CHECKS.get(name)
            if check is not None:
                check(built[name], source)
        except ConfigError as exc:
            flag = _override_label(exc.key, labels)
            if flag is not None:  # the bad value came from a flag, not from the file
                raise ConfigError(flag, exc.key, exc.problem) from None
            raise
    return Config(source=label, overridden=labels, **built)


def _override_label(key: str, labels: typing.Mapping[str, str]) -> str | None:
    """The flag to blame for an error at dotted ``key``, or None when the file is to blame.

    An override is to blame when it set ``key`` itself, a mapping that holds ``key``
    (``--set controller.observer={epsilon: 0}``), or a key below ``key`` that it created on its way
    (``--set controller.observr.epsilon=0.1`` makes the unknown key ``controller.observr``).
    """
    for dotted, flag in labels.items():
        if key == dotted or key.startswith((dotted + ".", dotted + "[")) or dotted.startswith(key + "."):
            return flag
    return None


def to_dict(config: Any) -> Any:
    """Plain-data (JSON/YAML-ready) form of a configuration or one of its sections."""
    return dataclasses.asdict(config)
