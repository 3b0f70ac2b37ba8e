"""End to end: the sequence's fixes (issues 8, 9, 11) with the simulator and the companion as processes.

Short flights over UDP on loopback; the simulator's configuration is edited where a fault is needed.
Timeouts are guards against hangs, never assertions about speed.
"""

from __future__ import annotations

import json
import resource
import signal
import subprocess
import sys
import time

import pytest
import yaml

from companion.config import read_config_tree
from companion.runtime.flight_log import log_paths, read_csv
from companion.testing import ManagedProcess, free_udp_port
from test_e2e_runtime import ENV, GUARD, companion_cmd, sim_cmd, wait_for_scenario_time

pytestmark = pytest.mark.e2e


def sim_config(tmp_path, edit) -> str:
    tree = read_config_tree()
    edit(tree)
    path = tmp_path / "sim.yaml"
    path.write_text(yaml.safe_dump(tree), encoding="utf-8")
    return str(path)


def logged_rows(truth) -> int:
    return truth.read_text().count("\n") if truth.exists() else 0


def flight(tmp_path, output: str, *extra: str, sim_extra: tuple[str, ...] = (), preexec=None, linger: int = 0):
    """One flight; ``linger`` rows: let the simulator log that many more after the companion's exit (it
    is frozen in lockstep until its real-time fallback, and flushes its truth log every 250 rows)."""
    port = free_udp_port()
    truth, log = tmp_path / "truth.csv", tmp_path / "f.csv"
    sim = ManagedProcess(sim_cmd(port, truth, *sim_extra), separate=True)
    try:
        comp = subprocess.run(companion_cmd(port, output, log, *extra), env=ENV, capture_output=True, text=True,
                              timeout=GUARD, preexec_fn=preexec)
        wanted, deadline = logged_rows(truth) + linger, time.monotonic() + GUARD
        while linger and logged_rows(truth) < wanted and sim.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
    finally:
        sim.stop()
    summary = json.loads(log_paths(log)[2].read_text())
    return comp, summary, log, truth


def test_second_sigint_on_the_wall_clock_holds_and_exits_at_once(tmp_path):
    port = free_udp_port()
    truth, log = tmp_path / "truth.csv", tmp_path / "f.csv"
    cmd = sim_cmd(port, truth)
    cmd.remove("--lockstep")
    sim = ManagedProcess(cmd, separate=True)
    comp = ManagedProcess(companion_cmd(port, "rates", log, "--clock", "wall"), separate=True)
    try:
        wait_for_scenario_time(log, 3.0, comp)
        comp.send_signal(signal.SIGINT)
        time.sleep(0.8)   # a second request counts from 0.5 s after the first (issue 17 item 2)
        comp.send_signal(signal.SIGINT)
        _out, err = comp.communicate(timeout=30)
        time.sleep(0.5)
    finally:
        comp.kill()
        sim.stop()
    assert comp.returncode == 130, err
    assert "interrupted twice" in err
    summary = json.loads(log_paths(log)[2].read_text())
    assert any("hold (AUTO.LOITER) requested: ACCEPTED" in e for e in summary["events"])
    tr = read_csv(truth)
    assert tr["mode"][-1] == "AUTO.LOITER" and tr["armed"][-1] == 1.0  # held in the air, not landed


def test_motors_output_against_a_vehicle_without_motor_setpoints_is_refused_before_arming(tmp_path):
    """A scripted PX4 heartbeat with no SIM_MOTOR_SP parameter: refused at once, nothing armed."""
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port = free_udp_port()
    vehicle = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    comp = ManagedProcess([sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                           "--output", "motors", "--arm", "--clock", "wall"], separate=True)
    commands = []
    try:
        give_up = time.monotonic() + 60
        while comp.poll() is None and time.monotonic() < give_up:
            vehicle.mav.heartbeat_send(2, 12, 1, 6 << 16, 3)
            while (m := vehicle.recv_match(blocking=True, timeout=0.2)) is not None:
                if m.get_type() == "COMMAND_LONG":
                    commands.append(m.command)
        _out, err = comp.communicate(timeout=30)
    finally:
        comp.kill()
        vehicle.close()
    assert comp.returncode == 1
    assert "a real PX4/ArduPilot takes no motor setpoints; use --output rates" in err
    assert 400 not in commands and 176 not in commands  # neither armed nor switched to OFFBOARD


def test_a_log_cut_by_a_file_size_limit_is_exit_6_and_the_flight_lands(tmp_path):
    def limit() -> None:  # in the companion's process only
        resource.setrlimit(resource.RLIMIT_FSIZE, (400_000, 400_000))

    comp, summary, log, truth = flight(tmp_path, "rates", "--duration", "4", preexec=limit)
    assert comp.returncode == 6, comp.stderr
    assert comp.stderr.count(f"warning: cannot write {log}:") == 1 and "File too large" in comp.stderr
    assert "exit 6:" in comp.stderr and "the log is incomplete" in summary["exit_reason"]
    assert not summary["log"]["complete"] and summary["log"]["last_t"] is not None
    rows = read_csv(log)
    assert rows["t"][-1] == summary["log"]["last_t"]  # the log parses up to the row the summary names
    tr = read_csv(truth)
    assert tr["armed"][-1] == 0.0 and tr["z"][-1] > -0.05  # flown, landed and disarmed all the same


def test_a_vehicle_that_does_not_disarm_by_itself_is_asked(tmp_path):
    def edit(tree):
        tree["autopilot"]["land_disarm_delay"] = 600.0

    comp, summary, _log, truth = flight(tmp_path, "motors", "--duration", "3",
                                        sim_extra=("--config", sim_config(tmp_path, edit)))
    assert comp.returncode == 0, comp.stderr
    assert any("after touchdown; asking it to disarm" in e for e in summary["events"])
    assert any("disarmed when asked" in e for e in summary["events"])
    assert read_csv(truth)["armed"][-1] == 0.0
    # on the vehicle clock the achieved rate is steps per vehicle second
    assert summary["loop"]["achieved_rate_hz"] == pytest.approx(250.0, rel=0.01)


def test_attitude_under_min_sample_rate_holds_with_3_and_a_slow_stream_is_asked_again(tmp_path):
    def dropout(p):
        def edit(tree):
            tree["sim"]["sensors"]["attitude"]["dropout"] = p
        return edit

    # slow from the start (a third of the samples lost): said at start-up, then watched against what it
    # delivered, not asked again every second (a drop mid-flight is: tests/test_faults_matrix.py's
    # rate-under-min row)
    slow, summary, _, _ = flight(tmp_path, "motors", "--duration", "3",
                                 sim_extra=("--config", sim_config(tmp_path, dropout(0.35))))
    assert slow.returncode == 0, slow.stderr
    assert not any("asking for it again" in e for e in summary["events"])
    starved, summary, _, truth = flight(tmp_path, "motors", "--duration", "6",
                                        "--set", "controller.link.min_sample_rate=120",
                                        sim_extra=("--config", sim_config(tmp_path, dropout(0.6))), linger=300)
    assert starved.returncode == 3, starved.stderr
    assert "under controller.link.min_sample_rate (120 Hz)" in summary["exit_reason"]
    assert read_csv(truth)["mode"][-1] == "AUTO.LOITER"


def test_a_vehicle_restart_is_exit_4(tmp_path):
    import os

    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    port, gcs_port = free_udp_port(), free_udp_port()
    truth, log = tmp_path / "truth.csv", tmp_path / "f.csv"
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    sim = ManagedProcess(sim_cmd(port, truth, "--mavlink", f"udpout:127.0.0.1:{gcs_port}"), separate=True)
    comp = ManagedProcess(companion_cmd(port, "rates", log), separate=True)
    try:
        assert gcs.wait_heartbeat(timeout=30) is not None
        wait_for_scenario_time(log, 2.0, comp)
        # MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: reboot the autopilot, forced (armed)
        gcs.mav.command_long_send(1, 1, 246, 0, 1, 0, 0, 0, 0, 20190226, 0)
        _out, err = comp.communicate(timeout=60)
    finally:
        comp.kill()
        sim.stop()
        gcs.close()
    assert comp.returncode == 4, err
    assert "vehicle restarted" in err
