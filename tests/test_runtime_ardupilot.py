"""ArduPilot's dialect: modes, hold = LAND, the thrust parameters checked, refused or set (DESIGN §5).

The parameter protocol runs over real UDP against a scripted ArduPilot (pymavlink, in a thread).
"""

from __future__ import annotations

import importlib.util
import os
import threading
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

from companion.config import load_config
from companion.runtime.autopilots import dialect_for_heartbeat, dialect_named
from companion.runtime.autopilots.ardupilot import ArduPilot
from companion.runtime.link import LinkIds, MavLink
from companion.runtime.session import Session
from companion.runtime.startup import FAIL, PASS, check_params, identify_autopilot, open_link
from companion.runtime.telemetry import Telemetry


class ScriptedArduPilot(threading.Thread):
    """Heartbeats as ArduCopter (autopilot 3, GUIDED_NOGPS), PARAM_REQUEST_READ and PARAM_SET answered."""

    def __init__(self, port: int, params: dict[str, float], read_only: tuple[str, ...] = ()) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
        self.params = dict(params)
        self.read_only = read_only
        self.sets: list[tuple[str, float]] = []
        self.running = True

    def _value(self, name: str) -> None:
        self.conn.mav.param_value_send(name.encode(), self.params[name], 2, len(self.params), 0)

    def run(self) -> None:
        last = 0.0
        while self.running:
            if time.monotonic() - last > 0.2:
                last = time.monotonic()
                self.conn.mav.heartbeat_send(2, 3, 1, 20, 3)
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if m.get_type() == "PARAM_REQUEST_READ" and m.param_id in self.params:
                self._value(m.param_id)
            elif m.get_type() == "PARAM_SET" and m.param_id in self.params:
                self.sets.append((m.param_id, m.param_value))
                if m.param_id not in self.read_only:
                    self.params[m.param_id] = m.param_value
                self._value(m.param_id)

    def stop(self) -> None:
        self.running = False
        self.join(5)
        self.conn.close()


def connected(params, read_only=()):
    from test_runtime_link import free_udp_port

    port = free_udp_port()
    session = Session(MavLink(f"udpin:127.0.0.1:{port}", LinkIds()), Telemetry())
    assert open_link(session, "udpin").status == PASS
    vehicle = ScriptedArduPilot(port, params, read_only)
    vehicle.start()
    assert session.wait(lambda: session.tel.heartbeats > 0, 10)
    return session, vehicle


def test_ardupilot_modes_and_commands():
    ap = dialect_named("ardupilot")
    assert isinstance(dialect_for_heartbeat(3), ArduPilot)
    assert ap.mode_name(20) == "GUIDED_NOGPS" and ap.in_control(20) and not ap.in_control(4)
    assert ap.mode_name(9) == "LAND" and ap.hold_mode == "LAND" and ap.hover_param == "MOT_THST_HOVER"
    names = [r.name for r in ap.param_rules(load_config(None).controller, "rates")]
    assert names == ["GUID_OPTIONS", "GUID_TIMEOUT", "ATC_ANGLE_BOOST"]
    assert ap.param_rules(load_config(None).controller, "motors") == []


def test_climb_rate_thrust_and_a_long_guid_timeout_are_refused_with_the_parameter_named():
    session, vehicle = connected({"GUID_OPTIONS": 0.0, "GUID_TIMEOUT": 3.0, "ATC_ANGLE_BOOST": 1.0})
    try:
        check, dialect = identify_autopilot(session, "auto")
        assert check.status == PASS and isinstance(dialect, ArduPilot) and session.tel.mode_name == "GUIDED_NOGPS"
        checks = check_params(session, dialect.param_rules(load_config(None).controller, "rates"), set_params=False)
    finally:
        vehicle.stop()
        session.link.close()
    assert [c.status for c in checks] == [FAIL, FAIL, FAIL] and vehicle.sets == []
    assert "GUID_OPTIONS is 0, the flight needs bit 3 (8) set" in checks[0].detail
    assert "climb-rate demand" in checks[0].detail and "--set-params" in checks[0].detail
    assert "GUID_TIMEOUT is 3, the flight needs <= 1 s" in checks[1].detail
    assert "ATC_ANGLE_BOOST is 1" in checks[2].detail and "tilt_compensation" in checks[2].detail


def test_set_params_sets_what_the_flight_needs():
    session, vehicle = connected({"GUID_OPTIONS": 4.0, "GUID_TIMEOUT": 3.0, "ATC_ANGLE_BOOST": 1.0})
    try:
        dialect = ArduPilot()
        checks = check_params(session, dialect.param_rules(load_config(None).controller, "rates"), set_params=True)
    finally:
        vehicle.stop()
        session.link.close()
    assert [c.status for c in checks] == [PASS, PASS, PASS], [c.detail for c in checks]
    assert vehicle.params == {"GUID_OPTIONS": 12.0, "GUID_TIMEOUT": 1.0, "ATC_ANGLE_BOOST": 0.0}
    assert "GUID_OPTIONS set 4 -> 12" in checks[0].detail


def test_a_parameter_the_vehicle_will_not_take_is_a_fail():
    session, vehicle = connected({"GUID_OPTIONS": 8.0, "GUID_TIMEOUT": 3.0, "ATC_ANGLE_BOOST": 0.0},
                                 read_only=("GUID_TIMEOUT",))
    try:
        checks = check_params(session, ArduPilot().param_rules(load_config(None).controller, "rates"), True)
    finally:
        vehicle.stop()
        session.link.close()
    assert [c.status for c in checks] == [PASS, FAIL, PASS]
    assert "GUID_TIMEOUT could not be set to 1 (the vehicle answered 3)" in checks[1].detail


def test_an_unknown_autopilot_exits_1_naming_what_it_saw(tmp_path):
    """A heartbeat from a GENERIC (0) autopilot: --autopilot auto refuses with exit 1."""
    import subprocess
    import sys

    from companion.testing import ManagedProcess, free_udp_port

    port = free_udp_port()
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    comp = ManagedProcess([sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}"],
                          separate=True)
    try:
        give_up = time.monotonic() + 60
        while comp.poll() is None and time.monotonic() < give_up:
            vehicle.mav.heartbeat_send(2, 0, 1, 0, 3)
            time.sleep(0.1)
        _out, err = comp.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        err = ""
    finally:
        comp.kill()
        vehicle.close()
    assert comp.returncode == 1
    assert "autopilot GENERIC (0), which the companion does not speak" in err


ARDUPILOT_SIM = importlib.util.find_spec("sim_bridge.ardupilot") is not None


@pytest.mark.e2e
@pytest.mark.skipif(not ARDUPILOT_SIM, reason="sim-bridge has no ArduPilot personality in this checkout yet "
                                              "(sim_bridge.ardupilot, from the simproto branch)")
def test_ardupilot_personality_flies_with_set_params_lands_and_disarms_itself(tmp_path):
    import json
    import subprocess

    from companion.runtime.flight_log import log_paths, read_csv
    from companion.testing import ManagedProcess, free_udp_port
    from test_e2e_runtime import ENV, GUARD, companion_cmd, sim_cmd

    port = free_udp_port()
    truth, log = tmp_path / "truth.csv", tmp_path / "f.csv"
    sim = ManagedProcess(sim_cmd(port, truth, "--autopilot", "ardupilot"), separate=True)
    try:
        refused = subprocess.run(companion_cmd(port, "rates", tmp_path / "r.csv", "--duration", "2"), env=ENV,
                                 capture_output=True, text=True, timeout=GUARD)
        flown = subprocess.run(companion_cmd(port, "rates", log, "--duration", "4", "--set-params"), env=ENV,
                               capture_output=True, text=True, timeout=GUARD)
    finally:
        sim.stop()
    assert refused.returncode == 1 and "--set-params" in refused.stderr
    assert flown.returncode == 0, flown.stderr
    summary = json.loads(log_paths(log)[2].read_text())
    assert any("autopilot ArduPilot" in e or "ArduPilot, mode" in e for e in summary["events"])
    assert any("requesting LAND" in e for e in summary["events"])
    tr = read_csv(truth)
    assert tr["armed"][-1] == 0.0 and min(tr["z"]) < -1.5


@pytest.mark.e2e
@pytest.mark.skipif(not ARDUPILOT_SIM, reason="sim-bridge has no ArduPilot personality in this checkout yet "
                                              "(sim_bridge.ardupilot, from the simproto branch)")
def test_ardupilot_personality_over_tcp_like_the_sitl(tmp_path):
    """sim-bridge serves TCP as ArduPilot's SITL does (5760); --autopilot auto picks ArduPilot's flow."""
    import json
    import socket
    import subprocess
    import sys

    from companion.runtime.flight_log import log_paths, read_csv
    from companion.testing import ManagedProcess, free_tcp_port
    from test_e2e_runtime import ENV, GUARD

    port = free_tcp_port()
    truth, log = tmp_path / "truth.csv", tmp_path / "f.csv"
    sim = ManagedProcess([sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--autopilot", "ardupilot",
                          "--mavlink", f"tcpin:127.0.0.1:{port}", "--truth-log", str(truth)], separate=True)
    try:
        give_up = time.monotonic() + 60
        while time.monotonic() < give_up:  # the server is up once it accepts (then closes) a probe
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                time.sleep(0.1)
        flown = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--connect", f"tcp:127.0.0.1:{port}",
                                "--arm", "--output", "rates", "--log", str(log), "--quiet", "--duration", "4",
                                "--set-params"], env=ENV, capture_output=True, text=True, timeout=GUARD)
    finally:
        sim.stop()
    assert flown.returncode == 0, flown.stderr
    summary = json.loads(log_paths(log)[2].read_text())
    events = " | ".join(summary["events"])
    assert "ArduPilot, mode" in events and "GUIDED_NOGPS accepted" in events
    assert "altitude from GLOBAL_POSITION_INT" in events  # no LOCAL_POSITION_NED without GPS
    assert "hover thrust" in events and "MOT_THST_HOVER" in events
    tr = read_csv(truth)
    assert tr["armed"][-1] == 0.0 and min(tr["z"]) < -1.5
