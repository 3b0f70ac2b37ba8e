"""Fuzzing `sim-bridge` and `companion run` as separate processes over UDP, in each of their states.

About 10⁴ hostile datagrams per process and state (the 10⁶ runs are the benchmark
``benchmarks/fuzz_mavlink.py``): waiting for the peer, armed and flying in lockstep, and landing
(over repeated landings). Each run shows 0 crashes (expected exit codes, no traceback), 0 hangs (no
silence from the process), and every datagram accounted for: the process's own counters hold exactly
the frames the fuzzer's model of DESIGN §3 puts in each bucket, and the kernel dropped none. Flights
fuzzed from a third address still end 0 within the end-to-end bounds, and no setpoint from a source
the configuration does not allow is flown. Timeouts are guards; nothing here is a timing assertion.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fuzz_mavlink as fz

pytestmark = pytest.mark.e2e


def check(run: fz.FuzzRun) -> None:
    print(f"\n[{run.target} {run.state}] {run.send.sent} frames, {run.send.fps:.0f} fps, {run.wall:.1f} s, "
          f"flights {run.flights}, exit codes {run.exit_codes}, longest silence {run.longest_gap:.2f} s, "
          f"pauses {run.send.waits}")
    print(run.accounting.table())
    assert run.send.sent > 0
    assert run.tracebacks == 0
    assert run.crashes == 0, (run.exit_codes, run.flight_checks, run.notes)
    assert run.failed_flights == 0, (run.exit_codes, run.flight_checks, run.notes)
    assert run.longest_gap < fz.HANG_GAP
    assert run.accounting.kernel_drops == 0
    assert run.accounting.ok, run.accounting.table()
    assert not run.flight_checks, run.flight_checks


@pytest.mark.parametrize("target", fz.TARGETS)
def test_waiting(target):
    check(fz.run_waiting(target, 10_000, seed=1))


@pytest.mark.parametrize("target", fz.TARGETS)
def test_waiting_on_a_signed_link(target):
    run = fz.run_waiting(target, 2000, seed=2, signed=True)
    check(run)
    assert run.send.by_kind["unsigned"] and run.send.by_kind["wrong_key"] and run.send.by_kind["old_timestamp"]
    assert run.accounting.predicted["bad_signature"] > 0


@pytest.mark.parametrize("target", fz.TARGETS)
def test_lockstep_flight_fuzzed_from_a_third_address(target):
    run = fz.run_flights(target, "flying", 10_000, seed=3, scenario=fz.SHORT_SCENARIO)
    check(run)
    assert run.flights == 1 and run.exit_codes == [0]
    if target == "sim":   # every fuzzed setpoint came from a source not allowed, and none was flown
        assert run.accounting.predicted["foreign_setpoint"] > 0
        assert run.accounting.predicted["setpoint"] == 0


@pytest.mark.parametrize("target", fz.TARGETS)
def test_repeated_landings_fuzzed(target):
    run = fz.run_flights(target, "landing", 6000, seed=4, chunk=500)
    check(run)


@pytest.mark.parametrize("target", fz.TARGETS)
def test_signed_flight_fuzzed_with_unsigned_wrongly_signed_and_replayed_frames(target):
    run = fz.run_flights(target, "flying", 2000, seed=5, signed=True, spoofed=target == "sim", duration=3.0)
    check(run)
    assert run.send.by_kind["replayed"] and run.send.by_kind["unsigned"]


def test_frames_with_the_vehicles_ids_from_another_address_are_not_believed():
    check(fz.run_flights("companion", "flying", 2000, seed=6, spoofed=True, scenario=fz.SHORT_SCENARIO))


def test_commands_from_a_source_not_allowed_are_not_acted_on_in_flight():
    check(fz.run_flights("sim", "flying", 3000, seed=7, commands=True, scenario=fz.SHORT_SCENARIO))


@pytest.mark.parametrize("target", fz.TARGETS)
def test_a_forged_frame_on_the_peers_stream_does_not_block_it(target):
    check(fz.run_flights(target, "flying", 1000, seed=8, signed=True, forgery=True, scenario=fz.SHORT_SCENARIO))
