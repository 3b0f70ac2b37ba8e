"""A second companion and a vehicle someone else flies (issue 17 item 1), over real sockets.

One lockstep `sim-bridge` with two links (as `--mavlink udpout:…:14540 --mavlink udpout:…:14550`),
companion A flying on the first. Then on the second:

- companion B without ``--take-over``: refused at start-up (exit 1, one line naming the mode and the
  landed state it saw), and nothing but its heartbeat sent to the vehicle (its own tlog);
- companion C with ``--take-over``: it streams setpoints; the vehicle (PX4's personality) echoes the
  rate setpoint it flies in ATTITUDE_TARGET, and a flying companion that sees rates it never sent says
  so, holds and exits 4. Whichever of A and C is airborne and sees the other first says it: A (C's
  setpoints while C gets ready), after which C takes the vehicle as asked and is stopped with SIGINT
  (it lands, 130); or C once airborne, after which A sees the hold (left OFFBOARD, 4). The simulator
  says the contested control link once a second at most, with a count of the switches, instead of a
  line per setpoint.

Process handling lives in :class:`Processes` (one place, for the test kit to port).
Timeouts are guards for a busy machine, never measurements.
"""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink import mavutil

from companion.runtime.flight_log import log_paths, read_csv
from companion.testing import ManagedProcess, free_udp_port
from test_e2e_runtime import ENV, GUARD, PATIENT_COMPANION, PATIENT_SIM

pytestmark = pytest.mark.e2e

#: a hover at 1 m for long enough that A is still flying whatever the machine's load
HOVER = "duration: 600\nsegments:\n  - {at: 0, channel: altitude, kind: step, to: 1}\n"


class Processes:
    """Our programs as separate OS processes (the loopback kit's), their output in files (read while they run)."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.procs: dict[str, ManagedProcess] = {}

    def start(self, name: str, args: list[str]) -> ManagedProcess:
        proc = ManagedProcess([sys.executable, "-m", *args], self.folder / f"{name}.out", separate=True)
        self.procs[name] = proc
        return proc

    def err(self, name: str) -> str:
        return self.procs[name].stderr()

    def out(self, name: str) -> str:
        return self.procs[name].stdout()

    def wait_for(self, what: Callable[[], bool], guard: float = GUARD) -> None:
        give_up = time.monotonic() + guard
        while not what():
            assert time.monotonic() < give_up, "never happened"
            time.sleep(0.1)

    def finish(self, name: str, sig: int | None = None, guard: float = GUARD) -> int:
        """Signal ``name`` (if given and still running), wait for it (killed after ``guard`` s); its exit status."""
        proc = self.procs[name]
        if sig is not None:
            return proc.stop(sig, guard)
        try:
            return proc.wait(timeout=guard)
        except subprocess.TimeoutExpired:
            return proc.kill()

    def close(self) -> None:
        for proc in self.procs.values():
            proc.close()


def truth_last(path: Path) -> dict[str, str]:
    """The last complete row of a truth log being written."""
    lines = path.read_text(encoding="utf-8").splitlines() if path.exists() else []
    if len(lines) < 3:
        return {}
    header = lines[0].split(",")
    row = lines[-2].split(",")   # the last one may be cut mid-write
    return dict(zip(header, row, strict=False)) if len(row) == len(header) else {}


def sent_by_companion(tlog: Path) -> list[str]:
    """Types of the frames the companion (1/191) sent, from its tlog."""
    mlog = mavutil.mavlink_connection(str(tlog))
    kinds = []
    while (msg := mlog.recv_match()) is not None:
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (1, 191):
            kinds.append(msg.get_type())
    return kinds


def companion(port: int, *extra: str) -> list[str]:
    return ["companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}", "--output", "rates", *PATIENT_COMPANION,
            *extra]


def test_second_companion_refused_then_taking_over_is_seen(tmp_path: Path) -> None:
    p1, p2 = free_udp_port(), free_udp_port()
    truth = tmp_path / "truth.csv"
    hover = tmp_path / "hover.yaml"
    hover.write_text(HOVER, encoding="utf-8")
    run = Processes(tmp_path)
    try:
        run.start("sim", ["sim_bridge.cli", "--lockstep", "--mavlink", f"udpout:127.0.0.1:{p1}",
                          "--mavlink", f"udpout:127.0.0.1:{p2}", "--truth-log", str(truth), *PATIENT_SIM])
        a = run.start("a", companion(p1, "--arm", "--scenario", str(hover), "--log", str(tmp_path / "a.csv")))
        run.wait_for(lambda: a.poll() is not None or float(truth_last(truth).get("z", "0") or 0) < -0.7)
        assert a.poll() is None, run.err("a")

        # B: refused, one line, nothing but heartbeats sent
        tlog = tmp_path / "b.tlog"
        b = subprocess.run([sys.executable, "-m", *companion(p2, "--arm", "--tlog", str(tlog))], env=ENV,
                           capture_output=True, text=True, timeout=GUARD)
        assert b.returncode == 1, b.stderr
        refusal = [line for line in b.stderr.splitlines() if "already armed" in line]
        assert len(refusal) == 1, b.stderr
        assert refusal[0].startswith("companion run: exit 1: the vehicle is already armed (mode OFFBOARD, in the air)")
        assert "--take-over" in refusal[0]
        assert b.stdout == "", b.stdout   # the exit line once, on stderr
        sent = sent_by_companion(tlog)
        assert sent and set(sent) == {"HEARTBEAT"}, sent
        assert a.poll() is None, run.err("a")   # A flew on, undisturbed

        # C: takes over on purpose; whoever is flying and sees the other's setpoints holds, exit 4
        c = run.start("c", companion(p2, "--take-over", "--log", str(tmp_path / "c.csv")))
        code_a = run.finish("a")
        run.wait_for(lambda: c.poll() is not None or "armed; flying" in run.err("c"), guard=GUARD)
        code_c = run.finish("c", signal.SIGINT)
        run.finish("sim", signal.SIGINT)
        err_a, err_c, sim_err = run.err("a"), run.err("c"), run.err("sim")
    finally:
        run.close()

    assert code_a == 4, err_a
    assert code_c in (4, 130), err_c
    seen = [(name, err) for name, err in (("a", err_a), ("c", err_c))
            if "exit 4: another source is sending setpoints" in err]
    assert seen, (err_a, err_c)
    name, err = seen[0]
    assert "warning: another source is sending setpoints" in err   # said at once, before the hold
    summary: dict[str, Any] = json.loads(log_paths(tmp_path / f"{name}.csv")[2].read_text())
    assert any("hold (AUTO.LOITER) requested" in e for e in summary["events"]), summary["events"]
    assert "AUTO.LOITER" in read_csv(truth)["mode"]   # held in the air

    # the simulator: a contested control link said once a second at most, with the count
    switch_lines = [line for line in sim_err.splitlines() if "control link" in line]
    counters = json.loads(re.search(r"sim-bridge: counters (\{.*\})", sim_err).group(1))
    changes = counters["control_link_changes"]
    assert any(line.endswith("its switches are counted and said once a second at most") for line in switch_lines)
    assert any(re.search(r"control link contested: \d+ switch(es)? since t=", line) for line in switch_lines), sim_err
    # every switch accounted for: a line each for a change of owner and a contest's start, then the counts
    said = sum(1 for line in switch_lines if "setpoints now come on" in line or "more than one link" in line)
    said += sum(int(m.group(1)) for line in switch_lines if (m := re.search(r"contested: (\d+) switch", line)))
    assert said == changes and len(switch_lines) < changes, (changes, switch_lines)
    assert counters["attitude_targets"] > 0


def test_take_over_is_in_the_help() -> None:
    help_text = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--help"], env=ENV,
                               capture_output=True, text=True, timeout=GUARD).stdout
    assert "--take-over" in help_text and "already armed" in " ".join(help_text.split())

