"""Decoding the companion's per-tick frames without pymavlink's parser (the same message objects).

A lockstep tick brings the simulator one setpoint frame (SET_ATTITUDE_TARGET or
HIL_ACTUATOR_CONTROLS) and now and then a HEARTBEAT; pymavlink's pure-Python parser takes about
20 µs a frame. :func:`decode_datagram` decodes an unsigned MAVLink 2 datagram made only of whole
frames of these messages with one struct unpack per frame, after the CRC check pymavlink does, and
builds the message as pymavlink's ``MAVLink.decode`` builds it (fields in constructor order, arrays
as lists, the header a receiver reads). Anything else (other messages, MAVLink 1, signed frames, a
bad CRC, trailing or missing bytes) returns None: the caller hands the datagram to pymavlink's
parser, which also makes the bad-data markers the server counts.
"""

from __future__ import annotations

import os
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

#: HEARTBEAT, SET_ATTITUDE_TARGET, HIL_ACTUATOR_CONTROLS (common.xml)
_MESSAGE_IDS = (0, 82, 93)

_mcrf4xx = getattr(mavlink, "mcrf4xx", None)   # fastcrc's CRC-16/MCRF4XX, as pymavlink uses it


def _recipe(cls: type) -> tuple[Any, ...]:
    """``(class, payload size, crc_extra byte, fields)``: per constructor argument, its wire index
    and its array length (0: a scalar), as pymavlink's decode reorders the unpacked payload."""
    lengths = cls.lengths   # type: ignore[attr-defined]
    fields = []
    for order in cls.orders:   # type: ignore[attr-defined]
        n = lengths[order]
        fields.append((sum(lengths[:order]), 0 if n == 1 else n))
    return cls, cls.unpacker.size, bytes((cls.crc_extra,)), tuple(fields)   # type: ignore[attr-defined]


_RECIPES: dict[int, tuple[Any, ...]] = {}
for _mid in _MESSAGE_IDS:
    _cls = mavlink.mavlink_map[_mid]
    if "s" not in _cls.unpacker.format:   # no text fields (pymavlink strips their NULs)
        _RECIPES[_mid] = _recipe(_cls)


def _decode_frame(data: bytes, start: int, end: int) -> Any:
    """The frame ``data[start:end]`` as pymavlink decodes it, or None for pymavlink's parser."""
    if data[start] != 0xFD or data[start + 2] != 0:
        return None
    plen = data[start + 1]
    msg_id = data[start + 7] | (data[start + 8] << 8) | (data[start + 9] << 16)
    recipe = _RECIPES.get(msg_id)
    if recipe is None:
        return None
    cls, size, crc_extra, fields = recipe
    body_end = start + 10 + plen
    crc = _mcrf4xx(crc_extra, _mcrf4xx(data[start + 1:body_end], 0xFFFF))  # type: ignore[misc]
    if crc != (data[body_end] | (data[body_end + 1] << 8)):
        return None
    payload = data[start + 10:body_end]
    if plen < size:
        payload += bytes(size - plen)   # MAVLink 2 trims trailing zeros
    elif plen > size:
        payload = payload[:size]
    t = cls.unpacker.unpack(payload)
    m = cls(*[t[i] if n == 0 else list(t[i:i + n]) for i, n in fields])
    m._signed = False
    m._msgbuf = msgbuf = bytearray(data[start:end])
    m._payload = msgbuf[6:10 + plen]
    m._crc = crc
    m._header = mavlink.MAVLink_header(msg_id, 0, data[start + 3], plen, data[start + 4], data[start + 5],
                                       data[start + 6])
    return m


def decode_datagram(data: bytes) -> list[Any] | None:
    """Every frame of an unsigned MAVLink 2 datagram of whole per-tick frames, or None.

    Parameters
    ----------
    data : bytes
        One datagram as read from the socket.

    Returns
    -------
    list of pymavlink messages, or None
        None when any part of it is not such a frame (the caller parses it with pymavlink).
    """
    if _mcrf4xx is None:
        return None
    n = len(data)
    out = []
    i = 0
    while i < n:
        if n - i < 12:
            return None
        end = i + data[i + 1] + 12
        if end > n:
            return None
        m = _decode_frame(data, i, end)
        if m is None:
            return None
        out.append(m)
        i = end
    return out or None
