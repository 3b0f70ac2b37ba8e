"""Property: the simulator's setpoint-frame decoder agrees with pymavlink on every byte string.

``sim_bridge.setpoint_frames.decode_datagram`` decodes an unsigned MAVLink 2 datagram made only of
whole HEARTBEAT, SET_ATTITUDE_TARGET and HIL_ACTUATOR_CONTROLS frames itself and answers None for
anything else (which then goes through pymavlink's robust parser, as before). So: whenever it answers,
pymavlink parses the same datagram into exactly the same messages (types, header, values, arrays as
lists, raw bytes, payload, CRC) with nothing bad and nothing left over. Inputs: arbitrary bytes, and
valid frames with arbitrary values (NaN, infinities) cut, extended, bit-flipped, relabelled and
concatenated, MAVLink 1 and 2 mixed, with other messages among them.
"""

from __future__ import annotations

import math
import os
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.setpoint_frames import _RECIPES, decode_datagram

FAST_IDS = sorted(_RECIPES)
OTHER_IDS = [30, 76, 11, 22, 86]   # messages the decoder leaves to pymavlink

_FMT = {"float": "f", "double": "d", "uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i",
        "uint16_t": "H", "int16_t": "h", "uint8_t": "B", "int8_t": "b"}


def _field(ftype: str) -> st.SearchStrategy:
    if ftype == "float":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    if ftype == "char":
        return st.binary(max_size=16)
    size = struct.calcsize(_FMT[ftype])
    signed = ftype.startswith("int")
    lo, hi = (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1) if signed else (0, (1 << (8 * size)) - 1)
    return st.integers(lo, hi)


@st.composite
def message(draw, ids=FAST_IDS + OTHER_IDS):
    cls = mavlink.mavlink_map[draw(st.sampled_from(ids))]
    args = []
    for name in cls.fieldnames:
        ftype = cls.fieldtypes[cls.fieldnames.index(name)]
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if length and ftype != "char":
            args.append(draw(st.lists(_field(ftype), min_size=length, max_size=length)))
        else:
            args.append(draw(_field(ftype)))
    return cls(*args)


@st.composite
def frame(draw, ids=FAST_IDS + OTHER_IDS):
    msg = draw(message(ids))
    mav = mavlink.MAVLink(None, draw(st.integers(0, 255)), draw(st.integers(0, 255)))
    mav.seq = draw(st.integers(0, 255))
    return bytes(msg.pack(mav, force_mavlink1=draw(st.booleans()) and draw(st.booleans())))


@st.composite
def mutated(draw):
    data = bytearray(b"".join(draw(st.lists(frame(), min_size=1, max_size=4))))
    kind = draw(st.sampled_from(["none", "none", "cut", "extend", "flip", "header", "junk_after"]))
    if kind == "cut" and len(data) > 1:
        data = data[:draw(st.integers(1, len(data) - 1))]
    elif kind == "extend":
        data += draw(st.binary(min_size=1, max_size=40))
    elif kind == "flip":
        i = draw(st.integers(0, len(data) - 1))
        data[i] ^= 1 << draw(st.integers(0, 7))
    elif kind == "header":
        i = draw(st.integers(0, min(9, len(data) - 1)))
        data[i] = draw(st.integers(0, 255))
    elif kind == "junk_after":
        data += draw(st.binary(min_size=1, max_size=12))
    return bytes(data)


def same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list):
        return (isinstance(b, list) and len(a) == len(b)
                and all(same_value(x, y) for x, y in zip(a, b, strict=True)))
    return type(a) is type(b) and a == b


def check(data: bytes) -> None:
    fast = decode_datagram(data)
    if fast is None:
        return   # pymavlink parses it (and counts what is bad): nothing to compare
    mav = mavlink.MAVLink(None, 0, 0)
    mav.robust_parsing = True
    ref = mav.parse_buffer(bytearray(data)) or []
    assert mav.buf_len() == 0, "decoded a datagram pymavlink leaves bytes of"
    assert all(m.get_type() != "BAD_DATA" for m in ref), [m.get_type() for m in ref]
    assert len(fast) == len(ref)
    for f, r in zip(fast, ref, strict=True):
        assert f.__class__ is r.__class__
        for attr in ("msgId", "incompat_flags", "compat_flags", "mlen", "seq", "srcSystem", "srcComponent"):
            assert getattr(f._header, attr) == getattr(r._header, attr), attr
        for name in r.get_fieldnames():
            assert same_value(getattr(f, name), getattr(r, name)), name
        assert f.get_msgbuf() == r.get_msgbuf() and type(f.get_msgbuf()) is type(r.get_msgbuf())
        assert f.get_payload() == r.get_payload()
        assert f.get_crc() == r.get_crc()
        assert f._signed == r._signed is False


SETTINGS = settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(st.binary(max_size=300))
def test_arbitrary_bytes(data):
    check(data)


@SETTINGS
@given(mutated())
def test_mutated_frames(data):
    check(data)


@settings(max_examples=400, deadline=None)
@given(st.lists(message(ids=FAST_IDS), min_size=1, max_size=4), st.integers(0, 255), st.integers(0, 255))
def test_setpoint_datagrams_take_the_fast_path(msgs, sysid, compid):
    mav = mavlink.MAVLink(None, sysid, compid)
    data = b"".join(bytes(m.pack(mav)) for m in msgs)
    assert decode_datagram(data) is not None
    check(data)


def test_what_it_cannot_check_goes_to_pymavlink():
    mav = mavlink.MAVLink(None, 255, 190)
    sp = bytes(mavlink.MAVLink_set_attitude_target_message(7, 1, 1, 128, [1, 0, 0, 0], 0.1, 0, 0, 0.5).pack(mav))
    assert decode_datagram(sp) is not None
    assert decode_datagram(sp[:-1] + bytes((sp[-1] ^ 1,))) is None            # bad CRC
    assert decode_datagram(sp[:2] + b"\x01" + sp[3:]) is None                 # signed flag
    assert decode_datagram(sp + b"\x00") is None                              # trailing byte
    assert decode_datagram(sp[:-3]) is None                                   # cut short
    v1 = bytes(mavlink.MAVLink_set_attitude_target_message(7, 1, 1, 128, [1, 0, 0, 0], 0.1, 0, 0, 0.5)
               .pack(mav, force_mavlink1=True))
    assert decode_datagram(v1) is None
    att = bytes(mavlink.MAVLink_attitude_message(1, 0.1, 0, 0, 0, 0, 0).pack(mav))
    assert decode_datagram(att) is None and decode_datagram(sp + att) is None
    assert decode_datagram(b"") is None


def test_a_udp_link_reads_setpoints_as_pymavlink_parses_them():
    """Through Link.read: a setpoint datagram (decoded here) and a bad one (pymavlink's BAD_DATA)."""
    import socket
    import time

    from sim_bridge.link import Link, LinkStreams
    from sim_bridge.transport import parse_endpoint

    link = Link(parse_endpoint("udpin:127.0.0.1:0"), 0, LinkStreams({}))
    port = link.transport.sock.getsockname()[1]
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        mav = mavlink.MAVLink(None, 255, 190)
        good = bytes(mavlink.MAVLink_set_attitude_target_message(7, 1, 1, 128, [1, 0, 0, 0], 0.25, -0.5, 1.0, 0.5)
                     .pack(mav))
        bad = good[:-1] + bytes((good[-1] ^ 1,))
        peer.sendto(good, ("127.0.0.1", port))
        peer.sendto(bad, ("127.0.0.1", port))
        got: list = []
        deadline = time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < deadline:
            got += link.read()
            time.sleep(0.01)
        assert [m.get_type() for m in got] == ["SET_ATTITUDE_TARGET", "BAD_DATA"]
        ref = mavlink.MAVLink(None, 0, 0).parse_buffer(bytearray(good))[0]
        assert got[0].to_dict() == ref.to_dict() and got[0].get_msgbuf() == ref.get_msgbuf()
        assert (got[0].get_srcSystem(), got[0].get_srcComponent(), got[0].get_seq()) == (255, 190, 0)
    finally:
        peer.close()
        link.close()
