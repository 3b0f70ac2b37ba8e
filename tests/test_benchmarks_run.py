"""Every benchmark under benchmarks/ runs, with its smallest arguments, so that none can rot unseen.

Each is run as a user runs it (``python benchmarks/NAME.py ARGS`` from the checkout, the packages on
PYTHONPATH) and must exit as it does when it ran through, print the machine line of
``benchmarks/_machine.py`` (load average and CPU count) and the head of its table. A new file under
benchmarks/ must be listed here: as a benchmark with its smallest arguments, as a module the benchmarks
import, or as one another test runs whole.

The figures are not judged (a smallest run is too short for them, and timings belong to a quiet
machine). The slowest runs are marked ``slow_benchmark`` and skipped unless ``RUN_SLOW_BENCHMARKS=1``
(CI's time); the module docstring of each benchmark says what its arguments mean.
"""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = ROOT / "benchmarks"
RUN_SLOW = os.environ.get("RUN_SLOW_BENCHMARKS") == "1"


@dataclass(frozen=True)
class Run:
    """One benchmark's smallest run: its arguments, a text its output must hold, the exits it may end with."""

    args: tuple[str, ...]
    expect: str
    exits: tuple[int, ...] = (0,)
    slow: bool = False
    absent: str | None = None  # a text that says the run did not fly


#: exit 1 = "ran through, a figure outside its bound": a 2 s scenario is not what the bounds are for
JUDGED = (0, 1)

RUNS: dict[str, Run] = {
    "ardupilot_angle_path.py": Run(("--seeds", "0"), "roll"),
    "ardupilot_personality.py": Run(("--gains", "10", "--scenario", "steps", "--no-per-axis", "--duration", "2"),
                                    "one gain k=10"),
    "bench_campaign.py": Run(("--quick",), "flights/min", slow=True),
    "bench_control_step.py": Run(("--steps", "300"), "median µs"),
    "bench_design.py": Run(("--repeat", "1"), "evaluations"),
    "bench_link_receive.py": Run(("--ticks", "200"), "median"),
    "bench_lockstep.py": Run(("--seconds", "1"), "x real time"),
    "bench_physics.py": Run(("--seconds", "0.2", "--repeat", "1"), "steps/s"),
    "bench_runtime.py": Run(("--smoke",), "x real time", slow=True),
    "bench_slow_cpu.py": Run(("--quick",), "Pi 4 (est.)"),
    "calibrated_px4_flights.py": Run(("--only-nominal", "--options", "default", "--duration", "2"),
                                     "| nominal | default |", JUDGED),
    "fault_matrix.py": Run(("--only", "stall-down-2-scenario-motors-lockstep"), "rows pass", JUDGED),
    "fuzz_mavlink.py": Run(("--target", "sim", "--state", "waiting", "--frames", "2000"), "frames"),
    "identified_flights.py": Run(("--personality", "px4", "--model", "bundled", "--identify", "no", "--seed", "0",
                                  "--duration", "2"), "| px4_bundled_0 |", JUDGED),
    "identify_in_flight.py": Run(("--cases", "21:0.04", "--jobs", "2", "--duration", "2"), "Flight-log judge",
                                 slow=True),
    "identify_rate_loop.py": Run((), "fits: first order"),
    "probe_receive_flood.py": Run(("--frames", "20000"), "frames"),
    "profile_tick.py": Run(("--quick",), "core step"),
    "rates_output_study.py": Run(("--study", "default"), "| default |"),
    "real_px4_comparison.py": Run(("--only", "idealized", "--duration", "2"), "roll, max deviation"),
    "run_all.py": Run(("--only", "bench_design.py", "--out", "out"), "outputs and index.md"),
    "stream_delivery.py": Run(("--seconds", "1"), "Hz"),
    "timing_comparison.py": Run(("--only", "lockstep", "--seeds", "0", "--duration", "2"), "lockstep ",
                                 absent="no flight ended 0"),
}

#: modules the benchmarks import, not benchmarks of their own
HELPERS = {"_machine.py", "flight_pair.py", "fuzz_accounting.py", "fuzz_frames.py"}
#: benchmarks another test runs whole
RUN_ELSEWHERE = {"docs_figures.py": "tests/test_docs_figures.py"}

MACHINE_LINE = "machine: load average "


def test_every_benchmark_is_listed() -> None:
    files = {p.name for p in BENCHMARKS.glob("*.py")}
    listed = set(RUNS) | HELPERS | set(RUN_ELSEWHERE)
    assert files - listed == set(), "benchmarks without a smallest run in tests/test_benchmarks_run.py"
    assert listed - files == set(), "listed in tests/test_benchmarks_run.py but not under benchmarks/"
    for name, test in RUN_ELSEWHERE.items():
        assert name in (ROOT / test).read_text(encoding="utf-8"), f"{test} does not run {name}"


def test_every_benchmark_prints_the_machine() -> None:
    """Every benchmark (not the modules they import) prints the shared machine line with its figures."""
    for name in set(RUNS) | set(RUN_ELSEWHERE):
        text = (BENCHMARKS / name).read_text(encoding="utf-8")
        assert "print_machine()" in text, f"{name} does not print the machine line"


def _params() -> list[object]:
    marks = {True: [pytest.mark.slow_benchmark,
                    pytest.mark.skipif(not RUN_SLOW, reason="slow: RUN_SLOW_BENCHMARKS=1 runs it")], False: []}
    return [pytest.param(name, run, id=name.removesuffix(".py"), marks=marks[run.slow])
            for name, run in sorted(RUNS.items())]


@pytest.mark.parametrize(("name", "run"), _params())
def test_benchmark_runs(name: str, run: Run, tmp_path: Path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
               MAVLINK20="1")
    proc = subprocess.run([sys.executable, str(BENCHMARKS / name), *run.args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    tail = (proc.stdout[-1500:] + "\n--- stderr ---\n" + proc.stderr[-1500:])
    assert proc.returncode in run.exits, f"{name} exited {proc.returncode}\n{tail}"
    assert MACHINE_LINE in proc.stdout, f"{name} printed no machine line\n{tail}"
    assert run.expect in proc.stdout, f"{name}'s output lacks {run.expect!r}\n{tail}"
    if run.absent is not None:
        assert run.absent not in proc.stdout, f"{name}'s output says {run.absent!r}\n{tail}"


def test_bench_runtime_full_step_runs() -> None:
    """bench_runtime's full step (its part 1, in process) against today's link: the part that crashed once
    (the link reads UDP from ``conn.port``) runs in CI even where the slow whole run is skipped."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import bench_runtime
    finally:
        sys.path.remove(str(BENCHMARKS))
    for output in ("motors", "rates"):
        median, p99 = bench_runtime.step_cost(output, 50, with_log=True, bundled=True)
        assert 0.0 < median <= p99
