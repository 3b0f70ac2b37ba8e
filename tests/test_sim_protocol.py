"""Protocol tests of sim-bridge over real UDP: the simulator is a separate OS process
(``python -m sim_bridge.cli``), the client a pymavlink connection in this process, on a free port.

Timing claims are judged in simulation time, from the truth log and the tick times; wall-clock
timeouts are only guards. Lockstep runs are used wherever a claim needs exact simulation times.
"""

from __future__ import annotations

import hashlib
import itertools
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config import read_config_tree
from sim_helpers import (
    Client,
    SimBridge,
    Tick,
    altitude_of,
    get_hover_thrust,
    hover_thrust_law,
    mavlink,
    read_truth,
)

pytestmark = pytest.mark.e2e

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
PERIOD_MS = 10   # default ATTITUDE 100 Hz


def mode_name(hb: Any) -> str:
    from pymavlink import mavutil
    return mavutil.mode_string_v10(hb)


def vehicle_heartbeat(c: Client, cond: Callable[[Any], bool] | None = None) -> Any:
    return c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1
                  and (cond is None or cond(m)))


def config_file(tmp_path: Path, **changes: Any) -> Path:
    """A copy of the bundled configuration with dotted keys changed."""
    data = read_config_tree()
    for dotted, value in changes.items():
        node = data
        parts = dotted.split("__")
        for part in parts[:-1]:
            node = node[part]
        node[parts[-1]] = value
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class Flight:
    """A lockstep client flying a trivial hover law, one answer per tick."""

    def __init__(self, c: Client, kind: str = "rates", target: float = 1.0) -> None:
        self.c = c
        self.kind = kind
        vehicle_heartbeat(c)   # udpin: the client can answer only once the vehicle has spoken
        self.hover = get_hover_thrust(c)
        self.law = hover_thrust_law(target, self.hover)
        self.h = 0.0
        self.tick: Tick | None = None
        self.landed_states: list[tuple[int, int]] = []
        self.disarmed_seen_ms: int | None = None   # first tick by which a heartbeat said disarmed

    def answer(self, tick: Tick) -> None:
        self.h, climb = altitude_of(tick, self.h)
        thrust = self.law(self.h, climb)
        if self.kind == "rates":
            self.c.rates((0.0, 0.0, 0.0), thrust, time_boot_ms=tick.time_boot_ms)
        else:
            # Equal motors give no torque; thrust ∝ Ω² = (u·Ω_max)².
            self.c.motors([thrust ** 0.5] * 4, time_boot_ms=tick.time_boot_ms)

    def step(self, before_answer: Callable[[Tick], None] | None = None) -> Tick:
        tick = self.c.next_tick()
        self.tick = tick
        ess = tick.msgs.get("EXTENDED_SYS_STATE")
        if ess is not None:
            self.landed_states.append((tick.time_boot_ms, ess.landed_state))
        hb = self.c.heartbeat
        if (self.disarmed_seen_ms is None and tick.time_boot_ms > 100 and hb is not None
                and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED):
            self.disarmed_seen_ms = tick.time_boot_ms
        if before_answer is not None:
            before_answer(tick)
        self.answer(tick)
        return tick

    def start(self) -> None:
        """Tick 0: stream position every tick and arm; tick 1: OFFBOARD (one setpoint is enough)."""
        c = self.c
        first = c.next_tick()
        assert first.time_boot_ms == 0
        assert c.command(511, 32, PERIOD_MS * 1000).result == ACCEPTED
        assert c.command(400, 1).result == ACCEPTED
        self.answer(first)
        self.step(lambda t: self._offboard())

    def _offboard(self) -> None:
        assert self.c.command(176, 1, 6).result == ACCEPTED

    def fly_until(self, sim_ms: int) -> Tick:
        while True:
            tick = self.step()
            if tick.time_boot_ms >= sim_ms:
                return tick


@pytest.fixture
def client() -> Any:
    c = Client()
    yield c
    c.close()


# ---------------------------------------------------------------------------- real-time clock


def test_heartbeat_commands_and_offboard_rule(client: Client, tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with SimBridge(client.port, "--truth-log", str(truth)) as sim:
        hb = vehicle_heartbeat(client)
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & (mavlink.MAV_MODE_FLAG_SAFETY_ARMED | mavlink.MAV_MODE_FLAG_HIL_ENABLED)
        assert hb.custom_mode == (4 << 16) | (3 << 24)
        assert mode_name(hb) == "LOITER"          # pymavlink's name of PX4 AUTO.LOITER
        client.wait("SYS_STATUS")
        ess = client.wait("EXTENDED_SYS_STATE")
        assert ess.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND

        ack = client.command(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack.result == ACCEPTED
        assert (ack.target_system, ack.target_component) == (1, 191)   # addressed to the sender
        av = client.wait("AUTOPILOT_VERSION")
        assert av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert client.command(31999).result == UNSUPPORTED
        assert get_hover_thrust(client) == pytest.approx(4.0 * 9.81 / (4 * 5.38e-7 * 7000.0**2), rel=1e-5)

        # Another source (a GCS, 255/190) gets its ACK addressed to it.
        client.mav.srcSystem, client.mav.srcComponent = 255, 190
        ack = client.command(400, 1)
        assert ack.result == ACCEPTED and (ack.target_system, ack.target_component) == (255, 190)
        client.mav.srcSystem, client.mav.srcComponent = 1, 191
        hb = vehicle_heartbeat(client, lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert mode_name(hb) == "LOITER"
        assert client.command(400, 0).result == ACCEPTED                 # on the ground
        vehicle_heartbeat(client, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

        # OFFBOARD: refused without a setpoint, accepted right after one (PX4's rule).
        assert client.command(176, 1, 6).result == TEMP_REJECTED
        client.rates((0.0, 0.0, 0.0), 0.0)
        assert client.command(176, 129, 6).result == ACCEPTED
        hb = vehicle_heartbeat(client, lambda m: m.custom_mode == 6 << 16)
        assert mode_name(hb) == "OFFBOARD"
        assert client.command(176, 1, 1).result == DENIED                # MANUAL: no stick input
        assert client.command(176, 1, 4, 6).result == DENIED             # land while disarmed
        assert client.command(176, 1, 4, 3).result == ACCEPTED
        assert mode_name(vehicle_heartbeat(client, lambda m: m.custom_mode != 6 << 16)) == "LOITER"
        assert any("OFFBOARD" in s for s in client.statustexts)
        time.sleep(0.3)
        assert sim.stop(signal.SIGINT) == 0
    rows = truth.read_text().splitlines()
    assert rows[0].split(",") == ["t", "x", "y", "z", "vx", "vy", "vz", "roll", "pitch", "yaw", "p", "q",
                                  "r", "roll_rate", "pitch_rate", "yaw_rate", "omega1", "omega2",
                                  "omega3", "omega4", "armed", "mode"]
    assert len(rows) > 10 and all(len(r.split(",")) == 22 for r in rows[1:])
    assert {r.split(",")[-1] for r in rows[1:]} <= {"AUTO.LOITER", "OFFBOARD"}
    # Like a daemon: start and stop on stderr, nothing on stdout.
    assert sim.stdout == ""
    assert "serving udpout:127.0.0.1" in sim.stderr and "real time" in sim.stderr and "stopped at" in sim.stderr


def test_malformed_bytes_and_unaddressed_frames_ignored(client: Client) -> None:
    with SimBridge(client.port) as sim:
        vehicle_heartbeat(client)
        good = mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(client.mav)
        bad_crc = bytearray(good)
        bad_crc[-1] ^= 0xFF
        for junk in (b"\x00\x01garbage\xff" * 20, bytes(bad_crc), good[:7], b"\xfd\xff" + bytes(300),
                     b"\xfe\x05\x00\x01\x01\x00"):
            client.conn.write(junk)
        # Addressed to system 2 / component 5: no ACK, not armed; a setpoint to system 2 is not one.
        client.mav.command_long_send(2, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        client.mav.command_long_send(1, 5, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        client.rates((0.0, 0.0, 0.0), 0.2, target=(2, 1))
        client.drain(0.5)
        assert not client.acks
        assert client.command(176, 1, 6).result == TEMP_REJECTED
        hb = vehicle_heartbeat(client)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        st = client.wait("SYS_STATUS", lambda m: m.errors_comm > 0)
        assert st.errors_comm >= 2
        client.rates((0.0, float("nan"), 0.0), 0.2)                      # rejected, counted
        client.drain(0.2)
        assert client.command(176, 1, 6).result == TEMP_REJECTED
        assert client.command(400, 1).result == ACCEPTED                # still alive and listening
        assert sim.stop() == 0
    assert "unaddressed 3" in sim.stderr and "rejected setpoints 1" in sim.stderr


def test_fuzzed_frames_do_not_crash(client: Client) -> None:
    """Random bytes and valid frames with hostile field values: counted, answered or ignored."""
    import math
    import random

    rng = random.Random(1234)
    weird = [math.nan, math.inf, -math.inf, 1e30, -1e30, 0.0, -1.0, 1.0, 2.0**31, 21196.0]

    def val() -> float:
        return rng.choice(weird) if rng.random() < 0.6 else rng.uniform(-1e4, 1e4)

    with SimBridge(client.port, "--speed", "2") as sim:
        vehicle_heartbeat(client)
        mav = client.mav
        commands = [400, 176, 21, 511, 512, 520, 0, 65535, rng.randrange(65536)]
        for i in range(1500):
            kind = i % 6
            if kind == 0:
                client.conn.write(bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))))
            elif kind == 1:
                mav.command_long_send(rng.choice([0, 1, 2]), rng.choice([0, 1, 5]), rng.choice(commands),
                                      rng.randrange(256), *[val() for _ in range(7)])
            elif kind == 2:
                mav.set_attitude_target_send(rng.randrange(2**32), rng.choice([0, 1]), rng.choice([0, 1]),
                                             rng.randrange(256), [val() for _ in range(4)], val(), val(),
                                             val(), val())
            elif kind == 3:
                mav.hil_actuator_controls_send(rng.randrange(2**63), [val() for _ in range(16)],
                                               rng.randrange(256), rng.randrange(2**63))
            elif kind == 4:
                mav.param_request_read_send(1, 1, bytes(rng.randrange(1, 128) for _ in range(16)),
                                            rng.randrange(-32768, 32768))
            else:
                frame = bytearray(mavlink.MAVLink_command_long_message(
                    1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav))
                frame[rng.randrange(len(frame))] ^= 1 << rng.randrange(8)
                client.conn.write(bytes(frame))
            if i % 100 == 0:
                client.drain(0.01)
        client.drain(0.5)
        client.acks.clear()
        assert client.command(176, 1, 4, 3).result == ACCEPTED         # still serving commands
        assert client.command(400, 0, 21196).result == ACCEPTED        # disarm (forced) whatever it is
        hb = vehicle_heartbeat(client, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None
        rc = sim.stop()
    assert rc in (0, 5), sim.stderr     # 5 only if the fuzz flew it away: a clean physics stop
    assert "Traceback" not in sim.stderr
    import re
    counts = {k: int(v) for k, v in re.findall(r"(malformed|unaddressed|rejected setpoints) (\d+)", sim.stderr)}
    # The fuzz reached every filter: junk counted, misaddressed frames and bad setpoints rejected.
    assert counts["malformed"] > 100 and counts["unaddressed"] > 10 and counts["rejected setpoints"] > 10


def test_signing_only_signed_frames_count(client: Client, tmp_path: Path) -> None:
    key_hex = hashlib.sha256(b"test passphrase").hexdigest()
    key_file = tmp_path / "key.hex"
    key_file.write_text(key_hex + "\n")
    key_file.chmod(0o600)
    signed = Client(sysid=245, compid=190, signing_key=bytes.fromhex(key_hex))
    try:
        with SimBridge(client.port, "--signing-key", str(key_file), ports=[signed.port]) as sim:
            vehicle_heartbeat(client)
            client.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            client.drain(0.5)
            assert not client.acks                                      # unsigned: ignored
            hb = vehicle_heartbeat(signed)
            assert hb.get_signed()                                      # the vehicle signs
            # The signed client talks to the simulator's second link (its mirror).
            assert signed.command(400, 1).result == ACCEPTED
            assert sim.stop() == 0
        assert "unsigned 1" in sim.stderr
    finally:
        signed.close()


def test_setpoint_source_restriction(client: Client, tmp_path: Path) -> None:
    cfg = config_file(tmp_path, autopilot__setpoint_source={"system": 245, "component": 190})
    with SimBridge(client.port, "--config", str(cfg)) as sim:
        vehicle_heartbeat(client)
        client.rates((0.0, 0.0, 0.0), 0.2)
        client.drain(0.2)
        assert client.command(176, 1, 6).result == TEMP_REJECTED        # 1/191 is not the source
        client.mav.srcSystem, client.mav.srcComponent = 245, 190
        client.rates((0.0, 0.0, 0.0), 0.2)
        assert client.command(176, 1, 6).result == ACCEPTED
        assert sim.stop() == 0


# ---------------------------------------------------------------------------- lockstep


def test_lockstep_ticks_freeze_resend_answer(client: Client, tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with SimBridge(client.port, "--lockstep", "--truth-log", str(truth)) as sim:
        hb = vehicle_heartbeat(client)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_HIL_ENABLED
        tick = client.next_tick()
        assert tick.time_boot_ms == 0
        assert tick.order[-1] == "SYSTEM_TIME" and "ATTITUDE" in tick.order
        assert "EXTENDED_SYS_STATE" in tick.order
        assert tick.msgs["ATTITUDE"].time_boot_ms == 0
        # Frozen until the first answer: the same tick comes again (resent every 0.1 s of wall time).
        repeats = [client.next_tick(allow_repeat=True).time_boot_ms for _ in range(3)]
        assert repeats == [0, 0, 0]
        client.rates((0, 0, 0), 0.0, time_boot_ms=7)                    # not this tick's time
        assert client.next_tick(allow_repeat=True).time_boot_ms == 0
        client.rates((0, 0, 0), 0.0, time_boot_ms=0)
        assert client.next_tick().time_boot_ms == PERIOD_MS
        # HIL_ACTUATOR_CONTROLS answers with time_usec = ms·1000 and the lockstep flag only.
        client.motors([0, 0, 0, 0], time_boot_ms=PERIOD_MS, lockstep=False)
        assert client.next_tick(allow_repeat=True).time_boot_ms == PERIOD_MS
        client.motors([0, 0, 0, 0], time_boot_ms=PERIOD_MS, lockstep=True)
        assert client.next_tick().time_boot_ms == 2 * PERIOD_MS
        # The ATTITUDE interval is the tick period: whole ms and whole physics steps, else DENIED.
        assert client.command(511, 30, 4000).result == ACCEPTED
        assert client.command(511, 30, 4500).result == DENIED
        assert client.command(511, 30, 2500.5).result == DENIED
        assert client.command(511, 30, -1).result == DENIED
        assert client.command(511, 77, 10000).result == DENIED          # not a stream
        times = []
        for _ in range(5):
            client.rates((0, 0, 0), 0.0, time_boot_ms=client.last_tick_ms)
            times.append(client.next_tick().time_boot_ms)
        assert [b - a for a, b in itertools.pairwise(times)] == [4, 4, 4, 4]
        assert sim.stop() == 0
    assert [r["t"] for r in read_truth(truth)][:4] == pytest.approx([0.0, 0.01, 0.02, 0.024])


def test_message_intervals_take_effect(client: Client) -> None:
    def counts(n: int) -> dict[str, int]:
        out: dict[str, int] = {}
        for _ in range(n):
            client.rates((0, 0, 0), 0.0, time_boot_ms=client.last_tick_ms)
            tick = client.next_tick()
            for k in tick.order:
                out[k] = out.get(k, 0) + 1
        return out

    # streams at exactly the asked rates: the idealized PX4 (the calibrated one's delivery:
    # tests/test_sim_px4_calibrated.py)
    with SimBridge(client.port, "--lockstep", "--autopilot", "px4_ideal") as sim:
        client.next_tick()
        c = counts(100)   # 1 s of simulation at the defaults (100, 30, 10, 50 Hz)
        assert c["ATTITUDE"] == c["SYSTEM_TIME"] == c["EXTENDED_SYS_STATE"] == 100
        assert 29 <= c["LOCAL_POSITION_NED"] <= 31 and 9 <= c["ALTITUDE"] <= 11
        assert 49 <= c["GLOBAL_POSITION_INT"] <= 51
        assert client.command(511, 32, 10000).result == ACCEPTED
        assert client.command(511, 141, -1).result == ACCEPTED
        assert client.command(511, 33, 100000).result == ACCEPTED
        c = counts(50)
        assert c["LOCAL_POSITION_NED"] == 50 and "ALTITUDE" not in c
        assert 4 <= c["GLOBAL_POSITION_INT"] <= 6
        assert client.command(511, 141, 0).result == ACCEPTED           # back to the default
        c = counts(50)
        assert 4 <= c["ALTITUDE"] <= 6
        assert sim.stop() == 0


def test_a_stream_asked_for_while_time_stands_still_comes_in_the_resent_tick(client: Client) -> None:
    # A companion starting up asks for its streams while lockstep time stands at 0: the resent tick
    # carries what a streaming autopilot would send meanwhile (else a stream the t = 0 tick skipped
    # would never come before the first answer). A resend sooner, or armed, is the tick as it was.
    with SimBridge(client.port, "--lockstep", "--autopilot", "px4_ideal") as sim:
        assert "LOCAL_POSITION_NED" in client.next_tick().order
        def resent_until(cond: Callable[[Any], bool]) -> Any:
            # resent every 0.1 s; after 0.5 s unanswered (the fallback timeout: nobody at work on this
            # tick) a resend is the standing tick, with every stream that is on
            for _ in range(30):
                tick = client.next_tick(allow_repeat=True)
                if cond(tick):
                    return tick
            raise AssertionError("no such resend within 3 s")

        assert client.command(511, 32, -1).result == ACCEPTED           # LOCAL_POSITION_NED off
        resent_until(lambda t: "LOCAL_POSITION_NED" not in t.order)
        assert client.command(511, 32, 20000).result == ACCEPTED
        tick = resent_until(lambda t: "LOCAL_POSITION_NED" in t.order)
        assert tick.time_boot_ms == 0
        assert tick.msgs["LOCAL_POSITION_NED"].time_boot_ms == 0
        assert sim.stop() == 0


def test_lockstep_fallback_and_resume(client: Client) -> None:
    with SimBridge(client.port, "--lockstep") as sim:
        tick = client.next_tick()
        # Disarmed: no fallback however long the controller is silent.
        client.drain(1.0)
        assert client.next_tick(allow_repeat=True).time_boot_ms == 0
        assert client.command(400, 1).result == ACCEPTED
        client.rates((0, 0, 0), 0.0, time_boot_ms=tick.time_boot_ms)
        last = client.next_tick().time_boot_ms
        # Armed and silent: after 0.5 s of wall time the clock runs on by itself.
        client.wait_statustext("Lockstep: no answer")
        later = client.next_tick().time_boot_ms
        assert later > last
        assert client.next_tick().time_boot_ms > later
        # Answers come back: lockstep resumes (any recent tick's answer shows the controller is back).
        for _ in range(200):
            client.rates((0, 0, 0), 0.0, time_boot_ms=client.next_tick().time_boot_ms)
            if any("resumed" in s for s in client.statustexts):
                break
        assert any("resumed" in s for s in client.statustexts)
        # Lockstep again: the current tick waits for its answer (disarmed on the ground first, so that
        # a slow test machine cannot meet the fallback timeout again while it looks).
        assert client.command(400, 0).result == ACCEPTED
        client.drain(0.3)
        held = client.next_tick(allow_repeat=True).time_boot_ms
        assert client.next_tick(allow_repeat=True).time_boot_ms == held
        assert sim.stop() == 0
    assert "real time" in sim.stderr and "lockstep fallbacks 1" in sim.stderr


def test_lockstep_runs_are_identical(tmp_path: Path) -> None:
    logs = []
    for run in range(2):
        c = Client()
        path = tmp_path / f"truth{run}.csv"
        try:
            with SimBridge(c.port, "--lockstep", "--seed", "7", "--duration", "0.8",
                           "--truth-log", str(path)) as sim:
                f = Flight(c)
                f.start()
                f.fly_until(800)
                assert sim.wait() == 0   # --duration ends the run at a fixed tick
        finally:
            c.close()
        assert "lockstep fallbacks 0" in sim.stderr
        logs.append(path.read_bytes())
    assert logs[0] == logs[1]
    rows = read_truth(tmp_path / "truth0.csv")
    assert max(-r["z"] for r in rows) > 0.1          # it flew: the runs are not trivially equal


@pytest.mark.parametrize("kind", ["rates", "motors"])
def test_setpoints_fly_and_setpoint_loss_failsafe(client: Client, tmp_path: Path, kind: str) -> None:
    truth = tmp_path / "truth.csv"
    with SimBridge(client.port, "--lockstep", "--truth-log", str(truth)) as sim:
        f = Flight(client, kind=kind)
        f.start()
        last = f.fly_until(3000)     # climb towards 1 m, answering every tick
        assert client.command(400, 0).result == DENIED                  # in the air: refused
        stop_ms = last.time_boot_ms  # the last answered tick: its setpoint is the newest
        # STATUSTEXT is tick-synchronous: it comes just before the tick whose samples show the failsafe.
        text = client.wait("STATUSTEXT", lambda m: "Failsafe" in m.text).text
        assert "AUTO.LOITER" in text
        announced_ms = client.wait("SYSTEM_TIME").time_boot_ms
        assert mode_name(vehicle_heartbeat(client, lambda m: m.custom_mode != 6 << 16)) == "LOITER"
        client.drain(1.0)            # the stabilizer holds for a while (real-time fallback)
        assert sim.stop() == 0
    rows = read_truth(truth)
    by_t = {round(r["t"] * 1000): r for r in rows}
    assert -by_t[stop_ms]["z"] > 0.6                                    # the setpoints flew it up
    first_hold = min(r["t"] for r in rows if r["mode"] == "AUTO.LOITER" and r["t"] > 0.1)
    timeout = 1.0 if kind == "rates" else 0.05
    # Judged in simulation time: the failsafe fires exactly the timeout after the newest setpoint.
    assert first_hold == pytest.approx(stop_ms / 1000 + timeout, abs=1e-6)
    assert announced_ms == round(first_hold * 1000)
    assert all(r["mode"] == "OFFBOARD" for r in rows if 0.02 < r["t"] < first_hold)
    after = [r for r in rows if r["t"] > first_hold + 0.5]
    assert after and min(-r["z"] for r in after) > 0.4                  # held, not dropped


def test_land_and_auto_disarm(client: Client, tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    with SimBridge(client.port, "--lockstep", "--truth-log", str(truth)) as sim:
        f = Flight(client)
        f.start()
        f.fly_until(3000)
        f.step(lambda t: assert_accepted(client.command(21)))          # MAV_CMD_NAV_LAND
        while True:
            tick = f.step()
            if any(s == mavlink.MAV_LANDED_STATE_ON_GROUND for ms, s in f.landed_states if ms > 3000):
                break
            assert tick.time_boot_ms < 20000, "did not land"
        touchdown_ms = tick.time_boot_ms
        assert any(s == mavlink.MAV_LANDED_STATE_LANDING for _, s in f.landed_states)
        while f.step().time_boot_ms < touchdown_ms + 2500:
            pass
        hb = vehicle_heartbeat(client)
        assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and mode_name(hb) == "LAND"
        client.wait_statustext("Disarmed by landing")
        assert sim.stop() == 0
        assert "lockstep fallbacks 0" in sim.stderr
    rows = read_truth(truth)
    disarm_t = min(r["t"] for r in rows if r["t"] > 1.0 and r["armed"] == 0)
    # Auto-disarm land_disarm_delay (2 s) after touchdown, in simulation time (to one tick).
    assert disarm_t - touchdown_ms / 1000 == pytest.approx(2.0, abs=PERIOD_MS / 1000 + 1e-6)
    # The heartbeat announcing the disarm came with the tick that first shows it, not a wall second later.
    assert f.disarmed_seen_ms == round(disarm_t * 1000)
    descent = [r["vz"] for r in rows if r["mode"] == "AUTO.LAND" and 0.3 < -r["z"] < 0.7]
    assert descent and sum(descent) / len(descent) == pytest.approx(0.5, abs=0.1)   # land_speed


def assert_accepted(ack: Any) -> None:
    assert ack.result == ACCEPTED


# ---------------------------------------------------------------------------- command line


def test_cli_usage_and_start_errors(tmp_path: Path) -> None:
    import subprocess
    import sys

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "sim_bridge.cli", *args], capture_output=True,
                              text=True, timeout=60)

    r = run("--help")
    assert r.returncode == 0 and "--lockstep" in r.stdout and "exit status" in r.stdout
    for args, needle in ((["--speed", "-1"], "--speed"), (["--config", str(tmp_path / "no.yaml")], "no.yaml"),
                         (["--bogus"], "--bogus")):
        r = run(*args)
        assert r.returncode == 2 and needle in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    (tmp_path / "k.hex").write_text("abc")
    (tmp_path / "k.hex").chmod(0o600)
    r = run("--signing-key", str(tmp_path / "k.hex"))
    assert r.returncode == 2 and "64 hexadecimal" in r.stderr
    bad = config_file(tmp_path, autopilot__stream_rates__attitude=300.0)   # 3.33 ms: not whole ms
    r = run("--config", str(bad))
    assert r.returncode == 2 and "autopilot.stream_rates.attitude" in r.stderr
    r = run("--mavlink", "udpin:203.0.113.1:14540", "--duration", "1")    # not an address of ours
    assert r.returncode == 1 and "could not open" in r.stderr and "Traceback" not in r.stderr


def test_physics_termination_exits_5_with_complete_log(client: Client, tmp_path: Path) -> None:
    # Started in the air (armed, in hold) with a roll disturbance far beyond the rotors' authority.
    cfg = config_file(tmp_path, sim__initial={"altitude": 20.0, "yaw": 0.0},
                      sim__disturbance_torque=[60.0, 0.0, 0.0])
    truth = tmp_path / "truth.csv"
    with SimBridge(client.port, "--config", str(cfg), "--truth-log", str(truth), "--speed", "4") as sim:
        hb = vehicle_heartbeat(client)
        assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and mode_name(hb) == "LOITER"
        assert sim.wait() == 5
    assert "physics termination" in sim.stderr and "body rate" in sim.stderr   # with the reason
    lines = truth.read_text().splitlines()
    assert len(lines) > 5 and all(len(x.split(",")) == 22 for x in lines[1:])
