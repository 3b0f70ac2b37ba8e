"""Fuzz frames for `sim-bridge` and `companion run`: hostile MAVLink datagrams, seeded (used by fuzz_mavlink.py).

Kinds (:data:`ALL_KINDS`): random bytes; truncated and overlong frames; bad CRCs; valid frames of
every message the target reads (DESIGN §3) with hostile payloads (NaN, ±inf, huge and negative
values, out-of-range enums, every bit of type masks, strings without a terminator); unknown message
ids; MAVLink 1 frames and datagrams mixing MAVLink 1 and 2; frames with the peer's ids ("spoofed");
and, for signed links, unsigned frames, a wrong key, a replayed frame, an old timestamp, and a forgery
on the peer's own stream with a timestamp in the future.
"""

from __future__ import annotations

import math
import os
import random
import struct
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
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
    "sim": ("SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS", "COMMAND_LONG", "COMMAND_INT", "SET_MODE",
            "PARAM_REQUEST_READ", "PARAM_REQUEST_LIST", "PARAM_SET"),
}
SETPOINTS = frozenset({"SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS"})
COMMANDS = frozenset({"COMMAND_LONG", "COMMAND_INT", "SET_MODE"})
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
