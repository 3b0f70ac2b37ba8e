"""End to end over a serial line: `sim-bridge` and `companion run` on a null-modem at 921 600 baud.

The null-modem is two pseudo-terminals joined by a relay (tests/null_modem.py); each program opens
its end as it would open /dev/ttyAMA0, through pyserial, at 921 600 baud. A pseudo-terminal does not
pace bytes, so what the line could carry is computed (companion.runtime.bandwidth) and checked here:
the bundled scenario's streams fit 921 600 baud, and a line too slow for them is warned about.
Separate OS processes, lockstep, default sensor noise, the bundled scenario, the e2e bounds of
tests/test_e2e_runtime.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest

from companion.config import load_config
from companion.metrics import compute_metrics
from companion.runtime.autopilots.px4 import Px4
from companion.runtime.bandwidth import companion_link_budget
from companion.runtime.flight_log import log_paths, read_csv
from null_modem import NullModem
from test_e2e_runtime import (
    ENV,
    GUARD,
    IDEAL_PX4,
    PATIENT_COMPANION,
    PATIENT_SIM,
    Flown,
    check_bounds,
    ideal_model,
    report,
    spawn,
    stop,
)

pytestmark = pytest.mark.e2e

BAUD = 921_600


def fly_serial(directory: Path, output: str, baud: int = BAUD, *extra: str) -> tuple[Flown, NullModem]:
    """One lockstep flight over the null-modem; the simulator is stopped once the companion exits."""
    truth, log = directory / f"serial_{output}.truth.csv", directory / f"serial_{output}.csv"
    with NullModem() as cable:
        vehicle_end, companion_end = cable.ends
        # the idealized PX4 delivers every stream at the asked rate, so the relayed bytes can be held to
        # the budget computed from those rates (the calibrated one leaves ATTITUDE out of ~17 % of ticks)
        sim = spawn([sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--mavlink", f"{vehicle_end},{baud}",
                     "--truth-log", str(truth), *IDEAL_PX4, *PATIENT_SIM])
        try:
            start = time.monotonic()
            comp = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--connect", f"{companion_end},{baud}",
                                   "--arm", "--output", output, "--log", str(log), "--quiet",
                                   *PATIENT_COMPANION, *(ideal_model() if output == "rates" else ()), *extra],
                                  env=ENV, capture_output=True, text=True, timeout=GUARD)
            wall = time.monotonic() - start
        finally:
            _, _, sim_err = stop(sim)
        relayed = cable.counters
    truth_cols = read_csv(truth)
    flown = Flown(comp.returncode, comp.stdout, comp.stderr, sim_err, log, read_csv(log), truth_cols,
                  json.loads(log_paths(log)[2].read_text()), wall, float(truth_cols["t"][-1]))
    return flown, relayed


@pytest.fixture(scope="module")
def serial_flights(tmp_path_factory):
    """Lazily flown, cached flights, one after the other: output -> (Flown, relay counters)."""
    directory = tmp_path_factory.mktemp("serial")
    cache: dict[str, tuple[Flown, object]] = {}

    def get(output: str) -> tuple[Flown, object]:
        if output not in cache:
            cache[output] = fly_serial(directory, output)
        return cache[output]

    return get


@pytest.mark.parametrize("output", ["motors", "rates"])
def test_serial_lockstep_flight_follows_the_reference_model(serial_flights, output):
    flown, counters = serial_flights(output)
    cfg = load_config()
    m = compute_metrics(flown.flight, flown.truth, cfg.controller)
    report(f"serial {output}", flown, m)
    check_bounds(flown, m, output)   # roll/pitch 0.5° motors / 1.0° rates, yaw 1.0° / 1.5°, takeoff 0.1 m
    assert flown.summary["clock"] == "vehicle" and flown.fallbacks == 0
    assert flown.summary["link"]["rx_bad"] == 0   # a byte stream, not datagrams: every frame parsed whole
    assert counters[0].dropped == 0 and counters[1].dropped == 0
    # what crossed the line fits 921 600 baud: the relay's byte counts over the simulated time agree
    # with the computed budget (the pty is faster than the line; the budget says the line would do)
    # the simulator is a PX4: the companion asks for ODOMETRY (its reset_counter) as well
    budget = companion_link_budget(BAUD, cfg.controller.loop_rate_hz, output,
                                   odometry_hz=Px4.heading_reset_rate_hz or 0.0)
    assert budget.warnings == ()
    down, up = budget.directions
    # The budget counts every byte of the fields the programs fill, so it is close: the setpoints sent
    # while disarmed are trimmed shorter on the wire; commands, parameters and the answers to resent
    # ticks come on top (a few hundred bytes in a flight).
    for relayed, planned in ((counters[0].relayed, down.bytes_per_s), (counters[1].relayed, up.bytes_per_s)):
        assert 0.85 * planned < relayed / flown.sim_time < 1.02 * planned


def _runtime_checks_the_budget() -> bool:
    """True once the runtime asks companion.runtime.bandwidth at start-up (branch runtime, issue 8)."""
    try:
        from companion.runtime.startup import serial_budget_warnings  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.xfail(not _runtime_checks_the_budget(), strict=True,
                   reason="needs branches simproto and runtime (the start-up bandwidth check)")
def test_a_line_too_slow_for_the_streams_is_warned_about(tmp_path):
    flown, _ = fly_serial(tmp_path, "rates", 57_600, "--duration", "0.5")
    assert flown.code == 0, flown.stderr
    warning = companion_link_budget(57_600, 250.0, "rates", odometry_hz=Px4.heading_reset_rate_hz or 0.0).warnings[0]
    assert warning in flown.stderr
