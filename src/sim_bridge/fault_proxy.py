"""A fault-injecting UDP proxy for a MAVLink link: loss, delay, duplicates, reordering, corruption, stalls.

It sits between a vehicle (an autopilot or ``sim-bridge``) and its companion, where the vehicle would
send to the companion's UDP port::

    vehicle --udp--> LISTEN [proxy] --udp--> FORWARD (the companion's udpin port)
    vehicle <--udp-- LISTEN [proxy] <--udp-- companion (answers the proxy's address)

Directions are named as MAVLink names them: **down** is from the vehicle (telemetry: ticks,
heartbeats, acknowledgements), **up** is to the vehicle (setpoints, commands). Each direction has its
own :class:`Faults` (probabilities per datagram, delay and jitter in s) and its own random stream,
seeded, so a run with the same seed and the same traffic makes the same decisions. A *stall* drops
every datagram of one direction for a stated time (a link that goes quiet); it is started from a test
with :meth:`FaultProxy.stall`, or on a schedule from the command line (``--stall up:5:0.3``).

The proxy works on datagrams and knows MAVLink only as far as a fault needs it: it reads the
vehicle's time from each SYSTEM_TIME (the end marker of a ``sim-bridge`` tick) so that a stall can be
placed on the vehicle's clock, and ``poison`` replaces the float fields of telemetry frames with NaN,
with a valid CRC (unsigned MAVLink 2 frames only), so the NaN row of the fault matrix can be flown.

The first address that sends to LISTEN is the vehicle, and only its datagrams are forwarded (others
are counted as ``foreign`` and dropped); likewise only datagrams from FORWARD go back up. Nothing
a peer sends stops the proxy.

It imports nothing of ``sim_bridge`` or ``companion`` and runs between any MAVLink programs (a PX4
SITL and MAVSDK, say); it lives in this package because it ships with the simulator as a test tool.
"""

from __future__ import annotations

import argparse
import dataclasses
import heapq
import json
import math
import os
import random
import select
import signal
import socket
import struct
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

DIRECTIONS = ("down", "up")

_SYSTEM_TIME_ID = 2
#: Message ids whose float fields ``poison`` turns into NaN: ATTITUDE, LOCAL_POSITION_NED, ALTITUDE.
POISON_IDS = (30, 32, 141)


@dataclass
class Faults:
    """What happens to the datagrams of one direction.

    Attributes
    ----------
    loss : float
        Probability that a datagram is dropped.
    duplicate : float
        Probability that a datagram is sent twice (the copy right after it).
    reorder : float
        Probability that a datagram is held back and sent after the next one of its direction (or
        after ``reorder_hold`` s when no next one comes).
    corrupt : float
        Probability that one random bit of a datagram is flipped.
    poison : float
        Probability that an unsigned MAVLink 2 frame of ATTITUDE, LOCAL_POSITION_NED or ALTITUDE has
        its float fields set to NaN (the CRC made valid again), per frame.
    delay : float
        s added to every datagram.
    jitter : float
        s, a uniform extra delay in [0, jitter] per datagram (datagrams may overtake each other).
    reorder_hold : float
        s a held-back datagram waits at most for the next one.
    """

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    poison: float = 0.0
    delay: float = 0.0
    jitter: float = 0.0
    reorder_hold: float = 0.05

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder", "corrupt", "poison"):
            p = getattr(self, name)
            if not (isinstance(p, (int, float)) and 0.0 <= p <= 1.0):
                raise ValueError(f"{name} must be a probability in [0, 1], got {p!r}")
        for name in ("delay", "jitter", "reorder_hold"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be 0 or more seconds, got {v!r}")


@dataclass
class Counters:
    """What the proxy did with one direction's datagrams."""

    received: int = 0     # datagrams that arrived from the right peer
    forwarded: int = 0    # datagrams written towards the other peer (copies and injections included)
    lost: int = 0         # dropped by ``loss``
    stalled: int = 0      # dropped during a stall
    duplicated: int = 0
    reordered: int = 0
    corrupted: int = 0
    poisoned: int = 0     # frames set to NaN
    injected: int = 0     # datagrams a test put into the stream (:meth:`FaultProxy.inject`)
    foreign: int = 0      # datagrams from an address that is not the peer (dropped)
    send_errors: int = 0  # writes the kernel refused (peer not there yet)


@dataclass
class Stall:
    """One stall of one direction: wall times (``time.monotonic``) and the vehicle time at its start.

    ``vehicle_ms`` is the time_boot_ms of the newest SYSTEM_TIME seen going down when the stall began
    (None before the first one): the stall's start on the vehicle's clock, to one control period.
    """

    direction: str
    start: float
    end: float
    vehicle_ms: int | None


def _walk_frames(data: bytes | bytearray) -> list[tuple[int, int, int]]:
    """(offset, total length, message id) of each whole MAVLink frame in a datagram, in order.

    Stops at the first byte that does not start a frame (the rest is not looked at).
    """
    out = []
    i, n = 0, len(data)
    while i + 8 <= n:
        magic = data[i]
        if magic == 0xFD and i + 12 <= n:
            length = data[i + 1] + 12 + (13 if data[i + 2] & 1 else 0)
            msg_id = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
        elif magic == 0xFE:
            length = data[i + 1] + 8
            msg_id = data[i + 5]
        else:
            break
        if i + length > n:
            break
        out.append((i, length, msg_id))
        i += length
    return out


def system_time_ms(data: bytes | bytearray) -> int | None:
    """time_boot_ms of the last SYSTEM_TIME frame of a datagram (MAVLink 1 or 2), or None."""
    found = None
    for off, _length, msg_id in _walk_frames(data):
        if msg_id != _SYSTEM_TIME_ID:
            continue
        if data[off] == 0xFD:
            plen, start = data[off + 1], off + 10
        else:
            plen, start = data[off + 1], off + 6
        # SYSTEM_TIME: uint64 time_unix_usec, uint32 time_boot_ms; MAVLink 2 trims trailing zeros
        payload = bytes(data[start:start + plen]) + bytes(max(0, 12 - plen))
        found = struct.unpack_from("<I", payload, 8)[0]
    return found


_POISON_SPECS: dict[int, tuple[int, list[tuple[int, int]]]] | None = None


def _poison_specs() -> dict[int, tuple[int, list[tuple[int, int]]]]:
    """crc_extra and the (offset, size) of each float field, per poisonable message id (pymavlink)."""
    global _POISON_SPECS
    if _POISON_SPECS is None:
        os.environ.setdefault("MAVLINK20", "1")
        from pymavlink.dialects.v20 import common as mavlink

        specs = {}
        for mid in POISON_IDS:
            cls = mavlink.mavlink_map[mid]
            floats, off = [], 0
            for name in cls.ordered_fieldnames:
                ftype = cls.fieldtypes[cls.fieldnames.index(name)]
                size = struct.calcsize("<" + {"float": "f", "double": "d", "uint64_t": "Q", "int64_t": "q",
                                              "uint32_t": "I", "int32_t": "i", "uint16_t": "H",
                                              "int16_t": "h", "uint8_t": "B", "int8_t": "b",
                                              "char": "c"}[ftype])
                if ftype == "float":
                    floats.append((off, size))
                off += size
            specs[mid] = (cls.crc_extra, floats)
        _POISON_SPECS = specs
    return _POISON_SPECS


def _crc16_mcrf4xx(data: bytes | bytearray, crc: int = 0xFFFF) -> int:
    """The X.25 CRC MAVLink uses (CRC-16/MCRF4XX)."""
    for b in data:
        tmp = (b ^ crc) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


def poison_frames(data: bytes, choose: Callable[[], bool]) -> tuple[bytes, int]:
    """Set the float fields of telemetry frames to NaN where ``choose()`` says so; fix their CRCs.

    Only unsigned MAVLink 2 frames of :data:`POISON_IDS` are touched (a signed frame cannot be
    rewritten without the key). Returns the new datagram and how many frames were poisoned.
    """
    specs = _poison_specs()
    out = bytearray(data)
    count = 0
    nan = struct.pack("<f", math.nan)
    for off, length, msg_id in _walk_frames(data):
        if out[off] != 0xFD or out[off + 2] != 0 or msg_id not in specs or not choose():
            continue
        crc_extra, floats = specs[msg_id]
        plen = out[off + 1]
        payload = bytearray(out[off + 10:off + 10 + plen])
        full = max(o + s for o, s in floats)
        payload.extend(bytes(max(0, full - len(payload))))
        for o, s in floats:
            payload[o:o + s] = nan
        # the frame keeps its length: NaN fields beyond a trimmed payload stay trimmed (they were 0)
        new = bytearray(out[off:off + 10]) + payload[:plen]
        crc = _crc16_mcrf4xx(bytes(new[1:]) + bytes((crc_extra,)))
        new += struct.pack("<H", crc)
        out[off:off + length] = new
        count += 1
    return bytes(out), count


class FaultProxy:
    """The proxy: two UDP sockets, a timed queue, and per-direction faults.

    Parameters
    ----------
    forward : (host, port)
        Where the companion listens (its ``udpin`` address).
    listen : (host, port)
        Where the vehicle sends; port 0 picks a free one (see :attr:`listen_address`).
    down, up : Faults
        Faults from the vehicle and to the vehicle.
    seed : int
        Seed of both directions' random streams.
    observer : callable, optional
        ``observer(direction, data, wall_time)`` for every datagram as it arrives, before any fault
        (tests use it to see what a process sent and when).
    """

    def __init__(self, forward: tuple[str, int], listen: tuple[str, int] = ("127.0.0.1", 0), *,
                 down: Faults | None = None, up: Faults | None = None, seed: int = 0,
                 observer: Callable[[str, bytes, float], None] | None = None) -> None:
        self.forward = (forward[0], int(forward[1]))
        self.faults = {"down": down or Faults(), "up": up or Faults()}
        self.counters = {d: Counters() for d in DIRECTIONS}
        self.seed = int(seed)
        self._rng = {d: random.Random(f"{seed}:{d}") for d in DIRECTIONS}
        self.observer = observer
        self.vehicle_addr: tuple[str, int] | None = None
        self.vehicle_ms: int | None = None
        self.stalls: list[Stall] = []
        self._stall_until = {d: -math.inf for d in DIRECTIONS}
        self._held: dict[str, tuple[float, bytes] | None] = {d: None for d in DIRECTIONS}
        self._queue: list[tuple[float, int, str, bytes]] = []
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._listen.bind(listen)
        self._listen.setblocking(False)
        self._companion = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._companion.bind(("0.0.0.0", 0))
        self._companion.setblocking(False)
        for s in (self._listen, self._companion):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)

    # ------------------------------------------------------------------ addresses and control

    @property
    def listen_address(self) -> tuple[str, int]:
        """Where the vehicle is to send (host, port)."""
        host, port = self._listen.getsockname()[:2]
        return host, port

    @property
    def companion_side_address(self) -> tuple[str, int]:
        """The address the companion sees the vehicle at (the proxy's other socket)."""
        host, port = self._companion.getsockname()[:2]
        return host, port

    def set_faults(self, direction: str, faults: Faults) -> None:
        """Change one direction's faults from now on."""
        _check_direction(direction)
        with self._lock:
            self.faults[direction] = faults

    def stall(self, direction: str, seconds: float) -> Stall:
        """Drop every datagram of ``direction`` for ``seconds`` of wall time from now."""
        _check_direction(direction)
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"stall time must be 0 or more seconds, got {seconds!r}")
        now = time.monotonic()
        with self._lock:
            rec = Stall(direction, now, now + seconds, self.vehicle_ms)
            self._stall_until[direction] = max(self._stall_until[direction], now + seconds)
            self.stalls.append(rec)
        self._wake()
        return rec

    def inject(self, direction: str, data: bytes) -> None:
        """Send ``data`` as if it came from that direction's sender (no faults applied)."""
        _check_direction(direction)
        with self._lock:
            self.counters[direction].injected += 1
            self._emit(direction, bytes(data))

    def counters_dict(self) -> dict[str, dict[str, int]]:
        """The counters of both directions as plain dicts."""
        with self._lock:
            return {d: dataclasses.asdict(c) for d, c in self.counters.items()}

    # ------------------------------------------------------------------ running

    def start(self) -> FaultProxy:
        """Run in a daemon thread; returns self."""
        self._thread = threading.Thread(target=self.run, name="fault-proxy", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the loop (safe from a signal handler or another thread) and wait for the thread."""
        self._stop = True
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    def close(self) -> None:
        self.stop()
        for s in (self._listen, self._companion, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> FaultProxy:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def run(self, schedule: Sequence[tuple[str, float, float]] = ()) -> None:
        """Serve until :meth:`stop`; ``schedule`` holds (direction, at s, for s) stalls.

        Schedule times count from the first datagram from the vehicle.
        """
        pending = sorted(schedule, key=lambda s: s[1])
        t0: float | None = None
        socks = [self._listen, self._companion, self._wake_r]
        while not self._stop:
            now = time.monotonic()
            with self._lock:
                self._release_due(now)
                wake = self._next_due(now)
            if t0 is None and self.vehicle_addr is not None:
                t0 = now
            while pending and t0 is not None and now >= t0 + pending[0][1]:
                d, _at, length = pending.pop(0)
                self.stall(d, length)
            if pending and t0 is not None:
                wake = min(wake, t0 + pending[0][1])
            try:
                readable, _, _ = select.select(socks, [], [], max(0.0, min(wake - now, 0.5)))
            except (OSError, ValueError):
                if self._stop:
                    break
                raise
            for s in readable:
                if s is self._wake_r:
                    try:
                        self._wake_r.recv(4096)
                    except OSError:
                        pass
                    continue
                self._drain(s)

    def _drain(self, sock: socket.socket) -> None:
        for _ in range(1024):   # bounded: the other socket and the queue get their turn
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:     # ICMP port unreachable reported on the socket: the peer is not up yet
                continue
            now = time.monotonic()
            if sock is self._listen:
                if self.vehicle_addr is None:
                    self.vehicle_addr = addr
                direction = "down" if addr == self.vehicle_addr else None
            else:
                direction = "up" if addr[1] == self.forward[1] and _same_host(addr[0], self.forward[0]) \
                    else None
            if direction is None:
                self.counters["down" if sock is self._listen else "up"].foreign += 1
                continue
            if direction == "down":
                ms = system_time_ms(data)
                if ms is not None:
                    self.vehicle_ms = ms
            if self.observer is not None:
                self.observer(direction, data, now)
            with self._lock:
                self._on_datagram(direction, data, now)

    # ------------------------------------------------------------------ faults (lock held)

    def _on_datagram(self, direction: str, data: bytes, now: float) -> None:
        c = self.counters[direction]
        f = self.faults[direction]
        rng = self._rng[direction]
        c.received += 1
        if now < self._stall_until[direction]:
            c.stalled += 1
            return
        # one draw per fault per datagram, always in this order, so a seed replays exactly
        r_loss, r_dup, r_reorder, r_corrupt = rng.random(), rng.random(), rng.random(), rng.random()
        if r_loss < f.loss:
            c.lost += 1
            return
        if f.poison > 0.0:
            data, n = poison_frames(data, lambda: rng.random() < f.poison)
            c.poisoned += n
        if r_corrupt < f.corrupt and data:
            bit = rng.randrange(len(data) * 8)
            b = bytearray(data)
            b[bit // 8] ^= 1 << (bit % 8)
            data = bytes(b)
            c.corrupted += 1
        copies = 2 if r_dup < f.duplicate else 1
        if copies == 2:
            c.duplicated += 1
        delay = f.delay + (rng.uniform(0.0, f.jitter) if f.jitter > 0 else 0.0)
        held = self._held[direction]
        if held is None and r_reorder < f.reorder:
            # held back until the next datagram of this direction has gone (a copy, if any, goes now)
            c.reordered += 1
            self._held[direction] = (now + f.reorder_hold, data)
            copies -= 1
        for _ in range(copies):
            self._schedule(now + delay, direction, data)
        if held is not None:
            self._held[direction] = None
            self._schedule(now + delay, direction, held[1])

    def _schedule(self, at: float, direction: str, data: bytes) -> None:
        if at <= time.monotonic() and not self._queue:
            self._emit(direction, data)
            return
        self._seq += 1
        heapq.heappush(self._queue, (at, self._seq, direction, data))

    def _release_due(self, now: float) -> None:
        q = self._queue
        while q and q[0][0] <= now:
            _, _, direction, data = heapq.heappop(q)
            self._emit(direction, data)
        for d in DIRECTIONS:
            held = self._held[d]
            if held is not None and held[0] <= now:
                self._held[d] = None
                self._emit(d, held[1])

    def _next_due(self, now: float) -> float:
        wake = now + 0.5
        if self._queue:
            wake = min(wake, self._queue[0][0])
        for d in DIRECTIONS:
            held = self._held[d]
            if held is not None:
                wake = min(wake, held[0])
        return wake

    def _emit(self, direction: str, data: bytes) -> None:
        c = self.counters[direction]
        try:
            if direction == "down":
                self._companion.sendto(data, self.forward)
            elif self.vehicle_addr is not None:
                self._listen.sendto(data, self.vehicle_addr)
            else:
                c.send_errors += 1
                return
        except OSError:
            c.send_errors += 1
            return
        c.forwarded += 1


def _same_host(a: str, b: str) -> bool:
    if a == b:
        return True
    try:
        return socket.gethostbyname(a) == socket.gethostbyname(b)
    except OSError:
        return False


def _check_direction(direction: str) -> None:
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")


# ---------------------------------------------------------------------- command line

_DESCRIPTION = """\
A UDP proxy between a vehicle (PX4, ArduPilot, sim-bridge) and its companion that drops, delays,
duplicates, reorders or corrupts datagrams with stated probabilities per direction, and stalls either
direction on a schedule. "down" is from the vehicle, "up" is to the vehicle. Point the vehicle at
--listen and the companion's udpin at --forward; the first address that sends to --listen is the
vehicle. Seeded: the same seed and the same traffic give the same decisions. At the end (SIGINT or
SIGTERM, or --duration) it prints what it did per direction, as one JSON line on stdout.
"""

_EPILOG = """\
examples:
  # sim-bridge sends to 14560, the companion listens on 14540; 5 % loss both ways
  mavlink-fault-proxy --listen 127.0.0.1:14560 --forward 127.0.0.1:14540 --loss 0.05
  sim-bridge --mavlink udpout:127.0.0.1:14560 &
  companion run --connect udpin:127.0.0.1:14540 --arm

  # 20 % loss up, 10 ms +- 5 ms delay down, and the uplink quiet for 0.3 s at 12 s
  mavlink-fault-proxy --forward 127.0.0.1:14540 --up-loss 0.2 --down-delay 0.01 --down-jitter 0.005 \\
      --stall up:12:0.3

exit status: 0 done, 1 could not bind, 2 usage error.
"""

_FAULT_FLAGS = (("loss", "probability a datagram is dropped"),
                ("duplicate", "probability a datagram is sent twice"),
                ("reorder", "probability a datagram is held back behind the next one"),
                ("corrupt", "probability one bit of a datagram is flipped"),
                ("poison", "probability a telemetry frame (ATTITUDE, LOCAL_POSITION_NED, ALTITUDE) "
                           "gets NaN floats with a valid CRC (unsigned MAVLink 2 only)"),
                ("delay", "s added to every datagram"),
                ("jitter", "s of uniform extra delay per datagram"))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, status 2, no usage dump
        print(f"mavlink-fault-proxy: error: {message}", file=sys.stderr)
        sys.exit(2)


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}") from None
    if not 0 <= p <= 65535:
        raise argparse.ArgumentTypeError(f"port out of range in {text!r}")
    return host, p


def _stall_spec(text: str) -> tuple[str, float, float]:
    parts = text.split(":")
    try:
        if len(parts) != 3 or parts[0] not in DIRECTIONS:
            raise ValueError
        at, length = float(parts[1]), float(parts[2])
        if not (math.isfinite(at) and math.isfinite(length) and at >= 0 and length >= 0):
            raise ValueError
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected DIRECTION:AT:SECONDS with DIRECTION up or down, "
                                         f"got {text!r}") from None
    return parts[0], at, length


def build_parser() -> argparse.ArgumentParser:
    """The ``mavlink-fault-proxy`` argument parser."""
    p = _Parser(prog="mavlink-fault-proxy", description=_DESCRIPTION, epilog=_EPILOG,
                formatter_class=argparse.RawDescriptionHelpFormatter, allow_abbrev=False)  # a near-miss is an error
    p.add_argument("--listen", type=_address, default=("127.0.0.1", 14560), metavar="HOST:PORT",
                   help="where the vehicle sends (default 127.0.0.1:14560)")
    p.add_argument("--forward", type=_address, default=("127.0.0.1", 14540), metavar="HOST:PORT",
                   help="where the companion listens (default 127.0.0.1:14540)")
    for name, text in _FAULT_FLAGS:
        p.add_argument(f"--{name}", type=float, metavar="X", help=f"{text}, both directions")
        for d in DIRECTIONS:
            p.add_argument(f"--{d}-{name}", type=float, metavar="X", help=f"{text}, {d} only")
    p.add_argument("--stall", type=_stall_spec, action="append", default=[], metavar="DIR:AT:S",
                   help="drop direction DIR (up or down) for S seconds, AT seconds after the vehicle's "
                        "first datagram; repeatable")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault decisions (default 0)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: on a signal)")
    return p


def faults_from_args(args: argparse.Namespace, direction: str) -> Faults:
    """One direction's faults: the per-direction flag, else the both-directions flag, else 0."""
    values: dict[str, Any] = {}
    for name, _ in _FAULT_FLAGS:
        flag = f"--{direction}-{name}"
        v = getattr(args, f"{direction}_{name}")
        if v is None:
            flag, v = f"--{name}", getattr(args, name)
        if v is None:
            continue
        try:
            Faults(**{name: v})
        except ValueError as exc:
            raise ValueError(f"{flag}: {str(exc).split(' ', 1)[1]}") from None
        values[name] = v
    return Faults(**values)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``mavlink-fault-proxy``; returns (and exits with) the exit status."""
    status = _main(argv)
    if argv is None:
        sys.exit(status)
    return status


def _main(argv: Sequence[str] | None) -> int:
    args = build_parser().parse_args(argv)
    try:
        down, up = faults_from_args(args, "down"), faults_from_args(args, "up")
    except ValueError as exc:
        print(f"mavlink-fault-proxy: error: {exc}", file=sys.stderr)
        return 2
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        print(f"mavlink-fault-proxy: error: --duration must be a positive number of seconds, got "
              f"{args.duration:g}", file=sys.stderr)
        return 2
    try:
        proxy = FaultProxy(args.forward, args.listen, down=down, up=up, seed=args.seed)
    except OSError as exc:
        print(f"mavlink-fault-proxy: cannot bind {args.listen[0]}:{args.listen[1]}: {exc.strerror or exc}",
              file=sys.stderr)
        return 1
    signal.signal(signal.SIGINT, lambda *_: proxy.stop())
    signal.signal(signal.SIGTERM, lambda *_: proxy.stop())
    if args.duration is not None:
        threading.Timer(args.duration, proxy.stop).start()
    host, port = proxy.listen_address
    print(f"mavlink-fault-proxy: vehicle -> {host}:{port} -> {args.forward[0]}:{args.forward[1]}; "
          f"down {_describe(down)}; up {_describe(up)}; seed {args.seed}", file=sys.stderr, flush=True)
    try:
        proxy.run(schedule=args.stall)
    finally:
        counters = proxy.counters_dict()
        stalls = [dataclasses.asdict(s) for s in proxy.stalls]
        proxy.close()
    print(json.dumps({"counters": counters, "stalls": stalls}), flush=True)
    return 0


def _describe(f: Faults) -> str:
    parts = [f"{name} {getattr(f, name):g}" for name, _ in _FAULT_FLAGS if getattr(f, name)]
    return ", ".join(parts) if parts else "no faults"


if __name__ == "__main__":  # python -m sim_bridge.fault_proxy
    main()
