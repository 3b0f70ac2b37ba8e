"""PX4's dialect (DESIGN §3, §5b): OFFBOARD, AUTO.LOITER as hold, AUTO.LAND, MPC_THR_HOVER.

custom_mode = (main_mode << 16) | (sub_mode << 24); OFFBOARD is main mode 6, AUTO.LOITER main 4 sub 3,
AUTO.LAND main 4 sub 6. SET_ATTITUDE_TARGET's thrust is collective thrust 0..1 (PX4 offboard).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.runtime.autopilots.base import AutopilotDialect, ParamRule

if TYPE_CHECKING:
    from companion.config import ControllerConfig
    from companion.runtime.link import CommandTransaction, MavLink

MAIN_OFFBOARD = 6
MAIN_AUTO = 4
SUB_LOITER = 3
SUB_LAND = 6
_MAIN_NAMES = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
_AUTO_SUB_NAMES = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}


def px4_event_id(name: str) -> int:
    """PX4's id of a named event: the 24-bit FNV-1a hash of the name, autopilot component (1) on top.

    As PX4's ``events::ID()`` (src/lib/events), which its Tools/px4events generator matches.
    """
    h = 0x811C9DC5
    for byte in name.encode("ascii"):
        h = ((h ^ byte) * 0x01000193) & 0xFFFFFFFF
    return (h & 0xFFFFFF) | (1 << 24)


# The events PX4's commander sends where older versions sent STATUSTEXT (DESIGN §5b)
PX4_EVENTS = {px4_event_id(name): text for name, text in (
    ("commander_takeoff_detected", "Takeoff detected"),
    ("commander_landing_detected", "Landing detected"),
)}


def px4_mode_name(custom_mode: int) -> str:
    """Human name of a PX4 custom_mode (``OFFBOARD``, ``AUTO.LOITER``, ``AUTO.LAND``, ...)."""
    main = (custom_mode >> 16) & 0xFF
    sub = (custom_mode >> 24) & 0xFF
    if main == MAIN_AUTO:
        return "AUTO." + _AUTO_SUB_NAMES.get(sub, str(sub))
    return _MAIN_NAMES.get(main, f"MODE{main}.{sub}")


class Px4(AutopilotDialect):
    """PX4 in offboard control."""

    name = "px4"
    title = "PX4"
    mav_autopilot = 12           # MAV_AUTOPILOT_PX4
    control_mode = "OFFBOARD"
    hold_mode = "AUTO.LOITER"
    land_mode = "AUTO.LAND"
    hover_param = "MPC_THR_HOVER"
    spoolup_param = "COM_SPOOLUP_TIME"
    # EKF2's heading resets show in ODOMETRY's reset_counter; 50 Hz is what PX4 delivers when asked
    # (a 250 Hz request is accepted but gives 125 Hz; DESIGN §5b)
    heading_reset_rate_hz = 50.0

    def mode_name(self, custom_mode: int) -> str:
        return px4_mode_name(custom_mode)

    def in_control(self, custom_mode: int) -> bool:
        return (custom_mode >> 16) & 0xFF == MAIN_OFFBOARD

    def request_control(self, link: MavLink) -> CommandTransaction:
        return link.do_set_mode(MAIN_OFFBOARD, label="OFFBOARD")

    def request_hold(self, link: MavLink) -> CommandTransaction:
        return link.do_set_mode(MAIN_AUTO, SUB_LOITER, label="AUTO.LOITER")

    def request_land(self, link: MavLink) -> CommandTransaction:
        return link.do_set_mode(MAIN_AUTO, SUB_LAND, label="AUTO.LAND")

    def param_rules(self, controller: ControllerConfig, output: str) -> list[ParamRule]:
        if output != "rates":
            return []
        # read and reported: PX4 flies the last rate setpoint this long after the companion goes silent
        return [ParamRule("COM_OF_LOSS_T", "s PX4 flies the last setpoint after the companion goes silent, "
                                           "then its failsafe")]

    def event_text(self, event_id: int) -> str | None:
        return PX4_EVENTS.get(event_id)
