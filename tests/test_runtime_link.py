"""The companion's MAVLink link over real UDP sockets against a scripted pymavlink vehicle."""

from __future__ import annotations

import os
import socket
import struct
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion.config import ConfigError
from companion.runtime.autopilots.px4 import px4_mode_name
from companion.runtime.link import LinkError, LinkIds, MavLink, read_signing_key
from companion.testing import free_udp_port

GUARD = 10.0  # s, wall-clock guard against hangs only


class Vehicle:
    """A scripted vehicle (1/1) talking to the companion's udpin port."""

    def __init__(self, port: int, sysid: int = 1, compid: int = 1, key: bytes | None = None) -> None:
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=sysid,
                                               source_component=compid)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=True)

    def heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(2, 12, 1, 6 << 16, 4)

    def recv(self, kind: str, timeout: float = GUARD):
        return self.conn.recv_match(type=kind, blocking=True, timeout=timeout)

    def close(self) -> None:
        self.conn.close()


@pytest.fixture
def pair():
    port = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}", LinkIds(), command_timeout=0.05, command_retries=3)
    link.open()
    vehicle = Vehicle(port)
    vehicle.heartbeat()
    yield link, vehicle, port
    link.close()
    vehicle.close()


def pump(link: MavLink, until, guard: float = GUARD) -> list:
    got = []
    end = time.monotonic() + guard
    while time.monotonic() < end:
        link.service()
        link.wait_readable(0.01)
        got += link.receive()
        if until(got):
            return got
    raise AssertionError("condition never met")


def test_heartbeat_is_an_onboard_controller(pair):
    link, vehicle, _ = pair
    pump(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
    link.heartbeat(force=True)
    hb = vehicle.recv("HEARTBEAT")
    assert hb.type == mavlink.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.autopilot == mavlink.MAV_AUTOPILOT_INVALID
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)


def test_a_setpoint_whose_check_fails_just_before_the_write_is_not_sent(pair):
    """The freshness check runs between encoding and the socket write: raising there sends nothing
    (and leaves the sequence number alone); passing, the frame goes out as pymavlink's send would."""
    link, vehicle, _ = pair
    pump(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))

    def stale() -> None:
        raise RuntimeError("stopped since the read")

    seq = link.conn.mav.seq
    with pytest.raises(RuntimeError):
        link.send_rates(1000, (0.1, 0.0, 0.0), 0.4, before_write=stale)
    assert link.conn.mav.seq == seq and vehicle.recv("SET_ATTITUDE_TARGET", timeout=0.3) is None
    link.send_rates(1004, (0.2, 0.0, 0.0), 0.4, before_write=lambda: None)
    got = vehicle.recv("SET_ATTITUDE_TARGET")
    assert got.time_boot_ms == 1004 and got.get_seq() == seq and link.conn.mav.seq == (seq + 1) % 256


def test_unanswered_command_is_retried_with_confirmation_then_times_out(pair):
    link, vehicle, _ = pair
    pump(link, lambda got: got)
    tr = link.arm(True)
    confirmations = []
    end = time.monotonic() + GUARD
    while not tr.done and time.monotonic() < end:
        link.service()
        link.receive()
        m = vehicle.conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.01)
        if m is not None:
            confirmations.append(m.confirmation)
    assert confirmations == [0, 1, 2, 3]
    assert tr.result_name == "NO ACK" and not tr.accepted
    assert link.counters.command_retries == 3


def test_temporarily_rejected_is_retried_and_in_progress_waits(pair):
    link, vehicle, _ = pair
    pump(link, lambda got: got)
    tr = link.do_set_mode(6, label="OFFBOARD")
    answers = iter([mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_IN_PROGRESS,
                    mavlink.MAV_RESULT_ACCEPTED])
    seen = []
    end = time.monotonic() + GUARD
    pending_answer = None
    while not tr.done and time.monotonic() < end:
        link.service()
        link.receive()
        m = vehicle.conn.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.01)
        if m is not None:
            seen.append(m.confirmation)
            result = next(answers)
            vehicle.conn.mav.command_ack_send(m.command, result, 0, 0, 1, 191)
            if result == mavlink.MAV_RESULT_IN_PROGRESS:
                pending_answer = m.command
        elif pending_answer is not None:
            vehicle.conn.mav.command_ack_send(pending_answer, next(answers), 0, 0, 1, 191)
            pending_answer = None
    assert tr.accepted
    assert tr.history == ["TEMPORARILY_REJECTED", "IN_PROGRESS", "ACCEPTED"]
    assert seen == [0, 1]  # one resend after the rejection, none while in progress


def test_denied_is_final(pair):
    link, vehicle, _ = pair
    pump(link, lambda got: got)
    tr = link.arm(True)
    m = vehicle.recv("COMMAND_LONG")
    vehicle.conn.mav.command_ack_send(m.command, mavlink.MAV_RESULT_DENIED, 0, 0, 1, 191)
    pump(link, lambda got: tr.done)
    assert tr.result_name == "DENIED"


def test_ack_addressed_to_someone_else_is_ignored(pair):
    link, vehicle, _ = pair
    pump(link, lambda got: got)
    tr = link.arm(True)
    m = vehicle.recv("COMMAND_LONG")
    vehicle.conn.mav.command_ack_send(m.command, mavlink.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    vehicle.conn.mav.command_ack_send(m.command, mavlink.MAV_RESULT_DENIED, 0, 0, 1, 191)
    pump(link, lambda got: tr.done)
    assert tr.result_name == "DENIED"
    assert link.counters.rx_foreign >= 1


def test_foreign_echo_and_garbage_are_counted_and_dropped(pair):
    link, vehicle, port = pair
    pump(link, lambda got: got)
    other = Vehicle(port, sysid=2, compid=1)
    echo = Vehicle(port, sysid=1, compid=191)
    try:
        other.conn.mav.attitude_send(1, 0.5, 0, 0, 0, 0, 0)
        echo.conn.mav.attitude_send(1, 0.5, 0, 0, 0, 0, 0)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.sendto(b"\xfd\x09\x00\x00\x00\x01\x01\x1e\x00\x00garbage-with-bad-crc", ("127.0.0.1", port))
        raw.sendto(bytes(range(256)), ("127.0.0.1", port))
        raw.close()
        vehicle.conn.mav.attitude_send(2, 0.1, 0.2, 0.3, 0, 0, 0)
        got = pump(link, lambda got: any(m.get_type() == "ATTITUDE" for m in got))
    finally:
        other.close()
        echo.close()
    att = [m for m in got if m.get_type() == "ATTITUDE"]
    assert len(att) == 1 and att[0].roll == pytest.approx(0.1)
    c = link.counters
    assert c.rx_foreign >= 1 and c.rx_echo >= 1 and c.rx_bad >= 1


def test_signing_drops_unsigned_frames(tmp_path):
    key = bytes(range(32))
    port = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}", LinkIds(), signing_key=key)
    notices: list[str] = []
    link.on_notice = notices.append
    link.open()
    plain, signed = Vehicle(port), Vehicle(port, key=key)
    try:
        plain.conn.mav.attitude_send(1, 0.5, 0, 0, 0, 0, 0)
        plain.conn.mav.attitude_send(1, 0.5, 0, 0, 0, 0, 0)
        signed.conn.mav.attitude_send(2, 0.1, 0, 0, 0, 0, 0)
        got = pump(link, lambda got: any(m.get_type() == "ATTITUDE" for m in got))
        assert [m.roll for m in got if m.get_type() == "ATTITUDE"] == [pytest.approx(0.1)]
        assert link.counters.rx_bad_signature >= 1
        assert len(notices) == 1 and "unsigned" in notices[0] and "refused by signing" in notices[0]
        link.heartbeat(force=True)
        hb = signed.recv("HEARTBEAT")
        assert hb.get_signed()
    finally:
        link.close()
        plain.close()
        signed.close()


def test_signing_key_file(tmp_path):
    good = tmp_path / "key.hex"
    good.write_text("ab" * 32 + "\n")
    good.chmod(0o600)
    assert read_signing_key(good) == bytes([0xAB]) * 32
    bad = tmp_path / "bad.hex"
    bad.write_text("xyz")
    bad.chmod(0o600)
    with pytest.raises(ConfigError, match="64 hexadecimal"):
        read_signing_key(bad)
    with pytest.raises(ConfigError, match="no such file"):
        read_signing_key(tmp_path / "missing")
    readable = tmp_path / "readable.hex"
    readable.write_text("ab" * 32 + "\n")
    readable.chmod(0o644)
    with pytest.raises(ConfigError, match="permissions 0644 are too open"):
        read_signing_key(readable)


def test_tlog_is_readable_by_pymavlink(tmp_path):
    port = free_udp_port()
    tlog = tmp_path / "f.tlog"
    link = MavLink(f"udpin:127.0.0.1:{port}", LinkIds(), tlog=tlog)
    link.open()
    vehicle = Vehicle(port)
    try:
        vehicle.heartbeat()
        pump(link, lambda got: got)
        link.heartbeat(force=True)
        link.send_rates(10, (0.1, 0.2, 0.3), 0.4)
    finally:
        link.close()
        vehicle.close()
    reader = mavutil.mavlink_connection(str(tlog))
    kinds = []
    while (m := reader.recv_match()) is not None:
        kinds.append(m.get_type())
    assert kinds == ["HEARTBEAT", "HEARTBEAT", "SET_ATTITUDE_TARGET"]


def test_busy_port_is_a_link_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        with pytest.raises(LinkError, match="busy"):
            MavLink(f"udpin:127.0.0.1:{port}", LinkIds()).open()


def test_px4_mode_names():
    assert px4_mode_name(6 << 16) == "OFFBOARD"
    assert px4_mode_name((4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert px4_mode_name((4 << 16) | (6 << 24)) == "AUTO.LAND"


def test_fast_path_agrees_with_pymavlink_and_rejects_bad_crc(pair):
    link, vehicle, port = pair
    pump(link, lambda got: got)
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    good = bytes(enc.attitude_encode(7, 0.25, -0.5, 3.0, 0.1, 0.2, 0.3).pack(enc))
    bad = bytearray(bytes(enc.attitude_encode(8, 0.75, 0, 0, 0, 0, 0).pack(enc)))
    bad[14] ^= 0x10  # a flipped payload bit: CRC mismatch
    two = bytes(enc.system_time_encode(1, 9).pack(enc)) + bytes(enc.attitude_encode(9, 0.5, 0, 0, 0, 0, 0).pack(enc))
    bad_before = link.counters.rx_bad
    for datagram in (good, bytes(bad), two):  # from the vehicle's address (the pinned one)
        vehicle.conn.port.sendto(datagram, ("127.0.0.1", port))
    got = pump(link, lambda got: sum(m.get_type() == "ATTITUDE" for m in got) >= 2)
    att = [m for m in got if m.get_type() == "ATTITUDE"]
    assert [(m.time_boot_ms, m.roll) for m in att] == [(7, 0.25), (9, 0.5)]
    assert att[0].pitch == pytest.approx(-0.5) and att[0].yaw == pytest.approx(3.0)
    assert any(m.get_type() == "SYSTEM_TIME" and m.time_boot_ms == 9 for m in got)
    assert link.counters.rx_bad == bad_before + 1


# --------------------------------------------------------------------------- address pinning (issue 9)


def test_the_vehicle_is_pinned_to_its_first_address_and_a_second_is_foreign(pair):
    """A second sender claiming 1/1 (a spoofer, a second simulator) is counted, said once, never believed."""
    link, vehicle, port = pair
    notices: list[str] = []
    link.on_notice = notices.append
    pump(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
    assert link.vehicle_address is not None
    spoofer = Vehicle(port)  # same ids, another UDP address
    try:
        for _ in range(3):  # "disarmed, AUTO.LAND" from the spoofer
            spoofer.conn.mav.heartbeat_send(2, 12, 1, (4 << 16) | (6 << 24), 4)
            spoofer.conn.mav.attitude_send(5, 0.7, 0, 0, 0, 0, 0)
        vehicle.conn.mav.attitude_send(6, 0.1, 0, 0, 0, 0, 0)
        got = pump(link, lambda got: any(m.get_type() == "ATTITUDE" for m in got))
        assert [m.roll for m in got if m.get_type() == "ATTITUDE"] == [pytest.approx(0.1)]
        assert not any(m.get_type() == "HEARTBEAT" for m in got)
        assert link.counters.rx_foreign_address == 6
        assert len(notices) == 1 and "counted as foreign" in notices[0]
        # what we send goes to the pinned vehicle only
        link.heartbeat(force=True)
        assert vehicle.recv("HEARTBEAT", timeout=5) is not None
        assert spoofer.recv("HEARTBEAT", timeout=0.5) is None
    finally:
        spoofer.close()


def test_nothing_is_sent_before_the_vehicle_is_heard():
    port = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}", LinkIds())
    link.open()
    try:
        link.heartbeat(force=True)
        assert link.counters.tx_messages == 1 and link.vehicle_address is None
    finally:
        link.close()


def raw_frame(msg_id: int, payload: bytes, crc_extra: int, sysid: int = 1, compid: int = 1) -> bytes:
    """A MAVLink 2 frame of any message id, encoded by hand (pymavlink's dialect may lack it)."""
    header = bytes((0xFD, len(payload), 0, 0, 0, sysid, compid, msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16))
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes((crc_extra,)))
    return header + payload + struct.pack("<H", crc.crc)


def test_px4_events_are_decoded_and_unknown_ids_counted_apart_from_foreign(pair):
    from companion.runtime.autopilots.px4 import Px4, px4_event_id

    link, vehicle, port = pair
    events = []
    link.on_event = events.append
    pump(link, lambda got: got)
    takeoff = px4_event_id("commander_takeoff_detected")
    payload = struct.pack("<IIHBBB40s", takeoff, 12_345, 7, 0, 0, 0x66, bytes(40)).rstrip(b"\x00")
    sender = vehicle.conn.port.getsockname()  # the pinned address is the vehicle's
    assert link.vehicle_address == ("127.0.0.1", sender[1])
    vehicle.conn.port.sendto(raw_frame(410, payload, 160), ("127.0.0.1", port))
    vehicle.conn.port.sendto(raw_frame(411, struct.pack("<HB", 7, 0), 106), ("127.0.0.1", port))
    vehicle.conn.port.sendto(raw_frame(436, bytes(9), 0), ("127.0.0.1", port))
    bad = bytearray(raw_frame(410, payload, 160))
    bad[-1] ^= 0xFF  # a wrong CRC: counted, not decoded
    vehicle.conn.port.sendto(bytes(bad), ("127.0.0.1", port))
    vehicle.conn.mav.attitude_send(9, 0.1, 0, 0, 0, 0, 0)
    pump(link, lambda got: any(m.get_type() == "ATTITUDE" for m in got))
    assert len(events) == 1 and events[0].event_id == takeoff and events[0].time_boot_ms == 12_345
    assert Px4().event_text(takeoff) == "Takeoff detected"
    c = link.counters
    assert c.unknown_ids == {410: 2, 411: 1, 436: 1} and c.rx_unknown == 4 and c.rx_foreign == 0
    assert c.as_dict()["unknown_ids"] == {"410": 2, "411": 1, "436": 1}


# --------------------------------------------------------------------------- connection strings (issue 8)


@pytest.mark.parametrize(("text", "kind", "where"), [
    ("udpin:0.0.0.0:14540", "udpin", ("0.0.0.0", 14540)),
    ("udp:127.0.0.1:14540", "udpin", ("127.0.0.1", 14540)),
    ("udpout:10.0.0.2:14550", "udpout", ("10.0.0.2", 14550)),
    ("tcp:127.0.0.1:5760", "tcp", ("127.0.0.1", 5760)),
    ("tcpin:0.0.0.0:5760", "tcpin", ("0.0.0.0", 5760)),
    ("/dev/ttyAMA0,921600", "serial", ("/dev/ttyAMA0", 921600)),
    ("serial:/dev/ttyUSB0:57600", "serial", ("/dev/ttyUSB0", 57600)),
    ("/dev/ttyACM0", "serial", ("/dev/ttyACM0", 57600)),
])
def test_connect_strings_in_pymavlink_forms(text, kind, where):
    from companion.runtime.connection import parse_connect

    ep = parse_connect(text)
    assert ep.kind == kind
    assert ((ep.device, ep.baud) if kind == "serial" else (ep.host, ep.port)) == where


@pytest.mark.parametrize("text", ["bogus", "udpin:14540", "tcp:host:port", "serial:/dev/ttyUSB0",
                                  "/dev/ttyAMA0,fast", "udpout:127.0.0.1:70000"])
def test_malformed_connect_strings_say_what_was_expected(text):
    from companion.runtime.connection import parse_connect

    with pytest.raises(ConfigError, match="expected udpin:HOST:PORT") as err:
        parse_connect(text)
    assert str(err.value).startswith("--connect: ")


def test_refused_tcp_connection_is_one_clear_link_error(capfd):
    port = free_udp_port()  # nothing listens on TCP there either
    with pytest.raises(LinkError, match="refused: nothing listens there"):
        MavLink(f"tcp:127.0.0.1:{port}", LinkIds()).open()
    assert "sleeping" not in capfd.readouterr().out


def test_missing_serial_device_is_a_link_error():
    with pytest.raises(LinkError, match="cannot open serial device /nonexistent/tty"):
        MavLink("/nonexistent/tty,921600", LinkIds()).open()


def test_serial_link_over_a_pseudo_terminal():
    """pyserial opens the pty's device at 921600 baud; frames go both ways (one peer: no address)."""
    master, slave = os.openpty()
    link = MavLink(f"{os.ttyname(slave)},921600", LinkIds())
    try:
        link.open()
        enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        os.write(master, enc.heartbeat_encode(2, 12, 1, 6 << 16, 4).pack(enc))
        got = pump(link, lambda got: any(m.get_type() == "HEARTBEAT" for m in got))
        assert got[0].autopilot == 12
        link.heartbeat(force=True)
        parser = mavlink.MAVLink(None)
        end = time.monotonic() + GUARD
        m = None
        while m is None and time.monotonic() < end:
            m = parser.parse_char(os.read(master, 280))
        assert m is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 191
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_a_byte_stream_is_decoded_whole_across_reads_cut_anywhere():
    """Serial: the fast path takes the leading hot frames of what a read returns, pymavlink the rest
    (other messages, garbage, a frame cut short until its bytes come), in order, every frame once."""
    import tty

    master, slave = os.openpty()
    tty.setraw(slave)
    link = MavLink(f"{os.ttyname(slave)},921600", LinkIds())
    try:
        link.open()
        enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        frames = [enc.attitude_encode(4, 0.1, 0, 0, 0, 0, 0).pack(enc),
                  enc.statustext_encode(6, b"hello").pack(enc),
                  enc.attitude_encode(8, 0.2, 0, 0, 0, 0, 0).pack(enc),
                  b"\x00garbage",
                  enc.local_position_ned_encode(8, 0, 0, -2.0, 0, 0, 0).pack(enc),
                  enc.system_time_encode(0, 8).pack(enc),
                  enc.attitude_encode(12, 0.3, 0, 0, 0, 0, 0).pack(enc)]
        stream = b"".join(frames)
        got: list = []
        for cut in (5, 40, 41, 77, len(stream) - 3, len(stream)):  # write the stream in pieces
            os.write(master, stream[:cut])
            stream = stream[cut:]
            time.sleep(0.01)
            link.wait_readable(0.1)
            got += link.receive()
        end = time.monotonic() + GUARD
        while len(got) < 6 and time.monotonic() < end:
            link.wait_readable(0.05)
            got += link.receive()
    finally:
        link.close()
        os.close(master)
        os.close(slave)
    kinds = [m.get_type() for m in got]
    assert kinds == ["ATTITUDE", "STATUSTEXT", "ATTITUDE", "LOCAL_POSITION_NED", "SYSTEM_TIME", "ATTITUDE"]
    assert [m.roll for m in got if m.get_type() == "ATTITUDE"] == [pytest.approx(0.1), pytest.approx(0.2),
                                                                   pytest.approx(0.3)]
    assert link.counters.rx_messages == 6 and link.counters.rx_bad >= 1


def test_incoming_samples_are_measured_for_a_bench_check(pair):
    """The start-up step a preflight shows: ATTITUDE's rate, gaps and delay jitter, from real datagrams."""
    import threading

    from companion.runtime.session import Session
    from companion.runtime.startup import PASS, WARN, measure_incoming
    from companion.runtime.telemetry import Telemetry

    link, vehicle, _ = pair
    session = Session(link, Telemetry())
    stop = threading.Event()

    def stream() -> None:  # 100 Hz on the vehicle's clock
        t0 = time.monotonic()
        k = 0
        while not stop.is_set():
            k += 1
            vehicle.conn.mav.attitude_send(10 * k, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            time.sleep(max(0.0, t0 + 0.01 * k - time.monotonic()))

    sender = threading.Thread(target=stream, daemon=True)
    sender.start()
    try:
        ok = measure_incoming(session, 100.0, span=1.0)
        slow = measure_incoming(session, 250.0, span=0.5)
    finally:
        stop.set()
        sender.join(5)
    assert ok.status == PASS and "ATTITUDE at 100.0 Hz (asked 100)" in ok.detail and "jitter p99" in ok.detail
    assert slow.status == WARN and "(asked 250)" in slow.detail


@pytest.mark.parametrize("vehicle_key, words", [(None, "the vehicle does not sign its frames"),
                                                (bytes([7]) * 32, "the vehicle signs with another key")])
def test_a_companion_with_a_key_says_why_it_hears_no_vehicle(vehicle_key, words):
    """Issue 8: with --signing-key facing a vehicle that does not sign (or signs otherwise), not only
    "no vehicle heartbeat": the frames signing refused, counted, and what that means."""
    import threading

    from companion.runtime.session import Session
    from companion.runtime.startup import FAIL, await_heartbeat
    from companion.runtime.telemetry import Telemetry

    port = free_udp_port()
    link = MavLink(f"udpin:127.0.0.1:{port}", LinkIds(), signing_key=bytes(range(32)))
    link.open()
    vehicle = Vehicle(port, key=vehicle_key)
    stop = threading.Event()

    def beat() -> None:
        while not stop.is_set():
            vehicle.heartbeat()
            time.sleep(0.05)

    sender = threading.Thread(target=beat, daemon=True)
    sender.start()
    try:
        check = await_heartbeat(Session(link, Telemetry()), link.url, 0.5)
    finally:
        stop.set()
        sender.join(5)
        link.close()
        vehicle.close()
    assert check.status == FAIL and check.detail.startswith("no vehicle heartbeat on ")
    assert "frames refused by signing" in check.detail and words in check.detail


class _Capture:
    """A pymavlink connection's file that keeps what is written."""

    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.frames.append(bytes(buf))


def _capturing_link(ids: LinkIds, frames_on_wire: bool, key: bytes | None = None) -> tuple[MavLink, _Capture]:
    link = MavLink("udpin:127.0.0.1:0", ids)
    link.frames_on_wire = frames_on_wire
    capture = _Capture()

    class Conn:
        mav = mavlink.MAVLink(capture, srcSystem=ids.system_id, srcComponent=ids.component_id)

    link.conn = Conn()
    if key is not None:
        link.conn.mav.signing.secret_key = key
        link.conn.mav.signing.sign_outgoing = True
        link.conn.mav.signing.timestamp = 1234
    return link, capture


@pytest.mark.parametrize("signed", [False, True])
def test_setpoints_encoded_without_pymavlink_are_its_bytes(signed):
    """The setpoints' own encoder gives pymavlink's frames (sequence numbers wrapping, trailing zeros
    trimmed, nan and inf); a signing link encodes them through pymavlink, signed."""
    ids = LinkIds(system_id=7, component_id=191, vehicle_system_id=3, vehicle_component_id=1)
    key = bytes(range(32)) if signed else None
    fast, got = _capturing_link(ids, True, key)
    ref, want = _capturing_link(ids, False, key)
    for link in (fast, ref):
        link.conn.mav.seq = 250
    cases = [(0, (0.0, 0.0, 0.0), 0.0), (4, (0.25, -1.5, 3.0), 0.62),
             (2**33 + 5, (float("nan"), float("inf"), -0.0), 1.0)]
    for k in range(4):
        for ms, rates, thrust in cases:
            for link in (fast, ref):
                link.send_rates(ms + k, rates, thrust)
                link.send_motors((ms + k) * 1000, (0.1 * k, 0.0, 0.5, 1.0), k % 2 == 0, k < 2)
    assert got.frames == want.frames and len(got.frames) == 24
    assert fast.conn.mav.seq == ref.conn.mav.seq == (250 + 24) % 256
    assert fast.counters.tx_messages == 24 and fast.conn.mav.total_bytes_sent == ref.conn.mav.total_bytes_sent
    assert all(bool(f[2] & 1) == signed for f in got.frames)   # MAVLINK_IFLAG_SIGNED
