"""MAVLink fuzzer for `sim-bridge` and `companion run`: hostile frames, paced, every frame accounted for.

It sends to a running process, from its own UDP address (a third party on the network):

- random bytes, truncated and overlong frames, bad CRCs, unknown message ids, MAVLink 1 and 2 mixed;
- valid frames of every message the target reads (DESIGN §3) with hostile payloads: NaN, ±inf, huge
  and negative values, out-of-range enums, every bit of type masks, strings without a terminator;
- frames with the right ids (the peer's: 1/1 to the companion, 1/191 to the simulator) from this
  other address;
- on signed links: unsigned frames, a wrong key, a replayed frame, an old timestamp, and a forgery
  that pushes the legitimate stream's timestamp into the future.

Accounting. Each datagram is also parsed here, exactly as the target parses it (pymavlink, robust
parsing, the parser reset after each datagram, the same signing key), and every decoded frame is put
into the *bucket* the target must count it in (DESIGN §3's rules: bad, bad signature, own echo,
foreign, unaddressed, setpoint, command, ...). After the run the target's own counters (the
companion's LinkCounters in its summary.json, sim-bridge's ServerCounters on its last stderr line)
must show the same numbers, and the kernel's drop counter of the receiving socket (``/proc/net/udp``)
says what never reached the process. The sender paces itself on the socket's receive queue (the same
file), so that nothing is dropped in the first place.

Command line (the 10⁶-frame benchmark; each run starts the processes it needs on free ports)::

    python benchmarks/fuzz_mavlink.py --target sim --state waiting --frames 1000000
    python benchmarks/fuzz_mavlink.py --target companion --state flying --frames 1000000
    python benchmarks/fuzz_mavlink.py --all --frames 1000000       # every target and state, one table

Tests import the functions (``FrameFactory``, ``Predictor``, ``send_paced``, ``account``, the
``run_*`` drivers) and run about 10⁴ frames.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

TARGETS = ("sim", "companion")
STATES = ("waiting", "flying", "landing")

VEHICLE = (1, 1)          # the vehicle's system and component (DESIGN §3)
COMPANION = (1, 191)      # the companion's (MAV_COMP_ID_ONBOARD_COMPUTER)

#: Messages each process reads (DESIGN §3), by name.
READS: dict[str, tuple[str, ...]] = {
    "companion": ("HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "ALTITUDE", "GLOBAL_POSITION_INT",
                  "EXTENDED_SYS_STATE", "SYSTEM_TIME", "STATUSTEXT", "PARAM_VALUE", "COMMAND_ACK"),
    "sim": ("SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS", "COMMAND_LONG", "COMMAND_INT",
            "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"),
}
SETPOINTS = frozenset({"SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS"})
COMMANDS = frozenset({"COMMAND_LONG", "COMMAND_INT"})
PARAMS = frozenset({"PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"})

#: Commands worth aiming at (the simulator's, PX4's reboot, and two that nobody implements).
COMMAND_IDS = (21, 176, 246, 400, 511, 512, 520, 0, 65535)

#: What can be sent, and its default weight. ``spoofed`` and the signing kinds are switched on per run.
KIND_WEIGHTS: dict[str, float] = {
    "random": 2.0, "truncated": 1.0, "overlong": 1.0, "bad_crc": 1.0, "hostile": 6.0,
    "unknown_id": 0.5, "mavlink1": 1.0, "mixed": 1.0,
}
SPOOF_KINDS = ("spoofed",)
SIGNING_KINDS = ("unsigned", "wrong_key", "replayed", "old_timestamp")
#: A forged frame (wrong key) on the legitimate stream with a timestamp in the future: a receiver
#: that records the stream's timestamp before checking the signature then rejects the real stream.
FORGERY_KINDS = ("future_forgery",)
ALL_KINDS = (*KIND_WEIGHTS, *SPOOF_KINDS, *SIGNING_KINDS, *FORGERY_KINDS)

_F32_MAX = 3.4028234e38
_HOSTILE_FLOATS = (math.nan, math.inf, -math.inf, _F32_MAX, -_F32_MAX, 1e-45, -0.0, 0.0, 1.0, -1.0, 0.5,
                   2.0, 1e9, -1e9, 21196.0)
_INT_RANGES = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
               "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1),
               "int64_t": (-(2**63), 2**63 - 1)}
_SIGNING_EPOCH = 1420070400   # MAVLink 2 signing timestamps count 10 µs units from 2015-01-01


def signing_now() -> int:
    """The current MAVLink 2 signing timestamp (10 µs units since 2015-01-01 UTC)."""
    return int((time.time() - _SIGNING_EPOCH) * 100_000)


# ---------------------------------------------------------------------------------------- frames


@dataclass
class Frame:
    """One datagram to send: its kind and bytes."""

    kind: str
    data: bytes


class FrameFactory:
    """Makes fuzz datagrams for one target.

    Parameters
    ----------
    target : {"sim", "companion"}
        Whose messages to make hostile (:data:`READS`).
    seed : int
        Seed of every random choice: the same seed gives the same frames (signing timestamps
        aside, which follow the clock).
    src_pool : sequence of (system, component), optional
        Source ids of hostile frames; default: any ids except the target's peer and the target itself.
    key : bytes, optional
        The link's signing key (32 bytes), when the link is signed: used to make the replayed and
        old-timestamp frames (as an eavesdropper who recorded a signed frame has them).
    peer : (system, component), optional
        The ids the target believes (spoofed frames claim them); default the vehicle for the
        companion, the companion for the simulator.
    """

    def __init__(self, target: str, seed: int = 0, *, src_pool: Sequence[tuple[int, int]] | None = None,
                 key: bytes | None = None, peer: tuple[int, int] | None = None) -> None:
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        self.target = target
        self.rng = random.Random(seed)
        self.peer = peer or (VEHICLE if target == "companion" else COMPANION)
        self.own = VEHICLE if target == "sim" else COMPANION
        self.src_pool = list(src_pool) if src_pool is not None else None
        self.key = key
        self.wrong_key = bytes(random.Random(seed + 1).randrange(256) for _ in range(32))
        self.reads = READS[target]
        self._classes = {n: mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{n}")] for n in self.reads}
        self._mav = mavlink.MAVLink(None, 0, 0)
        self._signer = mavlink.MAVLink(None, 0, 0)
        self._replay: bytes | None = None
        self._known_ids = set(mavlink.mavlink_map)

    # ---------------------------------------------------------------- values

    def _src(self) -> tuple[int, int]:
        if self.src_pool:
            return self.rng.choice(self.src_pool)
        while True:
            src = (self.rng.choice((0, 1, 2, 42, 245, 255, self.rng.randrange(256))),
                   self.rng.choice((0, 1, 190, 191, 200, 255, self.rng.randrange(256))))
            if src not in (self.peer, self.own):
                return src

    def _float(self) -> float:
        r = self.rng.random()
        if r < 0.6:
            return self.rng.choice(_HOSTILE_FLOATS)
        if r < 0.8:
            return self.rng.uniform(-10.0, 10.0)
        return self.rng.uniform(-1e6, 1e6)

    def _int(self, ftype: str) -> int:
        lo, hi = _INT_RANGES[ftype]
        return self.rng.choice((lo, hi, 0, 1, -1 if lo < 0 else 2, self.rng.randint(lo, hi),
                                self.rng.randint(lo, hi)))

    def _value(self, msg: str, name: str, ftype: str, length: int) -> Any:
        rng = self.rng
        if ftype == "char":
            n = rng.randrange(length + 1)
            return bytes(rng.choice((0x41, 0x7F, 0x80, 0xFF, 0x00, rng.randrange(256))) for _ in range(n))
        if length:
            return [self._value(msg, name, ftype, 0) for _ in range(length)]
        if name in ("target_system", "target_component") and rng.random() < 0.8:
            # mostly addressed to the target, so the frame reaches the handler
            return rng.choice((self.own[0 if name == "target_system" else 1], 0))
        if name == "type_mask":
            return rng.choice((*(1 << k for k in range(8)), 0, 7, 64, 128, 255, rng.randrange(256)))
        if name == "command" and msg in COMMANDS:
            return rng.choice((*COMMAND_IDS, rng.randrange(65536)))
        if ftype in ("float", "double"):
            return self._float()
        return self._int(ftype)

    def hostile_message(self, name: str | None = None) -> Any:
        """A message object of one the target reads, with hostile field values."""
        name = name or self.rng.choice(self.reads)
        cls = self._classes[name]
        args = []
        for fname in cls.fieldnames:
            ftype = cls.fieldtypes[cls.fieldnames.index(fname)]
            length = cls.array_lengths[cls.ordered_fieldnames.index(fname)]
            args.append(self._value(name, fname, ftype, length))
        return cls(*args)

    def plausible_message(self) -> Any:
        """A well-formed message the target acts on (what a spoofer sends to do harm)."""
        rng = self.rng
        if self.target == "companion":
            choice = rng.randrange(4)
            if choice == 0:   # the attack: "disarmed, AUTO.LAND"
                return mavlink.MAVLink_heartbeat_message(2, 12, 1, (4 << 16) | (6 << 24), 3, 3)
            if choice == 1:
                return mavlink.MAVLink_attitude_message(rng.randrange(2**32), 0.5, -0.5, 1.0, 0, 0, 0)
            if choice == 2:
                return mavlink.MAVLink_local_position_ned_message(rng.randrange(2**32), 0, 0, -50.0, 0, 0, 0)
            return mavlink.MAVLink_extended_sys_state_message(0, 1)
        choice = rng.randrange(3)
        if choice == 0:
            return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 3.0, 0.0, 0.0, 0.9)
        if choice == 1:
            return mavlink.MAVLink_hil_actuator_controls_message(0, [1.0, 0.0, 1.0, 0.0] + [0.0] * 12, 129, 0)
        return mavlink.MAVLink_command_long_message(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0)   # forced disarm

    # ---------------------------------------------------------------- encoding

    def pack(self, msg: Any, src: tuple[int, int], *, v1: bool = False) -> bytes:
        """Encode unsigned with ``src`` ids and a random sequence number."""
        mav = self._mav
        mav.srcSystem, mav.srcComponent = src
        mav.seq = self.rng.randrange(256)
        return bytes(msg.pack(mav, force_mavlink1=v1))

    def pack_signed(self, msg: Any, src: tuple[int, int], key: bytes, link_id: int, timestamp: int) -> bytes:
        """Encode signed with ``key``, on stream (``link_id``, ``src``), at ``timestamp`` (10 µs units)."""
        mav = self._signer
        mav.srcSystem, mav.srcComponent = src
        mav.seq = self.rng.randrange(256)
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.timestamp = timestamp
        return bytes(msg.pack(mav))

    def _valid(self) -> bytes:
        return self.pack(self.hostile_message(), self._src())

    def frame(self, kind: str) -> Frame:
        """One datagram of ``kind`` (one of :data:`ALL_KINDS`)."""
        rng = self.rng
        if kind == "random":
            n = rng.randrange(1, 300)
            data = bytearray(rng.randbytes(n))
            if rng.random() < 0.5:
                data[0] = rng.choice((0xFD, 0xFE))
            return Frame(kind, bytes(data))
        if kind == "truncated":
            data = self._valid()
            return Frame(kind, data[:rng.randrange(1, len(data))])
        if kind == "overlong":
            data = self._valid()
            if rng.random() < 0.5 or data[0] != 0xFD:   # junk after a whole frame
                return Frame(kind, data + rng.randbytes(rng.randrange(1, 64)))
            # a longer payload than the message has, with a valid CRC (extensions it does not know)
            extra = rng.randbytes(rng.randrange(1, 40))
            plen = min(255, data[1] + len(extra))
            body = bytearray(data[:10 + data[1]]) + extra
            body = body[:10 + plen]
            body[1] = plen
            msg_id = body[7] | (body[8] << 8) | (body[9] << 16)
            crc = mavlink.x25crc(bytes(body[1:]))
            crc.accumulate(bytes((mavlink.mavlink_map[msg_id].crc_extra,)))
            return Frame(kind, bytes(body) + struct.pack("<H", crc.crc))
        if kind == "bad_crc":
            data = bytearray(self._valid())
            i = rng.choice((len(data) - 1, len(data) - 2, rng.randrange(1, len(data))))
            data[i] ^= 1 << rng.randrange(8)
            return Frame(kind, bytes(data))
        if kind == "hostile":
            return Frame(kind, self._valid())
        if kind == "unknown_id":
            payload = rng.randbytes(rng.randrange(0, 64))
            src = self._src()
            if rng.random() < 0.5:
                while True:
                    mid = rng.randrange(1 << 24)
                    if mid not in self._known_ids:
                        break
                hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, rng.randrange(256), src[0], src[1],
                                  mid & 0xFFFF, mid >> 16)
            else:
                unknown = [m for m in range(256) if m not in self._known_ids]
                mid = rng.choice(unknown)
                hdr = struct.pack("<BBBBBB", 0xFE, len(payload), rng.randrange(256), src[0], src[1], mid)
            crc = mavlink.x25crc(hdr[1:] + payload)
            return Frame(kind, hdr + payload + struct.pack("<H", crc.crc))
        if kind == "mavlink1":
            return Frame(kind, self.pack(self.hostile_message(), self._src(), v1=True))
        if kind == "mixed":
            parts = [self.pack(self.hostile_message(), self._src(), v1=rng.random() < 0.5)
                     for _ in range(rng.randrange(2, 5))]
            return Frame(kind, b"".join(parts))
        if kind == "spoofed":
            return Frame(kind, self.pack(self.plausible_message(), self.peer))
        if kind == "unsigned":
            return Frame(kind, self.pack(self.plausible_message(), self.peer))
        if kind == "wrong_key":
            # the peer's ids on a stream of its own (link id 1..254): the peer's stream is left alone
            # (see "future_forgery" for a wrong key on the peer's own stream)
            return Frame(kind, self.pack_signed(self.plausible_message(), self.peer, self.wrong_key,
                                                rng.randrange(1, 255), signing_now()))
        if kind == "replayed":
            # an eavesdropper's copy of a signed frame, sent twice: once new, then again
            if self._replay is None:
                key = self.key or self.wrong_key
                self._replay = self.pack_signed(self.hostile_message(), self._src(), key,
                                                rng.randrange(1, 255), signing_now())
                return Frame(kind, self._replay)
            data, self._replay = self._replay, None
            return Frame(kind, data)
        if kind == "old_timestamp":
            key = self.key or self.wrong_key
            return Frame(kind, self.pack_signed(self.hostile_message(), self._src(), key, rng.randrange(1, 255),
                                                signing_now() - 60_000_000))   # 10 minutes ago
        if kind == "future_forgery":
            # claims the peer's stream (link 0), a timestamp a day ahead, and a wrong signature
            return Frame(kind, self.pack_signed(self.plausible_message(), self.peer, self.wrong_key, 0,
                                                signing_now() + 8_640_000_000))
        raise ValueError(f"unknown kind {kind!r} (expected one of {', '.join(ALL_KINDS)})")

    def frames(self, n: int, weights: dict[str, float]) -> list[Frame]:
        """``n`` datagrams with kinds drawn by ``weights`` (a replayed pair stays together)."""
        kinds = list(weights)
        w = [weights[k] for k in kinds]
        out: list[Frame] = []
        while len(out) < n:
            kind = self.rng.choices(kinds, w)[0]
            out.append(self.frame(kind))
            if kind == "replayed" and len(out) < n:
                out.append(self.frame(kind))
        return out


def weights_for(kinds: Iterable[str]) -> dict[str, float]:
    """Weights of the named kinds (the defaults; 1.0 for the switched-on ones)."""
    return {k: KIND_WEIGHTS.get(k, 1.0) for k in kinds}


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
        sim: commands only from these sources (None: from anyone, PX4's default).
    from_peer_address : bool
        companion: the datagrams come from the address the vehicle is pinned to (else frames with
        the vehicle's ids are foreign, DESIGN §3).
    """

    target: str
    key: bytes | None = None
    setpoint_source: tuple[int, int] | None = None
    command_sources: tuple[tuple[int, int], ...] | None = None
    from_peer_address: bool = False


def _addressed(msg: Any, own: tuple[int, int]) -> bool:
    return msg.target_system in (0, own[0]) and msg.target_component in (0, own[1])


def bucket_of(msg: Any, rules: Rules) -> str:
    """The bucket a decoded frame belongs in (``None`` markers are trailing partial frames: bad)."""
    if msg is None:
        return "bad"
    kind = msg.get_type()
    if kind == "BAD_DATA":
        return "bad_signature" if "signature" in str(getattr(msg, "reason", "")).lower() else "bad"
    header = msg._header
    src = (header.srcSystem, header.srcComponent)
    if rules.target == "companion":
        if src == COMPANION:
            return "echo"
        if src != VEHICLE:
            return "foreign"
        if hasattr(msg, "target_system"):
            t_sys, t_comp = msg.target_system, getattr(msg, "target_component", 0)
            if t_sys not in (0, COMPANION[0]) or (t_sys != 0 and t_comp not in (0, COMPANION[1])):
                return "foreign"
        return "vehicle" if rules.from_peer_address else "spoofed"
    # the simulator
    if src == VEHICLE:
        return "ignored"
    if kind == "SET_ATTITUDE_TARGET":
        if not _addressed(msg, VEHICLE):
            return "unaddressed"
        return "foreign_setpoint" if rules.setpoint_source not in (None, src) else "setpoint"
    if kind == "HIL_ACTUATOR_CONTROLS":
        return "foreign_setpoint" if rules.setpoint_source not in (None, src) else "setpoint"
    if kind in COMMANDS:
        if not _addressed(msg, VEHICLE):
            return "unaddressed"
        if rules.command_sources is not None and src not in rules.command_sources:
            return "foreign_command"
        return "command"
    if kind in PARAMS:
        return "param" if _addressed(msg, VEHICLE) else "unaddressed"
    return "ignored"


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
        out = [bucket_of(m, self.rules) for m in msgs]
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
               report: SendReport | None = None, on_sent: Callable[[Frame], None] | None = None) -> SendReport:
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
                  "vehicle": (("rx_messages",), ())},
    "sim": {"bad": (("malformed",), ()), "bad_signature": (("unsigned_rejected",), ()),
            "unaddressed": (("unaddressed",), ()), "foreign_setpoint": (("foreign_setpoints",), ()),
            "foreign_command": ((), ("foreign_command",)),
            "setpoint": (("autopilot.rate_setpoints", "autopilot.motor_setpoints",
                          "autopilot.rejected_setpoints"), ()),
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


# ------------------------------------------------------------------------------------ processes

ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
#: Takeoff, one roll step and back, 10 s: the scenario of the short fuzzed flights and the fault matrix.
SHORT_SCENARIO = Path(__file__).resolve().with_name("fault_scenario.yaml")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def sim_counters(stderr: str) -> dict[str, int]:
    """sim-bridge's counters from its last stderr line (``sim-bridge: counters {...}``)."""
    for line in reversed(stderr.splitlines()):
        if line.startswith("sim-bridge: counters "):
            return flatten(json.loads(line.split(" ", 2)[2]))
    raise ValueError("no counters line on sim-bridge's stderr")


def companion_counters(log: Path) -> dict[str, int]:
    """The companion's link counters from the summary beside its flight log."""
    summary = json.loads(log.with_suffix(".summary.json").read_text())
    return flatten(summary["link"])


def start(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen(cmd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen, sig: int | None = signal.SIGTERM, timeout: float = 60.0) -> tuple[int, str, str]:
    """Signal (if still running), wait, collect; a process that does not end is killed (code -9)."""
    if sig is not None and proc.poll() is None:
        proc.send_signal(sig)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
    return proc.returncode, out, err


def wait_bound(port: int, pid: int, timeout: float = 30.0) -> UdpSocket:
    give_up = time.monotonic() + timeout
    while time.monotonic() < give_up:
        row = find_socket(port=port, pid=pid)
        if row is not None:
            return row
        time.sleep(0.05)
    raise RuntimeError(f"process {pid} never bound UDP port {port}")


class Gap:
    """Longest silence (wall s) between datagrams from the target: a hung process shows as a gap."""

    def __init__(self) -> None:
        self.last: float | None = None
        self.longest = 0.0
        self.count = 0

    def saw(self, now: float) -> None:
        if self.last is not None:
            self.longest = max(self.longest, now - self.last)
        self.last = now
        self.count += 1


class Watcher(threading.Thread):
    """Reads a socket in the background: the vehicle's state from its HEARTBEATs, and silences.

    Parameters
    ----------
    sock : socket
        Bound UDP socket the target (or the simulator's ground-station mirror) sends to.
    """

    def __init__(self, sock: socket.socket) -> None:
        super().__init__(daemon=True)
        self.sock = sock
        self.sock.settimeout(0.05)
        self.gap = Gap()
        self.peer: tuple[str, int] | None = None
        self.armed = False
        self.custom_mode: int | None = None
        self.active = True      # gaps are measured only while active (between flights they are not)
        self._halt = False
        self._mav = mavlink.MAVLink(None, 0, 0)
        self._mav.robust_parsing = True

    @property
    def state(self) -> str:
        main = None if self.custom_mode is None else (self.custom_mode >> 16) & 0xFF
        sub = None if self.custom_mode is None else (self.custom_mode >> 24) & 0xFF
        if not self.armed:
            return "disarmed"
        if main == 6:
            return "flying"
        if main == 4 and sub == 6:
            return "landing"
        return "armed"

    def run(self) -> None:
        from sim_bridge.fault_proxy import _walk_frames

        while not self._halt:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._halt:
                    return
                continue
            self.peer = addr
            if self.active:
                self.gap.saw(time.monotonic())
            for off, length, msg_id in _walk_frames(data):
                if msg_id != 0:
                    continue
                msgs = self._mav.parse_buffer(bytearray(data[off:off + length])) or []
                for m in msgs:
                    if m.get_type() == "HEARTBEAT" and (m.get_srcSystem(), m.get_srcComponent()) == VEHICLE:
                        self.armed = bool(m.base_mode & 128)
                        self.custom_mode = m.custom_mode

    def stop(self) -> None:
        self._halt = True
        self.join(timeout=2.0)
        self.sock.close()


def _bind() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
    return s


@dataclass
class FuzzRun:
    """The outcome of one fuzz run against one process in one state."""

    target: str
    state: str
    send: SendReport
    accounting: Accounting
    exit_codes: list[int]
    expected_codes: tuple[int, ...]
    tracebacks: int
    longest_gap: float
    wall: float
    flights: int = 0
    flight_checks: list[str] = field(default_factory=list)   # per flight: "" when within the bounds
    notes: list[str] = field(default_factory=list)

    @property
    def crashes(self) -> int:
        return sum(1 for c in self.exit_codes if c not in self.expected_codes) + self.tracebacks

    @property
    def ok(self) -> bool:
        return (self.crashes == 0 and self.accounting.ok and self.longest_gap < HANG_GAP
                and not any(self.flight_checks))


#: A silence this long (wall s) from a process being fuzzed counts as a hang: the simulator resends
#: its tick every 0.1 s and the companion sends a heartbeat every second.
HANG_GAP = 3.0


def _kinds(target: str, state: str, *, signed: bool, spoofed: bool, forgery: bool) -> dict[str, float]:
    kinds = list(KIND_WEIGHTS)
    if spoofed:
        kinds += list(SPOOF_KINDS)
    if signed:
        kinds += [k for k in SIGNING_KINDS]
    if forgery:
        kinds += list(FORGERY_KINDS)
    return weights_for(kinds)


def _sim_config(directory: Path, *, setpoint_source: tuple[int, int] | None,
                command_sources: Sequence[tuple[int, int]] | None, resend: float | None = None) -> Path:
    """A configuration file for sim-bridge: the bundled one with the sources restricted."""
    import yaml

    from companion.config import read_config_tree

    tree = read_config_tree()
    ap = tree["autopilot"]
    if setpoint_source is not None:
        ap["setpoint_source"] = {"system": setpoint_source[0], "component": setpoint_source[1]}
    if command_sources is not None:
        ap["command_sources"] = [{"system": s, "component": c} for s, c in command_sources]
    if resend is not None:
        ap["lockstep_resend_interval"] = resend
    path = directory / "sim.yaml"
    path.write_text(yaml.safe_dump(tree, sort_keys=False), encoding="utf-8")
    return path


def _key_file(directory: Path, key: bytes) -> Path:
    path = directory / "key.hex"
    path.write_text(key.hex() + "\n")
    os.chmod(path, 0o600)
    return path


def _tracebacks(*texts: str) -> int:
    return sum(t.count("Traceback (most recent call last)") for t in texts)


def run_waiting(target: str, frames: int, *, seed: int = 0, signed: bool = False, chunk: int = 5000,
                directory: Path | None = None) -> FuzzRun:
    """Fuzz a process that waits for its peer: sim-bridge with no companion, the companion with no vehicle.

    sim-bridge (lockstep, default configuration: commands and setpoints from anyone, as PX4) is
    fuzzed on its companion link; the companion (``--heartbeat-timeout`` long) on its udpin port,
    with hostile frames both from foreign ids and with the vehicle's ids (every message but
    HEARTBEAT, which would end its waiting). Every bucket must match exactly: nobody else talks.
    """
    tmp = tempfile.TemporaryDirectory() if directory is None else contextlib.nullcontext(str(directory))
    with tmp as d:
        d = Path(d)
        key = bytes(range(32)) if signed else None
        factory_pool = None
        if target == "companion":
            factory_pool = [(1, 1), (1, 1), (1, 191), (255, 190), (42, 0), (0, 0), (1, 0), (2, 1)]
        factory = FrameFactory(target, seed, key=key, src_pool=factory_pool)
        if target == "companion":
            # a HEARTBEAT from the vehicle's ids would end the companion's waiting
            factory.reads = tuple(r for r in factory.reads if r != "HEARTBEAT")
        rules = Rules(target, key=key, from_peer_address=True)
        predictor = Predictor(rules)
        weights = _kinds(target, "waiting", signed=signed, spoofed=False, forgery=False)
        fuzz = _bind()
        t0 = time.monotonic()
        if target == "sim":
            sink = _bind()
            watcher = Watcher(sink)
            watcher.start()
            cmd = [sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--mavlink",
                   f"udpout:127.0.0.1:{sink.getsockname()[1]}"]
            if key is not None:
                cmd += ["--signing-key", str(_key_file(d, key))]
            proc = start(cmd)
            give_up = time.monotonic() + 30
            while watcher.peer is None and time.monotonic() < give_up:
                time.sleep(0.02)
            if watcher.peer is None:
                raise RuntimeError("sim-bridge sent nothing")
            address = watcher.peer
            row = find_socket(port=address[1], pid=proc.pid)
        else:
            port = free_udp_port()
            log = d / "waiting.csv"
            cmd = [sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                   "--heartbeat-timeout", "3600", "--log", str(log), "--quiet"]
            if key is not None:
                cmd += ["--signing-key", str(_key_file(d, key))]
            proc = start(cmd)
            row = wait_bound(port, proc.pid)
            address = ("127.0.0.1", port)
            watcher = Watcher(fuzz)   # the companion's heartbeats come back to the fuzzer's address
            watcher.start()
        assert row is not None, "target socket not found"
        report = SendReport(drops_before=row.drops)
        sent = 0
        while sent < frames and proc.poll() is None:
            batch = factory.frames(min(chunk, frames - sent), weights)
            send_paced(fuzz if target == "sim" else watcher.sock, address, batch, row.inode, report=report,
                       keep_going=lambda: proc.poll() is None, on_sent=predictor.add)
            sent += len(batch)
        report.drops_after = (socket_row(row.inode) or row).drops
        wait_drained(row.inode)
        alive = proc.poll() is None
        code, _out, err = finish(proc, signal.SIGTERM if target == "sim" else signal.SIGINT)
        watcher.stop()
        if target == "sim":
            fuzz.close()
        after = sim_counters(err) if target == "sim" else companion_counters(log)
        acc = account(target, predictor.buckets, {}, after, legit=False, kernel_drops=report.kernel_drops,
                      merged={"vehicle": ("foreign",)} if target == "companion" else None)
        expected = (0,) if target == "sim" else (130,)
        run = FuzzRun(target, "waiting", report, acc, [code if alive else -1], expected, _tracebacks(err),
                      watcher.gap.longest, time.monotonic() - t0)
        if not alive:
            run.notes.append(f"{target} ended during the fuzz with {code}: {err.strip().splitlines()[-1:]}")
        return run


def run_flights(target: str, state: str, frames: int, *, seed: int = 0, output: str = "motors",
                signed: bool = False, spoofed: bool = False, forgery: bool = False, commands: bool = False,
                scenario: Path | None = None, duration: float | None = None, chunk: int = 2000,
                max_flights: int = 500, stop_on_failure: bool = True, directory: Path | None = None) -> FuzzRun:
    """Fuzz one process of lockstep flights while the vehicle is flying (OFFBOARD) or landing (AUTO.LAND).

    Flights are flown one after another (one simulator, a companion per flight) until ``frames``
    datagrams have been sent in the chosen state. The simulator takes setpoints only from the
    companion (``autopilot.setpoint_source``). Each flight must end 0; flying a whole scenario
    (``duration`` None) it must also stay within the end-to-end bounds of the lockstep tests.

    Parameters
    ----------
    target : {"sim", "companion"}
        Whom the fuzzer sends to: the simulator's companion link, or the companion's udpin port.
    state : {"flying", "landing"}
        When to send: armed in OFFBOARD, or armed in AUTO.LAND (read from the simulator's
        ground-station mirror).
    frames : int
        Datagrams to send in that state, over all flights.
    output : {"motors", "rates"}
    signed : bool
        Sign the link (both processes get the key); add the signing kinds.
    spoofed : bool
        Add frames with the peer's ids from the fuzzer's address. The companion must count them as
        foreign (address pinning, DESIGN §3); the simulator has only signing to tell (PX4 does the
        same), so for it they belong on signed links.
    forgery : bool
        Add the future-timestamp forgery on the peer's signed stream.
    commands : bool
        Send well-formed hostile commands too, with the simulator configured to take commands only
        from the companion (``autopilot.command_sources``, from the simproto branch). Without it the
        simulator's fuzz has no commands (PX4 takes commands from anyone by default).
    scenario : path, optional
        ``companion run --scenario`` (default the bundled one; :data:`SHORT_SCENARIO` is shorter).
    duration : float, optional
        ``companion run --duration``; default the whole scenario when flying, 2 s when landing.
    stop_on_failure : bool
        Stop after the first flight that does not end 0 (the rest would only repeat it).
    """
    if state not in ("flying", "landing"):
        raise ValueError(f"state must be flying or landing, got {state!r}")
    tmp = tempfile.TemporaryDirectory() if directory is None else contextlib.nullcontext(str(directory))
    with tmp as d:
        d = Path(d)
        key = bytes(range(1, 33)) if signed else None
        key_args = ["--signing-key", str(_key_file(d, key))] if key is not None else []
        command_sources = (COMPANION,) if commands else None
        cfg = _sim_config(d, setpoint_source=COMPANION, command_sources=command_sources)
        factory = FrameFactory(target, seed, key=key)
        if target == "sim" and not commands:
            factory.reads = tuple(r for r in factory.reads if r not in COMMANDS)
        rules = Rules(target, key=key, setpoint_source=COMPANION, command_sources=command_sources)
        predictor = Predictor(rules)
        weights = _kinds(target, state, signed=signed, spoofed=spoofed, forgery=forgery)
        if duration is None and state == "landing":
            duration = 2.0
        fuzz, gcs = _bind(), _bind()
        watcher = Watcher(gcs)
        watcher.active = False
        watcher.start()
        report = SendReport()
        drops = 0
        codes: list[int] = []
        checks: list[str] = []
        tracebacks = 0
        comp_counters: dict[str, int] = {}
        flights = 0
        t0 = time.monotonic()
        port = free_udp_port()
        truth = d / "truth.csv"
        sim = start([sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--config", str(cfg),
                     "--mavlink", f"udpout:127.0.0.1:{port}", "--mavlink",
                     f"udpout:127.0.0.1:{gcs.getsockname()[1]}", "--truth-log", str(truth), *key_args])
        sim_row: UdpSocket | None = None
        sim_err = ""
        try:
            give_up = time.monotonic() + 30
            while watcher.peer is None and time.monotonic() < give_up and sim.poll() is None:
                time.sleep(0.02)
            if watcher.peer is None:
                _, _, sim_err = finish(sim)
                raise RuntimeError(f"sim-bridge sent nothing: {sim_err.strip()}")
            gcs_source_port = watcher.peer[1]
            while sim_row is None and time.monotonic() < give_up:
                sim_row = find_socket(pid=sim.pid, exclude_ports=(gcs_source_port,))
                time.sleep(0.02)
            if sim_row is None:
                raise RuntimeError("sim-bridge's companion link not found")
            while report.sent < frames and flights < max_flights and sim.poll() is None:
                flights += 1
                log = d / f"flight{flights}.csv"
                cmd = [sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                       "--arm", "--output", output, "--log", str(log), "--quiet", *key_args]
                if duration is not None:
                    cmd += ["--duration", f"{duration:g}"]
                if scenario is not None:
                    cmd += ["--scenario", str(scenario)]
                comp = start(cmd)
                row = wait_bound(port, comp.pid) if target == "companion" else sim_row
                address = ("127.0.0.1", row.port)
                drops0 = row.drops
                while comp.poll() is None and watcher.state != state:
                    time.sleep(0.002)
                watcher.active = True
                while comp.poll() is None and watcher.state == state and report.sent < frames:
                    batch = factory.frames(min(chunk, frames - report.sent), weights)
                    send_paced(fuzz, address, batch, row.inode, report=report, on_sent=predictor.add,
                               keep_going=lambda c=comp: watcher.state == state and c.poll() is None)
                watcher.active = False
                if target == "companion":
                    wait_drained(row.inode, timeout=10.0)
                cur = socket_row(row.inode)
                drops += (cur.drops - drops0) if cur is not None else 0
                code, _out, err = finish(comp, sig=None, timeout=900.0)
                tracebacks += _tracebacks(err)
                codes.append(code)
                if target == "companion":
                    for k, v in companion_counters(log).items():
                        comp_counters[k] = comp_counters.get(k, 0) + v
                if code != 0:
                    checks.append(f"flight {flights}: exit {code}: {' '.join(err.strip().splitlines()[-1:])}")
                    if stop_on_failure:
                        break
                elif state == "flying" and duration is None:
                    checks.append(_bounds_check(log, truth, output, flights))
        finally:
            if sim_row is not None:
                wait_drained(sim_row.inode, timeout=10.0)
            _, _, sim_err = finish(sim, signal.SIGTERM)
            watcher.stop()
            fuzz.close()
        tracebacks += _tracebacks(sim_err)
        report.drops_before, report.drops_after = 0, drops
        after = sim_counters(sim_err) if target == "sim" else comp_counters
        acc = account(target, predictor.buckets, {}, after, legit=True, kernel_drops=drops)
        return FuzzRun(target, state, report, acc, codes, (0,), tracebacks, watcher.gap.longest,
                       time.monotonic() - t0, flights, [c for c in checks if c])


def _bounds_check(log: Path, truth: Path, output: str, n: int) -> str:
    """Empty when flight ``n`` followed the reference within the lockstep end-to-end bounds, else why not."""
    from companion.config import load_config
    from companion.metrics import compute_metrics
    from companion.runtime.flight_log import read_csv

    m = compute_metrics(read_csv(log), read_csv(truth), load_config(None).controller)
    tilt, yaw = E2E_BOUNDS[output]
    ch = m.channels
    bad = []
    for axis, bound in (("roll", tilt), ("pitch", tilt), ("yaw", yaw)):
        dev = math.degrees(ch[axis]["max_ref_deviation"])
        if not dev < bound:
            bad.append(f"{axis} {dev:.3f} deg >= {bound}")
    if not ch["z"]["max_ref_deviation"] < 0.1:
        bad.append(f"z {ch['z']['max_ref_deviation']:.3f} m >= 0.1")
    return f"flight {n}: " + ", ".join(bad) if bad else ""


#: The end-to-end bounds of the lockstep tests (DESIGN §7): max deviation from the reference model,
#: degrees, (roll and pitch, yaw) per output; altitude 0.1 m.
E2E_BOUNDS = {"motors": (0.5, 1.0), "rates": (1.0, 1.5)}


# ------------------------------------------------------------------------------------ the table


def table(runs: Sequence[FuzzRun]) -> str:
    """The benchmark's table: one row per run."""
    head = (f"{'target':<10} {'state':<8} {'frames':>9} {'fps':>7} {'wall s':>7} {'flights':>7} {'crashes':>7} "
            f"{'longest gap s':>13} {'kernel drops':>12}  accounted")
    lines = [head, "-" * len(head)]
    for r in runs:
        lines.append(f"{r.target:<10} {r.state:<8} {r.send.sent:>9} {r.send.fps:>7.0f} {r.wall:>7.1f} "
                     f"{r.flights:>7} {r.crashes:>7} {r.longest_gap:>13.2f} {r.accounting.kernel_drops:>12}  "
                     f"{'yes' if r.accounting.ok else 'NO'}")
    return "\n".join(lines)


def fz_scenario(name: str) -> Path | None:
    """The scenario file for ``--scenario`` (None: the bundled one)."""
    return SHORT_SCENARIO if name == "short" else None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--target", choices=TARGETS, default="sim")
    p.add_argument("--state", choices=STATES, default="waiting")
    p.add_argument("--all", action="store_true", help="every target in every state")
    p.add_argument("--frames", type=int, default=10_000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--output", choices=("motors", "rates"), default="motors")
    p.add_argument("--signed", action="store_true", help="sign the link and add the signing kinds")
    p.add_argument("--spoofed", action="store_true", help="add frames with the peer's ids")
    p.add_argument("--commands", action="store_true",
                   help="flying/landing sim: fuzz commands too, with command_sources set (simproto)")
    p.add_argument("--scenario", choices=("bundled", "short"), default="bundled",
                   help="flying: the bundled 44 s scenario (default) or the short one (fault_scenario.yaml)")
    p.add_argument("--verbose", action="store_true", help="print each run's accounting table")
    args = p.parse_args(argv)
    pairs = [(t, s) for t in TARGETS for s in STATES] if args.all else [(args.target, args.state)]
    runs = []
    for target, state in pairs:
        if state == "waiting":
            run = run_waiting(target, args.frames, seed=args.seed, signed=args.signed)
        else:
            run = run_flights(target, state, args.frames, seed=args.seed, output=args.output, signed=args.signed,
                              spoofed=args.spoofed, commands=args.commands, stop_on_failure=False,
                              scenario=fz_scenario(args.scenario))
        runs.append(run)
        print(f"{target} {state}: {run.send.sent} frames in {run.wall:.1f} s, {run.send.fps:.0f} fps, "
              f"exit codes {sorted(Counter(run.exit_codes).items())}, accounted {run.accounting.ok}",
              file=sys.stderr, flush=True)
        if args.verbose or not run.accounting.ok:
            print(run.accounting.table(), file=sys.stderr)
        for line in run.flight_checks + run.notes:
            print(f"  {line}", file=sys.stderr)
    print(table(runs))
    return 0 if all(r.ok for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
