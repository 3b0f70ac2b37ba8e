"""The PX4 personality of the simulated autopilot (DESIGN §3, §5b): modes, offboard rules, failsafes.

- HEARTBEAT autopilot PX4 (12); custom_mode = (main_mode << 16) | (sub_mode << 24).
- The vehicle boots disarmed in AUTO.LOITER (hold): PX4 without a manual control input has nothing
  to fly in MANUAL, so requests for MANUAL are denied and arming happens in hold or offboard.
- OFFBOARD is entered only while the newest valid setpoint is younger than ``offboard_loss_timeout``
  (PX4 COM_OF_LOSS_T); one fresh setpoint is enough. Arming in OFFBOARD needs the stream too.
- In OFFBOARD the newest setpoint kind is flown. Rates: the last rate setpoint is flown until
  ``offboard_loss_timeout`` without setpoints, then ``offboard_loss_action`` (AUTO.LOITER or
  AUTO.LAND). Motors: after ``motor_setpoint_timeout`` without one the vehicle holds at once.
- SET_ATTITUDE_TARGET: type_mask 128 (attitude ignored) with rates and thrust is flown; thrust t is
  collective thrust t·4·b·Ω_max². Attitude setpoints are not flown here (rejected, counted).
- AUTO.LAND (DO_SET_MODE 4/6 or NAV_LAND) descends at ``land_speed`` and disarms itself
  ``land_disarm_delay`` (COM_DISARM_LAND) after touchdown.
- Parameters MPC_THR_HOVER, COM_OF_LOSS_T (settable), COM_OBL_RC_ACT, COM_DISARM_LAND (settable), MPC_LAND_SPEED,
  SIM_MOTOR_SP (1: this vehicle takes HIL_ACTUATOR_CONTROLS, which a real PX4 ignores).
"""

from __future__ import annotations

import enum
import math
from collections.abc import Sequence

from sim_bridge.autopilot import (
    FORCE_DISARM_MAGIC,
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_DENIED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_RESULT_UNSUPPORTED,
    PARAM_INT32,
    PARAM_REAL32,
    SEVERITY_CRITICAL,
    TYPE_MASK_IGNORE_ATTITUDE,
    TYPE_MASK_IGNORE_RATES,
    TYPE_MASK_IGNORE_THRUST,
    Autopilot,
    Demand,
    Param,
)

#: MAV_AUTOPILOT_PX4.
MAV_AUTOPILOT_PX4 = 12

CMD_NAV_LAND = 21
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400

#: PX4 main modes used here.
MAIN_MANUAL = 1
MAIN_AUTO = 4
MAIN_OFFBOARD = 6
SUB_AUTO_LOITER = 3
SUB_AUTO_LAND = 6


class Mode(enum.Enum):
    """PX4 flight modes the simulator knows: value = (name, main_mode, sub_mode)."""

    MANUAL = ("MANUAL", MAIN_MANUAL, 0)
    OFFBOARD = ("OFFBOARD", MAIN_OFFBOARD, 0)
    LOITER = ("AUTO.LOITER", MAIN_AUTO, SUB_AUTO_LOITER)
    LAND = ("AUTO.LAND", MAIN_AUTO, SUB_AUTO_LAND)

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
            if mode.value[1] == main and (mode.value[2] == sub or main != MAIN_AUTO):
                return mode
        return None


#: Names the truth log may carry in its ``mode`` column (PX4 personality).
MODE_NAMES: tuple[str, ...] = tuple(m.label for m in Mode)


#: COM_SPOOLUP_TIME, PX4's default (s).
PX4_SPOOLUP_TIME = 1.0


class Px4Autopilot(Autopilot):
    """PX4 v1.14+ as seen from an offboard companion (see the module docstring)."""

    personality = "px4"
    mav_autopilot = MAV_AUTOPILOT_PX4
    #: "1.14.0" release.
    flight_sw_version = (1 << 24) | (14 << 16) | (0 << 8) | 255
    mode_names = MODE_NAMES

    def boot_mode(self) -> Mode:
        return Mode.LOITER

    def _parameters(self) -> list[Param]:
        c = self.config
        return [
            Param("MPC_THR_HOVER", PARAM_REAL32, self.airframe.hover_thrust, read_only=True),
            Param("COM_OF_LOSS_T", PARAM_REAL32, c.offboard_loss_timeout, minimum=0.01, maximum=60.0),
            # the offboard-loss action (commander's failsafe action values: 5 Hold, 4 Land)
            Param("COM_OBL_RC_ACT", PARAM_INT32, 5.0 if c.offboard_loss_action == "hold" else 4.0, read_only=True),
            Param("COM_DISARM_LAND", PARAM_REAL32, c.land_disarm_delay, minimum=0.0, maximum=20.0),
            Param("MPC_LAND_SPEED", PARAM_REAL32, c.land_speed, read_only=True),
            Param("SIM_MOTOR_SP", PARAM_INT32, 1.0, read_only=True),
            # the spool-up after arming a companion waits for (PX4's default; this vehicle does not ramp
            # the motors itself: it flies the setpoints from arming)
            Param("COM_SPOOLUP_TIME", PARAM_REAL32, PX4_SPOOLUP_TIME, read_only=True),
        ]

    @property
    def offboard_loss_timeout(self) -> float:
        """COM_OF_LOSS_T in force, s."""
        return self.params["COM_OF_LOSS_T"]

    def land_disarm_delay(self) -> float:
        return self.params["COM_DISARM_LAND"]

    def in_control_mode(self) -> bool:
        return self.mode is Mode.OFFBOARD

    def in_landing_mode(self) -> bool:
        return self.mode is Mode.LAND

    def _mode_demand(self) -> Demand:
        return Demand.LAND if self.mode is Mode.LAND else Demand.HOLD

    def setpoint_stream_alive(self, t: float) -> bool:
        """True while the newest valid setpoint is younger than COM_OF_LOSS_T."""
        return t - self.newest_setpoint_t() < self.offboard_loss_timeout

    # ------------------------------------------------------------------ setpoints

    def on_attitude_target(self, t: float, type_mask: int, rates: Sequence[float], thrust: float) -> bool:
        if not (type_mask & TYPE_MASK_IGNORE_ATTITUDE) or type_mask & (TYPE_MASK_IGNORE_RATES
                                                                      | TYPE_MASK_IGNORE_THRUST):
            # Attitude setpoints are not flown (rates + thrust only); rejected and counted.
            self.count_rejected()
            return False
        return self.on_rate_setpoint(t, rates, thrust)

    # ------------------------------------------------------------------ commands

    def command(self, t: float, command_id: int, params: Sequence[float], landed: bool) -> int | None:
        p = list(params) + [0.0] * (7 - len(params))
        if command_id == CMD_COMPONENT_ARM_DISARM:
            if p[0] not in (0.0, 1.0):
                return MAV_RESULT_DENIED
            force = math.isfinite(p[1]) and round(p[1]) == FORCE_DISARM_MAGIC
            return self.arm_disarm(t, p[0] == 1.0, force=force, landed=landed)
        if command_id == CMD_DO_SET_MODE:
            if not all(math.isfinite(x) for x in p[:3]):
                return MAV_RESULT_DENIED
            return self.set_mode(t, int(p[0]), int(p[1]), int(p[2]))
        if command_id == CMD_NAV_LAND:
            return self.land(t)
        return None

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
            self._arm(t)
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

    def set_mode_message(self, t: float, base_mode: int, custom_mode: int) -> int:
        # PX4 turns SET_MODE into DO_SET_MODE: main and sub mode from custom_mode's bytes 2 and 3.
        return self.set_mode(t, base_mode, (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def land(self, t: float) -> int:
        """MAV_CMD_NAV_LAND (21): switch to AUTO.LAND; returns a MAV_RESULT (DENIED while disarmed)."""
        return self.set_mode(t, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAIN_AUTO, SUB_AUTO_LAND)

    # ------------------------------------------------------------------ time

    def next_deadline(self) -> float | None:
        if not self.armed:
            return None
        if self.mode is Mode.OFFBOARD:
            if self.demand is Demand.MOTORS:
                return self.last_motor_t + self.config.motor_setpoint_timeout
            return self.newest_setpoint_t() + self.offboard_loss_timeout
        return self._landing_deadline()

    def update(self, t: float, landed: bool) -> None:
        cfg = self.config
        if not self.armed:
            return
        if self.mode is Mode.OFFBOARD:
            loss = self.offboard_loss_timeout
            if self.demand is Demand.MOTORS and t - self.last_motor_t >= cfg.motor_setpoint_timeout - 1e-9:
                self.counters.failsafes += 1
                self._switch(t, Mode.LOITER, f"Failsafe: no motor setpoint {cfg.motor_setpoint_timeout:g} s, "
                             "AUTO.LOITER", SEVERITY_CRITICAL)
            elif t - self.newest_setpoint_t() >= loss - 1e-9:
                self.counters.failsafes += 1
                target = Mode.LAND if cfg.offboard_loss_action == "land" else Mode.LOITER
                self._switch(t, target, f"Failsafe: offboard lost {loss:g} s, {target.label}",
                             SEVERITY_CRITICAL)
        self._landing_update(t, landed)
