"""MAVLink adapter of the simulator: links, encoding, decoding, and the clocked main loop.

:class:`MavlinkServer` puts a :class:`~sim_bridge.simulator.Simulator` on the wire as a PX4-like
vehicle (system 1, component 1) per DESIGN §3:

- every control period a *tick*: ATTITUDE, the position messages that are due (LOCAL_POSITION_NED,
  ALTITUDE, GLOBAL_POSITION_INT), EXTENDED_SYS_STATE, then SYSTEM_TIME last as the end marker, all
  stamped with simulation time and sent as one datagram per link (as PX4 bundles its UDP output);
- on the wall clock: HEARTBEAT and SYS_STATUS (1 Hz), COMMAND_ACKs addressed to the sender,
  STATUSTEXT, PARAM_VALUE, AUTOPILOT_VERSION;
- the clock: real-time pacing on absolute deadlines (with a speed factor), or lockstep (advance one
  period per answer, resend the tick every 0.1 s wall, fall back to real-time pacing after 0.5 s without
  an answer while armed, resume when answers return).

Inputs are filtered as a vehicle does: frames from ourselves and frames addressed to another system or
component are ignored (counted), malformed bytes are counted and skipped, and with a signing key only
correctly signed frames count. Nothing a peer sends can raise out of :meth:`MavlinkServer.run`.
"""

from __future__ import annotations

import math
import os
import select
import struct
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TextIO

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from sim_bridge import autopilot as apmod
from sim_bridge.clock import LockstepGate, RealTimePacer
from sim_bridge.simulator import (
    MSG_ALTITUDE,
    MSG_ATTITUDE,
    MSG_AUTOPILOT_VERSION,
    MSG_EXTENDED_SYS_STATE,
    MSG_GLOBAL_POSITION_INT,
    MSG_HEARTBEAT,
    MSG_LOCAL_POSITION_NED,
    MSG_SYS_STATUS,
    MSG_SYSTEM_TIME,
    Simulator,
    Tick,
)
from sim_bridge.truth_log import TruthLog

SYSTEM_ID = 1
COMPONENT_ID = 1

#: Home of the local frame for GLOBAL_POSITION_INT (PX4 SITL's default, Zürich), deg and m AMSL.
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_M = 488.0
_EARTH_RADIUS = 6378137.0

#: flight_sw_version as PX4 encodes it: major, minor, patch, type (255 = release): "1.14.0".
FLIGHT_SW_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255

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

# Tick messages packed here rather than by pymavlink (the same bytes: MAVLink 2 header, payload with
# the trailing zeros trimmed, CRC with crc_extra), for unsigned links: they have scalar fields only,
# so the wire order is the whole recipe. Signed links and other messages go through pymavlink.
_FAST_PACK: dict[type, tuple[int, Any, tuple[str, ...], bytes]] = {}
for _mid in (MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_ALTITUDE, MSG_GLOBAL_POSITION_INT,
             MSG_EXTENDED_SYS_STATE, MSG_SYSTEM_TIME):
    _cls = mavlink.mavlink_map[_mid]
    if sum(_cls.lengths) == len(_cls.lengths):
        _FAST_PACK[_cls] = (_mid, _cls.unpacker, tuple(_cls.ordered_fieldnames), bytes((_cls.crc_extra,)))
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)   # fastcrc's CRC-16/MCRF4XX, as pymavlink uses it
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _pack_fast(msg: Any, spec: tuple[int, Any, tuple[str, ...], bytes], seq: int, src_system: int,
               src_component: int) -> bytes:
    """``msg.pack(mav)`` for an unsigned MAVLink 2 link, without pymavlink's per-frame objects."""
    msg_id, unpacker, names, crc_extra = spec
    payload = unpacker.pack(*[getattr(msg, n) for n in names])
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:
        plen -= 1
    frame = _HEADER.pack(253, plen, 0, 0, seq, src_system, src_component, msg_id & 0xFFFF, msg_id >> 16) \
        + payload[:plen]
    return frame + _CRC.pack(_mcrf4xx(crc_extra, _mcrf4xx(frame[1:], 0xFFFF)))


_TYPE_MASK_IGNORE_RATES = 0b0000_0111
_TYPE_MASK_IGNORE_THRUST = 0b0100_0000
_TYPE_MASK_IGNORE_ATTITUDE = 0b1000_0000


@dataclass
class ServerCounters:
    """What the server counted on its links."""

    ticks: int = 0
    tick_resends: int = 0
    malformed: int = 0            # bytes or frames that did not parse (CRC, length, prefix)
    unsigned_rejected: int = 0    # frames without a valid signature while signing is on
    unaddressed: int = 0          # frames addressed to another system or component
    foreign_setpoints: int = 0    # setpoints from a source other than autopilot.setpoint_source
    unsupported_setpoints: int = 0  # SET_ATTITUDE_TARGET with a type_mask other than rates + thrust
    commands: int = 0
    lockstep_fallbacks: int = 0
    lockstep_resumes: int = 0
    extra: dict[str, int] = field(default_factory=dict)


class Link:
    """One pymavlink connection (``udpout:HOST:PORT``, ``udpin:…``, ``tcp:…``, serial …).

    Parameters
    ----------
    url : str
        pymavlink connection string.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: outgoing frames are signed, unsigned incoming ones rejected.
    """

    def __init__(self, url: str, signing_key: bytes | None = None) -> None:
        self.url = url
        self.conn = mavutil.mavlink_connection(url, source_system=SYSTEM_ID, source_component=COMPONENT_ID,
                                               robust_parsing=True, dialect="common", autoreconnect=True)
        self.mav = self.conn.mav
        self.mav.robust_parsing = True
        if signing_key is not None:
            # No allow_unsigned_callback: only correctly signed frames count.
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.fd: int | None = getattr(self.conn, "fd", None)
        self.datagrams = isinstance(self.conn, mavutil.mavudp)

    def send_bundle(self, msgs: Sequence[Any]) -> None:
        """Pack ``msgs`` with this link's sequence numbers (and signature) and write them at once."""
        mav = self.mav
        parts = []
        fast = _FAST_PACK if _mcrf4xx is not None and not mav.signing.sign_outgoing else {}
        for m in msgs:
            spec = fast.get(m.__class__)
            parts.append(m.pack(mav) if spec is None else _pack_fast(m, spec, mav.seq, mav.srcSystem,
                                                                        mav.srcComponent))
            mav.seq = (mav.seq + 1) % 256
        try:
            self.conn.write(b"".join(parts))
        except OSError:
            pass   # a peer that went away is not the simulator's failure

    def read(self) -> list[Any]:
        """Everything that arrived (non-blocking): parsed messages, bad-data markers included."""
        out: list[Any] = []
        for _ in range(256):   # bounded: a flood cannot starve the clock
            try:
                data = self.conn.recv()
            except OSError:
                break
            if not data:
                break
            try:
                msgs = self.mav.parse_buffer(bytearray(data) if isinstance(data, (bytes, bytearray)) else data)
            except Exception:   # robust parsing should not raise; belt and braces against odd bytes
                self._reset_parser()
                out.append(None)
                continue
            if msgs:
                out.extend(msgs)
            if self.datagrams and self.mav.buf_len() > 0:
                # A datagram holds whole frames: a partial one left over is junk, and must not
                # swallow the frames of the next datagram.
                self._reset_parser()
                out.append(None)
        return out

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass


class MavlinkServer:
    """The simulator on one or more MAVLink links, paced by a real-time or lockstep clock.

    Parameters
    ----------
    sim : Simulator
        The in-process simulator (``sim.lockstep`` says which clock runs).
    urls : sequence of str
        pymavlink connection strings; the first is the companion's link, others mirror it (GCS).
    speed : float
        Real-time speed factor (simulation s per wall s) when not in lockstep, and in fallback.
    duration : float, optional
        Stop at this simulation time (s); None runs until :meth:`stop`.
    truth_log : TruthLog, optional
        Where each tick's truth row goes.
    signing_key : bytes, optional
        MAVLink 2 signing key for every link.
    stderr : text stream
        Where fallback and resume notices go.
    monotonic : callable
        Wall clock (s), ``time.monotonic`` by default.
    """

    def __init__(self, sim: Simulator, urls: Sequence[str], *, speed: float = 1.0,
                 duration: float | None = None, truth_log: TruthLog | None = None,
                 signing_key: bytes | None = None, stderr: TextIO = sys.stderr,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self.sim = sim
        self.links = [Link(u, signing_key) for u in urls]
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
        self.counters = ServerCounters()
        self._stop = False
        self._tick: Tick | None = None
        self._tick_msgs: list[Any] = []
        self._next_heartbeat = 0.0
        self._was_armed = False
        self._hb_state = (sim.autopilot.armed, sim.autopilot.custom_mode)
        self._params = self._param_table()
        self._fds = [lk.fd for lk in self.links if lk.fd is not None]
        self._boot_unix = time.time()
        sim.on_period_change = self._period_changed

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
        now = self.now()
        self._wall_tasks(now)
        self._new_tick(now)
        self.pacer.start(now)
        gate = self.gate
        while not self._stop:
            now = self.now()
            self._wall_tasks(now)
            armed = self.sim.autopilot.armed
            if armed and not self._was_armed:
                gate.activity(now)   # the fallback timer counts only armed waiting
            self._was_armed = armed
            if self.lockstep and not gate.in_fallback:
                if gate.answered:
                    if self._advance(now):
                        break
                    continue
                if gate.resend_due(now):
                    self._send_tick()
                    gate.resent(now)
                    self.counters.tick_resends += 1
                if gate.fallback_due(now, armed):
                    gate.enter_fallback()
                    self.counters.lockstep_fallbacks = gate.fallbacks
                    self._announce(apmod.SEVERITY_WARNING,
                                   f"Lockstep: no answer {gate.fallback_timeout:g} s, real time")
                    self.pacer.start(now)
                    continue
                wake = min(gate.next_resend(), self._next_heartbeat)
                if armed:
                    wake = min(wake, gate.next_fallback())
            else:
                if self.pacer.due(now):
                    self.pacer.consume(now)
                    if self._advance(now):
                        break
                    continue
                wake = min(self.pacer.deadline(), self._next_heartbeat)
            self._poll(max(0.0, wake - self.now()))

    # ------------------------------------------------------------------ ticks

    def _advance(self, now: float) -> bool:
        """One control period of physics, then the next tick; True when the run is over."""
        self.sim.advance_period()
        self._flush_statustext()
        self._heartbeat_on_change()
        self._new_tick(self.now())
        return self.duration is not None and self.sim.t >= self.duration - 0.5 * self.sim.physics_dt

    def _new_tick(self, now: float) -> None:
        tick = self.sim.sample_tick()
        self._tick = tick
        self._tick_msgs = self._encode_tick(tick)
        self.counters.ticks += 1
        self._send_tick()
        self.gate.tick_sent(tick.time_boot_ms, now)
        # Logged after sending: in lockstep the controller works on the tick meanwhile.
        if self.truth_log is not None:
            self.truth_log.write(tick.truth)

    def _send_tick(self) -> None:
        for lk in self.links:
            lk.send_bundle(self._tick_msgs)

    def _encode_tick(self, tick: Tick) -> list[Any]:
        ms = tick.time_boot_ms
        msgs: list[Any] = []
        for e in tick.earlier_attitudes:
            msgs.append(mavlink.MAVLink_attitude_message(round(e.t * 1000.0), e.roll, e.pitch, e.yaw,
                                                         e.p, e.q, e.r))
        a = tick.attitude
        if a is not None:
            # a sample carries the time it was taken (an autopilot publishing on a grid may send an
            # older one than the tick's)
            msgs.append(mavlink.MAVLink_attitude_message(round(a.t * 1000.0), a.roll, a.pitch, a.yaw,
                                                         a.p, a.q, a.r))
        pos = tick.position
        if pos is not None:
            pms = round(pos.t * 1000.0)
            if tick.send_local_position:
                msgs.append(mavlink.MAVLink_local_position_ned_message(
                    pms, pos.x, pos.y, pos.z, pos.vx, pos.vy, pos.vz))
            if tick.send_altitude:
                h = pos.altitude
                msgs.append(mavlink.MAVLink_altitude_message(
                    pms * 1000, HOME_ALT_M + h, HOME_ALT_M + h, h, h, h, h))
            if tick.send_global_position:
                msgs.append(self._global_position(pms, pos, a))
        msgs.append(mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED,
                                                               tick.landed_state))
        msgs.append(mavlink.MAVLink_system_time_message(int(self._boot_unix * 1e6) + ms * 1000, ms))
        return msgs

    @staticmethod
    def _global_position(ms: int, pos: Any, att: Any) -> Any:
        lat0 = math.radians(HOME_LAT_DEG)
        lat = HOME_LAT_DEG + math.degrees(pos.x / _EARTH_RADIUS)
        lon = HOME_LON_DEG + math.degrees(pos.y / (_EARTH_RADIUS * math.cos(lat0)))
        h = pos.altitude

        def cm(v: float) -> int:
            return max(-32768, min(32767, round(v * 100)))

        hdg = 65535 if att is None else round(math.degrees(att.yaw) % 360.0 * 100) % 36000
        return mavlink.MAVLink_global_position_int_message(
            ms, round(lat * 1e7), round(lon * 1e7), round((HOME_ALT_M + h) * 1000), round(h * 1000),
            cm(pos.vx), cm(pos.vy), cm(pos.vz), hdg)

    def _period_changed(self, period: float) -> None:
        self.pacer.set_period(period, self.now())

    # ------------------------------------------------------------------ wall-clock traffic

    def _wall_tasks(self, now: float) -> None:
        if now >= self._next_heartbeat:
            nxt = self._next_heartbeat + self.sim.heartbeat_interval
            self._next_heartbeat = nxt if nxt > now else now + self.sim.heartbeat_interval
            self._broadcast([self._heartbeat(), self._sys_status()])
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
        state = mavlink.MAV_STATE_ACTIVE if ap.armed else mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4,
                                                 self.sim.base_mode(), ap.custom_mode, state, 3)

    def _sys_status(self) -> Any:
        c = self.counters
        errors = min(65535, c.malformed + c.unsigned_rejected)
        # The geofence bit is healthy (no breach) though absent, as PX4 reports it; ground stations
        # read a missing health bit as a breach.
        return mavlink.MAVLink_sys_status_message(_SENSORS, _SENSORS, _SENSORS | mavlink.MAV_SYS_STATUS_GEOFENCE,
                                                  0, 16000, -1, 100, 0, errors, 0, 0, 0, 0)

    def _autopilot_version(self) -> Any:
        return mavlink.MAVLink_autopilot_version_message(
            _CAPABILITIES, FLIGHT_SW_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18)

    def _announce(self, severity: int, text: str) -> None:
        """STATUSTEXT to every link and the same line on stderr (clock changes)."""
        print(f"sim-bridge: t={self.sim.t:.3f} s: {text}", file=self.stderr, flush=True)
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

    def _param_table(self) -> list[tuple[str, float]]:
        ap = self.sim.config.autopilot
        table = [("MPC_THR_HOVER", self.sim.hover_thrust), ("COM_OF_LOSS_T", ap.offboard_loss_timeout),
                 # PX4's offboard-loss action: 5 Hold, 4 Land (commander's failsafe action values)
                 ("COM_OBL_RC_ACT", 5.0 if ap.offboard_loss_action == "hold" else 4.0),
                 ("COM_DISARM_LAND", ap.land_disarm_delay), ("MPC_LAND_SPEED", ap.land_speed),
                 ("SIM_MOTOR_SP", 1.0)]  # 1: takes HIL_ACTUATOR_CONTROLS (a real PX4 has no such parameter)
        return [(name, value) for name, value in table if name not in ap.missing_params]

    def _param_value(self, index: int) -> Any:
        name, value = self._params[index]
        return mavlink.MAVLink_param_value_message(name.encode("ascii"), float(value),
                                                   mavlink.MAV_PARAM_TYPE_REAL32, len(self._params), index)

    # ------------------------------------------------------------------ input

    def _poll(self, timeout: float) -> None:
        if self._fds:
            try:
                readable, _, _ = select.select(self._fds, [], [], timeout)
            except (OSError, ValueError):
                readable = self._fds
                time.sleep(min(timeout, 0.01))
            if not readable:
                return
        elif timeout > 0:
            time.sleep(min(timeout, 0.001))
        now = self.now()
        for lk in self.links:
            if lk.fd is None or lk.fd in readable:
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
            else:
                c.malformed += 1
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (SYSTEM_ID, COMPONENT_ID):
            return   # our own echo
        if mtype == "SET_ATTITUDE_TARGET":
            self._on_attitude_target(msg, src)
        elif mtype == "HIL_ACTUATOR_CONTROLS":
            self._on_actuator_controls(msg, src)
        elif mtype in ("COMMAND_LONG", "COMMAND_INT"):
            self._on_command(link, msg, src, now)
        elif mtype == "PARAM_REQUEST_READ":
            if not self._addressed(msg.target_system, msg.target_component):
                c.unaddressed += 1
                return
            index = msg.param_index
            if index < 0:
                name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "ignore")
                name = name.rstrip("\x00")
                names = [n for n, _ in self._params]
                if name not in names:
                    return   # PX4 stays silent on unknown names
                index = names.index(name)
            if 0 <= index < len(self._params):
                link.send_bundle([self._param_value(index)])
        elif mtype == "PARAM_REQUEST_LIST":
            if not self._addressed(msg.target_system, msg.target_component):
                c.unaddressed += 1
                return
            link.send_bundle([self._param_value(i) for i in range(len(self._params))])
        elif mtype == "PARAM_SET":
            if not self._addressed(msg.target_system, msg.target_component):
                c.unaddressed += 1
                return
            # Read-only parameters: answer with the value in force, as PX4 does on a rejected set.
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "ignore")
            names = [n for n, _ in self._params]
            if name.rstrip("\x00") in names:
                link.send_bundle([self._param_value(names.index(name.rstrip("\x00")))])

    def _setpoint_allowed(self, src: tuple[int, int]) -> bool:
        if self.setpoint_source is not None and src != self.setpoint_source:
            self.counters.foreign_setpoints += 1
            return False
        return True

    def _on_attitude_target(self, msg: Any, src: tuple[int, int]) -> None:
        if not self._addressed(msg.target_system, msg.target_component):
            self.counters.unaddressed += 1
            return
        if not self._setpoint_allowed(src):
            return
        mask = msg.type_mask
        if not (mask & _TYPE_MASK_IGNORE_ATTITUDE) or mask & (_TYPE_MASK_IGNORE_RATES | _TYPE_MASK_IGNORE_THRUST):
            # Attitude setpoints are not flown (rates + thrust only); rejected and counted.
            self.counters.unsupported_setpoints += 1
            self.sim.autopilot.counters.rejected_setpoints += 1
        else:
            self.sim.rate_setpoint((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), msg.thrust)
        if self.lockstep:
            # Even a rejected setpoint answers the tick it names: the controller is alive, and the
            # vehicle's own failsafes deal with what it sends.
            self._answer(msg.time_boot_ms)

    def _on_actuator_controls(self, msg: Any, src: tuple[int, int]) -> None:
        # No target fields: filtered by source only.
        if not self._setpoint_allowed(src):
            return
        self.sim.motor_setpoint(msg.controls[:4])
        if self.lockstep and msg.flags & 1 and msg.time_usec % 1000 == 0:
            self._answer(msg.time_usec // 1000)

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
            result, replies = self.sim.command(msg.command, params)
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
            elif mid == MSG_EXTENDED_SYS_STATE:
                out.append(mavlink.MAVLink_extended_sys_state_message(
                    mavlink.MAV_VTOL_STATE_UNDEFINED, self.sim.autopilot.landed_state(self.sim.landed)))
        # The ACK goes back on the link it came from; mode changes show on every link's heartbeat.
        link.send_bundle(out)
        self._flush_statustext()
        self.gate.activity(now)
        self._heartbeat_on_change()
