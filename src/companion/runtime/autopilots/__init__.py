"""Autopilot dialects behind one interface (:class:`~companion.runtime.autopilots.base.AutopilotDialect`).

A new autopilot is one module here with one class, added to :data:`DIALECTS`.
"""

from __future__ import annotations

from companion.runtime.autopilots.ardupilot import ArduPilot
from companion.runtime.autopilots.base import AutopilotDialect, ParamRule
from companion.runtime.autopilots.px4 import Px4

DIALECTS: dict[str, type[AutopilotDialect]] = {cls.name: cls for cls in (Px4, ArduPilot)}

# MAV_AUTOPILOT names of the values a heartbeat may carry, for the message naming what was seen
MAV_AUTOPILOT_NAMES = {0: "GENERIC", 3: "ARDUPILOTMEGA", 8: "INVALID", 12: "PX4"}


def dialect_named(name: str) -> AutopilotDialect:
    """The dialect registered under ``name`` (KeyError when there is none)."""
    return DIALECTS[name]()


def dialect_for_heartbeat(autopilot: int) -> AutopilotDialect | None:
    """The dialect whose HEARTBEAT.autopilot value is ``autopilot``, or None."""
    for cls in DIALECTS.values():
        if cls.mav_autopilot == autopilot:
            return cls()
    return None


def autopilot_label(autopilot: int) -> str:
    """``"PX4 (12)"``, ``"GENERIC (0)"``: a heartbeat's autopilot field for people."""
    return f"{MAV_AUTOPILOT_NAMES.get(autopilot, 'MAV_AUTOPILOT')} ({autopilot})"


__all__ = ["DIALECTS", "AutopilotDialect", "ParamRule", "autopilot_label", "dialect_for_heartbeat",
           "dialect_named"]
