"""What the vehicle flies between arming and the land request: a list of phases, the scenario last.

A phase commands [roll, pitch, yaw, z] (rad, rad, rad, m NED down) at loop time t and says when it is
finished. The sequence flies the spool-up first where configured, then the wait for liftoff, then the
``before_scenario`` phases (the slot for issue 7's in-flight identification of the rate loop), then the scenario. Every
phase is given the heading and z at arming (the ground), so that the scenario's altitudes are above
the ground and its yaw relative to the takeoff heading however long the phases before it flew.
"""

from __future__ import annotations

import math
from typing import Protocol

from companion.config import TakeoffConfig
from companion.core.takeoff import LiftoffDetector, takeoff_thrust
from companion.scenario import Scenario


class FlightPhase(Protocol):
    """One airborne phase of the flight."""

    name: str   # the flight log's ``phase`` column while it flies

    def title(self) -> str:
        """What it flies, for the progress line (``"scenario (44 s)"``)."""

    def start(self, t: float, yaw0: float, z0: float) -> None:
        """It starts at loop time ``t`` (s); heading (rad) and z (m NED) at arming."""

    def command(self, t: float) -> tuple[float, float, float, float]:
        """The command at loop time ``t`` (s)."""

    def finished(self, t: float) -> bool:
        """True once the phase is over at loop time ``t`` (s)."""


class TimedPhase:
    """A phase flown for ``duration`` s from its start, given the heading (rad) and z (m NED) at arming."""

    name = ""

    def __init__(self, duration: float) -> None:
        self.duration = duration
        self.t0: float | None = None
        self.yaw0 = 0.0
        self.z0 = 0.0

    def start(self, t: float, yaw0: float, z0: float) -> None:
        self.t0, self.yaw0, self.z0 = t, yaw0, z0

    def finished(self, t: float) -> bool:
        return self.t0 is not None and t - self.t0 >= self.duration - 1e-9


class ScenarioPhase(TimedPhase):
    """The scenario (DESIGN §3a), flown for ``duration`` s from its start."""

    name = "scenario"

    def __init__(self, scenario: Scenario, duration: float) -> None:
        super().__init__(duration)
        self.scenario = scenario

    def title(self) -> str:
        return f"scenario ({self.duration:g} s)"

    def command(self, t: float) -> tuple[float, float, float, float]:
        assert self.t0 is not None
        return self.scenario.command_at(t - self.t0, self.yaw0, self.z0)


class SpoolUpPhase(TimedPhase):
    """The spool-up (``controller.spoolup``): no control, the rotors brought to ``thrust``·m·g for
    ``duration`` s, which leaves the vehicle on the ground; the commands are the heading and z at
    arming. As PX4's COM_SPOOLUP_TIME and ArduPilot's spool-up: the takeoff step after it starts from
    spinning rotors, not through the motor lag from rest."""

    name = "spoolup"

    def __init__(self, duration: float, thrust: float) -> None:
        super().__init__(duration)
        self.thrust = thrust

    def title(self) -> str:
        return f"spool-up ({self.duration:g} s at {self.thrust:.0%} of the hover thrust)"

    def command(self, t: float) -> tuple[float, float, float, float]:
        return (0.0, 0.0, self.yaw0, self.z0)


class TakeoffPhase(TimedPhase):
    """The wait for liftoff (``controller.takeoff``, :mod:`companion.core.takeoff`): no control law, the
    commands the heading and z at arming, the collective rising open loop from the spool-up's
    ``start`` fraction of the hover collective at ``thrust_rate`` per s, bounded by ``max_thrust``;
    finished at liftoff, seen in the measured altitude fed to :meth:`altitude`, or after ``timeout`` s.

    Nothing integrates meanwhile (the observer is held at the measurement, the integral not started),
    so the phase after it (the scenario's takeoff step) starts from the liftoff, not from a wound-up
    altitude channel.
    """

    name = "takeoff"

    def __init__(self, config: TakeoffConfig, start: float) -> None:
        super().__init__(config.timeout)
        self.config = config
        self.start_thrust = start
        self.detector = LiftoffDetector(config.liftoff_height, config.liftoff_window)

    def title(self) -> str:
        c = self.config
        return (f"wait for liftoff (collective from {self.start_thrust:.0%} of the hover, rising "
                f"{c.thrust_rate:.0%}/s up to {c.max_thrust:.0%}; at most {c.timeout:g} s)")

    def start(self, t: float, yaw0: float, z0: float) -> None:
        super().start(t, yaw0, z0)
        self.detector.reset()

    def command(self, t: float) -> tuple[float, float, float, float]:
        return (0.0, 0.0, self.yaw0, self.z0)

    def altitude(self, t: float, z: float) -> bool:
        """A fresh altitude sample (loop time ``t`` s, ``z`` m NED); True once liftoff is seen."""
        return self.detector.update(t, z)

    @property
    def lifted_off(self) -> bool:
        return self.detector.liftoff is not None

    def finished(self, t: float) -> bool:
        return self.lifted_off or super().finished(t)

    def thrust(self, t: float) -> float:
        """The collective at loop time ``t``, as a fraction of the hover collective (m·g)."""
        assert self.t0 is not None
        c = self.config
        return takeoff_thrust(t - self.t0, self.start_thrust, c.thrust_rate, c.max_thrust)


def heading_text(yaw0: float, z0: float) -> str:
    return f"heading {math.degrees(yaw0):.1f} deg, z {z0:.3f} m"
