"""A scenario whose commands leave the envelope is refused before anything starts (issue 17 item 3).

`{at: 2, channel: roll, kind: step, to: 500}` used to pass validation: the flight took off and aborted
with exit 5 "commanded tilt 500.0 deg beyond the envelope". Now the scenario is checked against
``controller.envelope`` (tilt: max_cmd_tilt; altitude: max_altitude; the angle ramps' rate:
max_cmd_rate) when it is loaded: exit 2, one line naming the segment and the limit, and nothing is
sent to the vehicle (a real UDP socket where the vehicle would be receives not one datagram).
"""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from companion.config import ConfigError, load_config, parse_override_items
from companion.scenario import default_scenario_path, load_scenario

GUARD = 120.0   # s: a guard for a busy machine, not a measurement


def scenario_file(tmp_path: Path, *segments: str, duration: float = 10.0) -> Path:
    path = tmp_path / "scenario.yaml"
    body = "".join(f"  - {s}\n" for s in ("{at: 0, channel: altitude, kind: step, to: 2}", *segments))
    path.write_text(f"duration: {duration}\nsegments:\n{body}", encoding="utf-8")
    return path


def run_companion(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                          timeout=GUARD)


def test_roll_500_refused_before_a_single_datagram(tmp_path: Path) -> None:
    """Over a real socket: the companion would send its heartbeat first (udpout); it sends nothing."""
    path = scenario_file(tmp_path, "{at: 2, channel: roll, kind: step, to: 500}")
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 0))
    vehicle.setblocking(False)
    try:
        port = vehicle.getsockname()[1]
        proc = run_companion("run", "--connect", f"udpout:127.0.0.1:{port}", "--scenario", str(path), "--arm")
        with pytest.raises(BlockingIOError):
            vehicle.recv(4096)
    finally:
        vehicle.close()
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"companion run: error: {path}: segments[1].to: roll 500 deg")
    assert "max_cmd_tilt, 35.0 deg" in lines[0] and "controller.envelope.max_cmd_tilt" in lines[0]
    assert proc.stdout == "" and "Traceback" not in proc.stderr


def test_the_demo_refuses_it_before_starting_the_simulator(tmp_path: Path) -> None:
    path = scenario_file(tmp_path, "{at: 2, channel: pitch, kind: step, to: -40}")
    out = tmp_path / "demo_out"
    proc = run_companion("demo", "--scenario", str(path), "--out-dir", str(out))
    assert proc.returncode == 2, proc.stderr
    assert "segments[1].to: pitch -40 deg" in proc.stderr and "max_cmd_tilt" in proc.stderr
    assert "sim-bridge" not in proc.stderr.split("error:")[0]


def test_each_limit_named(tmp_path: Path) -> None:
    env = load_config().controller.envelope
    cases = [
        ("{at: 1, channel: altitude, kind: step, to: 500}", "segments[1].to", "max_altitude"),
        ("{at: 1, channel: yaw, kind: ramp, to: 90, over: 0.2}", "segments[1].over", "max_cmd_rate"),
        ("{at: 1, channel: roll, kind: ramp, to: 30, over: 0.05}", "segments[1].over", "max_cmd_rate"),
    ]
    for segment, key, limit in cases:
        path = scenario_file(tmp_path, segment)
        with pytest.raises(ConfigError, match=rf"{re.escape(key)}: .*{limit}") as info:
            load_scenario(path, env)
        assert f"controller.envelope.{limit}" in str(info.value)
        load_scenario(path)   # without an envelope only the file's own rules apply


def test_a_ramp_rate_counts_from_where_the_channel_is(tmp_path: Path) -> None:
    """30° → 40° over 0.1 s is 100 °/s (within 220 °/s); 0° → 40° over 0.1 s would be 400 °/s."""
    env = load_config().controller.envelope
    path = scenario_file(tmp_path, "{at: 1, channel: yaw, kind: step, to: 30}",
                         "{at: 2, channel: yaw, kind: ramp, to: 40, over: 0.1}")
    assert load_scenario(path, env).segments[-1].to == pytest.approx(math.radians(40.0))


def test_the_limit_from_set_is_named_as_such(tmp_path: Path) -> None:
    overrides = parse_override_items(["controller.envelope.max_cmd_tilt=0.1"])
    cfg = load_config(overrides=overrides, override_labels={k: "--set" for k in overrides})
    with pytest.raises(ConfigError, match=r"roll 10 deg is beyond the envelope's max_cmd_tilt, 5\.7 deg "
                                          r"\(--set: controller\.envelope\.max_cmd_tilt\)"):
        load_scenario(None, cfg.controller.envelope, cfg.source_of)


def test_the_bundled_scenario_is_within_the_bundled_envelope() -> None:
    load_scenario(default_scenario_path(), load_config().controller.envelope)
