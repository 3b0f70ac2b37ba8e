"""The fault-injecting proxy over real UDP sockets: forwarding, each fault, stalls, seeding, its CLI.

A "vehicle" socket sends to the proxy's listen port and a "companion" socket receives what comes
out (and answers back up); every datagram is numbered so the tests can tell what was dropped,
copied, held back or changed. Waits are guards against a hang, never measurements.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")

import itertools

from pymavlink.dialects.v20 import common as mavlink

from sim_bridge.fault_proxy import FaultProxy, Faults, poison_frames, system_time_ms

GUARD = 10.0


def _sock() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)   # room for every datagram a test sends
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.2)
    return s


def _drain(sock: socket.socket, quiet: float = 0.3) -> list[bytes]:
    """Everything that arrives until ``quiet`` s pass without a datagram."""
    out = []
    end = time.monotonic() + GUARD
    sock.settimeout(quiet)
    while time.monotonic() < end:
        try:
            out.append(sock.recv(65535))
        except TimeoutError:
            break
    return out


@pytest.fixture
def link():
    """(vehicle socket, companion socket, proxy factory) on loopback."""
    vehicle, companion = _sock(), _sock()
    proxies: list[FaultProxy] = []

    def make(**kw) -> FaultProxy:
        p = FaultProxy(companion.getsockname(), **kw).start()
        proxies.append(p)
        return p

    yield vehicle, companion, make
    for p in proxies:
        p.close()
    vehicle.close()
    companion.close()


def _send_numbered(vehicle: socket.socket, proxy: FaultProxy, n: int, gap: float = 0.0) -> None:
    for i in range(n):
        vehicle.sendto(struct.pack("<I", i) + b"payload", proxy.listen_address)
        if gap:
            time.sleep(gap)


def _numbers(data: list[bytes]) -> list[int]:
    return [struct.unpack_from("<I", d)[0] for d in data]


def test_forwards_both_ways_and_only_from_the_peers(link):
    vehicle, companion, make = link
    proxy = make()
    _send_numbered(vehicle, proxy, 50)
    got = _drain(companion)
    assert _numbers(got) == list(range(50))
    # the companion answers the address it heard from; the proxy sends it to the vehicle
    src = proxy.companion_side_address[1]
    companion.sendto(b"answer", ("127.0.0.1", src))
    assert _drain(vehicle) == [b"answer"]
    # a third party is neither the vehicle nor the companion
    other = _sock()
    other.sendto(b"intruder", proxy.listen_address)
    other.sendto(b"intruder", ("127.0.0.1", src))
    assert _drain(companion) == [] and _drain(vehicle) == []
    other.close()
    c = proxy.counters_dict()
    assert c["down"]["forwarded"] == 50 and c["up"]["forwarded"] == 1
    assert c["down"]["foreign"] == 1 and c["up"]["foreign"] == 1


def test_loss_duplicates_and_reordering_follow_their_probabilities(link):
    vehicle, companion, make = link
    proxy = make(down=Faults(loss=0.2, duplicate=0.1, reorder=0.1), seed=3)
    n = 2000
    _send_numbered(vehicle, proxy, n, gap=0.0002)
    got = _numbers(_drain(companion))
    c = proxy.counters_dict()["down"]
    assert c["received"] == n
    assert c["lost"] + c["forwarded"] - c["duplicated"] == n   # every datagram: lost or out (once more if copied)
    assert len(got) == c["forwarded"]
    # binomial counts within about 4 sigma of the stated probabilities
    for name, p in (("lost", 0.2), ("duplicated", 0.1 * 0.8), ("reordered", 0.1 * 0.8)):
        assert abs(c[name] - p * n) < 4 * math.sqrt(n * p * (1 - p)) + 1, (name, c[name])
    assert len(got) - len(set(got)) == c["duplicated"]
    inversions = sum(1 for a, b in itertools.pairwise(got) if b < a)
    assert inversions >= c["reordered"] // 2 > 0


def test_the_same_seed_makes_the_same_decisions(link):
    vehicle, companion, make = link
    outs = []
    for _ in range(2):
        proxy = make(down=Faults(loss=0.3, duplicate=0.2, reorder=0.2, corrupt=0.2), seed=11)
        _send_numbered(vehicle, proxy, 300, gap=0.0005)
        outs.append(_drain(companion))
        proxy.close()
    assert outs[0] == outs[1]


def test_corruption_flips_exactly_one_bit(link):
    vehicle, companion, make = link
    proxy = make(down=Faults(corrupt=1.0), seed=5)
    data = bytes(range(64))
    vehicle.sendto(data, proxy.listen_address)
    (got,) = _drain(companion)
    diff = sum(bin(a ^ b).count("1") for a, b in zip(got, data, strict=True))
    assert len(got) == len(data) and diff == 1


def test_delay_holds_every_datagram(link):
    vehicle, companion, make = link
    proxy = make(down=Faults(delay=0.2))
    sent = time.monotonic()
    vehicle.sendto(b"late", proxy.listen_address)
    companion.settimeout(GUARD)
    assert companion.recv(100) == b"late"
    assert time.monotonic() - sent >= 0.2


def test_a_stall_drops_one_direction_for_its_time_and_records_the_vehicle_time(link):
    vehicle, companion, make = link
    proxy = make()
    tick = mavlink.MAVLink_system_time_message(0, 1234).pack(mavlink.MAVLink(None, 1, 1))
    vehicle.sendto(tick, proxy.listen_address)
    assert _drain(companion) == [tick]
    stall = proxy.stall("down", 0.3)
    assert stall.vehicle_ms == 1234 and stall.direction == "down"
    vehicle.sendto(b"during", proxy.listen_address)
    companion.sendto(b"up goes on", ("127.0.0.1", proxy.companion_side_address[1]))
    assert _drain(vehicle) == [b"up goes on"]
    time.sleep(max(0.0, stall.end - time.monotonic()) + 0.02)
    vehicle.sendto(b"after", proxy.listen_address)
    assert _drain(companion) == [b"after"]
    assert proxy.counters_dict()["down"]["stalled"] == 1


def test_poison_sets_telemetry_floats_to_nan_with_a_valid_crc():
    mav = mavlink.MAVLink(None, 1, 1)
    att = mavlink.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6).pack(mav)
    hb = mavlink.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(mav)
    data, n = poison_frames(att + hb, lambda: True)
    assert n == 1
    parser = mavlink.MAVLink(None, 0, 0)
    msgs = parser.parse_buffer(bytearray(data))
    assert [m.get_type() for m in msgs] == ["ATTITUDE", "HEARTBEAT"]
    a = msgs[0]
    assert a.time_boot_ms == 10 and all(math.isnan(v) for v in (a.roll, a.pitch, a.yaw, a.rollspeed))
    assert system_time_ms(data) is None


def test_faults_are_validated():
    with pytest.raises(ValueError, match="loss"):
        Faults(loss=1.5)
    with pytest.raises(ValueError, match="delay"):
        Faults(delay=-1.0)


def test_command_line_runs_a_schedule_and_reports_its_counters(tmp_path):
    companion = _sock()
    listen = _sock()
    port = listen.getsockname()[1]
    listen.close()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge.fault_proxy", "--listen", f"127.0.0.1:{port}",
                             "--forward", f"127.0.0.1:{companion.getsockname()[1]}", "--down-loss", "0.5",
                             "--stall", "up:0:30", "--seed", "2"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        vehicle = _sock()
        deadline = time.monotonic() + GUARD
        got: list[bytes] = []
        while not got and time.monotonic() < deadline:   # until the proxy is up
            vehicle.sendto(b"hello", ("127.0.0.1", port))
            got = _drain(companion, quiet=0.1)
        for _ in range(200):
            vehicle.sendto(b"x", ("127.0.0.1", port))
        _drain(companion)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=GUARD)
    finally:
        if proc.poll() is None:
            proc.kill()
        companion.close()
    assert proc.returncode == 0, err
    assert "down loss 0.5" in err
    report = json.loads(out.strip().splitlines()[-1])
    down = report["counters"]["down"]
    assert down["received"] >= 200 and 0 < down["lost"] < down["received"]
    assert report["stalls"][0]["direction"] == "up"


def test_command_line_errors_name_the_flag():
    run = subprocess.run([sys.executable, "-m", "sim_bridge.fault_proxy", "--up-loss", "2"], capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 2
    assert run.stderr.strip() == "mavlink-fault-proxy: error: --up-loss: must be a probability in [0, 1], got 2.0"
