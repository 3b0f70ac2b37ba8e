"""The simulated autopilot's brain behind one interface, and the parts every personality shares.

An autopilot *personality* is one module (:mod:`sim_bridge.px4`, :mod:`sim_bridge.ardupilot`) with a
subclass of :class:`Autopilot`: its modes and how HEARTBEAT encodes them, its mode-change and arming
rules, what it does when setpoints stop, how it reads SET_ATTITUDE_TARGET's thrust, its parameters,
and which telemetry it has. :func:`create_autopilot` picks the class that ``autopilot.personality``
names; a third personality is one new module registered in :data:`PERSONALITIES`.

Everything here is pure: no sockets, clocks or files, and no pymavlink. Every call carries the
simulation time ``t`` (s), so the same object runs under the real-time clock, in lockstep and inside a
unit test. What the vehicle should do is read from :attr:`Autopilot.demand` (a :class:`Demand`) with
:attr:`Autopilot.rate_setpoint`, :attr:`Autopilot.thrust_setpoint`, :meth:`Autopilot.thrust_law` and
:attr:`Autopilot.motor_setpoint`; :attr:`Autopilot.demand_version` increases whenever any of them
changes, so that an adapter re-commands the vehicle only on a change (commanding *hold* again would
re-capture the altitude to hold).

Shared rules (DESIGN §3):

- A setpoint that is NaN or infinite is rejected and counted, never flown; each personality adds its
  own range rules (:meth:`Autopilot.check_rate_setpoint`). Motor commands must lie in [0, 1]. Rates are
  limited to the rate loop's ``max_rate`` per axis; a rate beyond :data:`RATE_REJECT_FACTOR` times that
  limit is taken as garbage (degrees sent as radians) and rejected.
- Motor commands (HIL_ACTUATOR_CONTROLS) are never held open-loop: after ``motor_setpoint_timeout``
  without one the vehicle's own stabilizer holds at once.
- Disarming in the air is refused unless forced (param2 = 21196, both autopilots); in the landing mode
  the vehicle disarms itself ``land_disarm_delay`` after touchdown.
- A restart (:meth:`Autopilot.reboot`) is a boot: disarmed, the boot mode, setpoints forgotten;
  parameters are kept (they live in the autopilot's storage).
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from companion.config import AutopilotConfig, VehicleConfig

# MAV_RESULT values (common.xml), kept here so that this module needs no pymavlink.
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

# MAV_SEVERITY values for STATUSTEXT.
SEVERITY_CRITICAL = 2
SEVERITY_WARNING = 4
SEVERITY_NOTICE = 5
SEVERITY_INFO = 6

# base_mode flags (MAV_MODE_FLAG).
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_GUIDED_ENABLED = 8
MAV_MODE_FLAG_STABILIZE_ENABLED = 16
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_MODE_FLAG_MANUAL_INPUT_ENABLED = 64
MAV_MODE_FLAG_SAFETY_ARMED = 128

# MAV_STATE for HEARTBEAT system_status.
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4

# MAV_PARAM_TYPE values for PARAM_VALUE.
PARAM_INT8 = 2
PARAM_INT16 = 4
PARAM_INT32 = 6
PARAM_REAL32 = 9
_INT_RANGES = {PARAM_INT8: (-128, 127), PARAM_INT16: (-32768, 32767), PARAM_INT32: (-2**31, 2**31 - 1)}

#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air (PX4 and ArduPilot).
FORCE_DISARM_MAGIC = 21196
#: param6 of MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN that forces a restart (REBOOT_SHUTDOWN_CONDITIONS_FORCE).
FORCE_REBOOT_MAGIC = 20190226

#: Tolerance on the [0, 1] range of thrust and motor commands (float32 rounding of the wire).
RANGE_TOLERANCE = 1e-6

#: Rates beyond this multiple of ``rate_loop.max_rate`` are rejected rather than limited.
RATE_REJECT_FACTOR = 2.0

# MAV_LANDED_STATE values for EXTENDED_SYS_STATE.
LANDED_STATE_ON_GROUND = 1
LANDED_STATE_IN_AIR = 2
LANDED_STATE_LANDING = 4

# Message ids the personalities speak of (common.xml).
MSG_LOCAL_POSITION_NED = 32
MSG_GLOBAL_POSITION_INT = 33
MSG_ALTITUDE = 141

# SET_ATTITUDE_TARGET type_mask bits.
TYPE_MASK_IGNORE_ROLL_RATE = 0b0000_0001
TYPE_MASK_IGNORE_PITCH_RATE = 0b0000_0010
TYPE_MASK_IGNORE_YAW_RATE = 0b0000_0100
TYPE_MASK_IGNORE_RATES = 0b0000_0111
TYPE_MASK_IGNORE_THRUST = 0b0100_0000
TYPE_MASK_IGNORE_ATTITUDE = 0b1000_0000


class Demand(enum.Enum):
    """What the vehicle is to do now."""

    IDLE = "idle"        # disarmed, motors stopped
    RATES = "rates"      # fly rate_setpoint + thrust (thrust_law) with the inner rate loop
    MOTORS = "motors"    # motor_setpoint straight to the motors
    HOLD = "hold"        # own stabilizer: level, hold altitude and heading
    LAND = "land"        # own stabilizer: descend at land_speed


@dataclass
class Counters:
    """What the autopilot counted; all start at zero."""

    rate_setpoints: int = 0
    motor_setpoints: int = 0
    rejected_setpoints: int = 0
    failsafes: int = 0
    auto_disarms: int = 0
    reboots: int = 0


@dataclass(frozen=True)
class Airframe:
    """What an autopilot knows of its airframe.

    Attributes
    ----------
    max_thrust : float
        Collective thrust at full throttle, N (4·b·Ω_max²).
    gravity : float
        m/s².
    hover_thrust : float
        Fraction of ``max_thrust`` that hovers, m·g / (4·b·Ω_max²) (PX4 MPC_THR_HOVER, ArduPilot
        MOT_THST_HOVER once learned).
    """

    max_thrust: float
    gravity: float
    hover_thrust: float

    @classmethod
    def of(cls, vehicle: VehicleConfig) -> Airframe:
        """The airframe of a ``vehicle`` section."""
        max_thrust = 4.0 * vehicle.thrust_coefficient * vehicle.omega_max ** 2
        return cls(max_thrust=max_thrust, gravity=vehicle.gravity,
                   hover_thrust=vehicle.mass * vehicle.gravity / max_thrust)


class ThrustLaw(abc.ABC):
    """Collective thrust computed by the autopilot every physics step from the vehicle's state.

    PX4 flies SET_ATTITUDE_TARGET's thrust as it is (no law: thrust t means t·4·b·Ω_max²); ArduPilot
    reads it as a climb rate or boosts it by 1/cos(tilt) (:mod:`sim_bridge.ardupilot`). The vehicle
    calls :meth:`start` when a new law takes over and :meth:`thrust` every physics step.
    """

    @abc.abstractmethod
    def start(self, physics: Any) -> None:
        """A new law takes over: capture what it holds (altitude target) from the vehicle now."""

    @abc.abstractmethod
    def thrust(self, physics: Any) -> float:
        """Collective thrust for this physics step, N."""


# --------------------------------------------------------------------------- parameters


@dataclass
class Param:
    """One autopilot parameter.

    Attributes
    ----------
    name : str
        Up to 16 characters, as PARAM_VALUE carries it.
    kind : int
        MAV_PARAM_TYPE (INT8, INT16, INT32 or REAL32); integers travel as their float value
        (MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT).
    value : float
        Current value (an integer for integer kinds).
    read_only : bool
        A PARAM_SET is answered with the value in force.
    minimum, maximum : float, optional
        Values outside are refused (answered with the value in force).
    """

    name: str
    kind: int
    value: float
    read_only: bool = False
    minimum: float | None = None
    maximum: float | None = None


class ParameterTable:
    """The parameters an autopilot offers over PARAM_REQUEST_READ / _LIST and PARAM_SET."""

    def __init__(self, params: Sequence[Param]) -> None:
        self._params = list(params)
        self._index = {p.name: i for i, p in enumerate(self._params)}
        self.on_change: Callable[[str, float], None] | None = None

    def __len__(self) -> int:
        return len(self._params)

    def __contains__(self, name: str) -> bool:
        return name in self._index

    def names(self) -> list[str]:
        return [p.name for p in self._params]

    def index(self, name: str) -> int | None:
        """Index of ``name``, or None if there is no such parameter."""
        return self._index.get(name)

    def at(self, index: int) -> Param:
        return self._params[index]

    def __getitem__(self, name: str) -> float:
        return self._params[self._index[name]].value

    def set(self, name: str, value: float) -> bool:
        """PARAM_SET: store ``value`` if the parameter exists, is writable and the value is sane.

        Integer parameters take the value truncated to an integer (as a C cast does) and must fit
        their type. Returns True if the value was stored; the caller answers with the value in force
        either way.
        """
        i = self._index.get(name)
        if i is None:
            return False
        p = self._params[i]
        if p.read_only or not math.isfinite(value):
            return False
        if p.kind in _INT_RANGES:
            lo, hi = _INT_RANGES[p.kind]
            value = float(math.trunc(value))
            if not lo <= value <= hi:
                return False
        if (p.minimum is not None and value < p.minimum) or (p.maximum is not None and value > p.maximum):
            return False
        p.value = value
        if self.on_change is not None:
            self.on_change(name, value)
        return True


# --------------------------------------------------------------------------- the interface


class Autopilot(abc.ABC):
    """Mode, arming and failsafe state machine of one autopilot personality, in simulation time.

    Parameters
    ----------
    config : AutopilotConfig
        The ``autopilot`` section.
    airframe : Airframe
        Thrust scale and hover thrust of the vehicle it flies.

    Notes
    -----
    Messages meant for STATUSTEXT accumulate in :attr:`messages` as ``(severity, text)`` pairs; the
    adapter sends and clears them.
    """

    #: ``autopilot.personality`` value this class plays.
    personality: ClassVar[str]
    #: HEARTBEAT autopilot (MAV_AUTOPILOT) and type (MAV_TYPE, quadrotor 2).
    mav_autopilot: ClassVar[int]
    mav_type: ClassVar[int] = 2
    #: AUTOPILOT_VERSION flight_sw_version: major << 24 | minor << 16 | patch << 8 | type (255 release).
    flight_sw_version: ClassVar[int]
    #: Names the truth log may carry in its ``mode`` column.
    mode_names: ClassVar[tuple[str, ...]]
    #: Whether SET_MODE (#11) is answered with a COMMAND_ACK for command 11 (ArduPilot does).
    acknowledges_set_mode: ClassVar[bool] = False
    #: Whether the autopilot streams ODOMETRY (#331) with its estimate's reset counter (PX4 does).
    sends_odometry: ClassVar[bool] = True

    def __init__(self, config: AutopilotConfig, airframe: Airframe) -> None:
        self.config = config
        self.airframe = airframe
        self.counters = Counters()
        self.messages: list[tuple[int, str]] = []
        max_rate = config.rate_loop.max_rate
        self._max_rate = (max_rate.roll, max_rate.pitch, max_rate.yaw)
        self.params = ParameterTable(self._parameters())
        self.demand_version = 0
        self._boot()

    def _boot(self) -> None:
        self.armed = False
        self.mode: Any = self.boot_mode()
        self.demand = Demand.IDLE
        self.demand_version += 1
        self.rate_setpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.thrust_setpoint = 0.0
        self.motor_setpoint: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.last_setpoint_kind: Demand | None = None
        self.last_rate_t = -math.inf
        self.last_motor_t = -math.inf
        self.touchdown_t: float | None = None

    # ------------------------------------------------------------------ personality hooks

    @abc.abstractmethod
    def boot_mode(self) -> Any:
        """The mode the vehicle boots in."""

    @abc.abstractmethod
    def _parameters(self) -> list[Param]:
        """The personality's parameters with their boot values."""

    @abc.abstractmethod
    def in_control_mode(self) -> bool:
        """Whether the current mode flies external setpoints (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS)."""

    @abc.abstractmethod
    def in_landing_mode(self) -> bool:
        """Whether the current mode lands the vehicle (and disarms it after touchdown)."""

    @abc.abstractmethod
    def command(self, t: float, command_id: int, params: Sequence[float], landed: bool) -> int | None:
        """A COMMAND_LONG the personality handles (arming, modes, landing); its MAV_RESULT, or None if
        the command is not one of the personality's (the simulator then tries its own)."""

    @abc.abstractmethod
    def set_mode_message(self, t: float, base_mode: int, custom_mode: int) -> int:
        """The SET_MODE message (#11): base_mode and custom_mode as HEARTBEAT encodes them; a
        MAV_RESULT (ArduPilot acknowledges it, PX4 does not)."""

    @abc.abstractmethod
    def on_attitude_target(self, t: float, type_mask: int, rates: Sequence[float], thrust: float) -> bool:
        """SET_ATTITUDE_TARGET by the personality's type_mask rules; False if not flown (counted)."""

    @abc.abstractmethod
    def update(self, t: float, landed: bool) -> None:
        """Failsafe and auto-disarm checks at simulation time ``t`` (s); ``landed``: on the ground now."""

    @abc.abstractmethod
    def next_deadline(self) -> float | None:
        """Simulation time (s) of the next event :meth:`update` could act on, or None.

        An adapter advancing the physics in chunks stops there so that failsafes and auto-disarm
        happen on time to one physics step.
        """

    def thrust_law(self) -> ThrustLaw | None:
        """How the vehicle turns :attr:`thrust_setpoint` into thrust, or None for thrust t meaning
        t·4·b·Ω_max² (PX4). The same object is returned while it stays in force."""
        return None

    def position_messages(self) -> frozenset[int]:
        """The position messages this vehicle has (LOCAL_POSITION_NED, ALTITUDE, GLOBAL_POSITION_INT)."""
        return frozenset({MSG_LOCAL_POSITION_NED, MSG_ALTITUDE, MSG_GLOBAL_POSITION_INT})

    def has_position_fix(self) -> bool:
        """Whether the vehicle knows where it is (lat/lon in GLOBAL_POSITION_INT, a home position)."""
        return True

    def altitude_resolution(self) -> tuple[float, float]:
        """(altitude, climb-rate) quantization of GLOBAL_POSITION_INT, m and m/s (0 = as encoded)."""
        return (0.0, 0.0)

    def base_mode(self, lockstep: bool = False) -> int:
        """HEARTBEAT base_mode: CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, HIL_ENABLED in lockstep."""
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            mode |= MAV_MODE_FLAG_SAFETY_ARMED
        if lockstep:
            mode |= MAV_MODE_FLAG_HIL_ENABLED
        return mode

    def system_status(self) -> int:
        """HEARTBEAT system_status (MAV_STATE): ACTIVE armed, STANDBY disarmed."""
        return MAV_STATE_ACTIVE if self.armed else MAV_STATE_STANDBY

    # ------------------------------------------------------------------ status

    @property
    def mode_name(self) -> str:
        """The personality's name of the current mode, as the truth log writes it."""
        return self.mode.label

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode of the current mode."""
        return self.mode.custom_mode

    def landed_state(self, landed: bool) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE: on ground, landing or in air."""
        if landed:
            return LANDED_STATE_ON_GROUND
        if self.in_landing_mode() and self.armed:
            return LANDED_STATE_LANDING
        return LANDED_STATE_IN_AIR

    def newest_setpoint_t(self) -> float:
        """Simulation time (s) of the newest valid setpoint of either kind (−inf if none yet)."""
        return max(self.last_rate_t, self.last_motor_t)

    # ------------------------------------------------------------------ setpoints

    def check_rate_setpoint(self, rates: Sequence[float], thrust: float) -> tuple[float, str | None]:
        """The thrust to fly for a rate setpoint, or a reason to reject it (finite values assumed).

        The default (PX4): thrust must lie in [0, 1].
        """
        if not -RANGE_TOLERANCE <= thrust <= 1.0 + RANGE_TOLERANCE:
            return thrust, f"thrust {thrust:g} outside 0..1"
        return min(max(thrust, 0.0), 1.0), None

    def on_rate_setpoint(self, t: float, rates: Sequence[float], thrust: float) -> bool:
        """Take a body-rate setpoint (SET_ATTITUDE_TARGET, type_mask 128).

        Parameters
        ----------
        t : float
            Simulation time of arrival, s.
        rates : sequence of 3 float
            Body rates p, q, r in rad/s (FRD).
        thrust : float
            SET_ATTITUDE_TARGET's thrust field (its meaning is the personality's).

        Returns
        -------
        bool
            False if the setpoint was rejected (and counted).
        """
        screened = self.screen_rate_setpoint(rates, thrust)
        if screened is None:
            return False
        self.take_rate_setpoint(t, *screened)
        return True

    def screen_rate_setpoint(self, rates: Sequence[float], thrust: float
                             ) -> tuple[tuple[float, float, float], float] | None:
        """The rates clipped to ``max_rate`` (rad/s) and the thrust to fly, or None when the setpoint is
        rejected (counted): non-finite, a thrust the personality refuses, a rate beyond
        ``RATE_REJECT_FACTOR`` × ``max_rate``."""
        values = [float(v) for v in rates]
        thrust = float(thrust)
        if len(values) != 3 or not all(math.isfinite(v) for v in values) or not math.isfinite(thrust):
            self._reject(f"non-finite rate setpoint {values} thrust {thrust}")
            return None
        thrust, why = self.check_rate_setpoint(values, thrust)
        if why is not None:
            self._reject(why)
            return None
        limited = []
        for v, lim in zip(values, self._max_rate, strict=True):
            if abs(v) > RATE_REJECT_FACTOR * lim:
                self._reject(f"rate {v:g} rad/s beyond {RATE_REJECT_FACTOR:g} x max_rate {lim:g}")
                return None
            limited.append(min(max(v, -lim), lim))
        return (limited[0], limited[1], limited[2]), thrust

    def take_rate_setpoint(self, t: float, rates: tuple[float, float, float], thrust: float) -> None:
        """Fly a screened rate setpoint (:meth:`screen_rate_setpoint`) from simulation time ``t`` (s)."""
        self.counters.rate_setpoints += 1
        self.last_rate_t = t
        self.rate_setpoint = rates
        self.thrust_setpoint = thrust
        self.last_setpoint_kind = Demand.RATES
        self._new_thrust_setpoint(thrust)
        if self.armed and self.in_control_mode():
            self._set_demand(Demand.RATES)

    def _new_thrust_setpoint(self, thrust: float) -> None:
        """A rate setpoint with this thrust was taken (a personality with a thrust law updates it)."""
        return None

    def on_motor_setpoint(self, t: float, controls: Sequence[float]) -> bool:
        """Take a motor setpoint (HIL_ACTUATOR_CONTROLS controls[0..3], rotor order 1–4, 0..1).

        Returns False if it was rejected (and counted) as non-finite or outside [0, 1].
        """
        values = [float(v) for v in controls]
        if len(values) != 4 or not all(math.isfinite(v) for v in values):
            return self._reject(f"non-finite motor setpoint {values}")
        if not all(-RANGE_TOLERANCE <= v <= 1.0 + RANGE_TOLERANCE for v in values):
            return self._reject(f"motor setpoint {values} outside 0..1")
        self.counters.motor_setpoints += 1
        self.last_motor_t = t
        c = [min(max(v, 0.0), 1.0) for v in values]
        self.motor_setpoint = (c[0], c[1], c[2], c[3])
        self.last_setpoint_kind = Demand.MOTORS
        if self.armed and self.in_control_mode():
            self._set_demand(Demand.MOTORS)
        return True

    def _reject(self, why: str) -> bool:
        self.counters.rejected_setpoints += 1
        # Say so once in a while, not at the setpoint rate.
        n = self.counters.rejected_setpoints
        if n & (n - 1) == 0:
            self.messages.append((SEVERITY_WARNING, f"Setpoint rejected ({n} so far): {why}"[:50]))
        return False

    def count_rejected(self) -> None:
        """A setpoint the adapter refused before it got here (an unsupported type_mask): counted."""
        self.counters.rejected_setpoints += 1

    # ------------------------------------------------------------------ restart

    def reboot(self, t: float) -> None:
        """Restart: disarmed, the boot mode, setpoints forgotten; parameters and counters kept."""
        self.counters.reboots += 1
        self.messages.clear()
        self._boot()
        self.messages.append((SEVERITY_INFO, f"Rebooted: disarmed, {self.mode.label}"))

    def start_in_air(self, t: float) -> None:
        """Boot armed, holding: a vehicle configured to start in the air holds itself."""
        self.armed = True
        self.messages.append((SEVERITY_INFO, f"Started in the air: armed, {self.mode.label}"))
        self._refresh_demand(t, force=True)

    # ------------------------------------------------------------------ shared mechanics

    def _arm(self, t: float) -> None:
        self.armed = True
        self.touchdown_t = None
        self.messages.append((SEVERITY_INFO, f"Armed in {self.mode.label}"))
        self._refresh_demand(t)

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.touchdown_t = None
        self.messages.append((SEVERITY_INFO, text))
        self._set_demand(Demand.IDLE)

    def _switch(self, t: float, mode: Any, text: str, severity: int = SEVERITY_INFO) -> None:
        changed = mode is not self.mode
        self.mode = mode
        self.touchdown_t = None
        if changed:
            self.messages.append((severity, text[:50]))
        self._refresh_demand(t, force=changed)

    def _landing_update(self, t: float, landed: bool) -> None:
        """In the landing mode: auto-disarm ``land_disarm_delay`` after touchdown (a bounce restarts it)."""
        if not (self.armed and self.in_landing_mode()):
            return
        if not landed:
            self.touchdown_t = None
        elif self.touchdown_t is None:
            self.touchdown_t = t
            self.messages.append((SEVERITY_INFO, "Landing detected"))
        elif t - self.touchdown_t >= self.land_disarm_delay() - 1e-9:
            self.counters.auto_disarms += 1
            self._disarm("Disarmed by landing")

    def land_disarm_delay(self) -> float:
        """Seconds on the ground in the landing mode before the vehicle disarms itself."""
        return self.config.land_disarm_delay

    def _landing_deadline(self) -> float | None:
        if self.armed and self.in_landing_mode() and self.touchdown_t is not None:
            return self.touchdown_t + self.land_disarm_delay()
        return None

    @abc.abstractmethod
    def _mode_demand(self) -> Demand:
        """What the vehicle does while armed in the current mode, setpoints aside."""

    def _refresh_demand(self, t: float, force: bool = False) -> None:
        if not self.armed:
            demand = Demand.IDLE
        elif self.in_control_mode():
            demand = self._control_demand(t)
        else:
            demand = self._mode_demand()
        self._set_demand(demand, force=force)
        if demand is Demand.MOTORS:
            # A motor setpoint already too old is not flown even once: the stabilizer holds at once.
            self.update(t, landed=False)

    def _control_demand(self, t: float) -> Demand:
        """Demand on entering (or arming in) the control mode: the newest setpoint kind, else hold."""
        return self.last_setpoint_kind or Demand.HOLD

    def _set_demand(self, demand: Demand, force: bool = False) -> None:
        # Setpoint demands change with every new setpoint; hold and land only on a transition.
        if force or demand is not self.demand or demand in (Demand.RATES, Demand.MOTORS):
            self.demand = demand
            self.demand_version += 1


#: Personality name -> module:class, imported on demand (a third autopilot is one more entry).
PERSONALITIES: dict[str, str] = {
    "px4": "sim_bridge.px4:Px4Autopilot",
    "ardupilot": "sim_bridge.ardupilot:ArduCopterAutopilot",
}


def autopilot_class(personality: str) -> type[Autopilot]:
    """The :class:`Autopilot` subclass that plays ``personality``.

    Raises
    ------
    KeyError
        No personality of that name.
    """
    import importlib

    module, _, name = PERSONALITIES[personality].partition(":")
    cls: type[Autopilot] = getattr(importlib.import_module(module), name)
    return cls


def create_autopilot(config: AutopilotConfig, vehicle: VehicleConfig,
                     hover_thrust: float | None = None) -> Autopilot:
    """The autopilot ``config.personality`` names, flying ``vehicle``.

    ``hover_thrust`` (fraction of full thrust) is what the autopilot believes hovers, if not the
    vehicle's exact m·g / (4·b·Ω_max²).
    """
    airframe = Airframe.of(vehicle)
    if hover_thrust is not None:
        airframe = dataclasses.replace(airframe, hover_thrust=float(hover_thrust))
    return autopilot_class(config.personality)(config, airframe)
