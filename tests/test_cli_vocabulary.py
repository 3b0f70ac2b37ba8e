"""The command lines of both programs: --help everywhere, no prefix matching, one flag vocabulary.

Issue 17 items 7 (``compare --help`` crashed), 8 (``compare --seed 1`` was taken as ``--seeds 1``) and
9 (one spelling per meaning across subcommands, old spellings kept as hidden aliases; an unknown flag
shows its subcommand's usage).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import SUBCOMMANDS, build_parser, main
from companion.runtime.demo_command import companion_args, configure_parser, simulator_command
from companion.runtime.flight_log import read_csv
from sim_bridge import cli as sim_cli
from sim_bridge import fault_proxy

ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """Every parser below ``parser`` by its prog (``companion config copy``), recursively."""
    found = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found[sub.prog] = sub
                found.update(_subparsers(sub))
    return found


def _options(command: str) -> set[str]:
    return set(_subparsers(build_parser())[f"companion {command}"]._option_string_actions)


COMPANION_HELP = [[name] for name in SUBCOMMANDS] + [["config", action] for action in ("list", "path", "copy")]


@pytest.mark.parametrize("flag", ["--help", "-h"])
@pytest.mark.parametrize("argv", [[], *COMPANION_HELP], ids=lambda a: " ".join(a) or "companion")
def test_every_companion_help_exits_0_with_its_usage(argv, flag, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([*argv, flag])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: " + " ".join(["companion", *argv]))
    assert "Traceback" not in out


@pytest.mark.parametrize("program", [sim_cli, fault_proxy], ids=["sim-bridge", "mavlink-fault-proxy"])
@pytest.mark.parametrize("flag", ["--help", "-h"])
def test_sim_bridge_and_fault_proxy_help_exit_0(program, flag, capsys):
    with pytest.raises(SystemExit) as exit_:
        program.build_parser().parse_args([flag])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.startswith("usage: " + program.build_parser().prog)


def test_the_console_scripts_help_as_processes():
    for module in ("companion.cli", "sim_bridge.cli", "sim_bridge.fault_proxy"):
        proc = subprocess.run([sys.executable, "-m", module, "--help"], env=ENV, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0 and proc.stdout.startswith("usage: "), (module, proc.stderr)
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "compare", "-h"], env=ENV, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0 and "mass and inertia +20 %" in " ".join(proc.stdout.split()), proc.stderr


def test_no_parser_matches_prefixes():
    parsers = {"companion": build_parser(), **_subparsers(build_parser()),
               "sim-bridge": sim_cli.build_parser(), "mavlink-fault-proxy": fault_proxy.build_parser()}
    assert {"companion run", "companion compare", "companion config copy"} <= set(parsers)
    assert [name for name, p in parsers.items() if p.allow_abbrev] == []


@pytest.mark.parametrize(("argv", "usage", "unknown"), [
    (["compare", "--seed", "1"], "usage: companion compare", "--seed 1"),    # was taken as --seeds 1
    (["run", "--conect", "udpin:0.0.0.0:14540"], "usage: companion run", "--conect udpin:0.0.0.0:14540"),
    (["demo", "--out", "x"], "usage: companion demo", "--out x"),            # demo never had --out
    (["campaign", "--flight", "3"], "usage: companion campaign", "--flight 3"),
    (["plot", "a.csv", "b.csv"], "usage: companion plot", "b.csv"),
])
def test_a_near_miss_is_an_error_with_the_subcommands_usage(argv, usage, unknown, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(usage)
    assert err.strip().splitlines()[-1] == f"{usage[7:]}: error: unrecognized arguments: {unknown}"


def test_sim_bridge_and_the_proxy_refuse_a_prefix(capsys):
    assert subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--lock"], env=ENV, capture_output=True,
                          timeout=60).returncode == 2
    with pytest.raises(SystemExit) as exit_:
        fault_proxy.build_parser().parse_args(["--dur", "1"])
    assert exit_.value.code == 2
    assert "unrecognized arguments: --dur" in capsys.readouterr().err


@pytest.mark.parametrize(("meaning", "flag", "commands"), [
    ("a folder written", "--out-dir", ("demo", "compare", "campaign", "plot")),
    ("parallel workers", "--jobs", ("compare", "campaign")),
    ("one configuration key", "--set", ("design", "run", "identify", "preflight", "demo", "compare", "campaign",
                                        "plot")),
    ("the configuration", "--config", ("design", "run", "identify", "preflight", "demo", "compare", "campaign",
                                       "plot")),
    ("the loop rate", "--rate", ("design", "run", "identify", "preflight", "demo")),
    ("no progress lines", "--quiet", ("run", "identify", "demo", "compare", "campaign")),
    ("one seed", "--seed", ("demo",)),
    ("how many seeds", "--seeds", ("compare",)),
])
def test_one_spelling_per_meaning(meaning, flag, commands):
    assert [c for c in commands if flag not in _options(c)] == [], meaning
    assert "--set" in sim_cli.build_parser()._option_string_actions


@pytest.mark.parametrize(("argv", "dest", "value", "new"), [
    (["compare", "--out", "d"], "out_dir", "d", "--out-dir"),
    (["campaign", "--out", "d"], "out_dir", "d", "--out-dir"),
    (["plot", "log.csv", "--out", "d"], "out_dir", "d", "--out-dir"),
    (["campaign", "--workers", "3"], "jobs", 3, "--jobs"),
])
def test_old_spellings_still_work_hidden_and_say_the_new_one(argv, dest, value, new, capsys):
    args = build_parser().parse_args(argv)
    assert getattr(args, dest) == value
    assert f"warning: {argv[-2]} is now {new}" in capsys.readouterr().err
    assert not re.search(f"{argv[-2]}(?![-\\w])", _subparsers(build_parser())[f"companion {argv[0]}"].format_help())
    assert getattr(build_parser().parse_args(argv[:-2]), dest) != value   # the default when not given


def test_design_takes_set(capsys):
    assert main(["design", "--json", "--set", "controller.loop_rate_hz=500"]) == 0
    assert json.loads(capsys.readouterr().out)["loop_rate_hz"] == 500
    assert main(["design", "--set", "controller.observer.epsilon=0"]) == 2
    assert capsys.readouterr().err.strip() == ("companion design: error: --set: controller.observer.epsilon: "
                                               "must be positive, got 0.0")


def _demo_args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    configure_parser(parser)
    return parser.parse_args(list(argv))


def test_demo_hands_each_program_the_set_items_of_the_sections_it_reads(tmp_path):
    args = _demo_args("--rate", "125", "--set", "sim.seed=7", "--set", "controller.observer.epsilon=0.02",
                      "--set", "vehicle.mass=1.1", "--set", "autopilot.land_speed=0.6")
    run = companion_args(args, 14999, "motors", tmp_path / "f.csv")
    assert run.set == ["controller.observer.epsilon=0.02", "vehicle.mass=1.1", "autopilot.land_speed=0.6"]
    assert run.rate == 125.0
    sim = simulator_command(args, 14999, tmp_path / "t.csv")
    assert [sim[i + 1] for i, a in enumerate(sim) if a == "--set"] == ["sim.seed=7", "vehicle.mass=1.1",
                                                                      "autopilot.land_speed=0.6"]


@pytest.mark.e2e
def test_demo_flies_with_rate_and_set_for_both_programs(tmp_path):
    """Over UDP, lockstep, two processes: --set sim.* reaches the simulator only (the companion refuses sim
    keys), --rate the companion."""
    scenario = tmp_path / "short.yaml"
    scenario.write_text("duration: 2.0\nsegments:\n  - {at: 0.0, channel: altitude, kind: step, to: 1.0}\n",
                        encoding="utf-8")
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "demo", "--output", "motors", "--scenario",
                           str(scenario), "--out-dir", str(out), "--quiet", "--no-plots", "--rate", "125",
                           "--set", "sim.seed=7"], env=ENV, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr
    assert "seed 7" in (out / "sim_motors.log").read_text(encoding="utf-8")
    t = [float(x) for x in read_csv(out / "flight_motors.csv")["t"]]
    steps = {round(b - a, 4) for a, b in itertools.pairwise(t)}
    assert steps == {0.008}, steps


@pytest.mark.e2e
def test_compare_quiet_prints_no_progress(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "compare", "--out-dir", str(tmp_path / "c"),
                           "--conditions", "nominal", "--laws", "hgo", "--seeds", "1", "--jobs", "1", "--no-plots",
                           "--quiet", "--set", "controller.observer.epsilon=0.02"],
                          env=ENV, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "flights/min" not in proc.stderr
    assert Path(tmp_path / "c" / "compare_table.md").exists()
