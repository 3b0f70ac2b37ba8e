"""The serial link budget (companion.runtime.bandwidth): frame sizes, capacity, fit, and the warning."""

from __future__ import annotations

import socket

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink

from companion.runtime.bandwidth import (
    SIGNATURE_BYTES,
    companion_link_budget,
    companion_streams,
    frame_length,
    line_capacity,
    link_budget,
)
from companion.runtime.link import LinkIds, MavLink

KEY = bytes(range(32))


def test_8n1_is_ten_bits_a_byte():
    assert line_capacity(921_600) == 92_160.0
    assert line_capacity(57_600) == 5_760.0
    with pytest.raises(ValueError):
        line_capacity(0)


def test_frame_lengths_are_mavlink2_header_payload_and_checksum():
    # 10 + payload + 2: ATTITUDE 28, SYSTEM_TIME 12, EXTENDED_SYS_STATE 2, HEARTBEAT 9 payload bytes
    assert frame_length("ATTITUDE") == 40 and frame_length("LOCAL_POSITION_NED") == 40
    assert frame_length("SYSTEM_TIME") == 24 and frame_length("EXTENDED_SYS_STATE") == 14
    assert frame_length("HEARTBEAT") == 21
    # SET_ATTITUDE_TARGET: 39 payload bytes, its thrust_body extension (never filled) trimmed
    assert frame_length("SET_ATTITUDE_TARGET") == 51
    assert frame_length("HIL_ACTUATOR_CONTROLS") == 93


def test_a_signature_adds_13_bytes_as_pymavlink_signs():
    signer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = KEY
    signer.signing.sign_outgoing = True
    signer.signing.link_id = 0
    signer.signing.timestamp = 1
    signed = mavlink.MAVLink_attitude_message(0x01010101, 1.2345, 1.2345, 1.2345, 1.2345, 1.2345, 1.2345).pack(signer)
    assert SIGNATURE_BYTES == 13
    assert len(signed) == frame_length("ATTITUDE", signed=True) == frame_length("ATTITUDE") + 13


@pytest.mark.parametrize("signed", [False, True])
def test_what_the_companion_really_sends_is_within_the_budgeted_lengths(signed):
    """The companion's own link encodes over a real UDP socket; the datagrams are no longer than budgeted."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(5.0)
    link = MavLink(f"udpout:127.0.0.1:{rx.getsockname()[1]}", LinkIds(), signing_key=KEY if signed else None)
    link.open()
    try:
        sizes = {}
        link.send_rates(123456, (0.11, -0.22, 0.33), 0.372)
        sizes["SET_ATTITUDE_TARGET"] = len(rx.recv(2048))
        link.send_motors(123456000, (0.41, 0.42, 0.43, 0.44), True, True)
        sizes["HIL_ACTUATOR_CONTROLS"] = len(rx.recv(2048))
        link.heartbeat(force=True)
        sizes["HEARTBEAT"] = len(rx.recv(2048))
    finally:
        link.close()
        rx.close()
    for name, size in sizes.items():
        assert size <= frame_length(name, signed), name
    assert sizes["SET_ATTITUDE_TARGET"] == frame_length("SET_ATTITUDE_TARGET", signed)  # every filled byte counts
    assert sizes["HIL_ACTUATOR_CONTROLS"] == frame_length("HIL_ACTUATOR_CONTROLS", signed)


def test_the_figures_of_the_issue_at_250_hz_and_921600_baud():
    budget = companion_link_budget(921_600, 250.0, "rates")
    down, up = budget.directions
    assert budget.capacity == pytest.approx(92_160.0)
    assert down.period_bytes == pytest.approx(118 + (21 + 43) / 250)     # one tick, status averaged in
    assert down.bytes_per_s == pytest.approx(30e3, rel=0.02)             # "a 250 Hz tick ≈ 30 kB/s"
    assert up.bytes_per_s == pytest.approx(13e3, rel=0.02)               # "setpoints ≈ 13 kB/s"
    assert budget.warnings == ()
    assert down.burst_s == pytest.approx(118 / 92_160, rel=0.01)         # 1.28 ms of the 4 ms period
    assert "92.2 kB/s each way" in budget.table()


def test_a_slow_line_warns_with_a_rate_and_a_baud_rate_that_fit():
    budget = companion_link_budget(57_600, 250.0, "rates")
    assert len(budget.warnings) == 1
    text = budget.warnings[0]
    assert text.startswith("serial 57600 baud carries 5.8 kB/s each way (8N1); at 250 Hz vehicle -> companion "
                           "needs 29.6 kB/s (513 % of it")
    assert "--rate 31.25 (or slower) fits 57600 baud" in text and "460800 baud or more fits 250 Hz" in text
    assert budget.fastest_rate_hz == 31.25
    assert companion_link_budget(57_600, 31.25, "rates").warnings == ()
    assert companion_link_budget(57_600, 40.0, "rates").warnings != ()
    assert companion_link_budget(460_800, 250.0, "rates").warnings == ()
    assert companion_link_budget(230_400, 250.0, "rates").warnings != ()


def test_motors_and_signing_cost_more_and_1_khz_needs_a_faster_line():
    plain = companion_link_budget(921_600, 250.0, "rates")
    heavy = companion_link_budget(921_600, 250.0, "motors", signed=True)
    assert heavy.directions[1].bytes_per_s == pytest.approx(250 * 106 + 34)
    assert heavy.directions[0].bytes_per_s == pytest.approx(plain.directions[0].bytes_per_s + 13 * (4 * 250 + 2))
    assert companion_link_budget(921_600, 1000.0, "motors", signed=True).warnings != ()


def test_a_real_autopilot_without_the_simulators_tick_needs_less():
    down, _ = companion_streams(250.0, "rates", "altitude", tick=False)
    assert set(down) == {"ATTITUDE", "ALTITUDE", "HEARTBEAT", "SYS_STATUS"}
    sim = companion_link_budget(115_200, 100.0, "rates")
    px4 = companion_link_budget(115_200, 100.0, "rates", tick=False)
    assert sim.warnings and not px4.warnings


@given(st.sampled_from([57_600, 115_200, 230_400, 460_800, 921_600]), st.floats(1.0, 1000.0),
       st.floats(1.0, 1000.0))
def test_more_rate_never_fits_better(baud, r1, r2):
    lo, hi = sorted((r1, r2))
    d_lo, u_lo = companion_streams(lo, "rates")
    d_hi, u_hi = companion_streams(hi, "rates")
    a = link_budget(baud, d_lo, u_lo, 1.0 / lo)
    b = link_budget(baud, d_hi, u_hi, 1.0 / hi)
    assert all(x.utilisation <= y.utilisation + 1e-12 for x, y in zip(a.directions, b.directions, strict=True))
    assert len(a.warnings) <= len(b.warnings)
