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
    disarm_wait: float = 5.0         # s of loop time after touchdown before the vehicle is asked to disarm
    disarm_answer_wait: float = 3.0  # s of wall time for that disarm to show in a heartbeat
    min_sample_rate: float = 50.0    # Hz of fresh attitude under which the flight ends (1 s window)
    altitude_source: str = "auto"    # local_position_ned | altitude | global_position_int | auto
    autopilot: str = "auto"          # px4 | ardupilot | auto (from the heartbeat)
    set_params: bool = False         # set the dialect's parameters the flight needs (else refuse)
    timing: str = "fixed"            # wall clock: fixed | sample (timing.py)
    snippet_path: str | None = None  # identification: where the controller.rate_loop_model snippet goes
    take_over: bool = False          # fly a vehicle found already armed (else refuse, exit 1)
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
