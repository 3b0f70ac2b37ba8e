"""A representative subset of the fault matrix of DESIGN §7, end to end over real sockets.

Each test flies one row of ``benchmarks/fault_matrix.py`` (the whole matrix is that benchmark):
``sim-bridge``, the fault proxy and ``companion run`` as separate processes, the short scenario, the
fault switched on in the row's phase, and the row's expected outcome judged from the exit code, the
truth log (time to the failsafe in simulation time) and logs that must parse to their last row.
The wall-clock rows here use the rates output, whose 1 s setpoint-loss timeout leaves room for a
busy machine; the motors output's 0.05 s is flown in lockstep. Rows that need only the start of a
flight (a second vehicle, a restart, a file-size limit) are flown shortened.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import pytest
import yaml

from companion.config import read_config_tree

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import fault_matrix as fm

pytestmark = pytest.mark.e2e

SUBSET = [
    "stall-up-0.3-scenario-motors-lockstep",      # a stall under 0.5 s changes nothing
    "stall-up-2-scenario-motors-lockstep",        # a longer one: the fallback, then motors hold after 0.05 s
    "stall-up-2-scenario-rates-wall",             # setpoint loss: hold after 1 s, exit 4
    "nan-all-scenario-rates-wall",                # NaN telemetry: stale, exit 3 after the link-loss timeout
    "companion-SIGSTOP-2-scenario-rates-wall",    # hold after 1 s; nothing from old data after SIGCONT
]
SHORTENED = [
    "second-1/1-scenario-rates-wall",
    "restart-scenario-rates-wall",
    "file-size-limit-flight-rates-wall",
]


def fly_and_judge(row: fm.Row, tmp_path: Path) -> str:
    o = fm.fly(row, tmp_path)
    why = fm.judge(o)
    print(f"\n[{row.name}] {o.happened()}; failsafe {fm._fmt_failsafe(o)}; logs {o.logs}; {o.wall:.1f} s wall")
    return why


#: Lockstep rows that must change nothing: flown with 5 s wall-clock timeouts (the simulator's
#: fallback, the companion's link loss) and a 20 ms resend interval, so that a machine that stalls a
#: process for half a second cannot fail them; the flight log holds vehicle-clock data only, so it
#: still has to equal the unfaulted flight's. The benchmark flies them with the defaults.
PATIENT = {"stall-up-0.3-scenario-motors-lockstep"}


@pytest.fixture(scope="module")
def patient_config(tmp_path_factory) -> Path:
    tree = read_config_tree()
    tree["autopilot"]["lockstep_fallback_timeout"] = 5.0
    tree["autopilot"]["lockstep_resend_interval"] = 0.02   # a lost tick or answer costs 20 ms, not 100
    path = tmp_path_factory.mktemp("patient") / "sim.yaml"
    path.write_text(yaml.safe_dump(tree, sort_keys=False), encoding="utf-8")
    return path


@pytest.mark.parametrize("name", SUBSET)
def test_fault_matrix_row(name, tmp_path, patient_config):
    row = fm.ROW[name]
    if name in PATIENT:
        row = replace(row, sim_args=(*row.sim_args, "--config", str(patient_config)),
                      comp_args=(*row.comp_args, "--set", "controller.link.link_loss_timeout=5.0"))
    why = fly_and_judge(row, tmp_path)
    assert not why, why


@pytest.mark.parametrize("name", SHORTENED)
def test_fault_matrix_row_shortened(name, tmp_path):
    """Rows that need only the start of a flight: at the takeoff, and a 3 s scenario."""
    row = fm.ROW[name]
    if row.phase == "scenario":
        row = replace(row, phase="takeoff", comp_args=(*row.comp_args, "--duration", "3"))
    why = fly_and_judge(row, tmp_path)
    assert not why, why


def test_every_row_is_judged_and_named_once():
    names = [r.name for r in fm.ROWS]
    assert len(names) == len(set(names))
    assert set(SUBSET) | {p if isinstance(p, str) else p.values[0] for p in SHORTENED} <= set(names)
    for r in fm.ROWS:
        assert r.phase in fm.PHASES and r.clock in ("wall", "lockstep") and r.output in ("motors", "rates")
