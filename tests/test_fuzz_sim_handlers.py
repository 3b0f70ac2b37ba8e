"""Property: the simulator's MAVLink handlers keep their invariants for any sequence of frames.

Frames of every message the simulator reads, with arbitrary field values (NaN, infinities, huge and
negative numbers, every type-mask bit, any command id, any ids and targets), MAVLink 1 and 2, signed
with the right key, a wrong key or not at all, and plain garbage, are decoded by the server's own
parser and dispatched in process (``MavlinkServer._handle``), one at a time. After each frame:

- it was counted in exactly one bucket, the one DESIGN §3's rules put it in (the fuzzer's
  :func:`fuzz_mavlink.bucket_of`), so the counters account for every frame;
- a frame that is bad, unsigned on a signed link, not addressed to the vehicle, or from a source the
  configuration does not allow changed nothing: modes, arming, setpoints, stream intervals and the
  lockstep gate are as they were;
- the setpoints the autopilot holds are finite and in range.

After the sequence the physics runs on and stays finite: no NaN reaches it.
"""

from __future__ import annotations

import copy
import enum
import math
import os
import socket
import sys
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from companion.config import load_config
from sim_bridge.mavlink_server import MavlinkServer
from sim_bridge.simulator import Simulator

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fuzz_mavlink as fz

KEY = bytes(range(7, 39))
WRONG_KEY = bytes(range(100, 132))
SIM_MESSAGES = [mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{n}")] for n in fz.READS["sim"]]
#: Buckets in which a frame must leave the vehicle's state alone.
INERT = frozenset({"bad", "bad_signature", "unaddressed", "foreign_setpoint", "foreign_command", "ignored"})
_INT = {"uint8_t": (0, 255), "int8_t": (-128, 127), "uint16_t": (0, 65535), "int16_t": (-32768, 32767),
        "uint32_t": (0, 2**32 - 1), "int32_t": (-(2**31), 2**31 - 1), "uint64_t": (0, 2**64 - 1)}
IDS = st.sampled_from([(1, 191), (1, 1), (255, 190), (245, 190), (1, 0), (0, 0), (42, 42)]) | st.tuples(
    st.integers(0, 255), st.integers(0, 255))


def _value(cls: Any, name: str, ftype: str) -> st.SearchStrategy:
    if name == "type_mask":
        return st.sampled_from([1 << k for k in range(8)] + [0, 7, 64, 128, 255]) | st.integers(0, 255)
    if name in ("target_system", "target_component"):
        return st.sampled_from([0, 1, 1, 1, 2, 255]) | st.integers(0, 255)
    if name == "command":
        return st.sampled_from([21, 176, 246, 400, 511, 512, 520]) | st.integers(0, 65535)
    if name == "time_usec" and cls.msgname == "HIL_ACTUATOR_CONTROLS":
        return st.sampled_from([0, 1000, 4000]) | st.integers(0, 2**64 - 1)
    if name == "flags":
        return st.sampled_from([0, 1]) | st.integers(0, 2**64 - 1)
    if ftype == "float":
        return st.floats(width=32) | st.sampled_from([0.0, 1.0, 0.5, 4.0, 6.0, 129.0, 21196.0, 4000.0, 1e6])
    if ftype == "char":
        return st.binary(max_size=16)
    lo, hi = _INT[ftype]
    return st.integers(lo, hi)


@st.composite
def hostile_message(draw) -> Any:
    cls = draw(st.sampled_from(SIM_MESSAGES))
    args = []
    for name in cls.fieldnames:
        ftype = cls.fieldtypes[cls.fieldnames.index(name)]
        length = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if length and ftype != "char":
            args.append(draw(st.lists(_value(cls, name, ftype), min_size=length, max_size=length)))
        else:
            args.append(draw(_value(cls, name, ftype)))
    return cls(*args)


@st.composite
def datagram(draw) -> bytes:
    """One datagram: a hostile frame (unsigned, signed, wrongly signed, MAVLink 1) or garbage."""
    if draw(st.integers(0, 9)) == 0:
        return draw(st.binary(min_size=1, max_size=80))
    msg = draw(hostile_message())
    mav = mavlink.MAVLink(None, *draw(IDS))
    mav.seq = draw(st.integers(0, 255))
    how = draw(st.sampled_from(["plain", "plain", "v1", "signed", "wrong_key"]))
    if how in ("signed", "wrong_key"):
        mav.signing.secret_key = KEY if how == "signed" else WRONG_KEY
        mav.signing.sign_outgoing = True
        mav.signing.link_id = draw(st.integers(0, 255))
        mav.signing.timestamp = fz.signing_now() + draw(st.integers(0, 1000))
    data = bytes(msg.pack(mav, force_mavlink1=how == "v1"))
    if draw(st.integers(0, 9)) == 0:   # a cut or flipped one now and then
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] if draw(st.booleans()) else data[:i] + bytes((data[i] ^ 0x10,)) + data[i + 1:]
    return data


def _plain(value: Any, depth: int = 0) -> Any:
    """A value as plain data that compares by content (objects by their attributes)."""
    if depth > 6 or isinstance(value, (int, float, str, bytes, bool, type(None), enum.Enum)):
        return value
    if isinstance(value, dict):
        return {k: _plain(v, depth + 1) for k, v in value.items()}
    if isinstance(value, (list, tuple, set, frozenset)):
        return type(value)(_plain(v, depth + 1) for v in value) if not isinstance(value, (set, frozenset)) \
            else sorted(map(repr, value))
    if callable(value) and not hasattr(value, "__dict__"):
        return repr(type(value))
    if hasattr(value, "__dict__"):
        return {k: _plain(v, depth + 1) for k, v in vars(value).items() if not callable(v)}
    return repr(value)


def state(server: MavlinkServer) -> dict[str, Any]:
    """Everything a frame could change about the vehicle (counters and message queues aside)."""
    sim, ap, gate = server.sim, server.sim.autopilot, server.gate
    return copy.deepcopy(_plain({
        "autopilot": {k: v for k, v in vars(ap).items() if k not in ("counters", "messages", "config")},
        "period_steps": sim.period_steps, "heartbeat_interval": sim.heartbeat_interval,
        "streams": {k: (s.interval, s.next_due) for k, s in sim.streams.items()},
        "gate": {k: v for k, v in vars(gate).items()},
        "links": [{k: v for k, v in vars(lk).items() if k in ("streams", "heartbeat_interval")}
                  for lk in server.links],
    }))


def counters(server: MavlinkServer) -> dict[str, int]:
    return fz.flatten({**vars(server.counters), "autopilot": vars(server.sim.autopilot.counters)})


@pytest.fixture(scope="module")
def sink():
    """Where the server's replies go (a bound socket nobody reads: the kernel drops the overflow)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


VARIANTS = {
    "open": ({}, None),                                               # PX4's default: anyone
    "setpoint_source": ({"autopilot.setpoint_source": {"system": 1, "component": 191}}, None),
    "signed": ({"autopilot.setpoint_source": {"system": 1, "component": 191}}, KEY),
}


def run_sequence(sink: int, variant: str, frames: list[bytes], armed_offboard: bool) -> None:
    overrides, key = VARIANTS[variant]
    cfg = load_config(None, sections=("vehicle", "autopilot", "sim"), overrides=overrides)
    sim = Simulator(cfg, lockstep=True)
    server = MavlinkServer(sim, [f"udpout:127.0.0.1:{sink}"], signing_key=key)
    try:
        server._new_tick(0.0)
        if armed_offboard:   # in the air in OFFBOARD on rates, as the companion flies it
            sim.rate_setpoint((0.0, 0.0, 0.0), 0.6)
            assert sim.command(176, [1, 6, 0, 0, 0, 0, 0])[0] == 0
            assert sim.command(400, [1, 0, 0, 0, 0, 0, 0])[0] == 0
            for _ in range(50):
                sim.rate_setpoint((0.0, 0.0, 0.0), 0.6)
                sim.advance_period()
        src = cfg.autopilot.setpoint_source
        rules = fz.Rules("sim", key=key, setpoint_source=None if src is None else (src.system, src.component),
                         strict_signing=True)
        predictor = fz.Predictor(rules)
        link = server.links[0]
        for data in frames:
            expected = predictor.datagram(data)
            before_state, before = state(server), counters(server)
            msgs = link.mav.parse_buffer(bytearray(data)) or []
            if link.mav.buf_len() > 0:
                link._reset_parser()
                msgs.append(None)
            for m in msgs:
                server._handle(link, m, 0.0)
            got = fz.observed("sim", before, counters(server))
            assert +got == fz.Counter(expected), (data.hex(), expected, got)
            if all(b in INERT for b in expected):
                assert state(server) == before_state, (data.hex(), expected)
            ap = sim.autopilot
            assert all(math.isfinite(v) for v in (*ap.rate_setpoint, ap.thrust_setpoint, *ap.motor_setpoint))
            assert 0.0 <= ap.thrust_setpoint <= 1.0 and all(0.0 <= u <= 1.0 for u in ap.motor_setpoint)
        for _ in range(5):
            sim.advance_period()
        truth = sim.vehicle.truth()
        assert all(math.isfinite(float(v)) for v in truth.values()), truth
    finally:
        server.close()


SETTINGS = settings(max_examples=70, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("variant", list(VARIANTS))
@SETTINGS
@given(frames=st.lists(datagram(), min_size=1, max_size=25), armed=st.booleans())
def test_handlers_keep_their_invariants(sink, variant, frames, armed):
    run_sequence(sink, variant, frames, armed)


def test_commands_from_a_source_not_allowed_change_nothing(sink):
    cfg = load_config(None, sections=("vehicle", "autopilot", "sim"),
                      overrides={"autopilot.command_sources": [{"system": 1, "component": 191}]})

    @settings(max_examples=40, deadline=None)
    @given(frames=st.lists(datagram(), min_size=5, max_size=25))
    def check(frames):
        sim = Simulator(cfg, lockstep=True)
        server = MavlinkServer(sim, [f"udpout:127.0.0.1:{sink}"])
        try:
            predictor = fz.Predictor(fz.Rules("sim", command_sources=(fz.COMPANION,)))
            link = server.links[0]
            for data in frames:
                expected = predictor.datagram(data)
                before = state(server)
                for m in link.mav.parse_buffer(bytearray(data)) or []:
                    server._handle(link, m, 0.0)
                link._reset_parser()
                if all(b in INERT for b in expected):
                    assert state(server) == before
        finally:
            server.close()

    check()
