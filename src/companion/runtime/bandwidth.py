"""Serial link budget: what a baud rate carries, what the companion's streams need, and whether they fit.

A UART does what a UDP socket does not: it has a fixed capacity. 8N1 framing puts 10 bits on the line
per byte (a start bit, 8 data bits, a stop bit), so a line carries ``baud / 10`` bytes per second in
each direction (921 600 baud: 92 160 B/s). Each control period the vehicle sends that period's
samples and the companion sends one setpoint; both must be on the wire well within the period.

Frame sizes are pymavlink's encoded MAVLink 2 lengths: 10 header bytes, the payload, 2 checksum bytes,
and 13 more when the frame is signed. MAVLink 2 trims trailing zero bytes of the payload; the lengths
here are those of the fields our programs fill, every byte of them counted (so an upper bound), and
the fields they never fill (SET_ATTITUDE_TARGET's ``thrust_body`` extension) trimmed, as on the wire.

Pure: numbers in, numbers and words out (pymavlink only encodes the sample frames; no I/O). The
runtime calls :func:`companion_link_budget` at start-up for a serial link and prints its warnings.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from companion.core.design import flyable_rates

BITS_PER_BYTE_8N1 = 10      # start bit + 8 data bits + stop bit
SIGNATURE_BYTES = 13        # MAVLink 2 signing: link id (1) + timestamp (6) + signature (6)
# Above this fraction of a direction's capacity a budget is refused: each period's burst of frames then
# takes most of the period to send (a delay added to every sample and setpoint), and anything extra
# (a command, its retry, a parameter, STATUSTEXT, a ground station sharing the link) spills into the
# next period, where the backlog grows without bound.
UTILISATION_LIMIT = 0.8

_T32 = 0x01010101                 # time fields: every byte non-zero (no trimming)
_T64 = 0x0101010101010101
_F = 1.2345                       # a float32 with no zero byte
_SAMPLES: dict[str, Callable[[], Any]] = {
    # vehicle -> companion: the tick (samples first, SYSTEM_TIME last) and 1 Hz status
    "ATTITUDE": lambda: mavlink.MAVLink_attitude_message(_T32, _F, _F, _F, _F, _F, _F),
    "LOCAL_POSITION_NED": lambda: mavlink.MAVLink_local_position_ned_message(_T32, _F, _F, _F, _F, _F, _F),
    "ALTITUDE": lambda: mavlink.MAVLink_altitude_message(_T64, _F, _F, _F, _F, _F, _F),
    "GLOBAL_POSITION_INT": lambda: mavlink.MAVLink_global_position_int_message(
        _T32, 473977420, 85455940, 502000, 2000, 101, 101, 101, 101),
    "EXTENDED_SYS_STATE": lambda: mavlink.MAVLink_extended_sys_state_message(1, 1),
    "SYSTEM_TIME": lambda: mavlink.MAVLink_system_time_message(_T64, _T32),
    "HEARTBEAT": lambda: mavlink.MAVLink_heartbeat_message(2, 12, 1, 1, 3, 3),
    "SYS_STATUS": lambda: mavlink.MAVLink_sys_status_message(1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1, 1),
    # PX4: EKF2's odometry, asked for its reset_counter (heading resets); NaN covariances are not zero
    "ODOMETRY": lambda: mavlink.MAVLink_odometry_message(
        _T64, 1, 12, _F, _F, _F, (_F, _F, _F, _F), _F, _F, _F, _F, _F, _F, [_F] * 21, [_F] * 21, 13, 1, 1),
    # companion -> vehicle: one setpoint per period, and its 1 Hz heartbeat
    "SET_ATTITUDE_TARGET": lambda: mavlink.MAVLink_set_attitude_target_message(
        _T32, 1, 1, 128, (_F, _F, _F, _F), _F, _F, _F, _F),
    "HIL_ACTUATOR_CONTROLS": lambda: mavlink.MAVLink_hil_actuator_controls_message(
        _T64, [_F] * 4 + [0.0] * 12, 129, 1),
}
ALTITUDE_MESSAGE = {"local_position_ned": "LOCAL_POSITION_NED", "altitude": "ALTITUDE",
                    "global_position_int": "GLOBAL_POSITION_INT"}
SETPOINT_MESSAGE = {"rates": "SET_ATTITUDE_TARGET", "motors": "HIL_ACTUATOR_CONTROLS"}


def line_capacity(baud: int, bits_per_byte: int = BITS_PER_BYTE_8N1) -> float:
    """Bytes per second one direction of a serial line carries (8N1 by default: baud / 10)."""
    if baud <= 0:
        raise ValueError(f"baud must be positive, got {baud}")
    return baud / bits_per_byte


@functools.cache
def frame_length(message: str, signed: bool = False) -> int:
    """Encoded MAVLink 2 length of one frame of ``message`` as our programs send it, bytes.

    Parameters
    ----------
    message : str
        A message name in :data:`_SAMPLES` (``ATTITUDE``, ``SET_ATTITUDE_TARGET``, ...).
    signed : bool
        Add the 13-byte signature.

    Raises
    ------
    KeyError
        For a message this budget does not know.
    """
    sample = _SAMPLES[message]()
    packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    return len(sample.pack(packer)) + (SIGNATURE_BYTES if signed else 0)


@dataclass(frozen=True)
class Stream:
    """One periodic message: its name, rate (Hz) and encoded frame length (bytes)."""

    message: str
    rate_hz: float
    frame_bytes: int

    @property
    def bytes_per_s(self) -> float:
        return self.rate_hz * self.frame_bytes


@dataclass(frozen=True)
class DirectionLoad:
    """The streams of one direction against the line's capacity.

    Attributes
    ----------
    name : str
        ``vehicle -> companion`` or ``companion -> vehicle``.
    streams : tuple of Stream
    bytes_per_s : float
        Sum of the streams, B/s.
    capacity : float
        What the line carries, B/s.
    period_bytes : float
        Bytes sent per control period (the streams at the loop rate, others averaged in), B.
    period_s : float
        The control period, s.
    """

    name: str
    streams: tuple[Stream, ...]
    bytes_per_s: float
    capacity: float
    period_bytes: float
    period_s: float

    @property
    def utilisation(self) -> float:
        """Fraction of the capacity used (above 1: does not fit)."""
        return self.bytes_per_s / self.capacity

    @property
    def burst_s(self) -> float:
        """Time one period's frames take on the wire, s (the delay the link adds to the last of them)."""
        return self.period_bytes / self.capacity


@dataclass(frozen=True)
class LinkBudget:
    """A serial link's budget: both directions, and the warnings when the streams do not fit."""

    baud: int
    capacity: float
    directions: tuple[DirectionLoad, ...]
    warnings: tuple[str, ...]
    fastest_rate_hz: float | None   # the fastest flyable loop rate that fits (None: none does)

    def table(self) -> str:
        """The budget for people, one line per direction."""
        lines = [f"serial {self.baud} baud, 8N1: {self.capacity / 1e3:.1f} kB/s each way"]
        for d in self.directions:
            lines.append(f"  {d.name}: {d.bytes_per_s / 1e3:.1f} kB/s ({100 * d.utilisation:.0f} %), "
                         f"{d.period_bytes:.0f} B per {d.period_s * 1e3:g} ms period, on the wire "
                         f"{d.burst_s * 1e3:.2f} ms: " + ", ".join(
                             f"{s.message} {s.rate_hz:g} Hz x {s.frame_bytes} B" for s in d.streams))
        return "\n".join(lines)


def direction_load(name: str, rates: Mapping[str, float], capacity: float, period_s: float,
                   signed: bool) -> DirectionLoad:
    """The load of ``rates`` (message name → Hz) in one direction of a line of ``capacity`` B/s."""
    streams = tuple(Stream(msg, float(hz), frame_length(msg, signed)) for msg, hz in rates.items() if hz > 0)
    total = sum(s.bytes_per_s for s in streams)
    return DirectionLoad(name, streams, total, capacity, total * period_s, period_s)


def companion_streams(rate_hz: float, output: str, altitude_source: str = "local_position_ned",
                      tick: bool = True, odometry_hz: float = 0.0) -> tuple[dict[str, float], dict[str, float]]:
    """The streams a flight of `companion run` asks for: (vehicle → companion, companion → vehicle), Hz.

    Parameters
    ----------
    rate_hz : float
        Loop rate: ATTITUDE and the altitude message are asked for at it, one setpoint is sent per step.
    output : str
        ``rates`` (SET_ATTITUDE_TARGET) or ``motors`` (HIL_ACTUATOR_CONTROLS).
    altitude_source : str
        ``controller.link.altitude_source``; the other altitude messages are switched off.
    tick : bool
        Count EXTENDED_SYS_STATE and SYSTEM_TIME every period, as sim-bridge sends them (the tick);
        a real autopilot sends them slower, and other streams of its own instead, so True is the
        conservative choice.
    odometry_hz : float
        ODOMETRY's rate where the companion watches its reset_counter (PX4: 50 Hz), else 0.
    """
    down = {"ATTITUDE": rate_hz, ALTITUDE_MESSAGE[altitude_source]: rate_hz, "HEARTBEAT": 1.0, "SYS_STATUS": 1.0}
    if odometry_hz > 0.0:
        down["ODOMETRY"] = odometry_hz
    if tick:
        down["EXTENDED_SYS_STATE"] = rate_hz
        down["SYSTEM_TIME"] = rate_hz
    up = {SETPOINT_MESSAGE[output]: rate_hz, "HEARTBEAT": 1.0}
    return down, up


def link_budget(baud: int, downlink: Mapping[str, float], uplink: Mapping[str, float], period_s: float,
                signed: bool = False, limit: float = UTILISATION_LIMIT) -> LinkBudget:
    """Whether the given streams fit a serial line.

    Parameters
    ----------
    baud : int
        Line rate, bits/s (8N1).
    downlink, uplink : mapping of message name to Hz
        vehicle → companion and companion → vehicle.
    period_s : float
        The control period, s (for the per-period burst).
    signed : bool
        Frames carry the 13-byte MAVLink 2 signature.
    limit : float
        Largest usable fraction of each direction's capacity.

    Returns
    -------
    LinkBudget
        With one warning per direction above ``limit`` (``fastest_rate_hz`` is left None here).
    """
    capacity = line_capacity(baud)
    dirs = (direction_load("vehicle -> companion", downlink, capacity, period_s, signed),
            direction_load("companion -> vehicle", uplink, capacity, period_s, signed))
    warnings = tuple(
        f"serial {baud} baud carries {capacity / 1e3:.1f} kB/s each way (8N1); {d.name} needs "
        f"{d.bytes_per_s / 1e3:.1f} kB/s ({100 * d.utilisation:.0f} %, more than {100 * limit:.0f} %)"
        for d in dirs if d.utilisation > limit)
    return LinkBudget(baud, capacity, dirs, warnings, None)


def companion_link_budget(baud: int, rate_hz: float, output: str, altitude_source: str = "local_position_ned",
                          signed: bool = False, tick: bool = True, physics_rate_hz: float = 1000.0,
                          limit: float = UTILISATION_LIMIT, odometry_hz: float = 0.0) -> LinkBudget:
    """The budget of a `companion run` flight on a serial line, with a warning that says what to change.

    Parameters
    ----------
    baud : int
        Line rate, bits/s (8N1).
    rate_hz : float
        Loop rate, Hz.
    output, altitude_source, tick, odometry_hz
        As :func:`companion_streams`.
    signed : bool
        With ``--signing-key``.
    physics_rate_hz : float
        For the flyable rates suggested (:func:`companion.core.design.flight_rate_problem`).
    limit : float
        Largest usable fraction of each direction's capacity.

    Returns
    -------
    LinkBudget
        ``warnings`` is empty when the streams fit; otherwise one line naming the baud rate, the load,
        the fastest flyable loop rate that fits (``fastest_rate_hz``) and the baud rate that fits this one.
    """
    down, up = companion_streams(rate_hz, output, altitude_source, tick, odometry_hz)
    budget = link_budget(baud, down, up, 1.0 / rate_hz, signed, limit)

    def fits(rate: float, line_baud: int) -> bool:
        d, u = companion_streams(rate, output, altitude_source, tick, odometry_hz)
        return not link_budget(line_baud, d, u, 1.0 / rate, signed, limit).warnings

    fastest = next((r for r in flyable_rates(physics_rate_hz) if fits(r, baud)), None)
    if not budget.warnings:
        return LinkBudget(budget.baud, budget.capacity, budget.directions, (), fastest)
    worst = max(budget.directions, key=lambda d: d.utilisation)
    standard = (57600, 115200, 230400, 460800, 921600, 1500000, 2000000, 3000000)
    enough = next((b for b in standard if fits(rate_hz, b)), None)
    advice = []
    if fastest is not None:
        advice.append(f"--rate {fastest:g} (or slower) fits {baud} baud")
    if enough is not None and enough != baud:
        advice.append(f"{enough} baud or more fits {rate_hz:g} Hz")
    text = (f"serial {baud} baud carries {budget.capacity / 1e3:.1f} kB/s each way (8N1); at {rate_hz:g} Hz "
            f"{worst.name} needs {worst.bytes_per_s / 1e3:.1f} kB/s ({100 * worst.utilisation:.0f} % of it; "
            f"at most {100 * limit:.0f} % leaves room for commands and retries): the samples will come late "
            "or not at all" + (f"; {', or '.join(advice)}" if advice else ""))
    return LinkBudget(budget.baud, budget.capacity, budget.directions, (text,), fastest)
