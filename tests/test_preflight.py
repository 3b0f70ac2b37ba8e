"""`companion preflight` against `sim-bridge` (issue 8): separate OS processes over real UDP.

The simulator runs in real time with its default (calibrated PX4) profile, or configured to deny a
stream, to lack the hover parameter, or to require signing; each preflight's JSON lines are checked.
One simulator serves the preflights of its configuration one after the other (each binds the same
port in turn). Timeouts are guards against hangs, never assertions.
"""

from __future__ import annotations

import contextlib
import io
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from companion.cli import main
from companion.runtime.flight_log import read_csv
from companion.testing import ManagedProcess, free_udp_port
from test_e2e_runtime import ENV

pytestmark = pytest.mark.e2e

GUARD = 120.0


class Sim:
    """``sim-bridge`` in real time sending to a free port, with extra flags (``--set``, ``--signing-key``)."""

    def __init__(self, directory: Path, *extra: str) -> None:
        self.port = free_udp_port()
        self.truth = directory / f"truth_{self.port}.csv"
        cmd = [sys.executable, "-m", "sim_bridge.cli", "--mavlink", f"udpout:127.0.0.1:{self.port}",
               "--truth-log", str(self.truth), *extra]
        self.proc = ManagedProcess(cmd, separate=True)

    def preflight(self, *extra: str, process: bool = False) -> tuple[int, dict[str, Any], str]:
        """One `companion preflight --json`; (exit code, the JSON, stderr).

        ``process``: as a separate OS process; else the same entry point in this process (the
        simulator is a separate process either way), which spares the interpreter's start-up.
        """
        argv = ["preflight", "--connect", f"udpin:127.0.0.1:{self.port}", "--seconds", "1", "--json", *extra]
        if process:
            comp = subprocess.run([sys.executable, "-m", "companion.cli", *argv], env=ENV, capture_output=True,
                                  text=True, timeout=GUARD)
            code, out, err = comp.returncode, comp.stdout, comp.stderr
        else:
            code, out, err = in_process(argv)
        report = json.loads(out) if out.strip().startswith("{") else {}
        return code, report, err

    def close(self) -> str:
        self.proc.stop()
        err = self.proc.stderr()
        return err


def in_process(argv: list[str]) -> tuple[int, str, str]:
    """`companion ARGV` through its entry point in this process: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def statuses(report: dict[str, Any]) -> dict[str, str]:
    """Item -> status; a step cost WARN counts as PASS: on a loaded test machine other jobs raise the
    step's wall p99 ("busy") and even its CPU p99 ("little room", 13 times the quiet figure once);
    the verdicts themselves are tested on given costs (test_step_cost_verdicts)."""
    return {c["item"]: "PASS" if c["item"] == "step cost" and c["status"] == "WARN" else c["status"]
            for c in report["checks"]}


def test_step_cost_verdicts():
    """Against a 4 ms period: CPU median ≥ half of it FAIL, CPU p99 ≥ a quarter WARN, wall p99 ≥ the
    period WARN (busy), else PASS."""
    from companion.runtime.preflight import step_cost_verdict
    from companion.runtime.startup import FAIL, PASS, WARN
    from companion.runtime.step_cost import StepCost

    def verdict(cpu_median: float, cpu_p99: float, wall_p99: float) -> tuple[str, str]:
        c = step_cost_verdict(StepCost(3000, cpu_median, cpu_p99, cpu_median, wall_p99, wall_p99), "rates", 250.0)
        return c.status, c.detail

    assert verdict(40e-6, 80e-6, 80e-6)[0] == PASS
    assert verdict(2.0e-3, 2.5e-3, 2.5e-3)[0] == FAIL and "cannot run the loop at 250 Hz" in verdict(
        2.0e-3, 2.5e-3, 2.5e-3)[1]
    status, text = verdict(40e-6, 1.0e-3, 1.0e-3)
    assert status == WARN and "little room" in text
    status, text = verdict(40e-6, 80e-6, 4.1e-3)
    assert status == WARN and "busy" in text


def detail(report: dict[str, Any], item: str) -> str:
    return next(c["detail"] for c in report["checks"] if c["item"] == item)


@pytest.fixture
def key_file(tmp_path: Path) -> Path:
    path = tmp_path / "key.hex"
    path.write_text("5a" * 32 + "\n")
    path.chmod(0o600)
    return path


@pytest.fixture
def sims(tmp_path: Path) -> Iterator[Any]:
    started: list[Sim] = []

    def start(*extra: str) -> Sim:
        sim = Sim(tmp_path, *extra)
        started.append(sim)
        return sim

    yield start
    for sim in started:
        sim.proc.kill()


def test_signed_simulator_all_pass_and_nothing_is_changed(sims, key_file):
    """Against the simulator (signed, as the deployment guide sets it up): every line PASS, exit 0; the
    vehicle was never armed, never left its boot mode, and got no setpoint."""
    sim = sims("--signing-key", str(key_file))
    code, report, err = sim.preflight("--signing-key", str(key_file), process=True)
    motors_code, motors, _ = sim.preflight("--signing-key", str(key_file), "--output", "motors")
    sim_err = sim.close()
    assert code == 0, err
    assert set(statuses(report).values()) == {"PASS"}, report["checks"]
    for item in ("link", "heartbeat", "autopilot", "vehicle", "signing", "clock", "ATTITUDE", "samples",
                 "altitude", "timing", "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "MPC_THR_HOVER", "step cost"):
        assert item in statuses(report), item
    # the calibrated PX4 delivers about 207 Hz of the 250 asked: said, with what it means for the loop
    assert "a fixed 250 Hz loop" in detail(report, "timing")
    assert "of the periods fly on the observer's prediction" in detail(report, "timing")
    assert "gaps 4/8/" in detail(report, "samples")  # its 4 ms grid: 4, 8 and (rarely) 12 ms
    assert motors_code == 0 and statuses(motors)["motors"] == "PASS"
    truth = read_csv(sim.truth)
    assert set(truth["armed"]) == {0.0} and set(truth["mode"]) == {"AUTO.LOITER"}
    assert "rejected setpoints 0" in sim_err


def test_unsigned_link_warns_and_a_key_the_vehicle_lacks_is_said(sims, key_file):
    sim = sims()
    code, report, err = sim.preflight()
    key_code, keyed, _ = sim.preflight("--signing-key", str(key_file), "--heartbeat-timeout", "2")
    sim.close()
    assert code == 0, err
    got = statuses(report)
    assert got["signing"] == "WARN" and [k for k, v in got.items() if v != "PASS"] == ["signing"]
    # issue 8: with a key facing a vehicle that does not sign, say what happened, not only "no heartbeat"
    assert key_code == 1 and statuses(keyed) == {"link": "PASS", "heartbeat": "FAIL"}
    assert "unsigned frames refused by signing (the vehicle does not sign" in detail(keyed, "heartbeat")


def test_a_vehicle_that_requires_signing_is_a_fail(sims, key_file):
    sim = sims("--signing-key", str(key_file))
    code, report, _ = sim.preflight()
    sim.close()
    assert code == 1
    assert statuses(report)["signing"] == "FAIL"
    assert "give the companion its --signing-key" in detail(report, "signing")
    assert "ATTITUDE" not in statuses(report)  # nothing more is asked of a vehicle that would not answer


def test_a_denied_stream_fails_and_a_missing_hover_parameter_warns(sims):
    sim = sims("--set", "autopilot.denied_streams=[attitude]", "--set", "autopilot.missing_params=[MPC_THR_HOVER]")
    code, report, _ = sim.preflight()
    param_code, param, _ = sim.preflight("--hover-thrust", "param")
    sim.close()
    assert code == 1
    got = statuses(report)
    assert got["ATTITUDE"] == "FAIL" and "refused ATTITUDE at 250 Hz (SET_MESSAGE_INTERVAL: DENIED" in \
        detail(report, "ATTITUDE")
    assert got["MPC_THR_HOVER"] == "WARN" and "measured in the hover" in detail(report, "MPC_THR_HOVER")
    assert "samples" not in got          # not measured without the stream
    assert param_code == 1 and statuses(param)["MPC_THR_HOVER"] == "FAIL"


def test_usage_errors_exit_2():
    for args in (["--rate", "400"], ["--connect", "bogus"], ["--seconds", "0"]):
        code, _, err = in_process(["preflight", *args])
        assert code == 2, (args, err)
        assert err.startswith("companion preflight: error: ") and "Traceback" not in err


def test_no_vehicle_is_a_fail_with_exit_1():
    code, out, _ = in_process(["preflight", "--connect", f"udpin:127.0.0.1:{free_udp_port()}",
                               "--heartbeat-timeout", "1"])
    assert code == 1
    assert "heartbeat  FAIL    no vehicle heartbeat" in out
    assert "note: nothing else checked: no vehicle" in out
    assert out.rstrip().endswith("1 FAIL, 0 WARN: not ready to fly (exit 1)")


def test_ardupilot_parameters_the_flight_needs_are_named(sims):
    """ArduPilot's defaults (GUID_OPTIONS 0, GUID_TIMEOUT 3 s, ATC_ANGLE_BOOST 1) are each a FAIL naming
    the parameter and why; read only (preflight never sets them); MOT_THST_HOVER gives the hover thrust."""
    sim = sims("--autopilot", "ardupilot")
    code, report, _ = sim.preflight()
    sim.close()
    assert code == 1
    got = statuses(report)
    assert got["autopilot"] == "PASS" and "ArduPilot" in detail(report, "autopilot")
    for name, words in (("GUID_OPTIONS", "GUID_OPTIONS is 0, the flight needs bit 3 (8) set"),
                        ("GUID_TIMEOUT", "GUID_TIMEOUT is 3, the flight needs <= 1 s"),
                        ("ATC_ANGLE_BOOST", "ATC_ANGLE_BOOST is 1, the flight needs 0")):
        assert got[name] == "FAIL" and words in detail(report, name)
    assert got["MOT_THST_HOVER"] == "PASS"
    assert got["GLOBAL_POSITION_INT"] == "PASS"   # no GPS: altitude from GLOBAL_POSITION_INT
