"""One MAVLink link of the simulator: a transport, its own encoder and decoder, its stream intervals.

Each link keeps its own sequence numbers and signing state (a signed link signs what it sends and
counts only frames signed with the key), parses what arrives into pymavlink messages (bad bytes become
markers the server counts), and holds its stream intervals, as PX4 and ArduPilot keep them per link.
Tick messages are packed here without pymavlink's per-frame objects on unsigned links (the same bytes),
and unsigned datagrams of setpoint frames are decoded without its parser (the same messages).
"""

from __future__ import annotations

import operator
import os
import struct
import time
from collections.abc import Callable, Sequence
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from companion import mavlink_signing as signing
from sim_bridge.setpoint_frames import decode_datagram
from sim_bridge.transport import Endpoint, Transport, open_transport, serial_capacity

SYSTEM_ID = 1
COMPONENT_ID = 1

# Message ids of the tick (common.xml), and ODOMETRY and ATTITUDE_TARGET, which go out with ticks.
_TICK_IDS = (30, 32, 141, 33, 245, 2, 331, 83)


def _wire_values(cls: Any) -> Callable[[Any], tuple[Any, ...]]:
    """A message's payload values in wire order, arrays spread as pymavlink's ``pack`` spreads them
    (``m.q[0], m.q[1], ...``): one attrgetter when every field is a scalar, else a function generated
    from the dialect's field names and lengths (a loop over the fields costs more than pymavlink's own
    pack saves)."""
    names, lengths = cls.ordered_fieldnames, cls.lengths
    if sum(lengths) == len(lengths):
        return operator.attrgetter(*names)
    items = ", ".join(f"m.{name}" if n == 1 else ", ".join(f"m.{name}[{i}]" for i in range(n))
                      for name, n in zip(names, lengths, strict=True))
    namespace: dict[str, Any] = {}
    exec(f"def values(m):\n    return ({items},)\n", namespace)  # generated from the dialect's field names
    return namespace["values"]


# Tick messages packed here rather than by pymavlink (the same bytes: MAVLink 2 header, payload with
# the trailing zeros trimmed, CRC with crc_extra), for unsigned links: numbers and arrays of numbers
# only, so the wire order and the arrays' lengths are the whole recipe. Signed links and other messages
# go through pymavlink.
_FAST_PACK: dict[type, tuple[int, Any, Any, bytes]] = {}
for _mid in _TICK_IDS:
    _cls = mavlink.mavlink_map[_mid]
    if "s" not in _cls.unpacker.format and len(_cls.ordered_fieldnames) > 1:
        _FAST_PACK[_cls] = (_mid, _cls.unpacker, _wire_values(_cls), bytes((_cls.crc_extra,)))
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)   # fastcrc's CRC-16/MCRF4XX, as pymavlink uses it
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")


def _pack_fast(msg: Any, spec: tuple[int, Any, Any, bytes], seq: int, src_system: int,
               src_component: int) -> bytes:
    """``msg.pack(mav)`` for an unsigned MAVLink 2 link, without pymavlink's per-frame objects."""
    msg_id, unpacker, fields, crc_extra = spec
    # MAVLink 2 trims the payload's trailing zeros, down to one byte
    payload = unpacker.pack(*fields(msg)).rstrip(b"\x00") or b"\x00"
    frame = _HEADER.pack(253, len(payload), 0, 0, seq, src_system, src_component, msg_id & 0xFFFF,
                         msg_id >> 16) + payload
    return frame + _CRC.pack(_mcrf4xx(crc_extra, _mcrf4xx(frame[1:], 0xFFFF)))


class LinkStreams:
    """A link's stream intervals (simulation s, None = off) and, off the control link, its schedule.

    Parameters
    ----------
    defaults : dict of int to float or None
        Interval per stream message id at boot.
    """

    def __init__(self, defaults: dict[int, float | None]) -> None:
        self.defaults = dict(defaults)
        self.intervals = dict(defaults)
        self.next_due = dict.fromkeys(defaults, 0.0)

    def reset(self) -> None:
        """Back to the boot intervals (a restart)."""
        self.intervals = dict(self.defaults)
        self.next_due = dict.fromkeys(self.defaults, 0.0)

    def set(self, msg_id: int, interval: float | None, t: float) -> None:
        self.intervals[msg_id] = interval
        self.next_due[msg_id] = t

    def ready(self, msg_id: int, t: float, tol: float) -> bool:
        """Whether stream ``msg_id`` is due at simulation time ``t`` (not consumed)."""
        iv = self.intervals.get(msg_id)
        return iv is not None and t >= self.next_due[msg_id] - tol

    def consume(self, msg_id: int, t: float, tol: float) -> None:
        """A message of stream ``msg_id`` went out at ``t``: schedule the next (no burst of catch-up)."""
        iv = self.intervals[msg_id]
        assert iv is not None
        nxt = self.next_due[msg_id] + iv
        self.next_due[msg_id] = nxt if nxt >= t - tol else t + iv


class Link:
    """One MAVLink link: a transport, its own encoder/decoder (sequence numbers, signing), its streams.

    Parameters
    ----------
    endpoint : Endpoint
        What to open (see :mod:`sim_bridge.transport`).
    index : int
        The link's number (its signing link id).
    streams : LinkStreams
        Its stream intervals.
    signing_key : bytes, optional
        32-byte MAVLink 2 signing key: outgoing frames are signed, only correctly signed frames count.
    """

    def __init__(self, endpoint: Endpoint, index: int, streams: LinkStreams,
                 signing_key: bytes | None = None) -> None:
        self.endpoint = endpoint
        self.url = endpoint.text
        self.index = index
        self.transport: Transport = open_transport(endpoint)
        self.mav = mavlink.MAVLink(None, srcSystem=SYSTEM_ID, srcComponent=COMPONENT_ID)
        self.mav.robust_parsing = True
        self.signing_key = signing_key
        if signing_key is not None:
            signing.install(self.mav, signing_key, index, signing.timestamp_from_unix(time.time()))
        self.streams = streams
        self.heartbeat_interval: float | None = None   # wall s; None: the simulator's default
        self.next_heartbeat = 0.0
        self._generation = self.transport.generation
        self.datagrams = self.transport.datagrams
        self.capacity = serial_capacity(endpoint.baud) if endpoint.is_serial else None
        self.tx_window: list[float] = [0.0, 0.0]   # [simulation s at window start, bytes]
        self.bandwidth_warned = False

    def send_bundle(self, msgs: Sequence[Any]) -> int:
        """Pack ``msgs`` with this link's sequence numbers (and signature) and write them at once;
        returns the number of bytes."""
        if not msgs:
            return 0
        mav = self.mav
        parts = []
        fast = _FAST_PACK if _mcrf4xx is not None and not mav.signing.sign_outgoing else {}
        for m in msgs:
            spec = fast.get(m.__class__)
            parts.append(m.pack(mav) if spec is None else _pack_fast(m, spec, mav.seq, mav.srcSystem,
                                                                        mav.srcComponent))
            mav.seq = (mav.seq + 1) % 256
        data = b"".join(parts)
        self.transport.write(data)
        return len(data)

    def read(self) -> list[Any]:
        """Everything that arrived (non-blocking): parsed messages, bad-data markers included."""
        out: list[Any] = []
        chunks = self.transport.read()
        if self.transport.generation != self._generation:
            self._generation = self.transport.generation   # a new client: no half frame carries over
            self._reset_parser()
        # unsigned datagrams of whole setpoint frames skip pymavlink's parser (the same messages)
        fast = self.datagrams and self.mav.signing.secret_key is None
        for data in chunks:
            if fast and self.mav.buf_len() == 0:
                msgs = decode_datagram(data)
                if msgs is not None:
                    out.extend(msgs)
                    continue
            try:
                msgs = self.mav.parse_buffer(bytearray(data))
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
            self.transport.close()
        except OSError:
            pass


