"""The offboard sequence and the autopilot dialect in process: a scripted link, an injected clock."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from companion.runtime import EXIT_MODE
from companion.runtime.autopilots import autopilot_label, dialect_for_heartbeat, dialect_named
from companion.runtime.autopilots.px4 import Px4
from companion.runtime.link import CommandTransaction
from companion.runtime.measurements import MeasurementTracker
from companion.runtime.outcome import FlightAbort, RunSettings
from companion.runtime.phases import ScenarioPhase
from companion.runtime.sequence import AIRBORNE, LANDING, WAIT_ARM, WAIT_CONTROL, WAIT_LAND, FlightSequence
from companion.runtime.startup import FAIL, PASS, WARN, check_signing, identify_autopilot, sample_rate_check
from companion.runtime.telemetry import Telemetry
from companion.scenario import load_scenario

OFFBOARD = 6 << 16
LAND = (4 << 16) | (6 << 24)


class ScriptedLink:
    """Records COMMAND_LONGs; the test acknowledges them by hand."""

    signing_key = None

    def __init__(self) -> None:
        self.sent: list[CommandTransaction] = []

    def command(self, command: int, params: tuple[float, ...] = (), label: str = "") -> CommandTransaction:
        p = tuple(float(x) for x in params) + (0.0,) * (7 - len(params))
        tr = CommandTransaction(command, p[:7], label)  # type: ignore[arg-type]
        self.sent.append(tr)
        return tr

    def do_set_mode(self, main: float, sub: float = 0.0, label: str = "") -> CommandTransaction:
        return self.command(176, (1, main, sub), label)

    def arm(self, arm: bool = True, force: bool = False) -> CommandTransaction:
        return self.command(400, (1.0 if arm else 0.0,), "ARM" if arm else "DISARM")


class ScriptedSession:
    def __init__(self) -> None:
        self.link = ScriptedLink()
        self.tel = Telemetry(dialect=Px4())
        self.stop_requests = 0


def ack(tr: CommandTransaction, when: float, result: int = 0) -> None:
    tr.result, tr.acked_at = result, when


def heartbeat(tel: Telemetry, custom_mode: int, armed: bool, when: float) -> None:
    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    tel.ingest(enc.heartbeat_encode(2, 12, 1 | (128 if armed else 0), custom_mode, 4), when)


class HoverPhase:
    """A phase in the slot before the scenario: hold 1 m above the ground for 2 s."""

    name = "identify"

    def __init__(self) -> None:
        self.t0 = None

    def title(self) -> str:
        return "hover (2 s)"

    def start(self, t, yaw0, z0):
        self.t0, self.z0 = t, z0

    def command(self, t):
        return (0.0, 0.0, 0.0, self.z0 - 1.0)

    def finished(self, t):
        return t - self.t0 >= 2.0


def make_sequence(phases, arm=True):
    session = ScriptedSession()
    meas = MeasurementTracker(0.004, 0.004, vehicle_clock=True)
    meas.last_att, meas.last_z = (0.0, 0.0, 0.5), -0.1
    notes: list[str] = []
    seq = FlightSequence(session, Px4(), RunSettings(arm=arm, preflight_time=0.5), phases, meas,  # type: ignore[arg-type]
                         notes.append)
    return session, seq, notes


def test_px4_dialect_modes_and_commands():
    px4 = dialect_named("px4")
    assert px4.mode_name(OFFBOARD) == "OFFBOARD" and px4.in_control(OFFBOARD)
    assert px4.mode_name(LAND) == "AUTO.LAND" and not px4.in_control(LAND)
    link = ScriptedLink()
    for request, p in ((px4.request_control, (1, 6, 0)), (px4.request_hold, (1, 4, 3)),
                       (px4.request_land, (1, 4, 6))):
        tr = request(link)  # type: ignore[arg-type]
        assert tr.command == 176 and tr.params[:3] == p
    assert px4.land_fallback(link, tr).command == 21  # type: ignore[arg-type]
    assert isinstance(dialect_for_heartbeat(12), Px4) and dialect_for_heartbeat(99) is None
    assert autopilot_label(3) == "ARDUPILOTMEGA (3)"


def test_identify_autopilot_from_the_heartbeat_or_the_flag():
    session = ScriptedSession()
    session.tel.dialect = None
    heartbeat(session.tel, OFFBOARD, False, 1.0)
    check, dialect = identify_autopilot(session, "auto")  # type: ignore[arg-type]
    assert check.status == PASS and isinstance(dialect, Px4) and session.tel.mode_name == "OFFBOARD"
    session.tel.autopilot = 0  # GENERIC: not an autopilot we speak
    check, dialect = identify_autopilot(session, "auto")  # type: ignore[arg-type]
    assert check.status == FAIL and dialect is None and "GENERIC (0)" in check.detail
    check, dialect = identify_autopilot(session, "px4")  # type: ignore[arg-type]
    assert check.status == WARN and isinstance(dialect, Px4)


def test_signing_and_sample_rate_lines():
    session = ScriptedSession()
    assert check_signing(session).status == WARN  # type: ignore[arg-type]
    session.tel.signed = True
    assert check_signing(session).status == FAIL  # type: ignore[arg-type]
    assert sample_rate_check("ATTITUDE", 125, 0.5, 250.0).status == PASS
    low = sample_rate_check("ATTITUDE", 50, 0.5, 250.0)
    assert low.status == WARN and "100.0 Hz, asked for 250 Hz" in low.detail


def test_a_phase_in_the_slot_flies_between_arming_and_the_scenario():
    scenario = ScenarioPhase(load_scenario(None), 3.0)
    extra = HoverPhase()
    session, seq, notes = make_sequence([extra, scenario])
    link, tel = session.link, session.tel
    seq.advance(0.0)
    assert seq.log_phase() == "preflight" and seq.command(0.0, (1, 2, 3, 4)) == (1, 2, 3, 4)
    seq.advance(0.5)
    assert seq.state == WAIT_CONTROL and link.sent[-1].label == "OFFBOARD"
    ack(link.sent[-1], 10.0)
    seq.advance(0.6)
    assert seq.state == WAIT_ARM and link.sent[-1].label == "ARM"
    ack(link.sent[-1], 10.1)
    seq.advance(0.7)
    assert seq.state == AIRBORNE and seq.log_phase() == "identify" and seq.flying
    assert seq.command(1.0, (0, 0, 0, 0)) == (0.0, 0.0, 0.0, pytest.approx(-1.1))
    heartbeat(tel, OFFBOARD, True, 10.2)
    seq.advance(2.7)   # the hover phase is over: the scenario starts, with the heading and z at arming
    assert seq.log_phase() == "scenario" and scenario.t0 == 2.7 and scenario.z0 == -0.1 and scenario.yaw0 == 0.5
    assert any("flying the scenario (3 s)" in n for n in notes)
    seq.advance(5.7)
    assert seq.state == WAIT_LAND and link.sent[-1].label == "AUTO.LAND" and seq.t_land == 5.7
    assert seq.command(9.0, (0, 0, 0, 0)) == scenario.command(5.7)  # frozen at the land request
    ack(link.sent[-1], 10.3, result=4)  # FAILED: PX4's other way to land
    seq.advance(5.8)
    assert link.sent[-1].command == 21
    ack(link.sent[-1], 10.4)
    seq.advance(5.9)
    assert seq.state == LANDING and seq.log_phase() == "land" and not seq.flying


def test_leaving_the_control_mode_in_flight_is_exit_4():
    session, seq, _ = make_sequence([ScenarioPhase(load_scenario(None), 3.0)])
    seq.advance(0.0)
    seq.advance(0.5)
    ack(session.link.sent[-1], 10.0)
    seq.advance(0.6)
    ack(session.link.sent[-1], 10.1)
    seq.advance(0.7)
    heartbeat(session.tel, (4 << 16) | (3 << 24), True, 10.5)  # a pilot switched to AUTO.LOITER
    with pytest.raises(FlightAbort) as stop:
        seq.advance(0.8)
    assert stop.value.code == EXIT_MODE and "left OFFBOARD (now AUTO.LOITER)" in stop.value.reason
