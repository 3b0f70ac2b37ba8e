"""The simulator's MAVLink server in process: what it encodes after a restart, and the lockstep gate's
answers (DESIGN §3 "Lockstep"), with the server's own parser and a real UDP socket as the sink."""

from __future__ import annotations

import os
import socket
from collections.abc import Iterator

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from companion.config import load_config
from sim_bridge.mavlink_server import MavlinkServer
from sim_bridge.simulator import Simulator

SECTIONS = ("vehicle", "autopilot", "sim")


@pytest.fixture()
def sink() -> Iterator[int]:
    """Where the server's frames go (a bound socket nobody reads)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


def test_a_restart_sends_no_sample_of_the_previous_boot(sink: int) -> None:
    """The calibrated PX4 publishes on its 4 ms grid, so right after a restart a tick may hold samples
    taken before it: their time since the new boot is negative, which no uint32 field holds (the
    simulator died of struct.error in the restart row of the fault matrix). They are left out."""
    sim = Simulator(load_config(None, sections=SECTIONS), seed=1)
    server = MavlinkServer(sim, [f"udpout:127.0.0.1:{sink}"])
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    try:
        assert sim.set_message_interval(30, 4000) == 0
        stale = 0
        for k in range(200):
            sim.sample_tick()
            sim.advance_period()
            if k % 20 != 7:
                continue
            assert sim.command(246, [1, 0, 0, 0, 0, 20190226])[0] == 0   # forced restart
            tick = sim.sample_tick()
            stale += any(s is not None and s.t < sim.boot_t
                         for s in (tick.attitude, tick.position, *getattr(tick, "earlier_attitudes", ())))
            for msg in server._encode_tick(tick)[0]:
                msg.pack(mav)                                              # raised struct.error before
                assert 0 <= getattr(msg, "time_boot_ms", 0) <= tick.time_boot_ms
            sim.advance_period()
        assert stale > 0   # the case the test is about did occur
    finally:
        server.close()


def test_a_repeated_answer_resends_the_current_tick_and_is_not_applied(sink: int) -> None:
    """The answer to the tick before the current one (the companion did not get the current tick)
    makes the tick go out again at once, at most once per prompt interval, and its setpoint is not
    flown again."""
    sim = Simulator(load_config(None, sections=SECTIONS), lockstep=True, seed=1)
    server = MavlinkServer(sim, [f"udpout:127.0.0.1:{sink}"])
    link = server.links[0]
    companion = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)

    def answer(ms: int, roll_rate: float) -> None:
        frame = companion.set_attitude_target_encode(ms, 1, 1, 128, [1, 0, 0, 0], roll_rate, 0.0, 0.0, 0.5).pack(
            companion)
        for m in link.mav.parse_buffer(bytearray(frame)) or []:
            server._handle(link, m, server.now())

    try:
        server._new_tick(server.now())
        first = server.gate.tick_ms
        answer(first, 0.1)
        assert server.gate.answered
        server._advance(server.now())
        assert server.gate.tick_ms > first and not server.gate.answered
        held = sim.autopilot.counters.rate_setpoints
        server.gate._sent_at -= 1.0                    # the current tick went out a while ago
        answer(first, 0.1)                             # the companion repeats its last answer
        c = server.counters
        assert c.tick_resends_prompted == 1 and c.repeated_answers == 1
        assert sim.autopilot.counters.rate_setpoints == held   # not flown again
        answer(first, 0.1)                             # at once again: within the prompt interval
        assert c.tick_resends_prompted == 1 and c.repeated_answers == 2
        assert not server.gate.answered
        answer(server.gate.tick_ms, 0.2)               # the current tick's answer still answers it
        assert server.gate.answered and sim.autopilot.counters.rate_setpoints == held + 1
    finally:
        server.close()
