"""Ctrl-C on `companion compare` (issue 17 item 14): the pool stops at once, the flights that finished
are kept (their table printed and written), exit 130."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
GUARD = 900.0   # s: a busy machine flies slowly
SHORT = "duration: 3.0\nsegments:\n  - {at: 0.0, channel: altitude, kind: step, to: 1.0}\n" \
        "  - {at: 1.0, channel: roll, kind: step, to: 5.0}\n"


def _group_gone(pgid: int, wait: float = 10.0) -> bool:
    """True once no process of the test's session is left (``wait`` s at most for the reaping)."""
    end = time.monotonic() + wait
    while True:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(0.1)


@pytest.mark.parametrize(("signum", "group", "jobs"), [
    (signal.SIGINT, True, 2),    # Ctrl-C at a terminal: the parent and its workers
    (signal.SIGTERM, False, 2),  # a service manager or a job scheduler: the parent only
    (signal.SIGINT, True, 1),    # flights in the process itself
], ids=["ctrl-c-workers", "sigterm-parent", "ctrl-c-one-process"])
def test_ctrl_c_stops_the_comparison_and_writes_the_table_of_what_finished(tmp_path, signum, group, jobs):
    (tmp_path / "short.yaml").write_text(SHORT, encoding="utf-8")
    out = tmp_path / "cmp"
    cmd = [sys.executable, "-m", "companion.cli", "compare", "--out-dir", str(out), "--conditions", "nominal",
           "--laws", "hgo", "cascade", "--seeds", "4", "--jobs", str(jobs), "--scenario", str(tmp_path / "short.yaml"),
           "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=ENV, start_new_session=True)
    out_bytes, err = bytearray(), bytearray()

    def read(stream, into: bytearray) -> None:
        while chunk := os.read(stream.fileno(), 4096):
            into.extend(chunk)

    readers = [threading.Thread(target=read, args=(proc.stdout, out_bytes), daemon=True),
               threading.Thread(target=read, args=(proc.stderr, err), daemon=True)]
    for reader in readers:
        reader.start()
    deadline = time.monotonic() + GUARD
    while b"compare: 1/16 flights" not in err and b"compare: 2/16 flights" not in err:
        assert proc.poll() is None, err.decode()
        assert time.monotonic() < deadline, "no flight finished"
        time.sleep(0.1)
    try:
        if group:
            os.killpg(proc.pid, signum)
        else:
            os.kill(proc.pid, signum)
        proc.wait(timeout=GUARD)
        for reader in readers:
            reader.join(timeout=10)   # workers left behind would hold the pipes open
        assert _group_gone(proc.pid), "worker processes left flying after the comparison stopped"
    finally:
        if not _group_gone(proc.pid, wait=0.0):
            os.killpg(proc.pid, signal.SIGKILL)
    stdout = bytes(out_bytes)
    text = err.decode()
    assert proc.returncode == 130, stdout.decode() + text
    assert "Traceback" not in text
    with open(out / "compare_flights.csv", newline="", encoding="utf-8") as f:
        kept = list(csv.DictReader(f))
    assert 1 <= len(kept) < 16
    assert f"compare: interrupted; {len(kept)} of 16 flights had finished: their table below" in text
    assert (out / "compare_table.md").read_text(encoding="utf-8").startswith(
        f"**Interrupted: {len(kept)} of 16 flights finished")
    assert any(line.startswith("law ") and "condition" in line for line in stdout.decode().splitlines())


@pytest.mark.parametrize("argv", [["compare", "--seeds", "0"],
                                  ["campaign", "--mavlink-logs", "sim.tlog", "companion.tlog"]],
                         ids=["compare", "campaign"])
def test_the_command_puts_the_callers_sigterm_handler_back(tmp_path, argv):
    """Run in the caller's process (``companion.cli.main``), compare and campaign turn SIGTERM into their
    interruption only while they run: the caller's handler is there again after, an error's exit too."""
    from companion.cli import main

    def callers(_signum, _frame):
        pass

    previous = signal.signal(signal.SIGTERM, callers)
    try:
        assert main([*argv, "--out-dir", str(tmp_path / "out")]) == 2
        assert signal.getsignal(signal.SIGTERM) is callers
    finally:
        signal.signal(signal.SIGTERM, previous)
