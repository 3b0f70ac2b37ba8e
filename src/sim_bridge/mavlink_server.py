"""MAVLink adapter of the simulator: links, encoding, decoding, and the clocked main loop.

:class:`MavlinkServer` puts a :class:`~sim_bridge.simulator.Simulator` on the wire as its autopilot
personality (system 1, component 1) per DESIGN §3:

- every control period a *tick*: ATTITUDE, the position messages that are due (those the personality
  has: LOCAL_POSITION_NED, ALTITUDE, GLOBAL_POSITION_INT), EXTENDED_SYS_STATE, then SYSTEM_TIME last
  as the end marker, all stamped with the time since boot and sent as one write per link (as PX4
  bundles its UDP output);
- on the wall clock: HEARTBEAT and SYS_STATUS (1 Hz per link), COMMAND_ACKs addressed to the sender,
  STATUSTEXT, PARAM_VALUE, AUTOPILOT_VERSION, HOME_POSITION;
- the clock: real-time pacing on absolute deadlines (with a speed factor), or lockstep (advance one
  period per answer, resend the tick every 0.1 s wall (at once when the companion repeats its answer to
  the tick before), fall back to real-time pacing after 0.5 s without
  an answer while armed, resume when answers return).

Links (:mod:`sim_bridge.transport`): UDP, a TCP server (one client at a time, reconnects accepted), a
TCP client, a serial device. Stream rates are per link, as PX4 and ArduPilot keep them: the *control
link* is the one whose setpoints the vehicle flies (the first link until setpoints come on another);
its ATTITUDE interval is the control period, and SET_MESSAGE_INTERVAL on another link (a ground
station) changes only what that link receives, decimated from the ticks.

Inputs are filtered as a vehicle does: frames from ourselves and frames addressed to another system or
component are ignored (counted), malformed bytes are counted and skipped, with a signing key only
correctly signed frames count (the first refused frame of each kind is logged), and with
``autopilot.setpoint_source`` / ``autopilot.command_sources`` only those sources' setpoints and
commands (COMMAND_LONG/INT, SET_MODE, the parameter messages) count. Nothing a peer sends can raise out
of :meth:`MavlinkServer.run`.
"""

from __future__ import annotations

import math
import os
import select
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from companion import mavlink_signing as signing
from sim_bridge import autopilot as apmod
from sim_bridge.clock import LockstepGate, RealTimePacer
from sim_bridge.link import COMPONENT_ID, SYSTEM_ID, Link, LinkStreams
from sim_bridge.physics import quaternion_from_euler
from sim_bridge.simulator import (
    CMD_SET_MESSAGE_INTERVAL,
    MSG_ALTITUDE,
    MSG_ATTITUDE,
    MSG_AUTOPILOT_VERSION,
    MSG_EXTENDED_SYS_STATE,
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_HOME_POSITION,
    MSG_LOCAL_POSITION_NED,
    MSG_ODOMETRY,
    MSG_SYS_STATUS,
    STREAMS,
    Simulator,
    Tick,
)
from sim_bridge.transport import parse_endpoint
from sim_bridge.truth_log import TruthLog

MSG_SET_MODE = 11

#: PX4 streams ATTITUDE_TARGET (#83) on its onboard link at 10 Hz: in offboard body-rate control its
#: body rates are the rate setpoint the vehicle flies (vehicle_rates_setpoint), a copy of the last
#: SET_ATTITUDE_TARGET taken, whoever sent it. A companion compares them with what it sent.
ATTITUDE_TARGET_INTERVAL = 0.1   # s of simulation time
#: s of simulation time within which control-link switches count as one contest (one line a second)
CONTEST_WINDOW = 1.0

#: Home of the local frame for GLOBAL_POSITION_INT (PX4 SITL's default, Zürich), deg and m AMSL.
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_M = 488.0
_EARTH_RADIUS = 6378137.0

_CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                 | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                 | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT)

#: SYS_STATUS sensor bits: 3D gyro, accel, mag, absolute pressure, attitude, z/altitude control,
#: motor outputs.
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)

#: Messages whose sources ``autopilot.command_sources`` restricts.
_COMMAND_TYPES = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
                            "PARAM_REQUEST_LIST"})

#: ODOMETRY's covariances: the upper right triangle of a 6×6 matrix, row by row; the diagonal's indices.
_COVARIANCE_DIAGONAL = (0, 6, 11, 15, 18, 20)


def _covariance(first: Sequence[float], second: Sequence[float]) -> list[float]:
    """ODOMETRY's 21 covariance entries as PX4 fills them (mavlink ODOMETRY.hpp): NaN, then the six
    variances (``first`` for x, y, z; ``second`` for the three rotations or rotation rates) on the
    diagonal; NaN in the first entry says "unknown" (MAVLink) where the estimator publishes none."""
    out = [math.nan] * 21
    for i, v in zip(_COVARIANCE_DIAGONAL, (*first, *second), strict=True):
        out[i] = v
    return out


def _odometry_message(o: Any, boot: float) -> Any:
    """ODOMETRY (#331) as PX4 v1.16 sends EKF2's vehicle_odometry: pose in MAV_FRAME_LOCAL_NED, velocity
    in MAV_FRAME_LOCAL_NED (EKF2 publishes it NED), body rates FRD, the attitude as a quaternion (body
    to NED), position and orientation variances on the pose covariance's diagonal (index 20 the
    heading's), velocity variances on the velocity covariance's, angular-rate variances unknown (NaN),
    ``reset_counter``, estimator type AUTOPILOT, quality 0 (EKF2 leaves it unset)."""
    a, pos, st = o.attitude, o.position, o.status
    q = quaternion_from_euler(a.roll, a.pitch, a.yaw)
    nan3 = (math.nan, math.nan, math.nan)
    if st is None:
        pose, vel, counter = [math.nan] * 21, [math.nan] * 21, 0
    else:
        pose = _covariance(st.position_variance, st.orientation_variance)
        vel = _covariance(st.velocity_variance, nan3)
        counter = st.reset_counter
    return mavlink.MAVLink_odometry_message(
        round((o.t - boot) * 1e6), mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED,
        pos.x, pos.y, pos.z, q, pos.vx, pos.vy, pos.vz, a.p, a.q, a.r, pose, vel, counter,
        mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT, 0)


@dataclass
class ServerCounters:
    """What the server counted on its links."""

    ticks: int = 0
    tick_resends: int = 0
    tick_resends_prompted: int = 0   # resent at once because the companion repeated its last answer
    repeated_answers: int = 0     # setpoints repeating the answer to the tick before (not applied again)
    malformed: int = 0            # bytes or frames that did not parse (CRC, length, prefix)
    unsigned_rejected: int = 0    # frames refused by signing (unsigned, another key, old timestamp)
    unaddressed: int = 0          # frames addressed to another system or component
    foreign_setpoints: int = 0    # setpoints from a source other than autopilot.setpoint_source
    foreign_commands: int = 0     # commands/parameter messages from outside autopilot.command_sources
    unsupported_setpoints: int = 0  # SET_ATTITUDE_TARGET the personality does not fly (type_mask)
    commands: int = 0
    param_requests: int = 0       # PARAM_REQUEST_READ, PARAM_REQUEST_LIST, PARAM_SET addressed to us
    ignored: int = 0              # frames of messages the vehicle does not read, and its own echoes
    lockstep_fallbacks: int = 0
    lockstep_resumes: int = 0
    control_link_changes: int = 0
    attitude_targets: int = 0     # ATTITUDE_TARGET sent (PX4: the rate setpoint flown, 10 Hz per link)
    restarts: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class MavlinkServer:
    """The simulator on one or more MAVLink links, paced by a real-time or lockstep clock.

    Parameters
    ----------
    sim : Simulator
        The in-process simulator (``sim.lockstep`` says which clock runs).
    urls : sequence of str
        Connection strings (:mod:`sim_bridge.transport`); the first is the companion's link (the control
        link until setpoints come on another), others mirror it (a ground station).
    speed : float
        Real-time speed factor (simulation s per wall s) when not in lockstep, and in fallback.
    duration : float, optional
        Stop at this simulation time (s); None runs until :meth:`stop`.
    truth_log : TruthLog, optional
        Where each tick's truth row goes.
    signing_key : bytes, optional
        MAVLink 2 signing key for every link.
    stderr : text stream
        Where connection, clock, restart and signing notices go.
    monotonic : callable
        Wall clock (s), ``time.monotonic`` by default.
    links : sequence of callable, optional
        Instead of ``urls``: one factory per link, called with the link's index and its streams
        (in process, :mod:`sim_bridge.inprocess`: message objects instead of bytes).

    Raises
    ------
    ValueError
        A connection string that is not one (the message says what was expected).
    OSError
        A link that cannot be opened (address, connection refused, device).
    """

    def __init__(self, sim: Simulator, urls: Sequence[str], *, speed: float = 1.0,
                 duration: float | None = None, truth_log: TruthLog | None = None,
                 signing_key: bytes | None = None, stderr: TextIO = sys.stderr,
                 monotonic: Callable[[], float] = time.monotonic,
                 links: Sequence[Callable[[int, LinkStreams], Link]] | None = None) -> None:
        self.sim = sim
        self.links: list[Link] = []
        if links is not None:   # in process: links made by the caller (sim_bridge.inprocess)
            self.links = [make(i, LinkStreams(self._default_intervals())) for i, make in enumerate(links)]
        else:
            endpoints = [parse_endpoint(u) for u in urls]
            try:
                for i, ep in enumerate(endpoints):
                    self.links.append(Link(ep, i, LinkStreams(self._default_intervals()), signing_key))
            except Exception:
                self.close()
                raise
        self.control = self.links[0]
        self.signing_key = signing_key
        self.signing = signing_key is not None
        self.lockstep = sim.lockstep
        self.duration = duration
        self.truth_log = truth_log
        self.stderr = stderr
        self.now = monotonic
        ap_cfg = sim.config.autopilot
        self.pacer = RealTimePacer(sim.control_period, speed)
        self.gate = LockstepGate(ap_cfg.lockstep_resend_interval, ap_cfg.lockstep_fallback_timeout)
        src = ap_cfg.setpoint_source
        self.setpoint_source = None if src is None else (src.system, src.component)
        self.command_sources = (None if ap_cfg.command_sources is None
                                else frozenset((s.system, s.component) for s in ap_cfg.command_sources))
        self.counters = ServerCounters()
        self._stop = False
        self.finished = False   # duration reached
        self._tick: Tick | None = None
        self._bundles: list[list[Any]] = [[] for _ in self.links]
        self._was_armed = False
        self._hb_state = (sim.autopilot.armed, sim.autopilot.custom_mode)
        self._boots = sim.boots
        self._boot_unix = time.time()
        self._logged: set[str] = set()
        # ATTITUDE_TARGET: the body rates of the last rate setpoint taken, as received (PX4 copies
        # them unchanged), and each link's next due time (simulation s)
        self._rates_flown: tuple[float, float, float] | None = None
        self._target_due = [0.0 for _ in self.links]
        # control-link switches: time of the last one and of the last line said, switches not yet said,
        # and whether setpoints come on more than one link (switches within CONTEST_WINDOW)
        self._switch_t: float | None = None
        self._switch_said_t = -math.inf
        self._switches_unsaid = 0
        self._contested = False
        sim.on_period_change = self._period_changed

    def _default_intervals(self) -> dict[int, float | None]:
        rates = self.sim.config.autopilot.stream_rates
        return {mid: (None if getattr(rates, name) <= 0 else 1.0 / getattr(rates, name))
                for mid, name in STREAMS.items()}

    # ------------------------------------------------------------------ control

    def stop(self) -> None:
        """Ask the main loop to end after the current step (safe from a signal handler)."""
        self._stop = True

    def close(self) -> None:
        for lk in self.links:
            lk.close()

    def run(self) -> None:
        """Serve until ``duration`` of simulation time has passed or :meth:`stop` is called.

        Raises
        ------
        sim_bridge.physics.PhysicsTermination
            When the physics terminates (the caller logs the reason and exits 5).
        """
        self.start(self.now())
        while not self._stop and not self.finished:
            wake = self.iterate(self.now())
            if wake is not None:
                self._poll(max(0.0, wake - self.now()))
        self._contest_lines(self.sim.t, final=True)

    def start(self, now: float) -> None:
        """The first heartbeat and tick, and the pacer's start (before the first :meth:`iterate`)."""
        self._wall_tasks(now)
        self._new_tick(now)
        self.pacer.start(now)

    def iterate(self, now: float) -> float | None:
        """One turn of the main loop at wall time ``now``, without waiting or reading the links.

        Returns
        -------
        float or None
            The wall time to wait for input until (the caller polls the links meanwhile), or None
            to turn again at once (a period was advanced, or the clock changed); :attr:`finished`
            is True once ``duration`` has passed.
        """
        gate = self.gate
        self._wall_tasks(now)
        armed = self.sim.autopilot.armed
        if armed and not self._was_armed:
            gate.activity(now)   # the fallback timer counts only armed waiting
        self._was_armed = armed
        if self.lockstep and not gate.in_fallback:
            if gate.answered:
                self.finished = self._advance(now)
                return None
            if gate.resend_due(now):
                self._resend_tick(now, armed)
                gate.resent(now)
                self.counters.tick_resends += 1
            if gate.fallback_due(now, armed):
                gate.enter_fallback()
                self.counters.lockstep_fallbacks = gate.fallbacks
                self._announce(apmod.SEVERITY_WARNING,
                               f"Lockstep: no answer {gate.fallback_timeout:g} s, real time")
                self.pacer.start(now)
                return None
            wake = min(gate.next_resend(), self._next_heartbeat())
            if armed:
                wake = min(wake, gate.next_fallback())
            return wake
        if self.pacer.due(now):
            self.pacer.consume(now)
            self.finished = self._advance(now)
            return None
        return min(self.pacer.deadline(), self._next_heartbeat())

    def pump(self, now: float) -> float:
        """In process (no select, no sleep): take in what the links hold, then turn the loop until it
        would wait; the wall time it would wait until. The same steps as :meth:`run`'s, in the same order."""
        self._take_input(now)
        while not self._stop and not self.finished:
            wake = self.iterate(now)
            if wake is not None:
                return wake
        return math.inf

    # ------------------------------------------------------------------ ticks

    def _advance(self, now: float) -> bool:
        """One control period of physics, then the next tick; True when the run is over."""
        self.sim.advance_period()
        self._contest_lines(self.sim.t)
        self._flush_statustext()
        self._heartbeat_on_change()
        self._new_tick(self.now())
        return self.duration is not None and self.sim.t >= self.duration - 0.5 * self.sim.physics_dt

    def _new_tick(self, now: float) -> None:
        tick = self.sim.sample_tick()
        self._tick = tick
        self._bundles = self._encode_tick(tick)
        self.counters.ticks += 1
        self._send_tick()
        self.gate.tick_sent(tick.time_boot_ms, now)
        # Logged after sending: in lockstep the controller works on the tick meanwhile.
        if self.truth_log is not None:
            self.truth_log.write(tick.truth)

    def _resend_tick(self, now: float, armed: bool) -> None:
        """Send the current, unanswered tick again."""
        if not armed and self.gate.unanswered_for(now) >= self.gate.fallback_timeout - 1e-9:
            # time stands still, disarmed, nobody answering (a companion starting up, or none):
            # resend what an autopilot streaming meanwhile sends. A lost answer's resend, the
            # companion still at work, stays the tick as it was (the run is the unfaulted one).
            self._bundles = self._encode_tick(self.sim.standing_tick(self._tick))
        self._send_tick()

    def _send_tick(self) -> None:
        t = self.sim.t
        for lk, msgs in zip(self.links, self._bundles, strict=True):
            n = lk.send_bundle(msgs)
            if lk.capacity is not None:
                self._account(lk, t, n)

    def _encode_tick(self, tick: Tick) -> list[list[Any]]:
        """Each link's bundle for this tick: the whole tick on the control link, the streams that are
        due on the others (ending with EXTENDED_SYS_STATE and SYSTEM_TIME when anything is)."""
        ap = self.sim.autopilot
        have = ap.position_messages()
        ms = tick.time_boot_ms
        boot = self.sim.boot_t

        def ms_of(sample: Any) -> int:
            # A sample carries the time it was taken, since boot (an autopilot publishing on a grid
            # may send an older one than the tick's).
            return round((sample.t - boot) * 1000.0)

        def this_boot(sample: Any) -> Any:
            # a sample taken before a restart (published late, on the autopilot's grid) is of the
            # previous boot: its time since this boot would be negative, which no uint32 field holds
            return sample if sample is not None and sample.t >= boot - 1e-9 else None

        earlier = [mavlink.MAVLink_attitude_message(ms_of(e), e.roll, e.pitch, e.yaw, e.p, e.q, e.r)
                   for e in getattr(tick, "earlier_attitudes", ()) if this_boot(e) is not None]
        att = None
        a = this_boot(tick.attitude)
        if a is not None:
            att = mavlink.MAVLink_attitude_message(ms_of(a), a.roll, a.pitch, a.yaw, a.p, a.q, a.r)
        pos = this_boot(tick.position)
        position: dict[int, Any] = {}
        due = {MSG_LOCAL_POSITION_NED: tick.send_local_position, MSG_ALTITUDE: tick.send_altitude,
               MSG_GLOBAL_POSITION_INT: tick.send_global_position}
        if pos is not None:
            if len(self.links) == 1 and self.links[0] is self.control:
                # the control link alone: only the position messages due on it are sent
                have = [mid for mid in have if due[mid]]
            pms = ms_of(pos)
            if MSG_LOCAL_POSITION_NED in have:
                position[MSG_LOCAL_POSITION_NED] = mavlink.MAVLink_local_position_ned_message(
                    pms, pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz)
            if MSG_ALTITUDE in have:
                h = pos.altitude
                position[MSG_ALTITUDE] = mavlink.MAVLink_altitude_message(
                    pms * 1000, HOME_ALT_M + h, HOME_ALT_M + h, h, h, h, h)
            if MSG_GLOBAL_POSITION_INT in have:
                position[MSG_GLOBAL_POSITION_INT] = self._global_position(pms, pos, a)
        target = self._attitude_target(ms)
        odometry = [_odometry_message(o, boot) for o in tick.odometry if this_boot(o) is not None]
        tail = [mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, tick.landed_state),
                mavlink.MAVLink_system_time_message(int(self._boot_unix * 1e6) + ms * 1000, ms)]
        control = (earlier + ([att] if att is not None else []) + [m for mid, m in position.items() if due[mid]]
                   + odometry + tail)
        t, tol = tick.t, 0.25 * self.sim.physics_dt
        bundles = []
        for i, lk in enumerate(self.links):
            extra: list[Any] = []
            if target is not None and t >= self._target_due[i] - tol:
                self._target_due[i] = t + ATTITUDE_TARGET_INTERVAL
                self.counters.attitude_targets += 1
                extra = [target]
            if lk is self.control:
                bundles.append(control[:-2] + extra + control[-2:])
                continue
            own: list[Any] = []
            st = lk.streams
            if att is not None and st.ready(MSG_ATTITUDE, t, tol):
                st.consume(MSG_ATTITUDE, t, tol)
                own.append(att)
            for mid, m in position.items():
                if st.ready(mid, t, tol):
                    st.consume(mid, t, tol)
                    own.append(m)
            own += extra
            if odometry and st.ready(MSG_ODOMETRY, t, tol):
                st.consume(MSG_ODOMETRY, t, tol)
                own.append(odometry[-1])
            bundles.append(own + tail if own else [])
        return bundles

    def _attitude_target(self, ms: int) -> Any:
        """PX4's ATTITUDE_TARGET while it flies an offboard rate setpoint (None otherwise, or ArduPilot).

        type_mask 128 (the attitude is not the target), q identity, the body rates as taken; PX4 fills
        thrust from its last attitude setpoint, which offboard rate control does not update: 0 here.
        """
        ap = self.sim.autopilot
        if self._rates_flown is None or ap.personality != "px4" or not (ap.armed and ap.in_control_mode()):
            return None
        p, q, r = self._rates_flown
        return mavlink.MAVLink_attitude_target_message(ms, 128, (1.0, 0.0, 0.0, 0.0), p, q, r, 0.0)

    def _global_position(self, ms: int, pos: Any, att: Any) -> Any:
        ap = self.sim.autopilot
        h = pos.altitude
        alt_q, climb_q = ap.altitude_resolution()
        rel_mm = round(h / alt_q) * round(alt_q * 1000) if alt_q > 0 else round(h * 1000)

        def cm(v: float) -> int:
            c = round(v * 100) if climb_q <= 0 else round(v / climb_q) * round(climb_q * 100)
            return max(-32768, min(32767, c))

        hdg = 65535 if att is None else round(math.degrees(att.yaw) % 360.0 * 100) % 36000
        if ap.has_position_fix():
            lat0 = math.radians(HOME_LAT_DEG)
            lat = HOME_LAT_DEG + math.degrees(pos.x / _EARTH_RADIUS)
            lon = HOME_LON_DEG + math.degrees(pos.y / (_EARTH_RADIUS * math.cos(lat0)))
            return mavlink.MAVLink_global_position_int_message(
                ms, round(lat * 1e7), round(lon * 1e7), round((HOME_ALT_M + h) * 1000), rel_mm,
                cm(pos.vx), cm(pos.vy), cm(pos.vz), hdg)
        # No position (ArduPilot without GPS): lat/lon unknown (0), altitude from the barometer only.
        return mavlink.MAVLink_global_position_int_message(ms, 0, 0, rel_mm, rel_mm, 0, 0, cm(pos.vz), hdg)

    def _period_changed(self, period: float) -> None:
        self.pacer.set_period(period, self.now())

    def _account(self, lk: Link, t: float, nbytes: int) -> None:
        """Bytes a serial link carries per simulation second, against what its baud rate carries."""
        window = lk.tx_window
        window[1] += nbytes
        span = t - window[0]
        if span < 1.0 - 1e-9:
            return
        rate = window[1] / span
        lk.tx_window = [t, 0.0]
        assert lk.capacity is not None
        if rate > lk.capacity and not lk.bandwidth_warned:
            lk.bandwidth_warned = True
            self._note(f"{lk.url}: the streams asked for need about {rate:,.0f} B/s, more than "
                       f"{lk.endpoint.baud} baud carries ({lk.capacity:,.0f} B/s): on a real line frames "
                       "would come late or be lost; lower the stream rates or raise the baud rate")
        elif rate <= lk.capacity and lk.bandwidth_warned:
            lk.bandwidth_warned = False
            self._note(f"{lk.url}: the streams fit in {lk.endpoint.baud} baud again ({rate:,.0f} B/s)")

    # ------------------------------------------------------------------ wall-clock traffic

    def _heartbeat_interval(self, lk: Link) -> float:
        return lk.heartbeat_interval if lk.heartbeat_interval is not None else self.sim.heartbeat_interval

    def _next_heartbeat(self) -> float:
        return min(lk.next_heartbeat for lk in self.links)

    def _wall_tasks(self, now: float) -> None:
        for lk in self.links:
            tr = lk.transport
            tr.maintain(now)
            if tr.events:
                for line in tr.events:
                    self._note(line)
                tr.events.clear()
            if now >= lk.next_heartbeat:
                iv = self._heartbeat_interval(lk)
                nxt = lk.next_heartbeat + iv
                lk.next_heartbeat = nxt if nxt > now else now + iv
                lk.send_bundle([self._heartbeat(), self._sys_status()])
        self._flush_statustext()

    def _heartbeat_on_change(self) -> None:
        # A mode or arming change (commanded, failsafe or auto-disarm) shows at once in a heartbeat,
        # sent before the next tick: at 1 Hz of wall time a lockstep run at 10x would show it only
        # ~10 s of simulation later.
        ap = self.sim.autopilot
        state = (ap.armed, ap.custom_mode)
        if state != self._hb_state:
            self._hb_state = state
            self._broadcast([self._heartbeat()])

    def _heartbeat(self) -> Any:
        ap = self.sim.autopilot
        return mavlink.MAVLink_heartbeat_message(ap.mav_type, ap.mav_autopilot, self.sim.base_mode(),
                                                 ap.custom_mode, ap.system_status(), 3)

    def _sys_status(self) -> Any:
        c = self.counters
        errors = min(65535, c.malformed + c.unsigned_rejected)
        # The geofence bit is healthy (no breach) though absent, as PX4 reports it; ground stations
        # read a missing health bit as a breach.
        return mavlink.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE,
                                                  0, 16000, -1, 100, 0, errors, 0, 0, 0, 0)

    def _autopilot_version(self) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES, self.sim.autopilot.flight_sw_version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1,
            [0] * 18)

    def _home_position(self) -> Any:
        return mavlink.MAVLink_home_position_message(
            round(HOME_LAT_DEG * 1e7), round(HOME_LON_DEG * 1e7), round(HOME_ALT_M * 1000), 0.0, 0.0, 0.0,
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, self.sim.time_boot_ms * 1000)

    def _note(self, text: str) -> None:
        """One line on stderr (connections, signing, command sources, bandwidth)."""
        print(f"sim-bridge: {text}", file=self.stderr, flush=True)

    def _note_once(self, kind: str, text: str) -> None:
        if kind not in self._logged:
            self._logged.add(kind)
            self._note(text)

    def _announce(self, severity: int, text: str) -> None:
        """STATUSTEXT to every link and the same line on stderr (clock changes, restarts)."""
        self._note(f"t={self.sim.t:.3f} s: {text}")
        self._broadcast([self._statustext(severity, text)])

    def _flush_statustext(self) -> None:
        msgs = self.sim.autopilot.messages
        if msgs:
            out = [self._statustext(sev, text) for sev, text in msgs]
            msgs.clear()
            self._broadcast(out)

    @staticmethod
    def _statustext(severity: int, text: str) -> Any:
        return mavlink.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50])

    def _broadcast(self, msgs: Sequence[Any]) -> None:
        for lk in self.links:
            lk.send_bundle(msgs)

    def _param_value(self, index: int) -> Any:
        params = self.sim.autopilot.params
        p = params.at(index)
        return mavlink.MAVLink_param_value_message(p.name.encode("ascii"), float(p.value), p.kind, len(params),
                                                   index)

    # ------------------------------------------------------------------ input

    def _poll(self, timeout: float) -> None:
        rfds: list[int] = []
        wfds: list[int] = []
        for lk in self.links:
            rfds += lk.transport.read_fds()
            wfds += lk.transport.write_fds()
        if rfds or wfds:
            try:
                readable, writable, _ = select.select(rfds, wfds, [], timeout)
            except (OSError, ValueError):
                readable, writable = rfds, wfds
                time.sleep(min(timeout, 0.01))
            for lk in self.links:
                if any(fd in writable for fd in lk.transport.write_fds()):
                    lk.transport.flush()
            if not readable:
                return
        else:
            time.sleep(min(timeout, 0.01))
            readable = []
        now = self.now()
        self._take_input(now, readable)

    def _take_input(self, now: float, readable: Sequence[int] | None = None) -> None:
        """Handle what the links hold (those with a readable descriptor, or none to select on)."""
        for lk in self.links:
            fds = lk.transport.read_fds()
            if readable is None or any(fd in readable for fd in fds) or not fds:
                for msg in lk.read():
                    self._handle(lk, msg, now)
        self._flush_statustext()

    @staticmethod
    def _addressed(target_system: int, target_component: int) -> bool:
        return target_system in (0, SYSTEM_ID) and target_component in (0, COMPONENT_ID)

    def _handle(self, link: Link, msg: Any, now: float) -> None:
        try:
            self._dispatch(link, msg, now)
        except Exception as exc:   # a peer's frame must never take the simulator down
            key = f"handler_error_{type(exc).__name__}"
            self.counters.extra[key] = self.counters.extra.get(key, 0) + 1

    def _dispatch(self, link: Link, msg: Any, now: float) -> None:
        c = self.counters
        if msg is None:
            c.malformed += 1
            return
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                c.unsigned_rejected += 1
                self._signing_rejected(link, msg)
            else:
                c.malformed += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (SYSTEM_ID, COMPONENT_ID):
            c.ignored += 1   # our own echo
            return
        if mtype in _COMMAND_TYPES and not self._command_allowed(link, mtype, src):
            return
        if mtype == "SET_ATTITUDE_TARGET":
            self._on_attitude_target(link, msg, src)
        elif mtype == "HIL_ACTUATOR_CONTROLS":
            self._on_actuator_controls(link, msg, src)
        elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(link, msg, src, now)
        elif mtype == "SET_MODE":
            self._on_set_mode(link, msg, src, now)
        elif mtype in ("PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"):
            self._on_param(link, msg)
        else:
            c.ignored += 1

    def _signing_rejected(self, link: Link, msg: Any) -> None:
        data = bytes(getattr(msg, "data", b""))
        assert self.signing_key is not None
        kind = signing.rejection_kind(data, self.signing_key)
        key = f"signing_{kind.split()[0]}"
        self.counters.extra[key] = self.counters.extra.get(key, 0) + 1
        ident = signing.frame_identity(data)
        what = "frame"
        if ident is not None:
            cls = mavlink.mavlink_map.get(ident[0])
            what = f"{cls.msgname if cls is not None else f'message {ident[0]}'} from {ident[1]}/{ident[2]}"
        self._note_once(key, f"signing: refused {what} on {link.url}: {kind}; only frames signed with the "
                             "key count (the first of its kind; later ones are only counted)")

    def _command_allowed(self, link: Link, mtype: str, src: tuple[int, int]) -> bool:
        if self.command_sources is None or src in self.command_sources:
            return True
        self.counters.foreign_commands += 1
        self._note_once(f"foreign_{mtype}", f"refused a {mtype} from {src[0]}/{src[1]} on {link.url}: not one "
                        "of autopilot.command_sources (the first of its kind; later ones are only counted)")
        return False

    def _setpoint_allowed(self, src: tuple[int, int]) -> bool:
        if self.setpoint_source is not None and src != self.setpoint_source:
            self.counters.foreign_setpoints += 1
            return False
        return True

    def _take_control(self, link: Link) -> None:
        """Setpoints came on ``link``: it becomes the control link, its stream intervals the simulator's."""
        old = self.control
        if link is old:
            return
        sim = self.sim
        t = sim.t
        # The old control link keeps what it had, now from its own schedule.
        for mid in STREAMS:
            old.streams.set(mid, old.streams.intervals[mid], t)
        self.control = link
        for mid in STREAMS:
            iv = link.streams.intervals[mid]
            us = -1.0 if iv is None else iv * 1e6
            if sim.set_message_interval(mid, us) != apmod.MAV_RESULT_ACCEPTED:
                sim.set_message_interval(mid, 0)   # ATTITUDE cannot be off on the control link
                link.streams.intervals[mid] = link.streams.defaults[mid]
        self.counters.control_link_changes += 1
        self._said_switch(t, link)

    def _said_switch(self, t: float, link: Link) -> None:
        """One line per change of owner; while setpoints come on two links at once (a contested control
        link, switching at every setpoint) one line when it starts, then a line a second at most with
        the count of switches, and one when it ends (:meth:`_contest_lines`)."""
        contested = self._switch_t is not None and t - self._switch_t < CONTEST_WINDOW
        self._switch_t = t
        if contested and self._contested:
            self._switches_unsaid += 1
            self._contest_lines(t)
            return
        self._switch_said_t = t
        if contested:
            self._contested = True
            self._note(f"t={t:.3f} s: control link contested: setpoints come on more than one link, now on "
                       f"{link.url}; its switches are counted and said once a second at most")
            return
        self._note(f"t={t:.3f} s: setpoints now come on {link.url}: it is the control link (its "
                   f"ATTITUDE interval, {self.sim.control_period * 1e3:g} ms, is the control period)")

    def _contest_lines(self, t: float, final: bool = False) -> None:
        """While the control link is contested: the switches not yet said, once a second; the end of it."""
        if not self._contested:
            return
        over = final or (self._switch_t is not None and t - self._switch_t >= CONTEST_WINDOW)
        if not over and t - self._switch_said_t < CONTEST_WINDOW:
            return
        n, self._switches_unsaid = self._switches_unsaid, 0
        since, self._switch_said_t = self._switch_said_t, t
        if over:
            self._contested = False
        if n or over:
            self._note(f"t={t:.3f} s: control link contested: {n} switch{'' if n == 1 else 'es'} since "
                       f"t={since:.3f} s, now on {self.control.url}"
                       + ("; the contest is over" if over else ""))

    def _on_attitude_target(self, link: Link, msg: Any, src: tuple[int, int]) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.unaddressed += 1
            return
        if not self._setpoint_allowed(src):
            return
        self._take_control(link)
        if self._repeated_answer(msg.time_boot_ms):
            return
        rejected = self.sim.autopilot.counters.rejected_setpoints
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        self.sim.attitude_target(msg.type_mask, rates, msg.thrust)
        if self.sim.autopilot.counters.rejected_setpoints > rejected:
            if msg.type_mask != 128:
                self.counters.unsupported_setpoints += 1
        elif msg.type_mask == 128:
            self._rates_flown = rates
        if self.lockstep:
            # Even a rejected setpoint answers the tick it names: the controller is alive, and the
            # vehicle's own failsafes deal with what it sends.
            self._answer(msg.time_boot_ms)

    def _on_actuator_controls(self, link: Link, msg: Any, src: tuple[int, int]) -> None:
        # No target fields: filtered by source only.
        if not self._setpoint_allowed(src):
            return
        self._take_control(link)
        answer = self.lockstep and msg.flags & 1 and msg.time_usec % 1000 == 0
        if answer and self._repeated_answer(msg.time_usec // 1000):
            return
        self.sim.motor_setpoint(msg.controls[:4])
        if answer:
            self._answer(msg.time_usec // 1000)

    def _repeated_answer(self, tick_ms: int) -> bool:
        """A lockstep answer to the tick before the current one: the companion did not get the
        current tick (or its answer was lost), so send the tick again now; the setpoint it carries
        was flown in its own period and is not applied again (arriving after the current tick's
        answer, reordered, it would replace it)."""
        gate = self.gate
        if not self.lockstep or gate.in_fallback or not gate.is_repeat_of_previous(tick_ms):
            return False
        self.counters.repeated_answers += 1
        now = self.now()
        if gate.prompt_due(now):
            self._resend_tick(now, self.sim.autopilot.armed)
            gate.prompted(now)
            self.counters.tick_resends_prompted += 1
        return True

    def _answer(self, tick_ms: int) -> None:
        gate = self.gate
        current = gate.tick_ms if gate.tick_ms is not None else -1
        answered = gate.answer(tick_ms)
        # In fallback the clock runs on, so an answer may name a tick a few periods old: any answer
        # to a recent tick shows the controller is back.
        recent = answered or 0 <= current - tick_ms <= 10 * self.sim.control_period * 1000
        if gate.in_fallback and recent:
            gate.leave_fallback()
            self.counters.lockstep_resumes += 1
            self._announce(apmod.SEVERITY_NOTICE, "Lockstep: answers back, lockstep resumed")

    def _on_command(self, link: Link, msg: Any, src: tuple[int, int], now: float) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.unaddressed += 1
            return
        self.counters.commands += 1
        if msg.get_type() == "COMMAND_LONG":
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x, msg.y, msg.z)
        try:
            if msg.command == CMD_SET_MESSAGE_INTERVAL and link is not self.control:
                result, replies = self._link_message_interval(link, params[0], params[1]), []
            elif msg.command == CMD_SET_MESSAGE_INTERVAL and params[0] == MSG_HEARTBEAT:
                result, replies = self._link_message_interval(link, params[0], params[1]), []
            else:
                result, replies = self.sim.command(msg.command, params)
                if msg.command == CMD_SET_MESSAGE_INTERVAL and result == apmod.MAV_RESULT_ACCEPTED:
                    self._record_interval(link, params[0], params[1])
        except Exception as exc:   # PhysicsTermination is not raised here; anything else is a bug
            key = f"command_error_{type(exc).__name__}"
            self.counters.extra[key] = self.counters.extra.get(key, 0) + 1
            result, replies = apmod.MAV_RESULT_FAILED, []   # still acknowledged, as every command is
        ack = mavlink.MAVLink_command_ack_message(msg.command, result, 0, 0, src[0], src[1])
        out = [ack]
        for mid in replies:
            if mid == MSG_AUTOPILOT_VERSION:
                out.append(self._autopilot_version())
            elif mid == MSG_HEARTBEAT:
                out.append(self._heartbeat())
            elif mid == MSG_SYS_STATUS:
                out.append(self._sys_status())
            elif mid == MSG_HOME_POSITION:
                out.append(self._home_position())
            elif mid == MSG_EXTENDED_SYS_STATE:
                out.append(mavlink.MAVLink_extended_sys_state_message(
                    mavlink.MAV_VTOL_STATE_UNDEFINED, self.sim.autopilot.landed_state(self.sim.landed)))
        # The ACK goes back on the link it came from; mode changes show on every link's heartbeat.
        link.send_bundle(out)
        self._after_command(now, src)

    def _after_command(self, now: float, src: tuple[int, int]) -> None:
        if self.sim.boots != self._boots:
            self._boots = self.sim.boots
            self._restarted(src)
        self._flush_statustext()
        self.gate.activity(now)
        self._heartbeat_on_change()

    def _restarted(self, src: tuple[int, int]) -> None:
        """The vehicle restarted: every link's streams back to their defaults, a heartbeat at once."""
        self.counters.restarts += 1
        for lk in self.links:
            lk.streams.reset()
            lk.heartbeat_interval = None
        self._announce(apmod.SEVERITY_NOTICE,
                       f"Restarted by {src[0]}/{src[1]}: disarmed, {self.sim.autopilot.mode_name}")
        self._hb_state = (None, None)   # type: ignore[assignment]   # force the heartbeat out

    def _link_message_interval(self, link: Link, msg_id: float, interval_us: float) -> int:
        """SET_MESSAGE_INTERVAL on a link that is not the control link (or HEARTBEAT on any): only that
        link's streams change. ATTITUDE intervals are held to the control-period rule, so that the link
        can become the control link."""
        if not (math.isfinite(msg_id) and math.isfinite(interval_us)):
            return apmod.MAV_RESULT_DENIED
        mid = int(msg_id)
        if mid == MSG_HEARTBEAT:
            if interval_us == 0:
                link.heartbeat_interval = None
            elif interval_us > 0:
                link.heartbeat_interval = interval_us * 1e-6
            else:
                return apmod.MAV_RESULT_DENIED
            return apmod.MAV_RESULT_ACCEPTED
        if mid not in STREAMS or not self.sim.has_stream(mid):
            return apmod.MAV_RESULT_DENIED
        if mid == MSG_ATTITUDE and interval_us > 0 and not self.sim.valid_control_interval(interval_us):
            return apmod.MAV_RESULT_DENIED
        self._record_interval(link, msg_id, interval_us)
        return apmod.MAV_RESULT_ACCEPTED

    def _record_interval(self, link: Link, msg_id: float, interval_us: float) -> None:
        mid = int(msg_id)
        if mid not in STREAMS:
            return
        st = link.streams
        if interval_us == 0:
            interval = st.defaults[mid]
        elif interval_us < 0:
            interval = None
        else:
            interval = interval_us * 1e-6
        st.set(mid, interval, self.sim.t)

    def _on_set_mode(self, link: Link, msg: Any, src: tuple[int, int], now: float) -> None:
        if msg.target_system not in (0, SYSTEM_ID):
            self.counters.unaddressed += 1
            return
        self.counters.commands += 1
        result = self.sim.set_mode_message(msg.base_mode, msg.custom_mode)
        if self.sim.autopilot.acknowledges_set_mode:
            # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id (11).
            link.send_bundle([mavlink.MAVLink_command_ack_message(MSG_SET_MODE, result, 0, 0, src[0], src[1])])
        self._after_command(now, src)

    def _on_param(self, link: Link, msg: Any) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.unaddressed += 1
            return
        self.counters.param_requests += 1
        params = self.sim.autopilot.params
        # autopilot.missing_params: a rehearsal of an autopilot without them (never reported, never set)
        hidden = self.sim.config.autopilot.missing_params
        mtype = msg.get_type()
        if mtype == "PARAM_REQUEST_LIST":
            link.send_bundle([self._param_value(i) for i in range(len(params)) if params.at(i).name not in hidden])
            return
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "ignore")
        name = name.rstrip("\x00")
        if mtype == "PARAM_REQUEST_READ":
            index = msg.param_index
            if index < 0:
                found = params.index(name)
                if found is None:
                    return   # PX4 and ArduPilot stay silent on unknown names
                index = found
            if 0 <= index < len(params) and params.at(index).name not in hidden:
                link.send_bundle([self._param_value(index)])
            return
        found = params.index(name)
        if found is None or name in hidden:
            return
        # Stored if writable and sane; the answer is the value in force either way (as PX4 and
        # ArduPilot answer a set), to every link, so that a ground station sees the change too.
        params.set(name, float(msg.param_value))
        self._broadcast([self._param_value(found)])
