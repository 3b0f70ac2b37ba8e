"""One Ctrl-C delivered twice is one request (issue 17 item 2), over real processes.

A wrapper that forwards SIGINT to the process group (``timeout --foreground``, some service managers)
made `companion run` see two SIGINTs microseconds apart: it printed "interrupted twice" and held in
the air. A second signal counts only from 0.5 s after the first. Here the two come 0.1 s apart (two
deliveries, not one the kernel merged: the companion says it got the second) during a lockstep
flight: the companion lands, the vehicle disarms, exit 130.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

import pytest

from companion.runtime.flight_log import read_csv
from companion.testing import ManagedProcess, free_udp_port
from test_e2e_runtime import GUARD, PATIENT_COMPANION, PATIENT_SIM, sim_cmd, wait_for_scenario_time

pytestmark = pytest.mark.e2e


def test_two_sigints_within_half_a_second_land_and_disarm(tmp_path: Path) -> None:
    port = free_udp_port()
    truth, log = tmp_path / "truth.csv", tmp_path / "f.csv"
    sim = ManagedProcess(sim_cmd(port, truth, *PATIENT_SIM), separate=True)
    comp = ManagedProcess([sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                           "--arm", "--output", "rates", "--log", str(log), *PATIENT_COMPANION], separate=True)
    try:
        wait_for_scenario_time(log, 3.0, comp)
        os.kill(comp.pid, signal.SIGINT)
        time.sleep(0.1)
        os.kill(comp.pid, signal.SIGINT)
        _out, err = comp.communicate(timeout=GUARD)
    finally:
        comp.kill()
        sim.stop()
    assert "SIGINT received; landing" in err
    assert "s after the one before: the same request" in err, err   # the second did arrive, and was one
    assert "interrupted twice" not in err
    assert comp.returncode == 130, err
    assert "exit 130: interrupted; landed and disarmed" in err
    tr = read_csv(truth)
    modes = [m for i, m in enumerate(tr["mode"]) if i == 0 or m != tr["mode"][i - 1]]
    assert modes[-2:] == ["OFFBOARD", "AUTO.LAND"], modes   # handed to the landing, not to a hold
    assert tr["armed"][-1] == 0.0 and tr["z"][-1] > -0.05   # down and disarmed before the exit
