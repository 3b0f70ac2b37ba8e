"""The interface every autopilot dialect implements: modes, commands, disarm rules, parameters, thrust.

The flight sequence, the loop drivers and the safety checks are the same for every autopilot; what
differs (DESIGN §3 for PX4, §5 for ArduPilot Copter) sits behind :class:`AutopilotDialect`, one
module per autopilot in this package, so that a third autopilot is one new file registered in
:mod:`companion.runtime.autopilots`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar

if TYPE_CHECKING:
    from companion.config import ControllerConfig
    from companion.runtime.link import CommandTransaction, MavLink


@dataclass(frozen=True)
class ParamRule:
    """A parameter the companion reads from the vehicle, and what it needs of it.

    Attributes
    ----------
    name : str
        The autopilot's parameter name (at most 16 characters).
    why : str
        What the value means for the companion, for the message that names it.
    acceptable : callable or None
        ``acceptable(value) -> bool``; None for a parameter that is only read and reported.
    fix : callable or None
        ``fix(value) -> value`` that ``--set-params`` writes when the one in force is not acceptable.
    wanted_text : str
        The requirement in words (``"bit 3 (8) set"``, ``"<= 1 s"``).
    """

    name: str
    why: str
    acceptable: Callable[[float], bool] | None = None
    fix: Callable[[float], float] | None = None
    wanted_text: str = ""

    @property
    def required(self) -> bool:
        return self.acceptable is not None


class AutopilotDialect(ABC):
    """One autopilot's dialect of the offboard flow.

    Class attributes name what the sequence prints and logs; the methods send the commands (through
    :class:`~companion.runtime.link.MavLink`, never waiting) and decode what the vehicle says.
    """

    name: ClassVar[str]               # the --autopilot choice: "px4", "ardupilot"
    title: ClassVar[str]              # for people: "PX4", "ArduPilot"
    mav_autopilot: ClassVar[int]      # HEARTBEAT.autopilot (MAV_AUTOPILOT): PX4 12, ARDUPILOTMEGA 3
    control_mode: ClassVar[str]       # the mode in which the companion flies: "OFFBOARD", "GUIDED_NOGPS"
    hold_mode: ClassVar[str]          # what "hold" is: "AUTO.LOITER", "LAND"
    land_mode: ClassVar[str]          # "AUTO.LAND", "LAND"
    hover_param: ClassVar[str | None]  # the hover thrust fraction (0..1), if the autopilot has one
    # altitude messages in the order ``controller.link.altitude_source: auto`` tries them
    altitude_sources: ClassVar[tuple[str, ...]] = ("local_position_ned", "global_position_int")
    # True when the thrust of SET_ATTITUDE_TARGET is collective thrust 0..1 without parameters
    thrust_is_collective: ClassVar[bool] = True
    # both autopilots disarm by themselves after landing, and refuse a plain disarm in flight
    disarms_after_landing: ClassVar[bool] = True
    # the parameter holding the autopilot's spool-up time (s) after arming, if it has one
    spoolup_param: ClassVar[str | None] = None
    # ODOMETRY (#331) rate (Hz) at which the companion watches its reset_counter for heading resets,
    # None where the autopilot does not signal them there
    heading_reset_rate_hz: ClassVar[float | None] = None

    # ------------------------------------------------------------------ modes
    @abstractmethod
    def mode_name(self, custom_mode: int) -> str:
        """The mode's name from HEARTBEAT.custom_mode (``"OFFBOARD"``, ``"GUIDED_NOGPS"``, ...)."""

    @abstractmethod
    def in_control(self, custom_mode: int) -> bool:
        """True while HEARTBEAT.custom_mode says the vehicle is in the companion's control mode."""

    # ------------------------------------------------------------------ commands (never wait)
    @abstractmethod
    def request_control(self, link: MavLink) -> CommandTransaction:
        """Ask for the control mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS)."""

    @abstractmethod
    def request_hold(self, link: MavLink) -> CommandTransaction:
        """Hand the vehicle to its own hold (the failsafe target of the companion's aborts)."""

    @abstractmethod
    def request_land(self, link: MavLink) -> CommandTransaction:
        """Hand the vehicle to its own landing (end of the flight, first signal)."""

    def land_fallback(self, link: MavLink, refused: CommandTransaction) -> CommandTransaction | None:
        """Another way to land after ``refused`` was refused, or None when there is none."""
        if refused.command != 21:
            return link.command(21, (), label="MAV_CMD_NAV_LAND")
        return None

    def request_disarm(self, link: MavLink) -> CommandTransaction:
        """A plain disarm (refused in flight by both autopilots), for a vehicle that stays armed on the ground."""
        return link.arm(False)

    # ------------------------------------------------------------------ parameters, thrust
    def param_rules(self, controller: ControllerConfig, output: str) -> list[ParamRule]:
        """The parameters to read before the flight, and what the flight needs of them."""
        return []

    def event_text(self, event_id: int) -> str | None:
        """Words for an EVENT (#410) id this autopilot sends, or None for one it does not name."""
        return None

    def altitude_order(self, configured: str) -> tuple[str, ...]:
        """Altitude sources to try: the configured one alone, or the dialect's order for ``auto``."""
        return self.altitude_sources if configured == "auto" else (configured,)
