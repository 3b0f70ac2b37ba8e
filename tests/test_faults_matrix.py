"""A representative subset of the fault matrix of DESIGN §7, end to end over real sockets.

Each test flies one row of ``benchmarks/fault_matrix.py`` (the whole matrix is that benchmark):
``sim-bridge``, the fault proxy and ``companion run`` as separate processes, the short scenario, the
fault switched on in the row's phase, and the row's expected outcome judged from the exit code, the
truth log (time to the failsafe in simulation time) and logs that must parse to their last row.
The wall-clock rows here use the rates output, whose 1 s setpoint-loss timeout leaves room for a
busy machine; the motors output's 0.05 s is flown in lockstep. Rows that wait on another branch's fix
are strict xfails, flown shortened (to the takeoff) so that they cost little until then.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fault_matrix as fm

pytestmark = pytest.mark.e2e

SUBSET = [
    "loss5-flight-motors-lockstep",               # loss in lockstep: slower, and the very same flight
    "stall-up-0.3-scenario-motors-lockstep",      # a stall under 0.5 s changes nothing
    "stall-up-2-scenario-motors-lockstep",        # a longer one: the fallback, then motors hold after 0.05 s
    "stall-up-2-scenario-rates-wall",             # setpoint loss: hold after 1 s, exit 4
    "nan-all-scenario-rates-wall",                # NaN telemetry: stale, exit 3 after the link-loss timeout
    "companion-SIGSTOP-2-scenario-rates-wall",    # hold after 1 s; nothing from old data after SIGCONT
]
WAITING = ["second-1/1-scenario-motors-wall", "restart-scenario-rates-wall", "file-size-limit-flight-rates-wall"]


def fly_and_judge(row: fm.Row, tmp_path: Path) -> str:
    o = fm.fly(row, tmp_path)
    why = fm.judge(o)
    print(f"\n[{row.name}] {o.happened()}; failsafe {fm._fmt_failsafe(o)}; logs {o.logs}; {o.wall:.1f} s wall")
    return why


@pytest.mark.parametrize("name", SUBSET)
def test_fault_matrix_row(name, tmp_path):
    why = fly_and_judge(fm.ROW[name], tmp_path)
    assert not why, why


def _waiting(name: str) -> object:
    row = fm.ROW[name]
    return pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=f"needs {row.needs}"))


@pytest.mark.parametrize("name", [_waiting(n) for n in WAITING])
def test_fault_matrix_row_waiting_on_another_branch(name, tmp_path):
    row = fm.ROW[name]
    if row.phase == "scenario":   # at the takeoff, and a 3 s scenario: the same row, sooner over
        row = replace(row, phase="takeoff", comp_args=(*row.comp_args, "--duration", "3"))
    why = fly_and_judge(row, tmp_path)
    assert not why, why


def test_every_row_is_judged_and_named_once():
    names = [r.name for r in fm.ROWS]
    assert len(names) == len(set(names))
    assert set(SUBSET + WAITING) <= set(names)
    for r in fm.ROWS:
        assert r.phase in fm.PHASES and r.clock in ("wall", "lockstep") and r.output in ("motors", "rates")
