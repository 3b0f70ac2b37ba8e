"""ArduPilot Copter's dialect (DESIGN §5): GUIDED_NOGPS, LAND as hold, thrust made collective.

custom_mode is the Copter mode number (GUIDED_NOGPS 20, LAND 9). SET_ATTITUDE_TARGET is obeyed in
GUIDED and GUIDED_NOGPS; its thrust is a climb-rate demand unless GUID_OPTIONS bit 3 (8) makes it
collective thrust, and ArduPilot divides it by cos(tilt) unless ATC_ANGLE_BOOST is 0. After
GUID_TIMEOUT s without setpoints it levels itself, flying the last body rates until then, hence
GUID_TIMEOUT <= 1 s. There is no LOITER without GPS: "hold" is LAND. Both LAND and the end of the
flight leave the disarm to the autopilot (a plain disarm is refused in flight).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from companion.runtime.autopilots.base import AutopilotDialect, ParamRule

if TYPE_CHECKING:
    from companion.config import ControllerConfig
    from companion.runtime.link import CommandTransaction, MavLink

GUIDED_NOGPS = 20
LAND = 9
GUID_OPTIONS_COLLECTIVE_THRUST = 8   # bit 3: SET_ATTITUDE_TARGET thrust is thrust, not a climb rate
MAX_GUID_TIMEOUT = 1.0               # s (DESIGN §7)
COPTER_MODES = {0: "STABILIZE", 1: "ACRO", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL",
                7: "CIRCLE", 9: "LAND", 11: "DRIFT", 13: "SPORT", 14: "FLIP", 15: "AUTOTUNE", 16: "POSHOLD",
                17: "BRAKE", 18: "THROW", 19: "AVOID_ADSB", 20: "GUIDED_NOGPS", 21: "SMART_RTL", 22: "FLOWHOLD",
                23: "FOLLOW", 24: "ZIGZAG", 25: "SYSTEMID", 26: "AUTOROTATE", 27: "AUTO_RTL", 28: "TURTLE"}


class ArduPilot(AutopilotDialect):
    """ArduPilot Copter in GUIDED_NOGPS with body-rate setpoints."""

    name = "ardupilot"
    title = "ArduPilot"
    mav_autopilot = 3            # MAV_AUTOPILOT_ARDUPILOTMEGA
    control_mode = "GUIDED_NOGPS"
    hold_mode = "LAND"
    land_mode = "LAND"
    hover_param = "MOT_THST_HOVER"
    spoolup_param = "MOT_SPOOL_TIME"
    thrust_is_collective = False  # not without GUID_OPTIONS bit 3

    def mode_name(self, custom_mode: int) -> str:
        return COPTER_MODES.get(custom_mode, f"MODE{custom_mode}")

    def in_control(self, custom_mode: int) -> bool:
        return custom_mode == GUIDED_NOGPS

    def request_control(self, link: MavLink) -> CommandTransaction:
        return link.do_set_mode(GUIDED_NOGPS, label="GUIDED_NOGPS")

    def request_hold(self, link: MavLink) -> CommandTransaction:
        return link.do_set_mode(LAND, label="LAND")

    def request_land(self, link: MavLink) -> CommandTransaction:
        return link.do_set_mode(LAND, label="LAND")

    def param_rules(self, controller: ControllerConfig, output: str) -> list[ParamRule]:
        if output != "rates":
            return []
        rules = [
            ParamRule("GUID_OPTIONS", "without bit 3 (8) ArduPilot reads SET_ATTITUDE_TARGET's thrust as a "
                                      "climb-rate demand, not the collective thrust the companion sends",
                      acceptable=lambda v: int(v) & GUID_OPTIONS_COLLECTIVE_THRUST != 0,
                      fix=lambda v: float(int(v) | GUID_OPTIONS_COLLECTIVE_THRUST), wanted_text="bit 3 (8) set"),
            ParamRule("GUID_TIMEOUT", "ArduPilot flies the last body rates for GUID_TIMEOUT s after the companion "
                                      "goes silent before it levels itself",
                      acceptable=lambda v: v <= MAX_GUID_TIMEOUT + 1e-6, fix=lambda _v: MAX_GUID_TIMEOUT,
                      wanted_text=f"<= {MAX_GUID_TIMEOUT:g} s"),
        ]
        if controller.tilt_compensation:
            rules.append(ParamRule("ATC_ANGLE_BOOST", "the companion divides its thrust by cos(tilt) itself "
                                                      "(controller.tilt_compensation); ArduPilot's angle boost "
                                                      "would do it a second time",
                                   acceptable=lambda v: v == 0.0, fix=lambda _v: 0.0, wanted_text="0"))
        else:
            rules.append(ParamRule("ATC_ANGLE_BOOST", "ArduPilot's own tilt compensation of the thrust"))
        return rules
