"""The ArduPilot Copter personality of the simulated autopilot (DESIGN §5, ArduCopter master of 2025).

- HEARTBEAT autopilot ARDUPILOTMEGA (3), type QUADROTOR; custom_mode is the Copter mode number
  (:class:`CopterMode`). Mode change by MAV_CMD_DO_SET_MODE (param1 with the custom-mode flag, param2
  the number) or SET_MODE; a change that cannot happen is FAILED, as ArduPilot answers it.
- It boots disarmed in STABILIZE. Without GPS (``autopilot.ardupilot.gps: false``, DESIGN §5's SITL)
  GUIDED, LOITER and RTL need a position and are refused. STABILIZE and ALT_HOLD hold level attitude
  and altitude (there are no sticks here: as a pilot's sticks held centred), LAND lands and disarms
  itself ``land_disarm_delay`` after touchdown (its land detector), LAND and RTL cannot be armed in.
- SET_ATTITUDE_TARGET is obeyed only in GUIDED and GUIDED_NOGPS; setpoints in other modes are dropped
  (ArduPilot does not keep them). type_mask 128 (attitude ignored) with all three body rates is rate
  control; some rates ignored but not all is ill-defined (the vehicle levels and holds altitude);
  ignoring thrust is refused; attitude setpoints are not flown here (rejected, counted).
- Thrust: a climb-rate demand (0.5 = hold altitude; above it up to WPNAV_SPEED_UP, below it down to
  WPNAV_SPEED_DN) flown by ArduPilot's vertical controller with MOT_THST_HOVER as its feed-forward,
  unless GUID_OPTIONS has bit 3 (8): then collective thrust 0..1. Either is divided by cos(tilt)
  unless ATC_ANGLE_BOOST = 0 (AC_AttitudeControl_Multi::get_throttle_boosted).
- GUID_TIMEOUT (``autopilot.offboard_loss_timeout``, default 3 s): the last body rates are flown until
  it passes without a setpoint, then the vehicle levels and holds altitude by itself, still in the
  same mode and silently (ArduPilot sends no message); the next setpoint takes over again.
- Arming (400): refused in LAND and RTL; with ARMING_CHECK having bit 0 (all) or bit 6 (RC) set, the
  pre-arm check "PreArm: RC not found" refuses it (there is no RC receiver here), unless forced (param2
  2989). A plain disarm is refused (FAILED) until landed; forced (param2 21196) it disarms. After
  DISARM_DELAY seconds armed on the ground outside LAND it disarms itself, as ArduPilot's auto-disarm.
- Parameters: GUID_OPTIONS, GUID_TIMEOUT, ATC_ANGLE_BOOST, MOT_THST_HOVER, ARMING_CHECK, DISARM_DELAY,
  WPNAV_SPEED_UP, WPNAV_SPEED_DN (cm/s), LAND_SPEED (cm/s, read-only), SIM_MOTOR_SP (1: this vehicle
  takes HIL_ACTUATOR_CONTROLS, which a real ArduPilot does not), MOT_SPOOL_TIME (s), SCHED_LOOP_RATE
  (Hz, read-only); they keep their values over a restart.
- The late liftoff (DESIGN §5): armed on the ground, the motors give nothing for ArduCopter's arming
  delay (``autopilot.ardupilot.arming_delay``, 2 s), then the thrust limit rises to full over
  MOT_SPOOL_TIME (:meth:`ArduCopterAutopilot.spool_limit`), whatever thrust is commanded.
- A rate setpoint is flown from ArduCopter's next main loop (SCHED_LOOP_RATE, 400 Hz).
- Without GPS the altitude is only in GLOBAL_POSITION_INT: relative_alt in mm quantized to 1 cm, vz in
  cm/s; lat/lon are 0 and there is no LOCAL_POSITION_NED, ALTITUDE or HOME_POSITION.
- Body rates fly through ArduCopter's attitude-target path (``autopilot.ardupilot.attitude_control``,
  :mod:`sim_bridge.ardupilot_attitude`: input shaping, angle P, feed-forward, the wander of the tilt
  estimate it flies on) in front of ``autopilot.rate_loop``, the rate controller alone; the bundled
  profile is calibrated so that from the angles it answers as DESIGN §5's GUIDED_NOGPS figures
  (benchmarks/ardupilot_angle_path.py). Without ``attitude_control`` the rate loop is the whole path.

Simplifications, stated: no position loop anywhere (LOITER and the hold level and hold altitude and
heading but drift), RTL with GPS lands where it is, throttle is linear in thrust (no MOT_THST_EXPO),
the angle boost uses the measured tilt where ArduPilot uses its target's, and the vertical controller is
a P on altitude and a PI on climb rate (autopilot.stabilizer gains) rather than ArduPilot's shaped
position-velocity-acceleration cascade.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Sequence
from typing import Any

from companion.config import AutopilotConfig
from sim_bridge.autopilot import (
    FORCE_DISARM_MAGIC,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_MODE_FLAG_GUIDED_ENABLED,
    MAV_MODE_FLAG_HIL_ENABLED,
    MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    MAV_MODE_FLAG_SAFETY_ARMED,
    MAV_MODE_FLAG_STABILIZE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_RESULT_UNSUPPORTED,
    MSG_GLOBAL_POSITION_INT,
    MSG_LOCAL_POSITION_NED,
    PARAM_INT8,
    PARAM_INT16,
    PARAM_INT32,
    PARAM_REAL32,
    SEVERITY_CRITICAL,
    SEVERITY_WARNING,
    TYPE_MASK_IGNORE_ATTITUDE,
    TYPE_MASK_IGNORE_RATES,
    TYPE_MASK_IGNORE_THRUST,
    Airframe,
    Autopilot,
    Demand,
    Param,
    ThrustLaw,
)

#: MAV_AUTOPILOT_ARDUPILOTMEGA.
MAV_AUTOPILOT_ARDUPILOTMEGA = 3

CMD_NAV_LAND = 21
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400

#: param2 of MAV_CMD_COMPONENT_ARM_DISARM that arms without the pre-arm checks (ArduPilot).
FORCE_ARM_MAGIC = 2989
#: GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate.
GUID_OPTIONS_THRUST_AS_THRUST = 8
#: ARMING_CHECK bits that include the RC checks: 1 (all) and 64 (RC channels).
ARMING_CHECK_ALL = 1
ARMING_CHECK_RC = 64


class CopterMode(enum.Enum):
    """ArduCopter flight modes the simulator knows: value = (name, mode number)."""

    STABILIZE = ("STABILIZE", 0)
    ALT_HOLD = ("ALT_HOLD", 2)
    GUIDED = ("GUIDED", 4)
    LOITER = ("LOITER", 5)
    RTL = ("RTL", 6)
    LAND = ("LAND", 9)
    GUIDED_NOGPS = ("GUIDED_NOGPS", 20)

    @property
    def label(self) -> str:
        """ArduPilot's name of the mode (truth log, STATUSTEXT)."""
        return self.value[0]

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT custom_mode: the mode number."""
        return self.value[1]

    @classmethod
    def from_number(cls, number: int) -> CopterMode | None:
        for mode in cls:
            if mode.value[1] == number:
                return mode
        return None


MODE_NAMES: tuple[str, ...] = tuple(m.label for m in CopterMode)
_GUIDED = (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS)
_NEEDS_POSITION = (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL)
_NOT_ARMABLE = (CopterMode.LAND, CopterMode.RTL)


def angle_boost(qx: float, qy: float) -> float:
    """ArduPilot's throttle factor for tilt: clamp(10·cos θ_tilt, 0, 1) / clamp(cos θ_tilt, 0.1, 1).

    ``qx, qy`` are the attitude quaternion's x and y parts (cos θ_tilt = 1 − 2(qx² + qy²) = cos φ·cos θ).
    It is 1/cos(tilt) up to 84°, then fades to 0 (thrust on its back would push the vehicle down).
    """
    cos_tilt = 1.0 - 2.0 * (qx * qx + qy * qy)
    inverted = min(max(10.0 * cos_tilt, 0.0), 1.0)
    return inverted / min(max(cos_tilt, 0.1), 1.0)


def _at_once(t: float) -> float:
    return 1.0


class CollectiveThrust(ThrustLaw):
    """GUID_OPTIONS bit 3: thrust t ∈ 0..1 is collective t·4·b·Ω_max², times :func:`angle_boost`, at most
    the spool-up's limit ``spool(t)`` (a fraction 0..1 of full thrust) allows."""

    def __init__(self, airframe: Airframe, boost: bool, spool: Callable[[float], float] = _at_once) -> None:
        self.max_thrust = airframe.max_thrust
        self.boost = boost
        self.spool = spool
        self.fraction = 0.0

    def start(self, physics: Any) -> None:
        pass

    def thrust(self, physics: Any) -> float:
        f = self.fraction * self.max_thrust
        if self.boost:
            f *= angle_boost(physics.qx, physics.qy)
        return min(f, self.max_thrust * self.spool(physics.t))


class ClimbRateThrust(ThrustLaw):
    """GUID_OPTIONS bit 3 clear: SET_ATTITUDE_TARGET's thrust is a climb-rate demand.

    The demanded climb rate (m/s, up) is shaped by a first-order lag of rate ``climb_rate_gain`` and
    integrated into an altitude target; the climb-rate setpoint is the shaped demand plus
    ``altitude_gain`` × the altitude error, and a PI on the climb-rate error (``climb_rate_gain``,
    ``climb_rate_integral``) gives the upward acceleration a. The thrust fraction is
    MOT_THST_HOVER·(1 + a/g), times :func:`angle_boost` when ATC_ANGLE_BOOST is on. On the ground with
    no positive demand the thrust is zero (ArduPilot's ground handling) and the targets follow the
    vehicle; so they do while the motors spool up on the ground (``spool(t)`` < 1, a fraction of full
    thrust), which then give at most the hover thrust.
    """

    def __init__(self, airframe: Airframe, config: AutopilotConfig, hover: float, boost: bool,
                 spool: Callable[[float], float] = _at_once) -> None:
        self.max_thrust = airframe.max_thrust
        self.spool = spool
        self.g = airframe.gravity
        self.gains = config.stabilizer
        self.hover = hover
        self.boost = boost
        self.climb_demand = 0.0      # m/s up, as the setpoint asks
        self.climb_shaped = 0.0
        self.altitude_target = 0.0
        self.integral = 0.0

    def start(self, physics: Any) -> None:
        self.altitude_target = -physics.z
        self.climb_shaped = -physics.vz
        self.integral = 0.0

    def thrust(self, physics: Any) -> float:
        h, climb, dt = -physics.z, -physics.vz, physics.dt
        if physics.contact and self.climb_demand <= 0.0:
            self.altitude_target, self.climb_shaped, self.integral = h, 0.0, 0.0
            return 0.0
        limit = self.spool(physics.t)
        if physics.contact and limit < 1.0:
            # spooling up on the ground: the vertical controller is relaxed (its targets follow the
            # vehicle, no integral) until the throttle is unlimited; the motors give what they may
            self.altitude_target, self.climb_shaped, self.integral = h, 0.0, 0.0
            return min(self.hover * self.max_thrust, self.max_thrust * limit)
        s = self.gains
        self.climb_shaped += s.climb_rate_gain * (self.climb_demand - self.climb_shaped) * dt
        self.altitude_target += self.climb_shaped * dt
        e = self.climb_shaped + s.altitude_gain * (self.altitude_target - h) - climb
        self.integral = min(max(self.integral + s.climb_rate_integral * e * dt, -self.g), self.g)
        a_up = s.climb_rate_gain * e + self.integral
        f = self.hover * max(1.0 + a_up / self.g, 0.0) * self.max_thrust
        if self.boost:
            f *= angle_boost(physics.qx, physics.qy)
        return min(f, self.max_thrust * self.spool(physics.t))


class ArduCopterAutopilot(Autopilot):
    """ArduPilot Copter as seen from a companion flying GUIDED_NOGPS (see the module docstring)."""

    personality = "ardupilot"
    mav_autopilot = MAV_AUTOPILOT_ARDUPILOTMEGA
    #: "4.6.0" official.
    flight_sw_version = (4 << 24) | (6 << 16) | (0 << 8) | 255
    mode_names = MODE_NAMES
    acknowledges_set_mode = True
    # ArduCopter reads ODOMETRY (visual odometry) but does not stream it: SET_MESSAGE_INTERVAL is DENIED
    sends_odometry = False

    def __init__(self, config: AutopilotConfig, airframe: Airframe) -> None:
        if config.ardupilot is None:
            raise ValueError("the ardupilot personality needs the autopilot.ardupilot section")
        self.ap = config.ardupilot
        self._law: ThrustLaw | None = None
        self._law_key: tuple[bool, bool] | None = None
        self._ground_since: float | None = None
        self._loop_period = 1.0 / self.ap.sched_loop_rate if self.ap.sched_loop_rate > 0 else 0.0
        self._pending: tuple[float, tuple[float, float, float], float] | None = None
        self._spool_start: float | None = None
        super().__init__(config, airframe)

    def _boot(self) -> None:
        super()._boot()
        self._law = None
        self._law_key = None
        self._ground_since = None
        self._pending = None
        self._spool_start = None

    def boot_mode(self) -> CopterMode:
        return CopterMode.STABILIZE

    def _parameters(self) -> list[Param]:
        a, c = self.ap, self.config
        hover = self.airframe.hover_thrust if a.mot_thst_hover is None else a.mot_thst_hover
        return [
            Param("GUID_OPTIONS", PARAM_INT32, float(a.guid_options), minimum=0),
            Param("GUID_TIMEOUT", PARAM_REAL32, c.offboard_loss_timeout, minimum=0.05, maximum=60.0),
            Param("ATC_ANGLE_BOOST", PARAM_INT8, float(a.atc_angle_boost), minimum=0, maximum=1),
            Param("MOT_THST_HOVER", PARAM_REAL32, hover, minimum=0.05, maximum=0.95),
            Param("ARMING_CHECK", PARAM_INT32, float(a.arming_check), minimum=0),
            Param("DISARM_DELAY", PARAM_INT8, float(a.disarm_delay), minimum=0),
            Param("WPNAV_SPEED_UP", PARAM_REAL32, a.climb_rate_up * 100.0, minimum=10.0, maximum=1000.0),
            Param("WPNAV_SPEED_DN", PARAM_REAL32, a.climb_rate_down * 100.0, minimum=10.0, maximum=500.0),
            Param("LAND_SPEED", PARAM_INT16, float(round(c.land_speed * 100.0)), read_only=True),
            Param("SIM_MOTOR_SP", PARAM_INT8, 1.0, read_only=True),
            Param("MOT_SPOOL_TIME", PARAM_REAL32, a.mot_spool_time, minimum=0.0, maximum=2.0),
            Param("SCHED_LOOP_RATE", PARAM_INT16, float(round(a.sched_loop_rate)), read_only=True),
        ]

    # ------------------------------------------------------------------ status

    def in_control_mode(self) -> bool:
        return self.mode in _GUIDED

    def in_landing_mode(self) -> bool:
        return self.mode is CopterMode.LAND or (self.mode is CopterMode.RTL and self.ap.gps)

    def _mode_demand(self) -> Demand:
        return Demand.LAND if self.in_landing_mode() else Demand.HOLD

    def _control_demand(self, t: float) -> Demand:
        # Guided starts by holding what the vehicle does (ArduPilot's angle_control_start); setpoints
        # sent before the mode change were not kept.
        return Demand.HOLD

    def base_mode(self, lockstep: bool = False) -> int:
        """ArduPilot's base_mode: custom mode, stabilize and manual-input flags always, guided in
        GUIDED/LOITER/RTL, armed; plus HIL_ENABLED in lockstep (ours)."""
        mode = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MAV_MODE_FLAG_STABILIZE_ENABLED | MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in (CopterMode.GUIDED, CopterMode.LOITER, CopterMode.RTL):
            mode |= MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            mode |= MAV_MODE_FLAG_SAFETY_ARMED
        if lockstep:
            mode |= MAV_MODE_FLAG_HIL_ENABLED
        return mode

    def position_messages(self) -> frozenset[int]:
        if self.ap.gps:
            return frozenset({MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT})
        return frozenset({MSG_GLOBAL_POSITION_INT})

    def has_position_fix(self) -> bool:
        return self.ap.gps

    def altitude_resolution(self) -> tuple[float, float]:
        return (0.01, 0.01)

    @property
    def guid_timeout(self) -> float:
        """GUID_TIMEOUT in force, s."""
        return self.params["GUID_TIMEOUT"]

    # ------------------------------------------------------------------ setpoints

    def check_rate_setpoint(self, rates: Sequence[float], thrust: float) -> tuple[float, str | None]:
        # ArduPilot constrains the thrust field rather than refusing it: 0..1 as a climb rate, −1..1
        # as thrust (this airframe has no reverse thrust, so 0..1 either way).
        return min(max(thrust, 0.0), 1.0), None

    def on_attitude_target(self, t: float, type_mask: int, rates: Sequence[float], thrust: float) -> bool:
        if not self.in_control_mode():
            return False   # ArduPilot drops SET_ATTITUDE_TARGET outside the guided modes
        if type_mask & TYPE_MASK_IGNORE_THRUST or not type_mask & TYPE_MASK_IGNORE_ATTITUDE:
            # Ignoring thrust is refused; attitude setpoints are not flown by this simulator.
            self.count_rejected()
            return False
        ignored = type_mask & TYPE_MASK_IGNORE_RATES
        if ignored == TYPE_MASK_IGNORE_RATES:
            rates = (0.0, 0.0, 0.0)   # neither attitude nor rates: hold the attitude (zero rates)
        elif ignored:
            # Some rates but not all: ill-defined, ArduPilot re-initialises guided (level, hold).
            self.count_rejected()
            if self.armed:
                self._set_demand(Demand.HOLD, force=True)
            return False
        return self.on_rate_setpoint(t, rates, thrust)

    def on_rate_setpoint(self, t: float, rates: Sequence[float], thrust: float) -> bool:
        """A screened rate setpoint is flown from ArduCopter's next loop (SCHED_LOOP_RATE): its loop is not
        in step with the companion's, so a setpoint arriving between two loops waits for the second
        (the newest one waiting is flown)."""
        screened = self.screen_rate_setpoint(rates, thrust)
        if screened is None:
            return False
        period = self._loop_period
        if period > 0.0:
            t_loop = math.ceil(t / period - 1e-9) * period
            if t_loop > t + 1e-9:
                self._pending = (t_loop, *screened)
                return True
        self._pending = None
        self.take_rate_setpoint(t, *screened)
        return True

    def spool_limit(self, t: float) -> float:
        """The largest thrust (a fraction 0..1 of full thrust) the motors give at simulation time ``t`` (s).

        After arming on the ground the motors give nothing while ArduCopter's arming delay keeps the
        interlock off (motors_output); then the throttle limit rises from 0 to full over MOT_SPOOL_TIME
        (AP_MotorsMulticopter::output_logic, SPOOLING_UP) and is lifted. ArduCopter's spin-up to ground
        idle before that ramp is taken as done within the arming delay: the recorded SITL lifts off
        2.54-2.56 s after arming, which both in series (2.0 + 0.5 + the ramp) would not allow
        (docs/simulator.md).
        """
        start = self._spool_start
        if start is None:
            return 1.0
        spool = self.params["MOT_SPOOL_TIME"]
        if spool <= 0.0:
            return 1.0 if t >= start else 0.0
        return min(max((t - start) / spool, 0.0), 1.0)

    def on_motor_setpoint(self, t: float, controls: Sequence[float]) -> bool:
        if not self.in_control_mode():
            return False
        return super().on_motor_setpoint(t, controls)

    def _new_thrust_setpoint(self, thrust: float) -> None:
        p = self.params
        as_thrust = bool(int(p["GUID_OPTIONS"]) & GUID_OPTIONS_THRUST_AS_THRUST)
        boost = p["ATC_ANGLE_BOOST"] != 0
        key = (as_thrust, boost)
        if key != self._law_key or self._law is None:
            self._law_key = key
            self._law = (CollectiveThrust(self.airframe, boost, self.spool_limit) if as_thrust
                         else ClimbRateThrust(self.airframe, self.config, p["MOT_THST_HOVER"], boost,
                                              self.spool_limit))
        law = self._law
        if isinstance(law, CollectiveThrust):
            law.fraction = thrust
        else:
            assert isinstance(law, ClimbRateThrust)
            law.hover = p["MOT_THST_HOVER"]
            law.climb_demand = self.climb_rate_of(thrust)

    def climb_rate_of(self, thrust: float) -> float:
        """The climb rate (m/s, up) a thrust field asks for: 0.5 holds, 1 climbs at WPNAV_SPEED_UP,
        0 descends at WPNAV_SPEED_DN (as ArduCopter's GCS_Mavlink.cpp converts it)."""
        p = self.params
        if thrust == 0.5:
            return 0.0
        if thrust > 0.5:
            return (thrust - 0.5) * 2.0 * p["WPNAV_SPEED_UP"] / 100.0
        return -(0.5 - thrust) * 2.0 * p["WPNAV_SPEED_DN"] / 100.0

    def thrust_law(self) -> ThrustLaw | None:
        return self._law

    # ------------------------------------------------------------------ commands

    def command(self, t: float, command_id: int, params: Sequence[float], landed: bool) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        if command_id == CMD_COMPONENT_ARM_DISARM:
            return self.arm_disarm(t, p[0], p[1], landed)
        if command_id == CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and math.isfinite(p[1])):
                return MAV_RESULT_FAILED
            return self.set_mode_message(t, int(p[0]), int(p[1]))
        if command_id == CMD_NAV_LAND:
            return self._change_mode(t, CopterMode.LAND)
        return None

    def arm_disarm(self, t: float, action: float, magic: float, landed: bool) -> int:
        """MAV_CMD_COMPONENT_ARM_DISARM: ``action`` param1 (1 arm, 0 disarm), ``magic`` param2
        (2989 arms without pre-arm checks, 21196 disarms in the air); returns a MAV_RESULT."""
        forced = round(magic) if math.isfinite(magic) else 0
        if action == 1.0:
            if self.armed:
                return MAV_RESULT_ACCEPTED
            if self.mode in _NOT_ARMABLE:
                self.messages.append((SEVERITY_CRITICAL, f"Arm: {self.mode.label} mode not armable"))
                return MAV_RESULT_FAILED
            checks = int(self.params["ARMING_CHECK"])
            if forced != FORCE_ARM_MAGIC and checks & (ARMING_CHECK_ALL | ARMING_CHECK_RC):
                self.messages.append((SEVERITY_CRITICAL, "PreArm: RC not found"))
                return MAV_RESULT_FAILED
            self._arm(t)
            self._ground_since = t if landed else None
            # ArduCopter's arming delay, then the spool-up (motors_output, AP_MotorsMulticopter::output_logic)
            self._spool_start = t + self.ap.arming_delay if landed else None
            return MAV_RESULT_ACCEPTED
        if action == 0.0:
            if not self.armed:
                return MAV_RESULT_ACCEPTED
            if not landed and forced != FORCE_DISARM_MAGIC:
                return MAV_RESULT_FAILED   # ArduPilot refuses a plain disarm until it has landed
            self._disarm("Disarming motors")
            return MAV_RESULT_ACCEPTED
        return MAV_RESULT_UNSUPPORTED

    def set_mode_message(self, t: float, base_mode: int, custom_mode: int) -> int:
        if not base_mode & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return MAV_RESULT_UNSUPPORTED
        mode = CopterMode.from_number(custom_mode)
        if mode is None:
            self.messages.append((SEVERITY_WARNING, f"Mode change to {custom_mode} failed: no such mode"))
            return MAV_RESULT_FAILED
        return self._change_mode(t, mode)

    def _change_mode(self, t: float, mode: CopterMode) -> int:
        if mode in _NEEDS_POSITION and not self.ap.gps:
            self.messages.append((SEVERITY_WARNING, f"Mode change to {mode.label} failed: requires position"))
            return MAV_RESULT_FAILED
        if mode is not self.mode and mode in _GUIDED:
            self._law, self._law_key = None, None   # guided starts afresh
        self._switch(t, mode, mode.label)
        return MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------------ time

    def next_deadline(self) -> float | None:
        deadlines = [] if self._pending is None else [self._pending[0]]
        if not self.armed:
            return deadlines[0] if deadlines else None
        if self.in_control_mode():
            if self.demand is Demand.MOTORS:
                deadlines.append(self.last_motor_t + self.config.motor_setpoint_timeout)
            elif self.demand is Demand.RATES:
                deadlines.append(self.last_rate_t + self.guid_timeout)
        landing = self._landing_deadline()
        if landing is not None:
            deadlines.append(landing)
        delay = self.params["DISARM_DELAY"]
        if self._ground_since is not None and delay > 0 and not self.in_landing_mode():
            deadlines.append(self._ground_since + delay)
        return min(deadlines) if deadlines else None

    def update(self, t: float, landed: bool) -> None:
        pending = self._pending
        if pending is not None and t >= pending[0] - 1e-9:
            self._pending = None
            self.take_rate_setpoint(pending[0], pending[1], pending[2])
        if not self.armed:
            self._ground_since = None
            return
        if self.in_control_mode():
            if self.demand is Demand.MOTORS and t - self.last_motor_t >= self.config.motor_setpoint_timeout - 1e-9:
                self.counters.failsafes += 1
                self.messages.append((SEVERITY_CRITICAL, "No motor setpoint: holding"))
                self._set_demand(Demand.HOLD, force=True)
            elif self.demand is Demand.RATES and t - self.last_rate_t >= self.guid_timeout - 1e-9:
                # GUID_TIMEOUT: level and hold altitude, in the same mode, without a word.
                self.counters.failsafes += 1
                self._set_demand(Demand.HOLD, force=True)
        self._landing_update(t, landed)
        if not self.armed:
            return
        # DISARM_DELAY: armed on the ground (outside LAND, which disarms by itself) for that long.
        if not landed:
            self._ground_since = None
        elif self._ground_since is None:
            self._ground_since = t
        delay = self.params["DISARM_DELAY"]
        if (self._ground_since is not None and delay > 0 and not self.in_landing_mode()
                and t - self._ground_since >= delay - 1e-9):
            self.counters.auto_disarms += 1
            self._disarm(f"Disarming motors: {delay:g} s on the ground")
