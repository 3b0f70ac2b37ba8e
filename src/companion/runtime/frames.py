"""Frames without pymavlink's per-frame work: the hot tick messages decoded, the setpoints encoded, and
EVENT (#410) decoded.

Fast path for the messages every tick brings (DESIGN §3): see :func:`fast_decode_all` (a datagram)
and :func:`fast_decode_stream` (the bytes a serial or TCP read returned). The setpoint sent every
step is encoded by :func:`encode_unsigned` into the bytes pymavlink's ``pack`` gives. EVENT is not
in the ``common`` dialect pymavlink ships here, which hands it over as an unknown message with neither
its CRC nor its signature checked: :func:`decode_event` checks the CRC and unpacks it.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (COMMON.md)

from pymavlink.dialects.v20 import common as mavlink

# Fast path for the messages every tick brings (DESIGN §3: ATTITUDE, LOCAL_POSITION_NED, ALTITUDE,
# GLOBAL_POSITION_INT, EXTENDED_SYS_STATE, SYSTEM_TIME; ODOMETRY and ATTITUDE_TARGET, which PX4 streams
# beside them) and HEARTBEAT: an unsigned MAVLink 2 datagram made only of whole such frames (sim-bridge
# bundles a tick into one datagram, as PX4 does) is decoded here with one struct unpack per frame,
# after the same CRC check pymavlink does. Any other datagram (other messages, signed frames, a bad
# CRC, trailing bytes) goes whole through pymavlink's parser, which also does the counting of bad
# frames: one message of another kind sends its whole tick there, which is why ODOMETRY and
# ATTITUDE_TARGET are here. These messages have numbers and arrays of numbers only (no text), so the
# wire order and the arrays' lengths are all there is to it.
_FAST_MESSAGE_IDS = (30, 32, 141, 33, 245, 2, 331, 83, 0)
_FAST: dict[int, tuple[Any, int, int, Callable[..., Any]]] = {}
_new = object.__new__
_Header = mavlink.MAVLink_header


def _message_builder(cls: Any) -> Callable[..., Any]:
    """A function (frame bytes, payload length, CRC, wire-order field values) -> a ``cls`` message.

    It gives the message the attributes pymavlink's parser does (its constructor's, in their order,
    then the frame's), stored one by one on a new instance instead of through the constructor, which
    builds a header and a buffer that the parser then replaces: the same object at half the cost.
    Generated per message class from its field names (as :mod:`dataclasses` generates ``__init__``).
    """
    lines = []
    for k, name in enumerate(cls.fieldnames):
        wire = cls.orders[k]
        first, count = sum(cls.lengths[:wire]), cls.lengths[wire]
        # an array field is a list of its values (pymavlink's decode), a scalar the value
        value = f"values[{first}]" if count == 1 else f"list(values[{first}:{first + count}])"
        lines.append(f"    m.{name} = {value}\n")
    fields = "".join(lines)
    source = (
        "def build(data, plen, crc, values):\n"
        "    header = _new(_Header)\n"   # MAVLink_header(msg_id, 0, data[3], plen, data[4], data[5], data[6])
        "    header.mlen = plen\n"
        "    header.seq = data[4]\n"
        "    header.srcSystem = data[5]\n"
        "    header.srcComponent = data[6]\n"
        f"    header.msgId = {cls.id}\n"
        "    header.incompat_flags = 0\n"
        "    header.compat_flags = data[3]\n"
        "    m = _new(cls)\n"
        "    m._header = header\n"
        "    m._payload = data[6:10 + plen]\n"
        "    m._msgbuf = bytearray(data)\n"
        "    m._crc = crc\n"
        "    m._fieldnames = cls.fieldnames\n"
        "    m._type = cls.msgname\n"
        "    m._signed = False\n"
        "    m._link_id = None\n"
        "    m._instances = None\n"
        "    m._instance_field = cls.instance_field\n"
        "    m._instance_offset = cls.instance_offset\n"
        f"{fields}"
        "    return m\n")
    namespace: dict[str, Any] = {"_new": _new, "_Header": _Header, "cls": cls}
    exec(source, namespace)  # generated from the dialect's own field names
    return namespace["build"]


for _mid in _FAST_MESSAGE_IDS:
    _cls = mavlink.mavlink_map[_mid]
    if "s" not in _cls.unpacker.format:   # numbers and arrays of numbers (no text: pymavlink strips it)
        _FAST[_mid] = (_cls, _cls.unpacker.size, _cls.crc_extra, _message_builder(_cls))
_x25crc = mavlink.x25crc
# pymavlink's x25crc wraps fastcrc's CRC-16/MCRF4XX when it is installed: call it directly (the same
# function, without building a CRC object per frame).
_mcrf4xx = getattr(mavlink, "mcrf4xx", None)
_CRC_EXTRA_BYTE = {mid: bytes((entry[2],)) for mid, entry in _FAST.items()}


def _frame_crc(body: bytes, crc_extra: bytes) -> int:
    """MAVLink's CRC of a frame: over ``body`` (the frame from its length byte to the end of the payload)
    then the message's one-byte ``crc_extra``."""
    if _mcrf4xx is not None:
        return _mcrf4xx(crc_extra, _mcrf4xx(body, 0xFFFF))
    x25 = _x25crc(body)
    x25.accumulate(crc_extra)
    return x25.crc


def _fast_decode(data: bytes) -> Any:
    """One frame of a hot message from one datagram, or None to use pymavlink's parser."""
    n = len(data)
    if n < 12 or data[0] != 0xFD or data[2] != 0:
        return None
    plen = data[1]
    if n != plen + 12:
        return None
    msg_id = data[7] | (data[8] << 8) | (data[9] << 16)
    entry = _FAST.get(msg_id)
    if entry is None:
        return None
    cls, size, _, build = entry
    crc = _frame_crc(data[1:10 + plen], _CRC_EXTRA_BYTE[msg_id])
    if crc != (data[10 + plen] | (data[11 + plen] << 8)):
        return None
    if plen >= size:
        return build(data, plen, crc, cls.unpacker.unpack_from(data, 10))
    # MAVLink 2 trims trailing zeros
    return build(data, plen, crc, cls.unpacker.unpack(data[10:10 + plen] + bytes(size - plen)))


_HEADER_V2 = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sysid, compid, msgid lo 16, hi 8


def encode_unsigned(cls: Any, mav: Any, *wire_values: Any) -> bytes:
    """One unsigned MAVLink 2 frame of message class ``cls``, the bytes pymavlink's ``pack`` gives.

    Parameters
    ----------
    cls : pymavlink message class
        Its payload format (``unpacker``), id and ``crc_extra`` are used.
    mav : pymavlink MAVLink
        Its sequence number and source ids go in the header (the caller advances ``mav.seq`` once the
        frame is written, as ``MAVLink.send`` does). Not for a link that signs (``mav.signing.sign_outgoing``).
    *wire_values
        The payload fields in wire order (``cls.ordered_fieldnames``), as pymavlink's ``pack`` passes them.
    """
    payload = cls.unpacker.pack(*wire_values)
    plen = len(payload)
    while plen > 1 and payload[plen - 1] == 0:  # MAVLink 2 trims trailing zeros (as pymavlink's _pack)
        plen -= 1
    msg_id = cls.id
    frame = _HEADER_V2.pack(253, plen, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, msg_id & 0xFFFF,
                            msg_id >> 16) + payload[:plen]
    crc = _frame_crc(frame[1:], bytes((cls.crc_extra,)))
    return frame + bytes((crc & 0xFF, crc >> 8))


def fast_decode_all(data: bytes) -> list[Any] | None:
    """Every frame of a datagram made only of whole hot-message frames, or None to use pymavlink."""
    n = len(data)
    if n >= 12 and n == data[1] + 12:
        m = _fast_decode(data)  # the usual case: one frame
        return None if m is None else [m]
    out = []
    i = 0
    while i < n:
        if n - i < 12:
            return None
        end = i + data[i + 1] + 12
        if end > n:
            return None
        m = _fast_decode(data[i:end])
        if m is None:
            return None
        out.append(m)
        i = end
    return out


def fast_decode_stream(data: bytes) -> tuple[list[Any], int]:
    """The leading whole hot-message frames of a byte stream (serial, TCP), and the bytes they took.

    Decoding stops at the first frame that is not one (another message, a signed frame, a bad CRC,
    garbage) and at a frame cut short: the rest, from the returned offset, is for pymavlink's parser,
    which keeps a partial frame until its remaining bytes arrive.
    """
    out: list[Any] = []
    n = len(data)
    i = 0
    while n - i >= 12 and data[i] == 0xFD:
        end = i + data[i + 1] + 12
        if end > n:
            break
        m = _fast_decode(data[i:end])
        if m is None:
            break
        out.append(m)
        i = end
    return out, i


def decode_event(buf: bytes, head: int, plen: int) -> VehicleEvent | None:
    """EVENT (#410) from a whole MAVLink 2 frame, or None when its CRC is wrong."""
    if len(buf) < head + plen + 2:
        return None
    if _frame_crc(buf[1:head + plen], bytes((EVENT_CRC_EXTRA,))) != (buf[head + plen] | (buf[head + plen + 1] << 8)):
        return None
    payload = buf[head:head + plen] + bytes(max(0, _EVENT_LAYOUT.size - plen))  # MAVLink 2 trims zeros
    event_id, time_ms, seq, _dcomp, _dsys, levels, args = _EVENT_LAYOUT.unpack(payload[:_EVENT_LAYOUT.size])
    return VehicleEvent(event_id, time_ms, seq, levels, args)



@dataclass(frozen=True)
class VehicleEvent:
    """One EVENT (#410) of the MAVLink events protocol, as PX4 sends takeoff and landing.

    ``event_id`` is the autopilot's event id (PX4: FNV-1a hash of the event's name, component 1 in
    the top byte); ``time_boot_ms`` the vehicle time it happened; ``log_levels`` 4 bits internal,
    4 bits external (0 emergency .. 7 debug).
    """

    event_id: int
    time_boot_ms: int
    sequence: int
    log_levels: int
    arguments: bytes


EVENT_MSG_ID = 410
EVENT_CRC_EXTRA = 160   # MAVLink common.xml EVENT
_EVENT_LAYOUT = struct.Struct("<IIHBBB40s")  # id, time, sequence, dest comp, dest sys, log levels, args
