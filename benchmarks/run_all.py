"""Every benchmark of the README's table in one run, each one's output kept: where the table's figures come from.

Runs the benchmarks one after another, as a user runs them (``python benchmarks/NAME.py ARGS`` from
the checkout, the packages on PYTHONPATH), with the arguments the README's table gives, and writes
each one's output to ``OUT/NAME.txt`` and an index ``OUT/index.md``: per benchmark its arguments, exit
code, wall time and the machine's load average before and after. Nothing runs beside them, so the
speed figures are of one machine in one state; the flight benchmarks (``--group flights``) are
deterministic lockstep or in-process flights whose figures do not depend on the load.

Left out: the hostile-input and fault benchmarks (``fuzz_mavlink.py``, ``fault_matrix.py``,
``probe_receive_flood.py``), whose figures are docs/faults.md's, from their own runs.

Run: ``python benchmarks/run_all.py --out DIR [--group speed|flights|all] [--only NAME ...]``
(``--list`` prints the runs without running them).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from _machine import machine_line, print_machine

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"


@dataclass(frozen=True)
class TableRun:
    """One row's run: the script, its arguments, its group (``speed``: needs a quiet machine)."""

    script: str
    args: tuple[str, ...] = ()
    group: str = "flights"


#: the README's table, in its order
RUNS: tuple[TableRun, ...] = (
    TableRun("bench_control_step.py", group="speed"),
    TableRun("bench_runtime.py", ("--quick",), group="speed"),
    TableRun("bench_lockstep.py", ("--seconds", "20"), group="speed"),
    TableRun("bench_physics.py", group="speed"),
    TableRun("bench_link_receive.py", group="speed"),
    TableRun("profile_tick.py", group="speed"),
    TableRun("bench_campaign.py", ("--flights", "24", "--workers", "1,2", "--batch-size", "4"), group="speed"),
    TableRun("bench_slow_cpu.py", group="speed"),
    TableRun("bench_design.py", group="speed"),
    TableRun("identified_flights.py", ("--personality", "px4", "ardupilot", "--model", "bundled", "wrong",
                                       "--identify", "yes", "--seed", "0", "7", "--jobs", "2")),
    TableRun("identified_flights.py", ("--personality", "px4", "ardupilot", "--model", "bundled", "handset",
                                       "--identify", "no", "--seed", "0", "7", "--jobs", "2")),
    TableRun("ardupilot_angle_path.py"),
    TableRun("identify_in_flight.py", ("--jobs", "2")),
    TableRun("rates_output_study.py", ("--sih", "--study", "disturbance", "--seeds", "0", "1", "2", "3", "4", "5")),
    TableRun("rates_output_study.py", ("--sih", "--study", "takeoff-floor")),
    TableRun("calibrated_px4_flights.py", ("--seed", "0")),
    TableRun("identify_rate_loop.py", ("--autopilot", "px4_ideal")),
    TableRun("identify_rate_loop.py", ("--config", "src/companion/data/sih_vehicle.yaml", "--noise-free")),
    TableRun("identify_rate_loop.py", ("--realise",)),
    TableRun("identify_rate_loop.py", ("--autopilot", "ardupilot", "--step", "0.05", "0.2", "0.5", "--noise-free")),
    TableRun("stream_delivery.py", ("--config", "src/companion/data/sih_vehicle.yaml")),
    TableRun("ardupilot_personality.py"),
    TableRun("real_px4_comparison.py"),
    TableRun("timing_comparison.py", ("--seeds", "0"), group="speed"),
    TableRun("docs_figures.py"),
)


def output_name(run: TableRun, index: int) -> str:
    """``NN_script-args.txt``: the order of the run and what it ran, in a file name."""
    tag = "_".join(a.strip("-").replace("/", "-").replace(",", "-") for a in run.args)[:60]
    return f"{index:02d}_{run.script[:-3]}{'_' + tag if tag else ''}.txt"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="directory for the outputs and index.md (required unless --list)")
    ap.add_argument("--group", choices=("speed", "flights", "all"), default="all",
                    help="speed: the timing benchmarks (a quiet machine); flights: the deterministic ones")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="only these scripts (e.g. bench_physics.py)")
    ap.add_argument("--list", action="store_true", help="print the runs and exit")
    a = ap.parse_args(argv)
    chosen = [(i, r) for i, r in enumerate(RUNS, 1)
              if (a.group == "all" or r.group == a.group) and (not a.only or r.script in a.only)]
    if a.only:
        unknown = sorted(set(a.only) - {r.script for r in RUNS})
        if unknown:
            ap.error(f"--only: not in the table: {', '.join(unknown)}")
    if a.list:
        for i, r in chosen:
            print(f"{i:2d} [{r.group}] python benchmarks/{r.script} {' '.join(r.args)}")
        return 0
    if a.out is None:
        ap.error("--out DIR is required")
    a.out.mkdir(parents=True, exist_ok=True)
    print_machine()
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")]))}
    rows = ["| # | command | exit | wall s | machine before | machine after |", "| --- | --- | --- | --- | --- | --- |"]
    failed = 0
    for i, r in chosen:
        before = machine_line().removeprefix("machine: ")
        start = time.monotonic()
        cmd = [sys.executable, str(BENCHMARKS / r.script), *r.args]
        print(f"[{i}] python benchmarks/{r.script} {' '.join(r.args)}", flush=True)
        with open(a.out / output_name(r, i), "w", encoding="utf-8") as out:
            rc = subprocess.run(cmd, cwd=ROOT, env=env, stdout=out, stderr=subprocess.STDOUT).returncode
        wall = time.monotonic() - start
        failed += rc not in (0, 1)   # 1: ran through with a figure outside its bound
        rows.append(f"| {i} | `python benchmarks/{r.script} {' '.join(r.args)}` | {rc} | {wall:.0f} | {before} | "
                    f"{machine_line().removeprefix('machine: ')} |")
        print(f"    exit {rc}, {wall:.0f} s", flush=True)
    (a.out / "index.md").write_text("\n".join(rows) + "\n", encoding="utf-8")
    print(f"outputs and index.md in {a.out}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
