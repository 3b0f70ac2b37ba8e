"""What the vehicle said: the newest of each message (:class:`Telemetry`) and the queue of
messages received but not yet taken in (:class:`Inbox`, so that a tick's messages stop at its
SYSTEM_TIME on the vehicle clock).

Mode names come from the autopilot dialect once it is known (:mod:`companion.runtime.autopilots`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from companion.core.heading_reset import HeadingResets

if TYPE_CHECKING:
    from companion.runtime.autopilots.base import AutopilotDialect
    from companion.runtime.link import MavLink

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_MODE_FLAG_HIL_ENABLED = 32
MAV_LANDED_STATE_ON_GROUND = 1

RESTART_BACKSTEP = 1.0  # s the vehicle's clock must go back to count as a restart (not reordering)

ALTITUDE_MESSAGES = {"local_position_ned": "LOCAL_POSITION_NED", "altitude": "ALTITUDE",
                     "global_position_int": "GLOBAL_POSITION_INT"}
ALTITUDE_MESSAGE_IDS = {"local_position_ned": 32, "altitude": 141, "global_position_int": 33}


@dataclass
class Sample:
    """One received sample: vehicle time (s, from the message), values, wall receive time (s)."""

    t: float
    values: tuple[float, ...]
    received: float


@dataclass
class Telemetry:
    """The newest of everything received from the vehicle.

    ``attitude`` values: (roll, pitch, yaw, p, q, r), rad and rad/s (the body rates go to
    ``Measurement.body_rates``, which the HGO ignores; DESIGN §3).
    ``altitude`` values: (z,), m NED (down), whatever the configured source message.
    The ``*_new`` flags say a sample arrived since :meth:`mark_consumed`.
    """

    altitude_source: str = "local_position_ned"
    attitude: Sample | None = None
    altitude: Sample | None = None
    attitude_new: bool = False
    altitude_new: bool = False
    # the new ATTITUDE samples since mark_consumed, oldest first (``attitude`` is the last; the newest
    # 64 before the loop takes them): two can arrive within one step (ArduPilot, 10 % of its
    # samples), and the identification fits on each
    attitude_batch: deque[Sample] = field(default_factory=lambda: deque(maxlen=64))
    base_mode: int | None = None
    custom_mode: int | None = None
    heartbeats: int = 0
    heartbeat_received: float = -1.0    # wall time the newest heartbeat arrived, s
    signed: bool = False                # the newest heartbeat came MAVLink 2 signed
    landed_state: int | None = None
    vehicle_time: float | None = None   # newest vehicle time seen, s
    vehicle_time_received: float = 0.0  # wall time it was received, s
    attitude_samples: int = 0           # new ATTITUDE samples taken (resends and older ones not counted)
    # (wall receive time, vehicle time) of the newest ATTITUDE samples, s: their rate, gaps and jitter
    attitude_arrivals: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=4096))
    restarts: int = 0                   # times the vehicle's clock went back by more than 1 s (a reboot)
    timed_since_heartbeat: int = 0      # messages with a vehicle time taken in after the newest heartbeat
    autopilot: int | None = None        # HEARTBEAT.autopilot (MAV_AUTOPILOT) of the newest heartbeat
    vehicle_type: int | None = None     # HEARTBEAT.type (MAV_TYPE)
    dialect: AutopilotDialect | None = None  # decodes custom_mode once the autopilot is known
    statustext: list[tuple[float | None, int, str]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    param_types: dict[str, int] = field(default_factory=dict)   # MAV_PARAM_TYPE of each, as reported
    message_counts: dict[str, int] = field(default_factory=dict)
    # SYSTEM_TIME's UTC clock against ours: vehicle time_unix_usec − our time.time() at receipt, s
    # (None until a SYSTEM_TIME with the vehicle's UTC clock set arrives)
    unix_offset: float | None = None
    # ATTITUDE_TARGET's body rates (rad/s) with their wall receive time (s), not yet looked at
    rate_targets: deque[tuple[float, tuple[float, float, float]]] = field(
        default_factory=lambda: deque(maxlen=64))
    # the estimator's heading resets (ODOMETRY's reset_counter against ATTITUDE's yaw), to be followed
    heading: HeadingResets = field(default_factory=HeadingResets)

    @property
    def armed(self) -> bool:
        return self.base_mode is not None and bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def lockstep(self) -> bool:
        return self.base_mode is not None and bool(self.base_mode & MAV_MODE_FLAG_HIL_ENABLED)

    @property
    def mode_name(self) -> str:
        """The vehicle's mode in its autopilot's words (``custom_mode N`` before the dialect is known)."""
        if self.custom_mode is None:
            return "UNKNOWN"
        if self.dialect is None:
            return f"custom_mode {self.custom_mode}"
        return self.dialect.mode_name(self.custom_mode)

    @property
    def in_control(self) -> bool:
        """The newest heartbeat shows the companion's control mode (OFFBOARD, GUIDED_NOGPS)."""
        return self.custom_mode is not None and self.dialect is not None and self.dialect.in_control(
            self.custom_mode)

    @property
    def landed(self) -> bool:
        return self.landed_state == MAV_LANDED_STATE_ON_GROUND

    def mark_consumed(self) -> None:
        self.attitude_new = False
        self.altitude_new = False
        self.attitude_batch.clear()

    def _time(self, ms: int, now: float) -> float:
        t = ms / 1000.0
        self.timed_since_heartbeat += 1
        if self.vehicle_time is not None and t < self.vehicle_time - RESTART_BACKSTEP:
            # time_boot_ms restarts when the autopilot reboots (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN)
            self.restarts += 1
            self.vehicle_time = None
        if self.vehicle_time is None or t >= self.vehicle_time:
            self.vehicle_time = t
            self.vehicle_time_received = now
        return t

    def ingest(self, msg: Any, now: float) -> None:
        """Record one accepted vehicle message received at wall time ``now`` (s)."""
        kind = msg._type   # get_type()
        counts = self.message_counts
        counts[kind] = counts.get(kind, 0) + 1
        handler = _INGEST.get(kind)
        if handler is not None:
            handler(self, msg, now)

    def _attitude(self, msg: Any, now: float) -> None:
        t = self._time(msg.time_boot_ms, now)
        values = (msg.roll, msg.pitch, msg.yaw, msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        # a sample is new only if it is newer than the one we have: a lockstep simulator resends
        # an unanswered tick, and its samples must not correct the observer a second time
        isfinite = math.isfinite
        if (isfinite(values[0]) and isfinite(values[1]) and isfinite(values[2]) and isfinite(values[3])
                and isfinite(values[4]) and isfinite(values[5])
                and (self.attitude is None or t > self.attitude.t)):
            self.attitude = Sample(t, values, now)
            self.attitude_new = True
            self.attitude_batch.append(self.attitude)
            self.attitude_samples += 1
            self.attitude_arrivals.append((now, t))
            self.heading.attitude(t, msg.yaw)

    def _altitude(self, msg: Any, now: float) -> None:
        """One of the altitude messages: a sample when it is the configured source's."""
        kind = msg.get_type()
        if kind != ALTITUDE_MESSAGES.get(self.altitude_source):
            return
        if kind == "LOCAL_POSITION_NED":
            z = float(msg.z)
            t = self._time(msg.time_boot_ms, now)
        elif kind == "ALTITUDE":
            z = -float(msg.altitude_local)
            t = self._time(msg.time_usec // 1000, now)
        else:
            z = -msg.relative_alt / 1000.0
            t = self._time(msg.time_boot_ms, now)
        if math.isfinite(z) and (self.altitude is None or t > self.altitude.t):
            self.altitude = Sample(t, (z,), now)
            self.altitude_new = True

    def _odometry(self, msg: Any, now: float) -> None:
        self._time(msg.time_usec // 1000, now)
        self.heading.odometry(msg.time_usec * 1e-6, int(msg.reset_counter))

    def _heartbeat(self, msg: Any, now: float) -> None:
        self.base_mode = int(msg.base_mode)
        self.custom_mode = int(msg.custom_mode)
        self.autopilot = int(msg.autopilot)
        self.vehicle_type = int(msg.type)
        self.heartbeats += 1
        self.heartbeat_received = now
        self.timed_since_heartbeat = 0
        self.signed = bool(getattr(msg._header, "incompat_flags", 0) & 1)  # MAVLINK_IFLAG_SIGNED

    def _extended_sys_state(self, msg: Any, now: float) -> None:
        self.landed_state = int(msg.landed_state)

    def _attitude_target(self, msg: Any, now: float) -> None:
        self.rate_targets.append((now, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)))

    def _system_time(self, msg: Any, now: float) -> None:
        self._time(msg.time_boot_ms, now)
        if msg.time_unix_usec > 0:
            self.unix_offset = msg.time_unix_usec * 1e-6 - time.time()

    def _statustext(self, msg: Any, now: float) -> None:
        text = msg.text if isinstance(msg.text, str) else msg.text.decode("ascii", "replace")
        self.statustext.append((self.vehicle_time, int(msg.severity), text.rstrip("\x00")))

    def _param_value(self, msg: Any, now: float) -> None:
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        self.params[name.rstrip("\x00")] = float(msg.param_value)
        self.param_types[name.rstrip("\x00")] = int(msg.param_type)

    def vehicle_time_now(self, now: float) -> float | None:
        """Estimate of the vehicle clock at wall time ``now`` (s), from the newest message time."""
        if self.vehicle_time is None:
            return None
        return self.vehicle_time + (now - self.vehicle_time_received)


#: what :meth:`Telemetry.ingest` does with each message it records (the others are only counted)
_INGEST: dict[str, Callable[[Telemetry, Any, float], None]] = {
    "ATTITUDE": Telemetry._attitude,
    **{kind: Telemetry._altitude for kind in ALTITUDE_MESSAGES.values()},
    "ODOMETRY": Telemetry._odometry,
    "HEARTBEAT": Telemetry._heartbeat,
    "EXTENDED_SYS_STATE": Telemetry._extended_sys_state,
    "ATTITUDE_TARGET": Telemetry._attitude_target,
    "SYSTEM_TIME": Telemetry._system_time,
    "STATUSTEXT": Telemetry._statustext,
    "PARAM_VALUE": Telemetry._param_value,
}


class Inbox:
    """Messages received but not yet processed, so a tick's messages stop at its SYSTEM_TIME."""

    def __init__(self, link: MavLink, telemetry: Telemetry, clock: Callable[[], float] = time.monotonic):
        self.link = link
        self.telemetry = telemetry
        self.clock = clock
        self.queue: deque[tuple[float, Any]] = deque()

    def fill(self) -> None:
        now = self.clock()
        for msg in self.link.receive():
            self.queue.append((now, msg))

    def has(self, kind: str) -> bool:
        """True when a message of this type waits in the queue."""
        return any(m.get_type() == kind for _, m in self.queue)

    def arrival_of(self, kind: str) -> float | None:
        """Wall time (s) the first queued message of this type arrived, or None when none waits."""
        return next((t for t, m in self.queue if m.get_type() == kind), None)

    def process_all(self) -> None:
        """Ingest everything queued (wall-clock loop)."""
        while self.queue:
            now, msg = self.queue.popleft()
            self.telemetry.ingest(msg, now)

    def process_until_tick(self) -> int | None:
        """Ingest queued messages up to and including the next SYSTEM_TIME; return its time_boot_ms."""
        while self.queue:
            now, msg = self.queue.popleft()
            self.telemetry.ingest(msg, now)
            if msg._type == "SYSTEM_TIME":   # get_type()
                return int(msg.time_boot_ms)
        return None
