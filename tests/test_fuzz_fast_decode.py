"""Property: the companion's fast frame decoder agrees with pymavlink on every byte string.

``companion.runtime.frames.fast_decode_all`` decodes a datagram made only of whole unsigned MAVLink 2
frames of the tick messages (ODOMETRY and ATTITUDE_TARGET, with their arrays, among them; and
HEARTBEAT) itself, and answers None for anything else, which then goes whole through pymavlink's
parser (robust parsing, which counts what is bad). So the property is: whenever the fast path
answers, pymavlink parses the same datagram into exactly the same messages (types, header fields,
values, raw bytes, CRC) with nothing bad and nothing left over. Inputs are arbitrary bytes, and valid
frames with arbitrary field values (NaN and infinities included) that are then cut, extended,
bit-flipped, relabelled and concatenated, MAVLink 1 and 2 mixed.
"""

from __future__ import annotations

import math
import os
import struct

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from companion.runtime.frames import _FAST, _fast_decode
from companion.runtime.frames import fast_decode_all as _fast_decode_all
from sim_bridge.link import _FAST_PACK, _pack_fast

FAST_IDS = sorted(_FAST)
OTHER_IDS = [0, 22, 77, 253, 76, 82]   # messages the fast path does not take (HEARTBEAT it does)

_FMT = {"float": "f", "double": "d", "uint64_t": "Q", "int64_t": "q", "uint32_t": "I", "int32_t": "i",
        "uint16_t": "H", "int16_t": "h", "uint8_t": "B", "int8_t": "b"}


def _field(ftype: str) -> st.SearchStrategy:
    if ftype == "float":
        return st.floats(width=32, allow_nan=True, allow_infinity=True)
    if ftype == "char":
        return st.binary(max_size=50)
    size = struct.calcsize(_FMT[ftype])
    signed = ftype.startswith("int")
    lo, hi = (-(1 << (8 * size - 1)), (1 << (8 * size - 1)) - 1) if signed else (0, (1 << (8 * size)) - 1)
    return st.integers(lo, hi)


@st.composite
def message(draw, ids=FAST_IDS + OTHER_IDS):
    """A message object of one of ``ids`` with arbitrary field values."""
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
def frame(draw):
    """One encoded frame: MAVLink 2 mostly, MAVLink 1 sometimes, any ids and sequence number."""
    msg = draw(message())
    mav = mavlink.MAVLink(None, draw(st.integers(0, 255)), draw(st.integers(0, 255)))
    mav.seq = draw(st.integers(0, 255))
    # MAVLink 1 carries message ids up to 255 only (ODOMETRY is 331)
    v1 = msg.id < 256 and draw(st.booleans()) and draw(st.booleans())
    return bytes(msg.pack(mav, force_mavlink1=v1))


@st.composite
def mutated(draw):
    """Whole frames, then a mutation: none, cut, extension, bit flip, header byte, or concatenation."""
    frames = draw(st.lists(frame(), min_size=1, max_size=4))
    data = bytearray(b"".join(frames))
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


def pymavlink_parse(data: bytes) -> tuple[list, int]:
    """pymavlink's view: the messages of the datagram and how many bytes were left over."""
    mav = mavlink.MAVLink(None, 0, 0)
    mav.robust_parsing = True
    msgs = mav.parse_buffer(bytearray(data)) or []
    return msgs, mav.buf_len()


def same_value(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    if isinstance(a, list):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def assert_same(fast, ref) -> None:
    assert fast.get_type() == ref.get_type()
    for attr in ("msgId", "incompat_flags", "compat_flags", "mlen", "seq", "srcSystem", "srcComponent"):
        assert getattr(fast._header, attr) == getattr(ref._header, attr), attr
    for name in ref.get_fieldnames():
        assert same_value(getattr(fast, name), getattr(ref, name)), name
    assert bytes(fast.get_msgbuf()) == bytes(ref.get_msgbuf())
    assert bytes(fast.get_payload()) == bytes(ref.get_payload())
    assert fast.get_crc() == ref.get_crc()
    assert fast._signed == ref._signed is False


def check(data: bytes) -> None:
    fast = _fast_decode_all(data)
    if fast is None:
        return   # pymavlink parses it (and counts what is bad): nothing to compare
    ref, left = pymavlink_parse(data)
    assert left == 0, "the fast path decoded a datagram pymavlink leaves bytes of"
    assert all(m.get_type() != "BAD_DATA" for m in ref), [m.get_type() for m in ref]
    assert len(fast) == len(ref)
    for f, r in zip(fast, ref, strict=True):
        assert_same(f, r)


SETTINGS = settings(max_examples=800, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@SETTINGS
@given(st.binary(max_size=300))
def test_arbitrary_bytes(data):
    check(data)


@SETTINGS
@given(mutated())
def test_mutated_frames(data):
    check(data)


@settings(max_examples=600, deadline=None)
@given(st.lists(message(ids=FAST_IDS), min_size=1, max_size=6), st.integers(0, 255), st.integers(0, 255))
def test_whole_tick_datagrams_take_the_fast_path(msgs, sysid, compid):
    """Unsigned MAVLink 2 datagrams of hot messages are decoded by the fast path (and equal pymavlink)."""
    mav = mavlink.MAVLink(None, sysid, compid)
    data = b"".join(bytes(m.pack(mav)) for m in msgs)
    fast = _fast_decode_all(data)
    assert fast is not None
    check(data)


def test_the_fast_path_refuses_what_it_cannot_check():
    mav = mavlink.MAVLink(None, 1, 1)
    att = bytes(mavlink.MAVLink_attitude_message(1, 0.1, 0, 0, 0, 0, 0).pack(mav))
    assert _fast_decode(att) is not None
    bad_crc = att[:-1] + bytes((att[-1] ^ 1,))
    assert _fast_decode_all(bad_crc) is None
    signed_flag = att[:2] + b"\x01" + att[3:]
    assert _fast_decode_all(signed_flag) is None
    v1 = bytes(mavlink.MAVLink_attitude_message(1, 0.1, 0, 0, 0, 0, 0).pack(mav, force_mavlink1=True))
    assert _fast_decode_all(v1) is None
    assert _fast_decode_all(att + b"\x00") is None


PACKED_IDS = sorted(cls.id for cls in _FAST_PACK)


@settings(max_examples=600, deadline=None)
@given(message(ids=PACKED_IDS), st.integers(0, 255), st.integers(0, 255), st.integers(0, 255))
def test_the_simulators_tick_packing_is_pymavlinks_and_takes_the_fast_path(msg, seq, sysid, compid):
    """The other end of the wire: sim-bridge packs the tick's messages itself (``sim_bridge.link``),
    arrays spread and trailing zeros trimmed; the bytes are pymavlink's ``pack`` to the byte, and the
    companion's fast decoder takes them."""
    mav = mavlink.MAVLink(None, sysid, compid)
    mav.seq = seq
    ours = _pack_fast(msg, _FAST_PACK[msg.__class__], seq, sysid, compid)
    assert ours == bytes(msg.pack(mav))
    check(ours)
    assert _fast_decode_all(ours) is not None


def test_the_simulator_packs_the_messages_the_companion_decodes_fast():
    """ODOMETRY and ATTITUDE_TARGET, with their arrays, are packed and decoded on both fast paths."""
    assert {331, 83} <= set(PACKED_IDS) <= set(FAST_IDS)
