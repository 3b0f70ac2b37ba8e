"""Start-up failures say what failed once, and nothing else (issue 17 item 11).

- the exit line of a start-up failure once (stderr), not again on stdout; no ``loop: 0 steps ... nan``
  for a loop that never ran;
- against ArduPilot every parameter at fault in the one line (as preflight lists them), not the first;
- the campaign without its extra: one prefix, and the install command;
- a link opened in words that fit it: a TCP client "connected to", not "listening on".

Real processes and sockets; timeouts are guards for a busy machine.
"""

from __future__ import annotations

import socket
import subprocess
import sys

from companion.runtime.outcome import FlightResult
from companion.runtime.run_command import format_summary
from companion.testing import ManagedProcess, free_udp_port
from test_e2e_runtime import ENV, GUARD, sim_cmd


def companion(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], env=ENV, capture_output=True, text=True,
                          timeout=GUARD)


def test_no_vehicle_is_one_exit_line_and_no_loop_line() -> None:
    port = free_udp_port()
    proc = companion("run", "--connect", f"udpin:127.0.0.1:{port}", "--heartbeat-timeout", "0.5")
    assert proc.returncode == 1
    assert proc.stdout == ""
    exits = [line for line in proc.stderr.splitlines() if "exit 1" in line]
    assert exits == [f"companion run: exit 1: no vehicle heartbeat on udpin:127.0.0.1:{port} within 0.5 s"], proc.stderr
    assert "loop:" not in proc.stderr and "nan" not in proc.stderr
    assert f"listening on udpin:127.0.0.1:{port}" in proc.stderr


def test_a_tcp_client_says_connected_to() -> None:
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    try:
        port = server.getsockname()[1]
        proc = companion("run", "--connect", f"tcp:127.0.0.1:{port}", "--heartbeat-timeout", "0.5")
    finally:
        server.close()
    assert proc.returncode == 1, proc.stderr
    assert f"connected to tcp:127.0.0.1:{port}; waiting for the vehicle's heartbeat" in proc.stderr
    assert "listening on" not in proc.stderr


def test_ardupilot_refusal_lists_every_parameter(tmp_path) -> None:
    """sim-bridge's ArduPilot boots with ArduCopter's defaults: GUID_OPTIONS 0, GUID_TIMEOUT 3,
    ATC_ANGLE_BOOST 1, each one the flight cannot fly with."""
    port = free_udp_port()
    sim = ManagedProcess(sim_cmd(port, tmp_path / "truth.csv", "--autopilot", "ardupilot"), separate=True)
    try:
        proc = companion("run", "--connect", f"udpin:127.0.0.1:{port}", "--output", "rates", "--quiet")
    finally:
        sim.stop()
    assert proc.returncode == 1, proc.stderr
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith("companion run: exit 1: GUID_OPTIONS is 0")
    assert "GUID_TIMEOUT is 3" in line and "ATC_ANGLE_BOOST is 1" in line
    assert line.endswith("; set them on the vehicle, or run with --set-params") and line.count("--set-params") == 1


def test_campaign_without_its_extra_one_prefix_and_the_install_command(tmp_path) -> None:
    code = ("import sys; sys.modules['dask'] = None; from companion.cli import main; "
            f"sys.exit(main(['campaign', '--flights', '2', '--out-dir', {str(tmp_path / 'c')!r}]))")
    proc = subprocess.run([sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=GUARD)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == ("companion campaign: error: campaign extra: dask is not installed: "
                                   "pip install 'hgo-companion[campaign]'")


def test_the_summary_says_nothing_of_a_loop_that_never_ran() -> None:
    summary = {"channels": {}, "loop": {"steps": 0, "clock": "wall", "overruns": 0, "missing_attitude": 0,
                                        "late_attitude": 0, "compute": {}, "period_jitter": {}}}
    text = format_summary(FlightResult(1, "no vehicle heartbeat", summary))
    assert text == "exit 1: no vehicle heartbeat"
    summary["loop"]["steps"] = 10
    assert "loop: 10 steps on the wall clock" in format_summary(FlightResult(0, "flown", summary))
