"""PX4-like mode, arming and failsafe logic of the simulated autopilot (pure, simulation time).

This module is the autopilot's brain without its body: it decides which mode the vehicle is in,
whether it is armed, which setpoints are valid and fresh, and when a failsafe fires. It has no
sockets, clocks or files; every call carries the simulation time ``t`` (s) explicitly, so the same
object runs under the real-time clock, in lockstep and inside a unit test.

What the vehicle should do is read from :attr:`Autopilot.demand` (one of :class:`Demand`), together
with :attr:`Autopilot.rate_setpoint`, :attr:`Autopilot.thrust_setpoint` and
:attr:`Autopilot.motor_setpoint`; :attr:`Autopilot.demand_version` increases whenever any of these
change, so that an adapter can re-command the vehicle only on a change (commanding *hold* again
would re-capture the altitude to hold).

Rules (DESIGN §3, PX4 semantics):

- The vehicle boots disarmed in AUTO.LOITER (hold): PX4 without a manual control input has nothing
  to fly in MANUAL, so requests for MANUAL are denied and arming happens in hold or offboard. A
  vehicle configured to start in the air boots armed in hold instead (:meth:`Autopilot.start_in_air`).
- OFFBOARD is entered only while the newest valid setpoint is younger than
  ``offboard_loss_timeout`` (PX4 COM_OF_LOSS_T); one fresh setpoint is enough.
- In OFFBOARD the newest setpoint kind is flown. Rates: the last rate setpoint is flown until
  ``offboard_loss_timeout`` without setpoints, then ``offboard_loss_action`` (hold or land). Motors:
  never held open-loop, after ``motor_setpoint_timeout`` without one the stabilizer holds at once.
- Disarming in the air is refused unless forced (param2 = 21196). In AUTO.LAND the vehicle disarms
  itself ``land_disarm_delay`` after touchdown (PX4 COM_DISARM_LAND).
- A setpoint that is NaN, infinite or out of range is rejected and counted, never flown. Rates are
  limited to the rate loop's ``max_rate`` per axis (as PX4's rate controller saturates); a rate beyond
  :data:`RATE_REJECT_FACTOR` times that limit is taken as garbage (degrees sent as radians) and
  rejected. Thrust and motor commands must lie in [0, 1].
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence
from dataclasses import dataclass

from companion.config import AutopilotConfig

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
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_MODE_FLAG_SAFETY_ARMED = 128

#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air (PX4 and ArduPilot).
FORCE_DISARM_MAGIC = 21196

#: Tolerance on the [0, 1] range of thrust and motor commands (float32 rounding of the wire).
RANGE_TOLERANCE = 1e-6

#: Rates beyond this multiple of ``rate_loop.max_rate`` are rejected rather than limited.
RATE_REJECT_FACTOR = 2.0

# MAV_LANDED_STATE values for EXTENDED_SYS_STATE.
LANDED_STATE_ON_GROUND = 1
LANDED_STATE_IN_AIR = 2
LANDED_STATE_LANDING = 4


class Mode(enum.Enum):
    """PX4 flight modes the simulator knows: value = (name, main_mode, sub_mode)."""

    MANUAL = ("MANUAL", 1, 0)
    OFFBOARD = ("OFFBOARD", 6, 0)
    LOITER = ("AUTO.LOITER", 4, 3)
    LAND = ("AUTO.LAND", 4, 6)

    @property
    def label(self) -> str:
        """The PX4 name used in STATUSTEXT and the truth log (``AUTO.LOITER`` …)."""
        return self.value[0]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode: ``(main_mode << 16) | (sub_mode << 24)``."""
        return (self.value[1] << 16) | (self.value[2] << 24)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> Mode | None:
        """The mode for a PX4 (main, sub) pair, or None if the simulator does not fly it.

        A sub mode of 0 with main mode AUTO is PX4's "AUTO" without a sub mode, not supported here.
        """
        for mode in cls:
            if mode.value[1] == main and (mode.value[2] == sub or main != 4):
                return mode
        return None


#: Names the truth log may carry in its ``mode`` column (PX4 personality).
MODE_NAMES: tuple[str, ...] = tuple(m.label for m in Mode)


class Demand(enum.Enum):
    """What the vehicle is to do now."""

    IDLE = "idle"        # disarmed, motors stopped
    RATES = "rates"      # fly rate_setpoint + thrust_setpoint with the inner rate loop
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


class Autopilot:
    """Mode, arming and failsafe state machine in simulation time.

    Parameters
    ----------
    config : AutopilotConfig
        The ``autopilot`` section: timeouts (s), failsafe action, land speed, rate limits.

    Notes
    -----
    Messages meant for STATUSTEXT accumulate in :attr:`messages` as ``(severity, text)`` pairs; the
    adapter sends and clears them.
    """

    def __init__(self, config: AutopilotConfig) -> None:
        self.config = config
        self.armed = False
        self.mode = Mode.LOITER
        self.demand = Demand.IDLE
        self.demand_version = 0
        self.rate_setpoint: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self.thrust_setpoint = 0.0
        self.motor_setpoint: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.last_setpoint_kind: Demand | None = None
        self.last_rate_t = -math.inf
        self.last_motor_t = -math.inf
        self.touchdown_t: float | None = None
        self.counters = Counters()
        self.messages: list[tuple[int, str]] = []
        max_rate = config.rate_loop.max_rate
        self._max_rate = (max_rate.roll, max_rate.pitch, max_rate.yaw)

    def start_in_air(self, t: float) -> None:
        """Boot armed in AUTO.LOITER: a vehicle configured to start in the air holds itself."""
        self.armed = True
        self.mode = Mode.LOITER
        self.messages.append((SEVERITY_INFO, "Started in the air: armed, AUTO.LOITER"))
        self._refresh_demand(t, force=True)

    # ------------------------------------------------------------------ status

    @property
    def mode_name(self) -> str:
        """PX4 name of the current mode, as the truth log writes it."""
        return self.mode.label

    def base_mode(self, lockstep: bool = False) -> int:
        """HEARTBEAT base_mode: CUSTOM_MODE_ENABLED, SAFETY_ARMED when armed, HIL_ENABLED in lockstep."""
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.armed:
            mode |= MAV_MODE_FLAG_SAFETY_ARMED
        if lockstep:
            mode |= MAV_MODE_FLAG_HIL_ENABLED
        return mode

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode of the current mode."""
        return self.mode.custom_mode

    def landed_state(self, landed: bool) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE: on ground, landing (AUTO.LAND) or in air."""
        if landed:
            return LANDED_STATE_ON_GROUND
        if self.mode is Mode.LAND and self.armed:
            return LANDED_STATE_LANDING
        return LANDED_STATE_IN_AIR

    def newest_setpoint_t(self) -> float:
        """Simulation time (s) of the newest valid setpoint of either kind (−inf if none yet)."""
        return max(self.last_rate_t, self.last_motor_t)

    def setpoint_stream_alive(self, t: float) -> bool:
        """True while the newest valid setpoint is younger than ``offboard_loss_timeout``."""
        return t - self.newest_setpoint_t() < self.config.offboard_loss_timeout

    # ------------------------------------------------------------------ setpoints

    def on_rate_setpoint(self, t: float, rates: Sequence[float], thrust: float) -> bool:
        """Take a body-rate setpoint (SET_ATTITUDE_TARGET, type_mask 128).

        Parameters
        ----------
        t : float
            Simulation time of arrival, s.
        rates : sequence of 3 float
            Body rates p, q, r in rad/s (FRD).
        thrust : float
            Collective thrust, fraction 0..1 of 4·b·Ω_max².

        Returns
        -------
        bool
            False if the setpoint was rejected (and counted) as non-finite or out of range.
        """
        values = [float(v) for v in rates]
        thrust = float(thrust)
        if len(values) != 3 or not all(math.isfinite(v) for v in values) or not math.isfinite(thrust):
            return self._reject(f"non-finite rate setpoint {values} thrust {thrust}")
        if not -RANGE_TOLERANCE <= thrust <= 1.0 + RANGE_TOLERANCE:
            return self._reject(f"thrust {thrust:g} outside 0..1")
        limited = []
        for v, lim in zip(values, self._max_rate, strict=True):
            if abs(v) > RATE_REJECT_FACTOR * lim:
                return self._reject(f"rate {v:g} rad/s beyond {RATE_REJECT_FACTOR:g} x max_rate {lim:g}")
            limited.append(min(max(v, -lim), lim))
        self.counters.rate_setpoints += 1
        self.last_rate_t = t
        self.rate_setpoint = (limited[0], limited[1], limited[2])
        self.thrust_setpoint = min(max(thrust, 0.0), 1.0)
        self.last_setpoint_kind = Demand.RATES
        if self.armed and self.mode is Mode.OFFBOARD:
            self._set_demand(Demand.RATES)
        return True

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
        if self.armed and self.mode is Mode.OFFBOARD:
            self._set_demand(Demand.MOTORS)
        return True

    def _reject(self, why: str) -> bool:
        self.counters.rejected_setpoints += 1
        # Say so once in a while, not at the setpoint rate.
        n = self.counters.rejected_setpoints
        if n & (n - 1) == 0:
            self.messages.append((SEVERITY_WARNING, f"Setpoint rejected ({n} so far): {why}"[:50]))
        return False

    # ------------------------------------------------------------------ commands

    def arm_disarm(self, t: float, arm: bool, *, force: bool, landed: bool) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM (400); returns a MAV_RESULT.

        Parameters
        ----------
        t : float
            Simulation time, s.
        arm : bool
            True to arm (param1 = 1), False to disarm.
        force : bool
            param2 == 21196: disarm even in the air.
        landed : bool
            Whether the vehicle is on the ground now.
        """
        if arm:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            if self.mode is Mode.LAND:
                self.messages.append((SEVERITY_CRITICAL, "Arming denied: switch out of AUTO.LAND"))
                return MAV_RESULT_DENIED
            if self.mode is Mode.OFFBOARD and not self.setpoint_stream_alive(t):
                self.messages.append((SEVERITY_CRITICAL, "Arming denied: no offboard setpoints"))
                return MAV_RESULT_DENIED
            self.armed = True
            self.touchdown_t = None
            self.messages.append((SEVERITY_INFO, f"Armed in {self.mode.label}"))
            self._refresh_demand(t)
            return MAV_RESULT_ACCEPTED
        if not self.armed:
            return MAV_RESULT_ACCEPTED
        if not landed and not force:
            self.messages.append((SEVERITY_CRITICAL, "Disarming denied: not landed"))
            return MAV_RESULT_DENIED
        self._disarm("Disarmed" if landed else "Disarmed in the air (forced)")
        return MAV_RESULT_ACCEPTED

    def set_mode(self, t: float, base_mode: int, main_mode: int, sub_mode: int) -> int:
        """MAV_CMD_DO_SET_MODE (176) with PX4 custom modes; returns a MAV_RESULT.

        Parameters
        ----------
        t : float
            Simulation time, s.
        base_mode : int
            param1; must have MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (the armed bit is ignored).
        main_mode, sub_mode : int
            param2 and param3, PX4's main and sub mode.
        """
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        mode = Mode.from_px4(main_mode, sub_mode)
        if mode is None:
            return MAV_RESULT_UNSUPPORTED
        if mode is Mode.MANUAL:
            self.messages.append((SEVERITY_CRITICAL, "MANUAL denied: no manual control input"))
            return MAV_RESULT_DENIED
        if mode is Mode.OFFBOARD and not self.setpoint_stream_alive(t):
            self.messages.append((SEVERITY_CRITICAL, "OFFBOARD denied: no fresh setpoint"))
            return MAV_RESULT_TEMPORARILY_REJECTED
        if mode is Mode.LAND and not self.armed:
            self.messages.append((SEVERITY_CRITICAL, "AUTO.LAND denied: disarmed"))
            return MAV_RESULT_DENIED
        self._switch(t, mode, f"Mode {mode.label}")
        return MAV_RESULT_ACCEPTED

    def land(self, t: float) -> int:
        """MAV_CMD_NAV_LAND (21): switch to AUTO.LAND; returns a MAV_RESULT (DENIED while disarmed)."""
        return self.set_mode(t, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 6)

    # ------------------------------------------------------------------ time

    def next_deadline(self) -> float | None:
        """Simulation time (s) of the next event :meth:`update` could act on, or None.

        An adapter advancing the physics in chunks stops there so that failsafes and auto-disarm
        happen on time to one physics step.
        """
        if not self.armed:
            return None
        if self.mode is Mode.OFFBOARD:
            if self.demand is Demand.MOTORS:
                return self.last_motor_t + self.config.motor_setpoint_timeout
            return self.newest_setpoint_t() + self.config.offboard_loss_timeout
        if self.mode is Mode.LAND and self.touchdown_t is not None:
            return self.touchdown_t + self.config.land_disarm_delay
        return None

    def update(self, t: float, landed: bool) -> None:
        """Run the failsafe and auto-disarm checks at simulation time ``t`` (s).

        ``landed`` is the vehicle's ground-contact state now.
        """
        cfg = self.config
        if not self.armed:
            return
        if self.mode is Mode.OFFBOARD:
            if self.demand is Demand.MOTORS and t - self.last_motor_t >= cfg.motor_setpoint_timeout - 1e-9:
                self.counters.failsafes += 1
                self._switch(t, Mode.LOITER, f"Failsafe: no motor setpoint {cfg.motor_setpoint_timeout:g} s, "
                             "AUTO.LOITER", SEVERITY_CRITICAL)
            elif t - self.newest_setpoint_t() >= cfg.offboard_loss_timeout - 1e-9:
                self.counters.failsafes += 1
                target = Mode.LAND if cfg.offboard_loss_action == "land" else Mode.LOITER
                self._switch(t, target, f"Failsafe: offboard lost {cfg.offboard_loss_timeout:g} s, "
                             f"{target.label}", SEVERITY_CRITICAL)
        if self.mode is Mode.LAND:
            if not landed:
                self.touchdown_t = None
            elif self.touchdown_t is None:
                self.touchdown_t = t
                self.messages.append((SEVERITY_INFO, "Landing detected"))
            elif t - self.touchdown_t >= cfg.land_disarm_delay - 1e-9:
                self.counters.auto_disarms += 1
                self._disarm("Disarmed by landing")

    # ------------------------------------------------------------------ internals

    def _switch(self, t: float, mode: Mode, text: str, severity: int = SEVERITY_INFO) -> None:
        changed = mode is not self.mode
        self.mode = mode
        self.touchdown_t = None
        if changed:
            self.messages.append((severity, text[:50]))
        self._refresh_demand(t, force=changed)

    def _disarm(self, text: str) -> None:
        self.armed = False
        self.touchdown_t = None
        self.messages.append((SEVERITY_INFO, text))
        self._set_demand(Demand.IDLE)

    def _refresh_demand(self, t: float, force: bool = False) -> None:
        if not self.armed:
            demand = Demand.IDLE
        elif self.mode is Mode.OFFBOARD:
            demand = self.last_setpoint_kind or Demand.HOLD
        elif self.mode is Mode.LAND:
            demand = Demand.LAND
        else:
            demand = Demand.HOLD
        self._set_demand(demand, force=force)
        if demand is Demand.MOTORS:
            # A motor setpoint already too old is not flown even once: the stabilizer holds at once.
            self.update(t, landed=False)

    def _set_demand(self, demand: Demand, force: bool = False) -> None:
        # Setpoint demands change with every new setpoint; hold and land only on a transition.
        if force or demand is not self.demand or demand in (Demand.RATES, Demand.MOTORS):
            self.demand = demand
            self.demand_version += 1
