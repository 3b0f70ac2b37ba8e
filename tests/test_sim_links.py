"""sim-bridge on its links, as a separate OS process: the ArduPilot personality over TCP, a serial
pty, per-link stream rates, HOME_POSITION, command sources and signing against a fuzzer in flight, the
restart, and the command line. Real sockets and pymavlink's encoder and parser throughout; wall-clock
timeouts are guards, behaviour is judged in simulation time (ticks, truth log).
"""

from __future__ import annotations

import hashlib
import os
import random
import re
import select
import socket
import subprocess
import sys
import time
import tty
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config import read_config_tree
from sim_helpers import GUARD, Client, SimBridge, free_tcp_port, get_param, mavlink, read_truth

pytestmark = pytest.mark.e2e

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED


def vehicle_heartbeat(c: Client, cond: Any = None) -> Any:
    return c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1
                  and (cond is None or cond(m)))


def tcp_client(port: int, sysid: int = 1, compid: int = 191) -> Client:
    """A pymavlink TCP client, once sim-bridge listens (no pymavlink retry noise)."""
    end = time.monotonic() + GUARD
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            break
        except OSError:
            if time.monotonic() > end:
                raise
            time.sleep(0.05)
    return Client(sysid, compid, url=f"tcp:127.0.0.1:{port}")


def config_file(tmp_path: Path, profile: str = "px4", **autopilot: Any) -> Path:
    tree = read_config_tree()
    tree["autopilot"] = read_config_tree_profile(profile)
    tree["autopilot"].update(autopilot)
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(tree))
    return path


def read_config_tree_profile(name: str) -> dict[str, Any]:
    from companion.config import resolve_autopilot_section
    section, _ = resolve_autopilot_section(name, "test")
    return dict(section)


def answer(c: Client, tick: Any, thrust: float, rates: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
    c.rates(rates, thrust, time_boot_ms=tick.time_boot_ms)


# ---------------------------------------------------------------------------- ArduPilot over TCP


def test_ardupilot_over_tcp_lockstep_parameters_and_a_client_that_reconnects(tmp_path: Path) -> None:
    port = free_tcp_port()
    truth = tmp_path / "truth.csv"
    with SimBridge(None, "--autopilot", "ardupilot", "--lockstep", "--truth-log", str(truth),
                   links=[f"tcpin:127.0.0.1:{port}"]) as sim:
        c = tcp_client(port)
        hb = vehicle_heartbeat(c)
        assert (hb.autopilot, hb.type, hb.custom_mode) == (mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                           mavlink.MAV_TYPE_QUADROTOR, 0)
        from pymavlink import mavutil
        assert mavutil.mode_string_v10(hb) == "STABILIZE"
        # The parameters a companion reads, with ArduPilot's types.
        expect = {"GUID_OPTIONS": (0.0, 6), "GUID_TIMEOUT": (3.0, 9), "ATC_ANGLE_BOOST": (1.0, 2),
                  "ARMING_CHECK": (0.0, 6), "SIM_MOTOR_SP": (1.0, 2)}
        for name, (value, kind) in expect.items():
            m = get_param(c, name)
            assert (m.param_value, m.param_type) == (value, kind), name
        assert get_param(c, "MOT_THST_HOVER").param_value == pytest.approx(0.3721, abs=1e-4)
        c.mav.param_request_list_send(1, 1)
        names = {c.wait("PARAM_VALUE").param_id for _ in range(10)}
        assert set(expect) | {"MOT_THST_HOVER"} <= names
        c.mav.param_set_send(1, 1, b"GUID_TIMEOUT", 0.5, mavlink.MAV_PARAM_TYPE_REAL32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_TIMEOUT").param_value == 0.5
        c.mav.param_set_send(1, 1, b"GUID_OPTIONS", 8, mavlink.MAV_PARAM_TYPE_INT32)
        assert c.wait("PARAM_VALUE", lambda m: m.param_id == "GUID_OPTIONS").param_value == 8
        # Without GPS: only GLOBAL_POSITION_INT carries the altitude, even when the others are asked for.
        assert c.command(511, 32, 10000).result == ACCEPTED
        assert c.command(511, 33, 10000).result == ACCEPTED
        tick = c.next_tick()
        assert tick.time_boot_ms == 0
        assert set(tick.order) == {"ATTITUDE", "GLOBAL_POSITION_INT", "EXTENDED_SYS_STATE", "SYSTEM_TIME"}
        # SET_MODE is acknowledged as ArduPilot does (COMMAND_ACK for command 11); GUIDED needs a position.
        c.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4)
        assert c.wait("COMMAND_ACK", lambda m: m.command == 11).result == FAILED
        c.mav.set_mode_send(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20)
        assert c.wait("COMMAND_ACK", lambda m: m.command == 11).result == ACCEPTED
        vehicle_heartbeat(c, lambda m: m.custom_mode == 20)
        assert c.command(400, 1).result == ACCEPTED
        hover = get_param(c, "MOT_THST_HOVER").param_value
        answer(c, tick, hover)
        rel_alts = []
        # ArduCopter's arming delay and spool-up (2.5 s), then 2 s: climb on collective thrust (GUID_OPTIONS 8)
        while tick.time_boot_ms < 4500:
            tick = c.next_tick()
            gpi = tick.msgs.get("GLOBAL_POSITION_INT")   # streams go out on ArduCopter's loop: not every tick
            if gpi is not None:
                rel_alts.append(gpi.relative_alt)
                assert (gpi.lat, gpi.lon, gpi.relative_alt % 10) == (0, 0, 0)  # 1 cm steps, no position
            answer(c, tick, hover + 0.08 if tick.time_boot_ms < 3500 else hover)
        assert max(rel_alts) > 500
        assert c.command(400, 0).result == FAILED                               # in the air: refused
        # The client goes and comes back: the server accepts it again and lockstep goes on.
        last_ms = tick.time_boot_ms
        c.close()
        c = tcp_client(port)
        tick = c.next_tick(allow_repeat=True)
        for _ in range(50):
            answer(c, tick, hover)
            tick = c.next_tick()
        assert tick.time_boot_ms > last_ms
        assert c.command(21).result == ACCEPTED                                 # LAND, then it disarms itself
        while True:
            answer(c, tick, hover)
            tick = c.next_tick()
            hb = c.heartbeat
            if hb is not None and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 9:
                break
            assert tick.time_boot_ms < 30000, "did not land and disarm"
        c.close()
        assert sim.stop() == 0
    # (tcp_client's probe connects too, so at least two.)
    assert sim.stderr.count("connected") >= 2 and "client gone: closed by the peer" in sim.stderr
    rows = read_truth(truth)
    assert {r["mode"] for r in rows} <= {"STABILIZE", "GUIDED_NOGPS", "LAND"}
    assert rows[-1]["armed"] == 0 and -rows[-1]["z"] < 0.05


# ---------------------------------------------------------------------------- serial


def _pty() -> tuple[int, str, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    return master, os.ttyname(slave), slave


class PtyClient:
    """A pymavlink parser and encoder on the master side of a pseudo-terminal."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        self.mav.robust_parsing = True
        self.pending: list[Any] = []

    def recv(self, timeout: float) -> Any:
        end = time.monotonic() + timeout
        while not self.pending:
            left = end - time.monotonic()
            if left <= 0:
                return None
            r, _, _ = select.select([self.fd], [], [], left)
            if r:
                try:
                    data = os.read(self.fd, 4096)
                except OSError:
                    return None
                self.pending.extend(self.mav.parse_buffer(bytearray(data)) or [])
        return self.pending.pop(0)

    def send(self, msg: Any) -> None:
        os.write(self.fd, msg.pack(self.mav))


def test_serial_pty_lockstep_and_bandwidth_warning() -> None:
    master, path, slave = _pty()
    try:
        with SimBridge(None, "--lockstep", "--duration", "1", links=[f"{path},921600"]) as sim:
            c = PtyClient(master)
            ticks = 0
            end = time.monotonic() + GUARD
            while sim.proc.poll() is None and time.monotonic() < end:
                m = c.recv(0.5)
                if m is not None and m.get_type() == "SYSTEM_TIME":
                    ticks += 1
                    c.send(mavlink.MAVLink_set_attitude_target_message(m.time_boot_ms, 1, 1, 128, [1, 0, 0, 0],
                                                                       0, 0, 0, 0.0))
            assert sim.wait() == 0            # --duration reached: every tick was answered over the pty
        assert ticks >= 100 and f"{path},921600: opened at 921600 baud" in sim.stderr
        assert "lockstep fallbacks 0" in sim.stderr and "more than" not in sim.stderr    # 921600 baud: it fits
        # 9600 baud carries 960 B/s; a tick every 10 ms is several times that: warned.
        with SimBridge(None, "--duration", "2", "--speed", "4", links=[f"serial:{path}:9600"]) as sim:
            assert sim.wait() == 0
        assert re.search(r"need about [\d,]+ B/s, more than 9600 baud carries \(960 B/s\)", sim.stderr)
    finally:
        os.close(master)
        os.close(slave)


# ---------------------------------------------------------------------------- stream rates per link


def test_message_intervals_per_link_and_home_position() -> None:
    control, gcs = Client(), Client(sysid=255, compid=190)
    try:
        # px4_ideal: ATTITUDE in every tick (the calibrated px4 profile drops some, as PX4 does).
        with SimBridge(control.port, "--lockstep", "--autopilot", "px4_ideal", ports=[gcs.port]) as sim:
            tick = control.next_tick()
            vehicle_heartbeat(gcs)
            # A ground station asks for 10 Hz attitude and no GLOBAL_POSITION_INT on its own link.
            assert gcs.command(511, 30, 100_000).result == ACCEPTED
            assert gcs.command(511, 33, -1).result == ACCEPTED
            assert gcs.command(511, 30, 4500).result == DENIED           # not a possible control period
            gcs.drain(0.2)
            gcs.other.clear()
            start = tick.time_boot_ms
            for _ in range(100):                                          # 1 s at the control link's 100 Hz
                control.rates((0, 0, 0), 0.0, time_boot_ms=tick.time_boot_ms)
                tick = control.next_tick()
                assert "ATTITUDE" in tick.msgs                            # the control link is not slowed
            got: dict[str, set[int]] = {}
            for m in gcs.drain(0.5):                                      # by time: resent ticks count once
                if hasattr(m, "time_boot_ms") and start < m.time_boot_ms <= tick.time_boot_ms:
                    got.setdefault(m.get_type(), set()).add(m.time_boot_ms)
            assert 10 <= len(got["ATTITUDE"]) <= 11 and "GLOBAL_POSITION_INT" not in got
            assert 29 <= len(got["LOCAL_POSITION_NED"]) <= 31     # its own default rate (30 Hz) stays
            assert got["ATTITUDE"] <= got["SYSTEM_TIME"]
            # REQUEST_MESSAGE HOME_POSITION is answered with the message (MAVSDK asks every 2 s).
            assert gcs.command(512, 242).result == ACCEPTED
            home = gcs.wait("HOME_POSITION")
            assert (home.latitude, home.longitude) == (473977420, 85455940)
            # Setpoints from the ground station's link make it the control link: its 10 Hz ATTITUDE is
            # now the control period.
            gcs.rates((0, 0, 0), 0.0, time_boot_ms=tick.time_boot_ms)
            gcs.last_tick_ms = tick.time_boot_ms
            nxt = gcs.next_tick()
            assert nxt.time_boot_ms == tick.time_boot_ms + 100
            gcs.rates((0, 0, 0), 0.0, time_boot_ms=nxt.time_boot_ms)
            assert gcs.next_tick().time_boot_ms == nxt.time_boot_ms + 100
            assert sim.stop() == 0
        assert "setpoints now come on udpout:127.0.0.1:" in sim.stderr and "100 ms, is the control period" in sim.stderr
    finally:
        control.close()
        gcs.close()


# ---------------------------------------------------------------------------- fuzzing in flight


def _fuzz_frames(rng: random.Random, mav: Any, n: int) -> list[bytes]:
    """Well-formed frames a hostile or confused peer could send: commands that would disarm, restart,
    change mode, rates or parameters, and setpoints."""
    out = []
    names = [b"GUID_OPTIONS", b"COM_OF_LOSS_T", b"COM_DISARM_LAND", b"MPC_THR_HOVER"]
    for i in range(n):
        kind = i % 6
        if kind == 0:
            cmd, params = rng.choice([(400, [0, 21196]), (400, [0, 0]), (246, [1, 0, 0, 0, 0, 20190226]),
                                      (176, [1, 4, 6]), (176, [1, 4, 3]), (21, []), (511, [30, 100_000]),
                                      (511, [30, 20_000])])
            p = [float(x) for x in params] + [0.0] * (7 - len(params))
            msg = mavlink.MAVLink_command_long_message(1, 1, cmd, 0, *p)
        elif kind == 1:
            msg = mavlink.MAVLink_command_int_message(1, 1, 0, 400, 0, 0, 0.0, 21196.0, 0, 0, 0, 0, 0.0)
        elif kind == 2:
            msg = mavlink.MAVLink_set_mode_message(1, 1, (4 << 16) | (6 << 24))
        elif kind == 3:
            msg = mavlink.MAVLink_param_set_message(1, 1, rng.choice(names), rng.uniform(0, 0.1), 9)
        elif kind == 4:
            msg = mavlink.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], rng.uniform(-3, 3),
                                                              rng.uniform(-3, 3), 0.0, rng.uniform(0, 1))
        else:
            msg = mavlink.MAVLink_hil_actuator_controls_message(0, [rng.uniform(0, 1)] * 4 + [0.0] * 12, 128, 0)
        out.append(msg.pack(mav))
    return out


@pytest.mark.parametrize("guard", ["sources", "signing"])
def test_fuzzing_in_flight_changes_nothing(tmp_path: Path, guard: str) -> None:
    """A third party sends 2000 well-formed commands and setpoints (ids 1/191 and 255/190 spoofed)
    during a lockstep hover: with command and setpoint sources configured, or with signing, none is
    acted on; the flight goes on armed, in OFFBOARD, at its altitude."""
    key_hex = hashlib.sha256(b"fuzz").hexdigest()
    args = ["--lockstep"]
    if guard == "sources":
        cfg = config_file(tmp_path, setpoint_source={"system": 245, "component": 190},
                          command_sources=[{"system": 245, "component": 190}])
        args += ["--config", str(cfg)]
        pilot = Client(sysid=245, compid=190)
    else:
        key = tmp_path / "key.hex"
        key.write_text(key_hex)
        key.chmod(0o600)
        args += ["--signing-key", str(key)]
        pilot = Client(sysid=245, compid=190, signing_key=bytes.fromhex(key_hex))
    truth = tmp_path / "truth.csv"
    rng = random.Random(7)
    spoofer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with SimBridge(pilot.port, *args, "--truth-log", str(truth)) as sim:
            tick = pilot.next_tick()
            sim_addr = next(iter(pilot.conn.clients))
            hover = float(get_param(pilot, "MPC_THR_HOVER").param_value)
            assert pilot.command(400, 1).result == ACCEPTED
            pilot.rates((0, 0, 0), hover + 0.1, time_boot_ms=tick.time_boot_ms)
            tick = pilot.next_tick()
            assert pilot.command(176, 1, 6).result == ACCEPTED
            frames: list[bytes] = []
            for ids in ((1, 191), (255, 190)):
                frames += _fuzz_frames(rng, mavlink.MAVLink(None, srcSystem=ids[0], srcComponent=ids[1]), 1000)
            if guard == "signing":
                wrong = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
                wrong.signing.secret_key, wrong.signing.sign_outgoing = b"\x01" * 32, True
                wrong.signing.link_id, wrong.signing.timestamp = 0, 2**40
                frames[::10] = _fuzz_frames(rng, wrong, len(frames[::10]))   # signed, with another key
            rng.shuffle(frames)
            n = 0
            while tick.time_boot_ms < 2500:
                for f in frames[n:n + 10]:
                    spoofer.sendto(f, sim_addr)
                n += 10
                thrust = hover + 0.1 if tick.time_boot_ms < 1000 else hover - 0.01
                pilot.rates((0, 0, 0), thrust, time_boot_ms=tick.time_boot_ms)
                tick = pilot.next_tick()
            assert n >= len(frames)
            hb = vehicle_heartbeat(pilot)
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.custom_mode == 6 << 16
            assert sim.stop() == 0
    finally:
        spoofer.close()
        pilot.close()
    rows = [r for r in read_truth(truth) if r["t"] >= 0.02]
    assert all(r["armed"] == 1 and r["mode"] == "OFFBOARD" for r in rows)
    assert abs(rows[-1]["roll"]) < 0.01 and abs(rows[-1]["pitch"]) < 0.01   # no fuzzed rate was flown
    assert "restarts 0" in sim.stderr
    counts = {k: int(v) for k, v in re.findall(r"(foreign commands|foreign setpoints|unsigned) (\d+)", sim.stderr)}
    if guard == "sources":
        assert counts["foreign commands"] >= 1300 and counts["foreign setpoints"] >= 600
        assert "not one of autopilot.command_sources" in sim.stderr
    else:
        assert counts["unsigned"] >= 2000
        assert sim.stderr.count("signing: refused") == 2       # the first unsigned, the first with another key
        assert ": unsigned; only frames signed" in sim.stderr and ": bad signature (another key);" in sim.stderr


# ---------------------------------------------------------------------------- signing hardened


def test_signing_refuses_open_key_files_logs_each_kind_and_resists_a_forged_timestamp(tmp_path: Path) -> None:
    key_hex = hashlib.sha256(b"hardened").hexdigest()
    key = tmp_path / "key.hex"
    key.write_text(key_hex + "\n")
    key.chmod(0o644)
    r = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--signing-key", str(key)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "too open" in r.stderr and "chmod 600" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    key.chmod(0o600)
    signed = Client(sysid=245, compid=190, signing_key=bytes.fromhex(key_hex))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with SimBridge(signed.port, "--signing-key", str(key)) as sim:
            vehicle_heartbeat(signed)
            addr = next(iter(signed.conn.clients))
            s = signed.mav.signing
            # A forged frame (another key) claiming the signed client's stream with a timestamp far
            # ahead: pymavlink's own check would store that timestamp and refuse every genuine frame after.
            forger = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
            forger.signing.secret_key, forger.signing.sign_outgoing = b"\x02" * 32, True
            forger.signing.link_id, forger.signing.timestamp = s.link_id, s.timestamp + 10**12
            raw.sendto(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(forger), addr)
            # An unsigned frame, and a replay of a genuine signed frame.
            raw.sendto(mavlink.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(
                mavlink.MAVLink(None, srcSystem=245, srcComponent=190)), addr)
            genuine = mavlink.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(signed.mav)
            raw.sendto(genuine, addr)
            signed.wait("AUTOPILOT_VERSION")
            raw.sendto(genuine, addr)                      # the same bytes again: an old timestamp
            signed.drain(0.3)
            assert not vehicle_heartbeat(signed).base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert signed.command(400, 1).result == ACCEPTED   # the genuine stream still counts
            assert sim.stop() == 0
    finally:
        raw.close()
        signed.close()
    for kind in ("unsigned", "bad signature (another key)", "old timestamp (a replay, or a stale stream)"):
        assert len(re.findall(rf"refused COMMAND_LONG from 245/190 on \S+: {re.escape(kind)};", sim.stderr)) == 1, kind
    assert "unsigned 3" in sim.stderr


# ---------------------------------------------------------------------------- restart


def test_restart_over_the_wire() -> None:
    c = Client()
    try:
        with SimBridge(c.port, "--lockstep") as sim:
            tick = c.next_tick()
            assert c.command(511, 30, 4000).result == ACCEPTED
            assert c.command(400, 1).result == ACCEPTED
            for _ in range(50):
                c.rates((0, 0, 0), 0.0, time_boot_ms=tick.time_boot_ms)
                tick = c.next_tick()
            assert tick.time_boot_ms == 200
            assert c.command(246, 1).result == DENIED                          # armed
            assert c.command(246, 1, 0, 0, 0, 0, 20190226).result == ACCEPTED  # forced
            hb = vehicle_heartbeat(c, lambda m: not m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            assert hb.custom_mode == (4 << 16) | (3 << 24)                     # boot mode AUTO.LOITER
            c.rates((0, 0, 0), 0.0, time_boot_ms=tick.time_boot_ms)     # the tick outstanding at the restart
            c.last_tick_ms = -1
            times = []
            for _ in range(3):
                tick = c.next_tick()
                times.append(tick.time_boot_ms)
                c.rates((0, 0, 0), 0.0, time_boot_ms=tick.time_boot_ms)
            assert times == [10, 20, 30]      # time since boot from 0, the default 100 Hz (not 250 Hz) again
            assert sim.stop() == 0
    finally:
        c.close()
    assert "Restarted by 1/191" in sim.stderr and "restarts 1" in sim.stderr


# ---------------------------------------------------------------------------- command line


def test_version_help_and_link_errors() -> None:
    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, "-m", "sim_bridge.cli", *args], capture_output=True, text=True,
                              timeout=60)

    r = run("--version")
    assert r.returncode == 0 and re.fullmatch(r"sim-bridge \d+\.\d+\.\d+\n", r.stdout)
    r = run("--help")
    assert r.returncode == 0 and "stderr" in r.stdout and "tcpin:HOST:PORT" in r.stdout
    assert "--autopilot ardupilot" in r.stdout and "DEVICE,BAUD" in r.stdout
    for bad in ("bogus", "udpout:127.0.0.1", "tcpin:host:99999", "/dev/ttyX,fast"):
        r = run("--mavlink", bad)
        assert r.returncode == 2 and "--mavlink" in r.stderr, bad
        assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    r = run("--mavlink", "udpout:127.0.0.1")
    assert "expected udpout:HOST:PORT" in r.stderr
    r = run("--mavlink", f"tcp:127.0.0.1:{free_tcp_port()}")        # nobody listens
    assert r.returncode == 1 and "could not open" in r.stderr and "Connection refused" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "sleeping" not in r.stderr
    r = run("--mavlink", "/dev/no-such-tty,57600")
    assert r.returncode == 1 and "could not open" in r.stderr and "Traceback" not in r.stderr
