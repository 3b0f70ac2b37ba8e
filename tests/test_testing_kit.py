"""The loopback test kit itself (companion.testing and its pytest plugin).

Its flights are the end-to-end suite's (tests/test_e2e_runtime.py is built on it); these tests are about
what the kit promises on its own: a hung simulator killed at the time limit and said so, a crashed one
reported with its last lines, files kept, the assertion helper's message, no process outliving a pytest
session, mistakes refused before anything starts.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import companion
from companion.config import load_config
from companion.testing import (
    FlightFailedError,
    FlightResult,
    LoopbackError,
    LoopbackFlight,
    OutOfBoundsError,
    ProcessOutcome,
    assert_within,
    condition_overrides,
    figure_names,
    fly,
)

pytestmark = pytest.mark.e2e


def alive(pid: int) -> bool:
    """True while ``pid`` is a running (not zombie) process."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_hung_simulator_is_killed_at_the_time_limit_and_the_result_says_so(tmp_path):
    # the companion waits for a heartbeat far longer than the limit: only the time limit ends this flight
    with LoopbackFlight(tmp_path / "hung", output="motors", time_limit=8.0, stop_grace=2.0,
                        companion_args=["--heartbeat-timeout", "600"]) as flight:
        assert flight.simulator is not None
        os.kill(flight.simulator.pid, signal.SIGSTOP)   # hangs: it never sends or answers anything
        result = flight.wait()
    assert not result.ok and result.timed_out
    assert "time limit of 8 s reached" in result.reason
    assert result.simulator.killed and "did not stop" in result.simulator.reason
    assert result.simulator.exit_code == -signal.SIGKILL
    assert 8.0 <= result.wall_s < 8.0 + 3 * 2.0 + 30.0   # stopped at the limit, not at the companion's timeout
    assert not any(alive(pid) for pid in result.pids)
    assert (tmp_path / "hung" / "sim.log").exists() and (tmp_path / "hung" / "result.json").exists()
    with pytest.raises(FlightFailedError, match="time limit"):
        assert_within(result, {"roll": 1.0})


def test_a_crashed_simulator_is_reported_with_its_last_lines_and_the_files_are_kept(tmp_path):
    # a fly-away bound of 0.5 m ends the simulation in the takeoff: physics termination, exit 5
    result = fly(tmp_path / "crash", output="motors", sim_set={"sim.limits.flyaway_distance": 0.5})
    assert not result.ok
    assert result.simulator.exit_code == 5
    assert "sim-bridge exited during the flight (status 5)" in result.reason
    assert "fly-away" in result.simulator.tail or "flyaway" in result.simulator.tail, result.simulator.tail
    assert result.companion.exit_code is not None and result.companion.exit_code != 0
    for key in ("flight", "truth", "sim_log", "companion_log", "result"):
        assert result.files[key].exists(), key
    assert json.loads(result.files["result"].read_text())["simulator"]["exit_code"] == 5
    with pytest.raises(FlightFailedError) as err:
        assert_within(result, {"roll": 1.0})
    text = str(err.value)
    assert "sim-bridge exit 5" in text and "sim-bridge's last lines" in text and str(result.folder) in text
    assert not any(alive(pid) for pid in result.pids)


def test_a_short_flight_through_the_fault_proxy_flies_and_counts_its_drops(tmp_path):
    result = fly(tmp_path / "lossy", output="rates", duration=3.0, faults={"loss": 0.05}, seed=3)
    assert result.ok, result.describe()
    assert result.proxy is not None and result.proxy.exit_code == 0
    counters = json.loads(result.proxy.tail.splitlines()[-1])["counters"]
    assert counters["down"]["lost"] > 0 and counters["up"]["lost"] > 0
    assert result.figures["truth.max_ref_deviation.z"] < 0.5   # it took off and followed the step


def test_a_port_taken_before_the_companion_binds_it_is_flown_again_on_another(tmp_path, monkeypatch):
    import socket

    import companion.testing as kit

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:   # someone else's, between probe and bind
        taken.bind(("127.0.0.1", 0))
        ports, probe = iter([taken.getsockname()[1]]), kit.free_udp_port
        monkeypatch.setattr(kit, "free_udp_port", lambda host="127.0.0.1": next(ports, None) or probe(host))
        result = fly(tmp_path / "retry", output="motors", duration=1.0)
    assert result.ok, result.describe()
    assert result.attempts == 2
    assert any("taken before the companion bound it" in n for n in result.notes), result.notes


def synthetic(tmp_path: Path, **figures: float) -> FlightResult:
    """A result that flew, with the figures given (full names with ``_`` for ``.``)."""
    done = ProcessOutcome("companion", [], 1, 0, "scenario flown; landed and disarmed", False, None, "")
    sim = ProcessOutcome("sim-bridge", [], 2, 0, "stopped normally", False, None, "")
    values = dict.fromkeys(figure_names(), 0.0)
    values.update({k.replace("__", "."): v for k, v in figures.items()})
    (tmp_path / "flight.csv").write_text("t\n")
    return FlightResult("mine", tmp_path, True, "flown", done, sim, files={"flight": tmp_path / "flight.csv"},
                        figures=values)


def test_the_assertion_names_channel_figure_excess_bound_and_folder(tmp_path):
    r = synthetic(tmp_path, truth__max_ref_deviation__roll=0.75, log__yaw_wander=2.0)
    assert_within(r, {"roll": 0.8, "z": 0.1})   # within: nothing raised
    with pytest.raises(OutOfBoundsError) as err:
        assert_within(r, {"roll": 0.5, "pitch": 0.5, "log.yaw_wander": 1.5}, plots=False)
    text = str(err.value)
    assert "roll: truth.max_ref_deviation.roll = 0.75 deg exceeds the bound 0.5 deg by 0.25 deg, 50 %" in text
    assert "yaw: log.yaw_wander = 2 deg exceeds the bound 1.5 deg" in text
    assert "pitch" not in text.split("files kept")[0]
    assert f"files kept in {tmp_path}: flight.csv" in text
    # a bare channel under another judge, and the factor
    with pytest.raises(OutOfBoundsError, match=r"log\.max_deviation\.z"):
        assert_within(r, {"z": 0.1}, judge="log", factor=-1.0, plots=False)
    r.figures["truth.max_ref_deviation.yaw"] = math.nan
    with pytest.raises(OutOfBoundsError, match=r"yaw: truth\.max_ref_deviation\.yaw was not measured"):
        assert_within(r, {"yaw": 1.0}, plots=False)
    with pytest.raises(LoopbackError, match="unknown figure 'colour'"):
        assert_within(r, {"colour": 1.0})


@pytest.mark.parametrize(("options", "needle"), [
    ({"companion_set": {"controller.observer.epsilon": 0.0}}, "companion_set: controller.observer.epsilon"),
    ({"sim_set": ["sim.colour=3"]}, "sim_set: sim.colour"),
    ({"condition": "rain"}, "condition: unknown condition 'rain'"),
    ({"condition": "rate_gain", "output": "motors"}, "rate_gain applies to the rates output only"),
    ({"faults": {"snow": 0.1}}, "faults: unknown fault 'snow'"),
    ({"personality": "px5"}, "personality: 'px5' is neither"),
    ({"output": "torque"}, "output: expected motors or rates"),
    ({"time_limit": 0}, "time_limit: must be a positive number"),
    ({"config": "missing.yaml"}, "missing.yaml: file: no such file"),
])
def test_mistakes_are_refused_in_one_line_before_anything_starts(tmp_path, options, needle):
    with pytest.raises(LoopbackError) as err:
        LoopbackFlight(tmp_path / "bad", **options)
    assert needle in str(err.value) and "\n" not in str(err.value)
    assert not (tmp_path / "bad" / "sim.log").exists()


def test_conditions_are_the_simulators_values_changed_on_top_of_its_own(paper_config):
    cfg = load_config(None, autopilot_profile="px4")
    noise = condition_overrides("noise_x5", cfg, paper_config, "motors")
    assert noise == {"sim.sensors.attitude.noise_std": 5 * cfg.sim.sensors.attitude.noise_std,
                     "sim.sensors.rates.noise_std": 5 * cfg.sim.sensors.rates.noise_std,
                     "sim.sensors.altitude.noise_std": 5 * cfg.sim.sensors.altitude.noise_std}
    assert condition_overrides("nominal", cfg, paper_config, "rates") == {}
    # PX4's rate controller: MC_*RATE_K ×0.7; ArduPilot's first-order loop: its own gains ×0.7
    gain = condition_overrides("rate_gain", cfg, paper_config, "rates")
    assert gain == {f"autopilot.rate_loop.px4.{a}.k": pytest.approx(0.7) for a in ("roll", "pitch", "yaw")}
    ardu = load_config(None, autopilot_profile="ardupilot")
    gain = condition_overrides("rate_gain", ardu, paper_config, "rates")
    assert gain["autopilot.rate_loop.first_order.gain.roll"] == pytest.approx(0.7 * 160.0)


INNER_TESTS = '''
import json, os
from pathlib import Path

import pytest

from companion.testing import LoopbackFlight, assert_within

PIDS = Path(os.environ["KIT_PIDS"])


def record(*pids):
    old = json.loads(PIDS.read_text()) if PIDS.exists() else []
    PIDS.write_text(json.dumps(old + list(pids)))


def test_impossible_bound(loopback):
    result = loopback("short", output="motors", duration=2.0)
    record(*result.pids)
    assert result.ok, result.describe()
    assert_within(result, {"z": 0.0001})


def test_an_exception_inside_the_flight(tmp_path):
    with pytest.raises(RuntimeError):
        with LoopbackFlight(tmp_path / "boom", output="rates") as flight:
            record(flight.simulator.pid, flight.companion.pid)
            raise RuntimeError("the test itself failed mid-flight")


def test_sim_bridge_process(sim_bridge_process):
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0")
    sim = sim_bridge_process(conn.port.getsockname()[1], ["--lockstep"])
    record(sim.pid)
    assert conn.wait_heartbeat(timeout=60) is not None
    conn.close()
'''


def test_a_users_session_fails_clearly_and_leaves_no_process_behind(tmp_path):
    """A pytest session of a user's file (the plugin from the source tree): one flight out of bounds,
    one interrupted by an exception, a bare simulator; afterwards no process the kit started is alive."""
    (tmp_path / "test_user.py").write_text(textwrap.dedent(INNER_TESTS))
    # the plugin once, whether the package is installed (its entry point) or on PYTHONPATH only
    (tmp_path / "conftest.py").write_text("from companion.testing.pytest_plugin import register\n\n\n"
                                          "def pytest_configure(config):\n    register(config)\n")
    pids = tmp_path / "pids.json"
    src = str(Path(companion.__file__).resolve().parents[1])   # src/ here, site-packages when installed
    env = dict(os.environ, KIT_PIDS=str(pids), PYTHONPATH=os.pathsep.join([src, os.environ.get("PYTHONPATH", "")]))
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--basetemp", str(tmp_path / "base"),
           "test_user.py"]
    run = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
    out = run.stdout + run.stderr
    assert run.returncode == 1, out
    assert "1 failed, 2 passed" in out, out
    assert "z: truth.max_ref_deviation.z" in out and "exceeds the bound 0.0001 m" in out, out
    assert f"files kept in {tmp_path / 'base'}" in out, out
    started = json.loads(pids.read_text())
    assert len(started) == 5
    deadline = time.monotonic() + 10.0   # the session has ended: its children were stopped and reaped
    while any(alive(p) for p in started) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in started if alive(p)]
