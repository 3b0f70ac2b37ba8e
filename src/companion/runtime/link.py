"""The companion's MAVLink link: connection, ids, heartbeat, commands with retries, signing, counters.

A thin adapter over pymavlink (MAVLink 2, ``common`` dialect). It never blocks on its own: the caller
drains the socket with :meth:`MavLink.receive` and drives timeouts with :meth:`MavLink.service`, so the
same link serves the wall-clock loop (commands resolve in later periods) and the vehicle clock (the
runtime waits for a command's acknowledgement before it answers the current tick).

Filtering (DESIGN §3): telemetry is accepted only from the vehicle's (system, component); our own
echoes and frames addressed to someone else are dropped and counted; malformed frames (bad CRC,
bad signature, garbage) are counted and dropped, never raised. On UDP the vehicle is pinned to the
address it was first heard from: frames claiming its ids from any other address are counted as
foreign (and said once), never believed, and everything we send goes to the pinned address only
(pymavlink's udpin would answer every address it has heard). Messages our dialect does not know
(PX4's events protocol, 410 EVENT and 411 CURRENT_EVENT_SEQUENCE, 436 CURRENT_MODE, ...) are counted
by id apart from foreign frames; EVENT is decoded (CRC checked) and handed to ``on_event``.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (COMMON.md)

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion import mavlink_signing
from companion.runtime.connection import Endpoint, parse_connect
from companion.runtime.frames import (
    EVENT_MSG_ID,
    VehicleEvent,
    decode_event,
    encode_unsigned,
    fast_decode_all,
    fast_decode_stream,
)

MAV_RESULT_NAMES = {
    mavlink.MAV_RESULT_ACCEPTED: "ACCEPTED",
    mavlink.MAV_RESULT_TEMPORARILY_REJECTED: "TEMPORARILY_REJECTED",
    mavlink.MAV_RESULT_DENIED: "DENIED",
    mavlink.MAV_RESULT_UNSUPPORTED: "UNSUPPORTED",
    mavlink.MAV_RESULT_FAILED: "FAILED",
    mavlink.MAV_RESULT_IN_PROGRESS: "IN_PROGRESS",
    6: "CANCELLED",  # MAV_RESULT_CANCELLED (newer dialects)
}


UNSIGNED = "unsigned"                                 # kinds of frames refused by signing
SIGNED_ELSEWHERE = "signed with another key or replayed"


class LinkError(RuntimeError):
    """The link could not be opened (port busy, bad address, device missing)."""


def read_signing_key(path: str | Path) -> bytes:
    """Read a MAVLink 2 signing key file for ``--signing-key``: see :func:`companion.mavlink_signing.read_key_file`.

    Raises
    ------
    ConfigError
        Missing file, a file that others can read or write (as ssh refuses a private key), or content
        that is not 64 hex digits (exit status 2 at the command line).
    """
    return mavlink_signing.read_key_file(path, "--signing-key")


@dataclass
class LinkCounters:
    """What the link saw and did, for the summary."""

    rx_messages: int = 0        # accepted from the vehicle
    rx_bad: int = 0             # malformed frames (bad CRC, garbage, truncated)
    rx_bad_signature: int = 0   # unsigned or wrongly signed while signing is on
    rx_foreign: int = 0         # from another system/component, or addressed to someone else
    rx_foreign_address: int = 0  # the vehicle's ids from another network address than the pinned one
    rx_unknown: int = 0         # from the vehicle, a message id the common dialect does not have
    rx_echo: int = 0            # our own frames coming back
    tx_messages: int = 0
    commands_sent: int = 0
    command_retries: int = 0

    unknown_ids: dict[int, int] = field(default_factory=dict)  # message id -> count (rx_unknown)
    # (system, component) -> frames, of the sources counted in rx_foreign (to name a misconfigured id)
    foreign_sources: dict[tuple[int, int], int] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = dict(self.__dict__)
        d["unknown_ids"] = {str(k): v for k, v in sorted(self.unknown_ids.items())}
        del d["foreign_sources"]
        return d

    def count_foreign(self, src: tuple[int, int]) -> None:
        self.rx_foreign += 1
        if src in self.foreign_sources or len(self.foreign_sources) < 32:
            self.foreign_sources[src] = self.foreign_sources.get(src, 0) + 1




@dataclass
class CommandTransaction:
    """One COMMAND_LONG and its fate.

    ``result`` is None while pending, else the MAV_RESULT (or -1 after the retries ran out with no
    acknowledgement). ``confirmation`` counts the resends, as MAVLink asks.
    """

    command: int
    params: tuple[float, float, float, float, float, float, float]
    label: str
    sent_at: float = 0.0
    confirmation: int = 0
    result: int | None = None
    in_progress: bool = False
    acked_at: float | None = None   # monotonic time the final acknowledgement arrived
    history: list[str] = field(default_factory=list)

    TIMEOUT = -1

    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def accepted(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED

    def outcome(self, waited: float | None = None) -> str:
        """What happened, in words: ``ACCEPTED``, ``DENIED``, ``not acknowledged within 2.0 s``, ...

        ``waited`` is how long (wall s) the caller waited for a command still pending; None when it
        did not wait.
        """
        if self.result is None:
            return ("sent, not waited for" if waited is None
                    else f"not acknowledged within {waited:.1f} s")
        if self.result == self.TIMEOUT:
            return f"no acknowledgement after {self.confirmation + 1} attempts"
        return self.result_name

    @property
    def result_name(self) -> str:
        if self.result is None:
            return "PENDING"
        if self.result == self.TIMEOUT:
            return "NO ACK"
        return MAV_RESULT_NAMES.get(self.result, str(self.result))


@dataclass(frozen=True)
class LinkIds:
    """Our ids and the vehicle's (DESIGN §3)."""

    system_id: int = 1
    component_id: int = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
    vehicle_system_id: int = 1
    vehicle_component_id: int = 1


def _probe_udp_bind(host: str, port: int) -> None:
    """Raise LinkError when the UDP port is taken (pymavlink binds with SO_REUSEADDR, which hides it)."""
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        probe.bind((host, port))
    except OSError as exc:
        if exc.errno == errno.EADDRINUSE:
            raise LinkError(f"UDP port {port} on {host} is busy (another program listens there)") from None
        raise LinkError(f"cannot bind UDP {host}:{port}: {exc.strerror or exc}") from None
    finally:
        probe.close()


_SET_ATTITUDE_TARGET = mavlink.MAVLink_set_attitude_target_message
_HIL_ACTUATOR_CONTROLS = mavlink.MAVLink_hil_actuator_controls_message
_UNUSED_CONTROLS = (0.0,) * 12   # HIL_ACTUATOR_CONTROLS.controls[4..15]
#: message type -> whether it names a target (target_system): what every message of a type has
_TARGETED: dict[str, bool] = {}


class MavLink:
    """The companion's MAVLink connection.

    Parameters
    ----------
    url : str
        pymavlink connection string (``udpin:0.0.0.0:14540``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``,
        a serial device with ``,BAUD``).
    ids : LinkIds
        Our system/component and the vehicle's.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: outgoing frames are signed, unsigned incoming ones dropped.
    tlog : path, optional
        Write every frame received from the vehicle and every frame sent, in the .tlog format
        (8-byte big-endian µs timestamp, then the frame) that pymavlink's tools read.
    command_timeout : float
        s of wall time before an unacknowledged COMMAND_LONG is resent.
    command_retries : int
        Resends before giving up (TEMPORARILY_REJECTED answers count as attempts).
    clock : callable
        Monotonic clock in s (tests may inject one).
    """

    def __init__(self, url: str, ids: LinkIds, *, signing_key: bytes | None = None,
                 tlog: str | Path | None = None, command_timeout: float = 0.5, command_retries: int = 3,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.url = url
        self.endpoint: Endpoint = parse_connect(url)  # ConfigError (exit 2) when malformed
        self.ids = ids
        self.signing_key = signing_key
        self.tlog_path = Path(tlog) if tlog is not None else None
        self.command_timeout = float(command_timeout)
        self.command_retries = int(command_retries)
        self.clock = clock
        self.counters = LinkCounters()
        self.conn: Any = None
        self._tlog: BinaryIO | None = None
        self._pending: dict[int, CommandTransaction] = {}
        self._last_heartbeat_sent = -1e9
        self.last_rx = None  # monotonic time of the last accepted vehicle message
        self._is_udp = self.endpoint.is_udp
        self.fast_path = True   # decode the hot tick messages ourselves (frames.py); False: pymavlink only
        self._vehicle_src = (ids.vehicle_system_id, ids.vehicle_component_id)
        self._own_src = (ids.system_id, ids.component_id)
        self.vehicle_address: tuple[str, int] | None = None  # UDP: the pinned address of the vehicle
        self._foreign_warned: set[tuple[str, int]] = set()
        # frames refused by signing, by kind ("unsigned", "signed with another key or replayed"): a
        # companion with a key that hears only these says why it hears no vehicle
        self.signature_refusals: dict[str, int] = {}
        # one line for people (a foreign address, once each); an EVENT from the vehicle
        self.on_notice: Callable[[str], None] | None = None
        self.on_event: Callable[[VehicleEvent], None] | None = None
        self.tlog_error: str | None = None
        self.on_tlog_error: Callable[[str], None] | None = None

    #: the link writes frames (bytes) to a connection: the setpoints may be encoded without pymavlink
    #: (False where messages are handed over as objects, :mod:`companion.evaluation.inprocess_link`)
    frames_on_wire = True

    # ------------------------------------------------------------------ open / close
    def open(self) -> None:
        """Open the connection.

        Raises
        ------
        LinkError
            The port is busy, the TCP connection is refused, the device cannot be opened.
        """
        ep = self.endpoint
        if ep.kind == "udpin":
            _probe_udp_bind(ep.host, ep.port)
        try:
            self.conn = mavutil.mavlink_connection(
                ep.pymavlink_device, baud=ep.baud or 115200, source_system=self.ids.system_id,
                source_component=self.ids.component_id, dialect="common", autoreconnect=False,
                retries=0)  # one TCP attempt: no "Connection refused sleeping" retries
        except ConnectionRefusedError:
            raise LinkError(f"TCP connection to {ep.host}:{ep.port} refused: nothing listens there "
                            "(is the vehicle's MAVLink TCP server up?)") from None
        except OSError as exc:
            what = f"serial device {ep.device}" if ep.kind == "serial" else str(ep)
            raise LinkError(f"cannot open {what}: {exc.strerror or exc}") from None
        except Exception as exc:  # pyserial's SerialException and friends
            what = f"serial device {ep.device}" if ep.kind == "serial" else str(ep)
            code = exc.args[0] if exc.args and isinstance(exc.args[0], int) else None
            raise LinkError(f"cannot open {what}: {os.strerror(code) if code else exc}") from None
        self.conn.mav.robust_parsing = True
        if self._is_udp:
            self.conn.clients = set()  # nothing is sent until the vehicle's address is pinned
        if self.signing_key is not None:
            # Only frames signed with our key count, and a frame's signature is checked before its
            # timestamp may move its stream (pymavlink 2.4.50 does it the other way round: one forged
            # frame would silence the vehicle). Link id 0, as pymavlink's setup_signing.
            mavlink_signing.install(self.conn.mav, self.signing_key, 0,
                                    mavlink_signing.timestamp_from_unix(time.time()))
        if self.tlog_path is not None:
            self._tlog = open(self.tlog_path, "wb")

    def close(self) -> None:
        """Close the socket and the tlog (idempotent)."""
        if self._tlog is not None:
            try:
                self._tlog.close()
            except OSError:
                pass
            self._tlog = None
        if self.conn is not None:
            try:
                self.conn.close()
            except Exception:
                pass
            self.conn = None

    def fileno(self) -> int | None:
        fd = getattr(self.conn, "fd", None)
        return fd if isinstance(fd, int) else None

    def wait_readable(self, timeout: float) -> None:
        """Sleep until the socket is readable or ``timeout`` s (wall) have passed."""
        timeout = max(0.0, timeout)
        fd = self.fileno()
        if fd is None:
            time.sleep(min(timeout, 0.001))
            return
        try:
            select.select([fd], [], [], timeout)
        except (OSError, ValueError):
            time.sleep(min(timeout, 0.001))

    # ------------------------------------------------------------------ tlog
    def _log_frame(self, buf: bytes | bytearray) -> None:
        if self._tlog is not None:
            usec = int(time.time() * 1.0e6) & ~3
            try:
                self._tlog.write(struct.pack(">Q", usec) + bytes(buf))
            except OSError as exc:  # disk full, file-size limit: the tlog ends, the flight goes on
                tlog, self._tlog = self._tlog, None
                try:
                    tlog.close()
                except OSError:
                    pass
                self.tlog_error = f"cannot write {self.tlog_path}: {exc.strerror or exc}; the tlog ends there"
                if self.on_tlog_error is not None:
                    self.on_tlog_error(self.tlog_error)

    # ------------------------------------------------------------------ receive
    def receive(self, max_datagrams: int = 10000) -> list[Any]:
        """Drain what the socket holds now, without blocking.

        Returns
        -------
        list of pymavlink messages
            Those accepted from the vehicle, in arrival order (COMMAND_ACKs for pending commands are
            consumed here and also returned).
        """
        out: list[Any] = []
        conn = self.conn
        if conn is None:
            return out
        mav = conn.mav
        # the fast path needs no signing (signed frames must be checked); on UDP whole datagrams, on a
        # byte stream (serial, TCP) a parser holding no partial frame
        fast = self.signing_key is None and self.fast_path
        sock = conn.port if self._is_udp else None
        addr: tuple[str, int] | None = None
        for _ in range(max_datagrams):
            try:
                if sock is not None:
                    # recvfrom ourselves: pymavlink's recv would add every sender to its answer list
                    data, addr = sock.recvfrom(65535)
                else:
                    data = conn.recv(4096)  # everything waiting (pyserial and sockets read what is there)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                break
            if not data:
                break
            if fast and mav.buf_len() == 0:
                if sock is not None:
                    msgs = fast_decode_all(data)
                    if msgs is not None:
                        for msg in msgs:
                            self._accept(msg, out, addr)
                        continue
                else:
                    msgs, used = fast_decode_stream(data)
                    for msg in msgs:
                        self._accept(msg, out, addr)
                    if used == len(data):
                        continue
                    data = data[used:]
            try:
                msg = mav.parse_char(data)
                while msg is not None:
                    self._accept(msg, out, addr)
                    # parse what is left only when something is (the usual datagram holds one frame)
                    msg = mav.parse_char(b"") if mav.buf_len() > 0 else None
            except Exception:  # robust parsing returns BAD_DATA; anything else is also just bad bytes
                self.counters.rx_bad += 1
                self._reset_parser()
                continue
            if self._is_udp and mav.buf_len() > 0:
                # A datagram holds whole frames: a partial one left over is garbage and must not
                # swallow the next datagram's frames.
                self.counters.rx_bad += 1
                self._reset_parser()
        if out:
            self.last_rx = self.clock()
        return out

    def _reset_parser(self) -> None:
        mav = self.conn.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def _from_vehicle_address(self, addr: tuple[str, int] | None) -> bool:
        """Pin the vehicle's UDP address on its first frame; False for its ids from another address."""
        if addr is None:
            return True  # TCP or serial: one peer
        if self.vehicle_address is None:
            self.vehicle_address = addr
            if self.endpoint.kind == "udpin" and self.conn is not None:
                self.conn.clients = {addr}  # pymavlink's udpin then answers this address only
            return True
        if addr == self.vehicle_address:
            return True
        self.counters.rx_foreign_address += 1
        if addr not in self._foreign_warned:
            self._foreign_warned.add(addr)
            if self.on_notice is not None:
                pinned = self.vehicle_address
                self.on_notice(f"warning: frames with the vehicle's ids from {addr[0]}:{addr[1]}, not from "
                               f"the vehicle's address {pinned[0]}:{pinned[1]}: counted as foreign, never believed "
                               "(a second vehicle or simulator on this port?)")
        return False

    def _say_rejected(self, buf: bytes, addr: tuple[str, int] | None) -> None:
        """Count a frame refused by signing by its kind (unsigned, wrongly signed); the first of each is said."""
        kind = SIGNED_ELSEWHERE if len(buf) > 2 and buf[0] == 0xFD and buf[2] & 1 else UNSIGNED
        seen = self.signature_refusals.get(kind, 0)
        self.signature_refusals[kind] = seen + 1
        if seen:
            return
        if self.on_notice is not None:
            where = f" from {addr[0]}:{addr[1]}" if addr is not None else ""
            self.on_notice(f"warning: a frame {kind}{where} refused by signing (counted in rx_bad_signature; "
                           "said once per kind)")

    def _accept(self, msg: Any, out: list[Any], addr: tuple[str, int] | None = None) -> None:
        c = self.counters
        kind = msg._type
        if kind == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                c.rx_bad_signature += 1
                self._say_rejected(bytes(getattr(msg, "data", b"") or b""), addr)
            else:
                c.rx_bad += 1
            return
        if kind.startswith("UNKNOWN_"):
            self._accept_unknown(msg, addr)
            return
        header = msg._header
        src = (header.srcSystem, header.srcComponent)
        if src != self._vehicle_src:
            if src == self._own_src:
                c.rx_echo += 1
            else:
                c.count_foreign(src)
            return
        if not self._from_vehicle_address(addr):
            return
        targeted = _TARGETED.get(kind)
        if targeted is None:
            targeted = _TARGETED[kind] = hasattr(msg, "target_system")
        if targeted:
            target_sys = msg.target_system
            target_comp = getattr(msg, "target_component", 0)
            if target_sys not in (0, self.ids.system_id) or (
                    target_sys != 0 and target_comp not in (0, self.ids.component_id)):
                c.rx_foreign += 1
                return
        c.rx_messages += 1
        if self._tlog is not None:
            self._log_frame(msg.get_msgbuf())
        if kind == "COMMAND_ACK":
            self._on_ack(msg)
        out.append(msg)

    def _accept_unknown(self, msg: Any, addr: tuple[str, int] | None) -> None:
        """A frame whose id the common dialect lacks: pymavlink checks neither its CRC nor its signature."""
        c = self.counters
        buf = bytes(msg.get_msgbuf())
        v2 = len(buf) >= 12 and buf[0] == 0xFD
        if v2:
            plen, src, msg_id, head = buf[1], (buf[5], buf[6]), buf[7] | (buf[8] << 8) | (buf[9] << 16), 10
            signed = bool(buf[2] & 1)
        elif len(buf) >= 8 and buf[0] == 0xFE:
            plen, src, msg_id, head, signed = buf[1], (buf[3], buf[4]), buf[5], 6, False
        else:
            c.rx_bad += 1
            return
        if src != self._vehicle_src:
            if src == self._own_src:
                c.rx_echo += 1
            else:
                c.count_foreign(src)
            return
        if self.signing_key is not None and not (
                signed and self.conn.mav.check_signature(bytearray(buf), src[0], src[1])):
            c.rx_bad_signature += 1
            self._say_rejected(buf, addr)
            return
        if not self._from_vehicle_address(addr):
            return
        c.rx_unknown += 1
        c.unknown_ids[msg_id] = c.unknown_ids.get(msg_id, 0) + 1
        if self._tlog is not None:
            self._log_frame(buf)
        if msg_id == EVENT_MSG_ID and self.on_event is not None:
            event = decode_event(buf, head, plen)
            if event is not None:
                self.on_event(event)

    # ------------------------------------------------------------------ send
    def send(self, msg: Any, before_write: Callable[[], None] | None = None) -> None:
        """Encode (and sign) one message and send it; errors of a dead socket are ignored.

        ``before_write`` runs after the frame is encoded and just before the socket write, and may raise
        to send nothing: a setpoint's freshness is checked there, as late as the process can check it
        (a SIGSTOP between a check and the write would send it from old data after SIGCONT).
        """
        if self.conn is None:
            return
        mav = self.conn.mav
        if before_write is not None:
            # pymavlink's MAVLink.send, with the check between its encoding (signed where signing is
            # on) and its write
            self._send_frame(msg.pack(mav), before_write)
            return
        try:
            mav.send(msg)
        except OSError:
            return
        self.counters.tx_messages += 1
        if self._tlog is not None:
            self._log_frame(msg.get_msgbuf())

    def _send_frame(self, buf: bytes, before_write: Callable[[], None] | None) -> None:
        """Send one frame already encoded as :meth:`send` sends a message: ``before_write``
        just before the write, then the sequence number and counters advanced as pymavlink's
        ``MAVLink.send`` does, the frame in the tlog."""
        mav = self.conn.mav
        try:
            if before_write is not None:
                before_write()
            mav.file.write(buf)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(buf)
        except OSError:
            return
        self.counters.tx_messages += 1
        if self._tlog is not None:
            self._log_frame(buf)

    def heartbeat(self, now: float | None = None, force: bool = False) -> None:
        """Send our 1 Hz heartbeat (onboard controller, no autopilot) when due."""
        now = self.clock() if now is None else now
        if force or now - self._last_heartbeat_sent >= 1.0:
            self._last_heartbeat_sent = now
            self.send(self.conn.mav.heartbeat_encode(
                mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                mavlink.MAV_STATE_ACTIVE))

    # ------------------------------------------------------------------ commands
    def command(self, command: int, params: tuple[float, ...] = (), label: str = "") -> CommandTransaction:
        """Send a COMMAND_LONG to the vehicle and track its acknowledgement.

        A previous transaction of the same command id still pending is superseded (an ACK only
        names the command id).
        """
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        tr = CommandTransaction(command=command, params=p[:7], label=label or str(command))  # type: ignore[arg-type]
        self._pending[command] = tr
        self._send_command(tr, self.clock())
        self.counters.commands_sent += 1
        return tr

    def _send_command(self, tr: CommandTransaction, now: float) -> None:
        tr.sent_at = now
        self.send(self.conn.mav.command_long_encode(
            self.ids.vehicle_system_id, self.ids.vehicle_component_id, tr.command, tr.confirmation,
            *tr.params))

    def _on_ack(self, msg: Any) -> None:
        tr = self._pending.get(msg.command)
        if tr is None:
            return
        result = int(msg.result)
        tr.history.append(MAV_RESULT_NAMES.get(result, str(result)))
        if result == mavlink.MAV_RESULT_IN_PROGRESS:
            tr.in_progress = True
            tr.sent_at = self.clock()  # progress: restart the wait, do not resend
            return
        if result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
            if tr.confirmation >= self.command_retries:
                tr.result = result
                tr.acked_at = self.clock()
                del self._pending[tr.command]
            # else: resent by service() after command_timeout
            return
        tr.result = result
        tr.acked_at = self.clock()
        del self._pending[tr.command]

    def service(self, now: float | None = None) -> None:
        """Resend unacknowledged commands whose timeout passed; give up after the retries."""
        if not self._pending:
            return
        now = self.clock() if now is None else now
        for tr in list(self._pending.values()):
            if now - tr.sent_at < self.command_timeout:
                continue
            if tr.in_progress:
                # IN_PROGRESS promised a final ACK; allow the retries' worth of time for it.
                if now - tr.sent_at < self.command_timeout * (self.command_retries + 1):
                    continue
            if tr.confirmation >= self.command_retries:
                tr.result = CommandTransaction.TIMEOUT
                del self._pending[tr.command]
                continue
            tr.confirmation += 1
            self.counters.command_retries += 1
            self._send_command(tr, now)

    @property
    def pending(self) -> bool:
        """True while a command waits for its final acknowledgement."""
        return bool(self._pending)

    def abandon_commands(self) -> None:
        self._pending.clear()

    # ------------------------------------------------------------------ helpers
    def set_message_interval(self, msg_id: int, interval_us: float) -> CommandTransaction:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): message ``msg_id`` every ``interval_us`` µs."""
        return self.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (msg_id, interval_us),
                            label=f"SET_MESSAGE_INTERVAL {mavlink.mavlink_map[msg_id].msgname} "
                                  f"{interval_us:.0f} us" if msg_id in mavlink.mavlink_map else "")

    def do_set_mode(self, custom_mode: float, custom_sub_mode: float = 0.0, label: str = "") -> CommandTransaction:
        """MAV_CMD_DO_SET_MODE (176), custom mode enabled: param2 and param3 as the autopilot reads them.

        PX4 reads its main and sub mode there, ArduPilot its mode number in param2.
        """
        return self.command(mavlink.MAV_CMD_DO_SET_MODE,
                            (mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode, custom_sub_mode), label=label)

    def arm(self, arm: bool = True, force: bool = False) -> CommandTransaction:
        """MAV_CMD_COMPONENT_ARM_DISARM (400); ``force`` sends PX4's 21196 magic."""
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
                            (1.0 if arm else 0.0, 21196.0 if force else 0.0),
                            label="ARM" if arm else "DISARM")

    def request_param(self, name: str) -> None:
        """PARAM_REQUEST_READ of one parameter by name."""
        self.send(self.conn.mav.param_request_read_encode(
            self.ids.vehicle_system_id, self.ids.vehicle_component_id, name.encode("ascii"), -1))

    def set_param(self, name: str, value: float, param_type: int = mavlink.MAV_PARAM_TYPE_REAL32) -> None:
        """PARAM_SET of one parameter (the vehicle answers with PARAM_VALUE, the value in force)."""
        self.send(self.conn.mav.param_set_encode(
            self.ids.vehicle_system_id, self.ids.vehicle_component_id, name.encode("ascii"), float(value),
            int(param_type)))

    def send_rates(self, time_boot_ms: int, rates: tuple[float, float, float], thrust: float,
                   before_write: Callable[[], None] | None = None) -> None:
        """SET_ATTITUDE_TARGET, type_mask 128 (ignore attitude): body rates rad/s FRD, thrust 0..1."""
        mav = self.conn.mav
        if self.frames_on_wire and not mav.signing.sign_outgoing:
            # the setpoint of every step: its bytes encoded here (frames.encode_unsigned), not by pymavlink
            self._send_frame(encode_unsigned(
                _SET_ATTITUDE_TARGET, mav, int(time_boot_ms) & 0xFFFFFFFF, 1.0, 0.0, 0.0, 0.0, float(rates[0]),
                float(rates[1]), float(rates[2]), float(thrust), self.ids.vehicle_system_id,
                self.ids.vehicle_component_id, 128), before_write)
            return
        self.send(mav.set_attitude_target_encode(
            int(time_boot_ms) & 0xFFFFFFFF, self.ids.vehicle_system_id, self.ids.vehicle_component_id,
            128, (1.0, 0.0, 0.0, 0.0), float(rates[0]), float(rates[1]), float(rates[2]), float(thrust)),
            before_write)

    def send_motors(self, time_usec: int, motors: tuple[float, ...], armed: bool, lockstep: bool,
                    before_write: Callable[[], None] | None = None) -> None:
        """HIL_ACTUATOR_CONTROLS: controls[0..3] = motors 0..1 in rotor order; flags bit 0 = lockstep."""
        mode = (mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) if armed else 0
        mav = self.conn.mav
        if self.frames_on_wire and not mav.signing.sign_outgoing:
            # the setpoint of every step: its bytes encoded here (frames.encode_unsigned), not by pymavlink
            self._send_frame(encode_unsigned(
                _HIL_ACTUATOR_CONTROLS, mav, int(time_usec), 1 if lockstep else 0,
                *[float(m) for m in motors[:4]], *_UNUSED_CONTROLS, mode), before_write)
            return
        controls = [float(m) for m in motors[:4]] + [0.0] * 12
        self.send(mav.hil_actuator_controls_encode(int(time_usec), controls, mode,
                                                               1 if lockstep else 0), before_write)
