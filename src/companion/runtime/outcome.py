"""What `companion run` was asked to do, and how a run ends: settings, the abort signal, the result."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class RunSettings:
    """What `companion run` was asked to do (flags merged over the configuration).

    Times in s; ``rate_hz`` is the loop rate; ``duration`` overrides the scenario's when set.
    """

    url: str = "udpin:0.0.0.0:14540"
    output: str = "rates"
    rate_hz: float = 250.0
    clock: str = "auto"
    duration: float | None = None
    arm: bool = False
    hover_source: str = "auto"       # auto (param, else measure) | param | measure | config
    preflight_time: float = 0.5      # s of neutral setpoints before the control mode is requested
    heartbeat_timeout: float = 10.0
    link_loss_timeout: float = 0.5
    land_timeout: float = 60.0       # s of loop time from the land request to disarm
    altitude_source: str = "local_position_ned"
    autopilot: str = "px4"           # px4 | ardupilot | auto (from the heartbeat)
    quiet: bool = False


@dataclass
class FlightResult:
    """Exit status and reason of a run, with the summary written beside the log."""

    code: int
    reason: str
    summary: dict[str, Any] = field(default_factory=dict)


class FlightAbort(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Ends the run with an exit status (DESIGN §3a) and a reason; ``hold`` hands the vehicle to its hold."""

    def __init__(self, code: int, reason: str, hold: bool = False) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason
        self.hold = hold
