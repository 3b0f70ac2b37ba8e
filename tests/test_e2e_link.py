"""End to end over real sockets: address pinning, connection strings and events (issues 8, 9, 11).

Separate OS processes, free ports, lockstep; short flights. Timeouts are guards, never assertions.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest

from companion.runtime.flight_log import log_paths, read_csv
from companion.testing import ManagedProcess, free_udp_port
from test_e2e_runtime import ENV, GUARD, PATIENT_COMPANION, PATIENT_SIM, companion_cmd, sim_cmd

pytestmark = pytest.mark.e2e


def test_a_second_simulator_on_the_port_is_foreign_and_said_once(tmp_path):
    port = free_udp_port()
    truth_a, truth_b, log = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "f.csv"
    sim_a = ManagedProcess(sim_cmd(port, truth_a, *PATIENT_SIM), separate=True)
    cmd = companion_cmd(port, "motors", log, "--duration", "2", *PATIENT_COMPANION)
    cmd.remove("--quiet")
    comp = ManagedProcess(cmd, separate=True)
    sim_b = None
    try:
        give_up = time.monotonic() + GUARD
        while "vehicle found" not in comp.stderr():  # the first simulator is pinned before the second starts
            assert comp.poll() is None and time.monotonic() < give_up, comp.stderr()
            time.sleep(0.05)
        sim_b = ManagedProcess(sim_cmd(port, truth_b), separate=True)
        _out, err = comp.communicate(timeout=GUARD)
    finally:
        comp.kill()
        sim_a.stop()
        if sim_b is not None:
            sim_b.stop()
    assert comp.returncode == 0, err
    summary = json.loads(log_paths(log)[2].read_text())
    assert summary["link"]["rx_foreign_address"] > 0
    warnings = [e for e in summary["events"] if "counted as foreign" in e]
    assert len(warnings) == 1 and err.count("counted as foreign") == 1
    tb = read_csv(truth_b)
    assert max(tb["armed"], default=0.0) == 0.0  # nothing the companion sent reached the second one
    assert max(read_csv(truth_a)["armed"]) == 1.0


def test_a_refused_tcp_connection_is_one_line_and_exit_1():
    port = free_udp_port()
    comp = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--connect", f"tcp:127.0.0.1:{port}"],
                          env=ENV, capture_output=True, text=True, timeout=60)
    assert comp.returncode == 1
    assert "refused: nothing listens there" in comp.stderr
    assert "sleeping" not in comp.stdout + comp.stderr and "Traceback" not in comp.stderr
