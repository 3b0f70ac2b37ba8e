"""Accounting of fuzz frames: what the target must count each one as, and what the kernel dropped.

:class:`Predictor` parses each datagram exactly as the target does (pymavlink, robust parsing, reset
after a partial frame, the same signing key) and :func:`bucket_of` puts every decoded frame in the
bucket DESIGN §3's rules say the target counts it in. :func:`account` compares that with the change
of the target's own counters (the companion's LinkCounters, sim-bridge's ServerCounters).
``/proc/net/udp`` gives each socket's receive queue and drop counter: :func:`send_paced` waits on the
queue so that nothing is dropped, and the drop counter proves it.
"""

from __future__ import annotations

import hashlib
import math
import os
import re
import socket
import struct
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from fuzz_frames import COMMANDS, COMPANION, PARAMS, VEHICLE, Frame, signing_now

# ---------------------------------------------------------------------------------- prediction


@dataclass(frozen=True)
class Rules:
    """Whom the target believes: the rules of DESIGN §3 that sort a decoded frame into a bucket.

    Attributes
    ----------
    target : {"sim", "companion"}
    key : bytes or None
        The target's signing key.
    setpoint_source : (system, component) or None
        sim: setpoints only from this source (``autopilot.setpoint_source``).
    command_sources : tuple of (system, component), or None
        sim: commands, SET_MODE and parameter messages only from these sources
        (``autopilot.command_sources``; None: from anyone, PX4's default).
    from_peer_address : bool
        companion: the datagrams come from the address the vehicle is pinned to (else frames with
        the vehicle's ids are foreign, DESIGN §3).
    strict_signing : bool
        The target checks a signature before it records the stream's timestamp (the MAVLink signing
        specification; sim-bridge's ``signing.install``). False: pymavlink's check, which records it
        first.
    """

    target: str
    key: bytes | None = None
    setpoint_source: tuple[int, int] | None = None
    command_sources: tuple[tuple[int, int], ...] | None = None
    from_peer_address: bool = False
    strict_signing: bool = False


#: Messages whose sources ``autopilot.command_sources`` restricts (checked before their targets).
RESTRICTED = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET", "PARAM_REQUEST_READ",
                        "PARAM_REQUEST_LIST"})


def _addressed(msg: Any, own: tuple[int, int]) -> bool:
    return msg.target_system in (0, own[0]) and msg.target_component in (0, own[1])


def _raw_source(buf: bytes) -> tuple[int, int] | None:
    """(system, component) from a frame's header (MAVLink 1 or 2), or None."""
    if len(buf) >= 12 and buf[0] == 0xFD:
        return buf[5], buf[6]
    if len(buf) >= 8 and buf[0] == 0xFE:
        return buf[3], buf[4]
    return None


def bucket_of(msg: Any, rules: Rules, signature_ok: Callable[[bytes, int, int], bool] | None = None) -> str:
    """The bucket a decoded frame belongs in (``None`` markers are trailing partial frames: bad).

    ``signature_ok(buf, system, component)`` checks an unknown-id frame's signature on a signed link
    (pymavlink checks neither the CRC nor the signature of a message id it does not know).
    """
    if msg is None:
        return "bad"
    kind = msg.get_type()
    if kind == "BAD_DATA":
        return "bad_signature" if "signature" in str(getattr(msg, "reason", "")).lower() else "bad"
    if rules.target == "companion":
        if kind.startswith("UNKNOWN_"):
            buf = bytes(msg.get_msgbuf())
            src = _raw_source(buf)
            if src is None:
                return "bad"
            if src != VEHICLE:
                return "echo" if src == COMPANION else "foreign"
            if rules.key is not None and not (len(buf) > 2 and buf[0] == 0xFD and buf[2] & 1
                                              and signature_ok is not None and signature_ok(buf, *src)):
                return "bad_signature"
            return "vehicle" if rules.from_peer_address else "foreign"
        header = msg._header
        src = (header.srcSystem, header.srcComponent)
        if src == COMPANION:
            return "echo"
        if src != VEHICLE:
            return "foreign"
        if not rules.from_peer_address:
            return "foreign"   # the vehicle's ids from an address that is not the pinned one
        if hasattr(msg, "target_system"):
            t_sys, t_comp = msg.target_system, getattr(msg, "target_component", 0)
            if t_sys not in (0, COMPANION[0]) or (t_sys != 0 and t_comp not in (0, COMPANION[1])):
                return "foreign"
        return "vehicle"
    # the simulator
    header = msg._header
    src = (header.srcSystem, header.srcComponent)
    if src == VEHICLE:
        return "ignored"
    if kind in RESTRICTED and rules.command_sources is not None and src not in rules.command_sources:
        return "foreign_command"
    if kind == "SET_ATTITUDE_TARGET":
        if not _addressed(msg, VEHICLE):
            return "unaddressed"
        return "foreign_setpoint" if rules.setpoint_source not in (None, src) else "setpoint"
    if kind == "HIL_ACTUATOR_CONTROLS":
        return "foreign_setpoint" if rules.setpoint_source not in (None, src) else "setpoint"
    if kind == "SET_MODE":
        return "command" if msg.target_system in (0, VEHICLE[0]) else "unaddressed"
    if kind in COMMANDS:
        return "command" if _addressed(msg, VEHICLE) else "unaddressed"
    if kind in PARAMS:
        return "param" if _addressed(msg, VEHICLE) else "unaddressed"
    return "ignored"


def strict_check_signature(mav: Any) -> Callable[[bytearray, int, int], bool]:
    """A ``check_signature`` for ``mav`` that verifies the signature, then the timestamp, then keeps it.

    The MAVLink signing specification's order (pymavlink 2.4.50 keeps the timestamp first).
    """
    def check(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        s = mav.signing
        if hashlib.sha256(s.secret_key + bytes(msgbuf[:-6])).digest()[:6] != bytes(msgbuf[-6:]):
            return False
        tlow, thigh = struct.unpack("<IH", bytes(msgbuf[-12:-6]))
        timestamp = tlow + (thigh << 32)
        stream = (msgbuf[-13], src_system, src_component)
        last = s.stream_timestamps.get(stream)
        if (last is not None and timestamp <= last) or (last is None and timestamp + 6_000_000 < s.timestamp):
            return False
        s.stream_timestamps[stream] = timestamp
        s.timestamp = max(s.timestamp, timestamp)
        return True
    return check


class Predictor:
    """Parses datagrams as the target does and counts the buckets its frames belong in.

    The target's parser is pymavlink's with robust parsing, reset after a datagram that leaves a
    partial frame (which counts as one bad frame); with a key, only correctly signed frames decode.
    """

    def __init__(self, rules: Rules) -> None:
        self.rules = rules
        self.mav = mavlink.MAVLink(None, 0, 0)
        self.mav.robust_parsing = True
        if rules.key is not None:
            s = self.mav.signing
            s.secret_key = rules.key
            s.sign_outgoing = False
            s.allow_unsigned_callback = None
            s.timestamp = signing_now()
            if rules.strict_signing:
                self.mav.check_signature = strict_check_signature(self.mav)
        self.buckets: Counter[str] = Counter()
        self.by_kind: dict[str, Counter[str]] = {}

    def _reset(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def datagram(self, data: bytes) -> list[str]:
        """The buckets of one datagram's frames, in order (also added to :attr:`buckets`)."""
        msgs: list[Any] = []
        try:
            got = self.mav.parse_buffer(bytearray(data))
            if got:
                msgs.extend(got)
            if self.mav.buf_len() > 0:
                self._reset()
                msgs.append(None)
        except Exception:
            self._reset()
            msgs.append(None)
        check = self.mav.check_signature if self.rules.key is not None else None
        out = [bucket_of(m, self.rules, lambda buf, sy, co: bool(check(bytearray(buf), sy, co))) for m in msgs]
        self.buckets.update(out)
        return out

    def add(self, frame: Frame) -> None:
        """Predict one sent frame (kept per kind as well)."""
        self.by_kind.setdefault(frame.kind, Counter()).update(self.datagram(frame.data))


# ------------------------------------------------------------------------------ kernel counters


@dataclass(frozen=True)
class UdpSocket:
    """One row of ``/proc/net/udp``: local address, receive queue (bytes), drops, inode."""

    host: str
    port: int
    rx_queue: int
    drops: int
    inode: int


def udp_sockets() -> list[UdpSocket]:
    """The IPv4 UDP sockets of this machine, from ``/proc/net/udp``."""
    out = []
    with open("/proc/net/udp") as f:
        next(f)
        for line in f:
            cols = line.split()
            ip_hex, port_hex = cols[1].split(":")
            ip = socket.inet_ntoa(struct.pack("<I", int(ip_hex, 16)))
            out.append(UdpSocket(ip, int(port_hex, 16), int(cols[4].split(":")[1], 16), int(cols[-1]),
                                 int(cols[9])))
    return out


def socket_inodes(pid: int) -> set[int]:
    """Inodes of the sockets process ``pid`` holds open."""
    out = set()
    fd_dir = Path(f"/proc/{pid}/fd")
    for fd in fd_dir.iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        m = re.fullmatch(r"socket:\[(\d+)\]", link)
        if m:
            out.add(int(m.group(1)))
    return out


def find_socket(*, port: int | None = None, pid: int | None = None,
                exclude_ports: Sequence[int] = ()) -> UdpSocket | None:
    """The UDP socket bound to ``port`` (and held by ``pid`` when given), else the only one of ``pid``."""
    inodes = socket_inodes(pid) if pid is not None else None
    rows = [s for s in udp_sockets() if (inodes is None or s.inode in inodes)
            and (port is None or s.port == port) and s.port not in exclude_ports]
    return rows[0] if len(rows) == 1 else None


def socket_row(inode: int) -> UdpSocket | None:
    """The current row of the socket with this inode (None once it is closed)."""
    for s in udp_sockets():
        if s.inode == inode:
            return s
    return None


# ------------------------------------------------------------------------------------- sending


@dataclass
class SendReport:
    """What :func:`send_paced` did."""

    sent: int = 0
    seconds: float = 0.0
    waits: int = 0              # times the sender paused for the receiver's queue to drain
    send_errors: int = 0
    drops_before: int = 0
    drops_after: int = 0
    by_kind: Counter[str] = field(default_factory=Counter)

    @property
    def kernel_drops(self) -> int:
        return self.drops_after - self.drops_before

    @property
    def fps(self) -> float:
        return self.sent / self.seconds if self.seconds > 0 else math.nan


def send_paced(sock: socket.socket, address: tuple[str, int], frames: Sequence[Frame], inode: int, *,
               queue_limit: int = 48 * 1024, check_every: int = 16, keep_going: Callable[[], bool] | None = None,
               report: SendReport | None = None, on_sent: Callable[[Frame], None] | None = None,
               max_fps: float | None = None) -> SendReport:
    """Send ``frames`` to ``address``, pausing while the receiving socket's queue is over ``queue_limit``.

    Parameters
    ----------
    sock : socket
        The fuzzer's own UDP socket (its address is the "other address").
    address : (host, port)
        The target socket.
    frames : sequence of Frame
    inode : int
        The target socket's inode (its ``/proc/net/udp`` row: queue and drops).
    queue_limit : int
        Bytes of receive queue (kernel accounting, about 1 KiB per small datagram) above which the
        sender waits; the default leaves most of a default 208 KiB buffer free.
    check_every : int
        Datagrams between two looks at the queue.
    keep_going : callable, optional
        Checked with the queue; sending stops (early) when it returns False.
    report : SendReport, optional
        Added to (a run over several calls); a new one by default.
    on_sent : callable, optional
        Called with each frame the kernel took (the predictor counts exactly what was sent).
    max_fps : float, optional
        At most this many datagrams per second (default: as fast as the receiver drains).

    Returns
    -------
    SendReport
        Datagrams sent, time, pauses, and the socket's drop counter before and after.
    """
    rep = report or SendReport()
    row = socket_row(inode)
    if row is None:
        return rep
    if report is None:
        rep.drops_before = row.drops
    start = time.monotonic()
    i = 0
    n = len(frames)
    while i < n:
        if max_fps is not None:
            ahead = start + i / max_fps - time.monotonic()
            if ahead > 0:
                time.sleep(ahead)
        if i % check_every == 0:
            if keep_going is not None and not keep_going():
                break
            row = socket_row(inode)
            if row is None:
                break
            give_up = time.monotonic() + 5.0
            while row is not None and row.rx_queue > queue_limit and time.monotonic() < give_up:
                rep.waits += 1
                time.sleep(0.0005)
                row = socket_row(inode)
            if row is None:
                break
        f = frames[i]
        try:
            sock.sendto(f.data, address)
            rep.sent += 1
            rep.by_kind[f.kind] += 1
            if on_sent is not None:
                on_sent(f)
        except OSError:
            rep.send_errors += 1
        i += 1
    rep.seconds += time.monotonic() - start
    row = socket_row(inode)
    if row is not None:
        rep.drops_after = row.drops
    return rep


def wait_drained(inode: int, timeout: float = 30.0) -> bool:
    """Wait until the socket's receive queue is empty (the process has read everything)."""
    give_up = time.monotonic() + timeout
    while time.monotonic() < give_up:
        row = socket_row(inode)
        if row is None or row.rx_queue == 0:
            return True
        time.sleep(0.01)
    return False


# ----------------------------------------------------------------------------------- accounting

#: Buckets and the target counters that hold them: exact counter names, and name prefixes for
#: families a process may grow (a counter ``rx_foreign_address`` added later counts as foreign).
COUNTER_NAMES: dict[str, dict[str, tuple[tuple[str, ...], tuple[str, ...]]]] = {
    "companion": {"bad": (("rx_bad",), ()), "bad_signature": (("rx_bad_signature",), ()),
                  "echo": (("rx_echo",), ()), "foreign": (("rx_foreign",), ("rx_foreign_",)),
                  "vehicle": (("rx_messages", "rx_unknown"), ())},
    "sim": {"bad": (("malformed",), ()), "bad_signature": (("unsigned_rejected",), ()),
            "unaddressed": (("unaddressed",), ()), "foreign_setpoint": (("foreign_setpoints",), ()),
            "foreign_command": ((), ("foreign_command",)),
            "setpoint": (("autopilot.rate_setpoints", "autopilot.motor_setpoints",
                          "autopilot.rejected_setpoints", "repeated_answers"), ()),
            "command": (("commands",), ()), "param": (("param_requests",), ()), "ignored": (("ignored",), ()),
            "handler_error": ((), ("handler_error_", "command_error_"))},
}


def flatten(counters: dict[str, Any], prefix: str = "") -> dict[str, int]:
    """Nested counter dicts as ``{"a.b": n}`` (``extra`` entries lifted to the top)."""
    out: dict[str, int] = {}
    for k, v in counters.items():
        if isinstance(v, dict):
            out.update(flatten(v, "" if k == "extra" else f"{prefix}{k}."))
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            out[f"{prefix}{k}"] = int(v)
    return out


def observed(target: str, before: dict[str, int], after: dict[str, int]) -> Counter[str]:
    """Bucket counts from the change of the target's counters (see :data:`COUNTER_NAMES`)."""
    out: Counter[str] = Counter()
    for bucket, (names, prefixes) in COUNTER_NAMES[target].items():
        for key in set(before) | set(after):
            if key in names or any(key.startswith(p) for p in prefixes):
                out[bucket] += after.get(key, 0) - before.get(key, 0)
    return out


@dataclass
class Accounting:
    """Predicted against observed, per bucket."""

    target: str
    predicted: Counter[str]
    observed: Counter[str]
    exact: tuple[str, ...]          # buckets only the fuzzer fills: must match
    at_least: tuple[str, ...]       # buckets legitimate traffic also fills: observed >= predicted
    kernel_drops: int
    merged: dict[str, tuple[str, ...]] = field(default_factory=dict)   # bucket -> buckets summed with it

    def rows(self) -> list[tuple[str, int, int, str]]:
        """(bucket, predicted, observed, verdict) for every bucket either side has."""
        rows = []
        seen: set[str] = {m for members in self.merged.values() for m in members}
        for b in sorted(set(self.predicted) | set(self.observed) | set(self.merged)):
            if b in seen:
                continue
            group = (b, *self.merged.get(b, ()))
            seen.update(group)
            p = sum(self.predicted[g] for g in group)
            o = sum(self.observed[g] for g in group)
            name = "+".join(group)
            if b in self.exact:
                ok = "ok" if p == o else ("kernel drops" if self.kernel_drops and o < p else "MISMATCH")
            elif b in self.at_least:
                ok = "ok" if o >= p else ("kernel drops" if self.kernel_drops else "MISMATCH")
            else:
                ok = "-"
            rows.append((name, p, o, ok))
        return rows

    @property
    def ok(self) -> bool:
        return self.kernel_drops == 0 and all(r[3] in ("ok", "-") for r in self.rows())

    def table(self) -> str:
        lines = [f"{'bucket':<32} {'predicted':>10} {'observed':>10}  verdict"]
        lines += [f"{b:<32} {p:>10} {o:>10}  {v}" for b, p, o, v in self.rows()]
        lines.append(f"kernel drops {self.kernel_drops}")
        return "\n".join(lines)


def account(target: str, predicted: Counter[str], before: dict[str, int], after: dict[str, int], *,
            legit: bool, kernel_drops: int, merged: dict[str, tuple[str, ...]] | None = None) -> Accounting:
    """Compare the predicted buckets with the change of the target's counters.

    With ``legit`` traffic (a peer flying) the buckets it also fills are checked as lower bounds;
    without it every bucket must match exactly.
    """
    obs = observed(target, before, after)
    shared = {"companion": ("vehicle",), "sim": ("setpoint", "command", "param", "ignored")}[target]
    buckets = tuple(COUNTER_NAMES[target])
    exact = tuple(b for b in buckets if not (legit and b in shared))
    at_least = tuple(b for b in buckets if legit and b in shared)
    return Accounting(target, predicted, obs, exact, at_least, kernel_drops, merged or {})
