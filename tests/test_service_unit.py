"""deploy/hgo-companion.service: its command lines run as systemd would run them (without systemd).

systemd is not PID 1 on a test machine, so the unit's ExecStartPre and ExecStart lines are unescaped
as systemd does ($$ -> $, %% -> %) and run by /bin/sh with the environment the unit gives them
(EnvironmentFile, Environment=, CREDENTIALS_DIRECTORY, LOGS_DIRECTORY), against sim-bridge on a
null-modem, with a ground station that plays the pilot who arms. `systemd-analyze verify` is run where
it exists.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.runtime.flight_log import read_csv
from companion.testing import ManagedProcess, free_udp_port
from null_modem import NullModem
from test_e2e_runtime import GUARD

pytestmark = pytest.mark.e2e

DEPLOY = Path(__file__).resolve().parent.parent / "deploy"
UNIT = DEPLOY / "hgo-companion.service"


def unit_values(name: str) -> list[str]:
    return [line.split("=", 1)[1] for line in UNIT.read_text().splitlines() if line.startswith(name + "=")]


def systemd_unescape(command: str) -> str:
    return command.replace("$$", "\0").replace("%%", "%").replace("\0", "$")


def service_env(tmp_path: Path, connect: str, args: str) -> dict[str, str]:
    """The environment the unit gives its commands, with this test's paths in place of /opt and /var."""
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "HOME", "LANG")}
    env_file = dict(re.findall(r"^(\w+)=(.*)$", (DEPLOY / "hgo-companion.env").read_text(), re.M))
    assert set(env_file) == {"COMPANION_CONNECT", "COMPANION_ARGS"}
    env.update(env_file)
    env.update(item.split("=", 1) for item in unit_values("Environment")[0].split())
    credentials, logs = tmp_path / "credentials", tmp_path / "logs"
    credentials.mkdir()
    logs.mkdir()
    key = credentials / "signing.key"
    key.write_text("5e" * 32 + "\n")
    key.chmod(0o600)
    env.update(CREDENTIALS_DIRECTORY=str(credentials), LOGS_DIRECTORY=str(logs), COMPANION_CONNECT=connect,
               COMPANION_ARGS=args)
    return env


def service_command(name: str) -> list[str]:
    """The unit's command line, unescaped, with the venv of this test run in place of /opt/hgo-companion."""
    line = systemd_unescape(unit_values(name)[0])
    line = line.replace("/opt/hgo-companion/venv/bin/companion", f"{sys.executable} -m companion.cli")
    return shlex.split(line)


def test_the_unit_is_sound_where_systemd_analyze_exists():
    if shutil.which("systemd-analyze") is None:
        pytest.skip("no systemd-analyze here")
    proc = subprocess.run(["systemd-analyze", "verify", str(UNIT)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    for must in ("Restart=no", "TimeoutStopSec=90", "KillSignal=SIGTERM", "SuccessExitStatus=130"):
        assert must in UNIT.read_text().splitlines()


@pytest.mark.parametrize("args", ["--output rates --arm", "--quiet --ar --output rates"])
def test_a_service_refuses_to_arm_before_anything_starts(tmp_path, args):
    proc = subprocess.run(service_command("ExecStartPre"), env=service_env(tmp_path, "/dev/null,921600", args),
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "hgo-companion: --arm is refused in a service: a person arms the vehicle"


def test_the_service_flies_when_a_person_arms_and_sigterm_lands_it(tmp_path):
    gcs_port = free_udp_port()
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{gcs_port}", source_system=255, source_component=190)
    key = tmp_path / "vehicle.key"
    key.write_text("5e" * 32 + "\n")
    key.chmod(0o600)   # a signing key readable by its owner only
    with NullModem() as cable:
        vehicle_end, companion_end = cable.ends
        env = service_env(tmp_path, f"{companion_end},921600", "--output rates")
        assert subprocess.run(service_command("ExecStartPre"), env=env, timeout=60).returncode == 0
        truth = tmp_path / "truth.csv"
        sim = ManagedProcess([sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--mavlink",
                              f"{vehicle_end},921600", "--mavlink", f"udpout:127.0.0.1:{gcs_port}", "--signing-key",
                              str(key), "--truth-log", str(truth)], separate=True)
        gcs.setup_signing(bytes.fromhex("5e" * 32), sign_outgoing=True)
        service = subprocess.Popen(service_command("ExecStart"), env=env, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)
        try:
            give_up = time.monotonic() + GUARD
            while time.monotonic() < give_up:   # the service switches to OFFBOARD and waits, disarmed
                hb = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
                if hb is not None and (hb.custom_mode >> 16) & 0xFF == 6:
                    break
            else:
                raise AssertionError("never in OFFBOARD")
            assert not hb.base_mode & 128
            gcs.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)   # the pilot arms
            logs = Path(env["LOGS_DIRECTORY"])
            while time.monotonic() < give_up:   # 2 s into the scenario, systemctl stop
                flights = list(logs.glob("flight-*Z.csv"))
                if flights and flights[0].read_text().count(",scenario,") > 500:
                    break
                time.sleep(0.05)
            service.send_signal(signal.SIGTERM)
            _out, err = service.communicate(timeout=GUARD)
        finally:
            if service.poll() is None:
                service.kill()
                service.communicate()
            sim.stop()
            gcs.close()
    assert service.returncode == 130, err          # SuccessExitStatus=130: a clean stop
    assert "SIGTERM received; landing" in err and "vehicle disarmed itself" in err
    assert re.fullmatch(r"flight-\d{8}T\d{6}Z\.csv", flights[0].name)   # one log set per flight, UTC
    tr = read_csv(truth)
    assert tr["mode"][-1] == "AUTO.LAND" and tr["armed"][-1] == 0.0 and tr["z"][-1] > -0.1
