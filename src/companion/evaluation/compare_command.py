"""`companion compare`: every law under every condition of DESIGN §6, in process, with the same seeds.

Writes into ``--out`` (default ``compare_out/``): ``compare_flights.csv`` (one row per flight),
``compare_table.csv`` (per law, output and condition: mean and spread of every figure),
``compare_table.md`` (the human table with mean ± spread), ``compare_roll_overlay.png`` (the laws'
roll doublets per condition, seed 0) and prints the table (means).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from companion.config import ConfigError, load_config
from companion.config.command_line import (
    add_config_flag,
    add_jobs,
    add_out_dir,
    add_quiet,
    add_set_flag,
    config_overrides,
    help_text,
)
from companion.config.output_paths import check_output_dir, create_output_dir
from companion.core.laws import CascadeLaw
from companion.evaluation.compare import (
    LAW_OUTPUTS,
    CompareInterrupted,
    aggregate,
    default_jobs,
    format_markdown,
    format_text,
    plan,
    run_all,
    write_csv,
)
from companion.evaluation.conditions import CONDITIONS
from companion.evaluation.stop_signals import sigterm_as_interrupt
from companion.runtime import EXIT_INTERRUPTED
from companion.scenario import load_scenario


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Register the flags of `companion compare`."""
    laws = sorted({law for law, _ in LAW_OUTPUTS})
    parser.description = (
        "Fly the bundled scenario in process with every law (hgo, true_rates, finite_difference, cascade; "
        "hgo and cascade also on the rates output) under every condition of DESIGN §6, with the same "
        "simulator seeds for every law, and write the table (CSV, Markdown) and the roll-doublet overlay.")
    add_out_dir(parser, "compare_out", old="--out")
    parser.add_argument("--conditions", metavar="NAME", nargs="+", default=list(CONDITIONS),
                        help=help_text("conditions to fly (default all): " + ", ".join(
                            f"{c.name} ({c.title})" for c in CONDITIONS.values())))
    parser.add_argument("--laws", metavar="LAW", nargs="+", default=None,
                        help="laws to fly (default all): " + ", ".join(laws))
    parser.add_argument("--seeds", type=int, metavar="N", default=3,
                        help="simulator seeds 0..N-1, the same for every law (default 3)")
    add_config_flag(parser, "the companion's configuration; the simulator starts from the same file before each "
                            "condition's change")
    parser.add_argument("--scenario", metavar="FILE", help="scenario YAML (default: the bundled one)")
    add_set_flag(parser)
    add_jobs(parser)
    parser.add_argument("--no-plots", action="store_true", help="skip the overlay figure")
    add_quiet(parser, "no progress line (the table and the files are still printed)")


def run(args: argparse.Namespace) -> int:
    """Entry point of `companion compare`: 0 done, 2 usage or configuration error, 130 interrupted (the
    table of the flights that finished written)."""
    with sigterm_as_interrupt():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    for name in args.conditions:
        if name not in CONDITIONS:
            raise ConfigError("--conditions", name, "unknown condition (expected one of "
                              + ", ".join(CONDITIONS) + ")")
    known_laws = {law for law, _ in LAW_OUTPUTS}
    for name in args.laws or ():
        if name not in known_laws:
            raise ConfigError("--laws", name, "unknown law (expected one of " + ", ".join(sorted(known_laws)) + ")")
    if args.seeds < 1:
        raise ConfigError("--seeds", "N", f"must be at least 1, got {args.seeds}")
    jobs = default_jobs() if args.jobs is None else args.jobs
    if jobs < 1:
        raise ConfigError("--jobs", "N", f"must be at least 1, got {jobs}")
    check_output_dir(args.out_dir, "--out-dir")
    overrides, labels = config_overrides(args.set)
    cfg = load_config(args.config, overrides=overrides, override_labels=labels)  # errors before anything flies
    load_scenario(args.scenario, cfg.controller.envelope, cfg.source_of)
    out = create_output_dir(args.out_dir, "--out-dir")
    print("\n".join(CascadeLaw(cfg.vehicle, cfg.controller).describe()))
    print(f"finite_difference: backward difference, first-order low-pass at "
          f"{cfg.controller.finite_difference.corner:g} rad/s")
    tasks = plan(args.conditions, args.seeds, args.laws, args.config, args.scenario, tuple(args.set))
    print(f"compare: {len(tasks)} flights ({len(args.conditions)} conditions, seeds 0..{args.seeds - 1}) "
          f"on {jobs} worker process{'es' if jobs > 1 else ''}", flush=True)
    start = time.monotonic()

    def progress(done: int, total: int) -> None:
        if args.quiet:
            return
        rate = done / max(time.monotonic() - start, 1e-9)
        sys.stderr.write(f"\rcompare: {done}/{total} flights, {rate * 60:.1f} flights/min")
        sys.stderr.flush()

    try:
        rows = run_all(tasks, jobs, progress)
    except CompareInterrupted as stop:
        sys.stderr.write("\n")
        rows = stop.rows
        kept = ["compare_flights.csv", "compare_table.csv", "compare_table.md"] if rows else []
        print(f"compare: interrupted; {len(rows)} of {len(tasks)} flights had finished"
              + (f": their table below and in {out}/ ({', '.join(kept)}); the others were not flown (no figure)"
                 if rows else ": nothing kept"), file=sys.stderr, flush=True)
        if rows:
            print(write_tables(out, rows, args.seeds, interrupted=len(tasks)))
        return EXIT_INTERRUPTED
    if not args.quiet:
        sys.stderr.write("\n")
    print(write_tables(out, rows, args.seeds))
    files = ["compare_flights.csv", "compare_table.csv", "compare_table.md"]
    if not args.no_plots:
        from companion.evaluation.plots import PlotsUnavailable, roll_overlay
        try:
            files += roll_overlay(rows, args.conditions, {k: c.title for k, c in CONDITIONS.items()},
                                  out / "compare_roll_overlay.png")
        except PlotsUnavailable as exc:
            print(f"compare: {exc}")
    bad = [r for r in rows if not r["completed"]]
    for r in bad:
        print(f"compare: {r['law']} {r['output']} {r['condition']} seed {r['seed']}: {r['outcome']}")
    print(f"compare: {len(rows)} flights in {time.monotonic() - start:.0f} s; wrote {', '.join(files)} in {out}/")
    return 0


def write_tables(out: Path, rows: list[dict[str, Any]], seeds: int, interrupted: int | None = None) -> str:
    """Write the flights, the table (CSV) and the human table (Markdown) of ``rows`` into ``out``; returns
    the table for a terminal. ``interrupted``: the number of flights planned, when not all finished."""
    aggs = aggregate(rows)
    write_csv(out / "compare_flights.csv", rows)
    write_csv(out / "compare_table.csv", aggs)
    partial = ("" if interrupted is None else
               f"**Interrupted: {len(rows)} of {interrupted} flights finished; the table holds those only.** ")
    header = (f"{partial}Comparison: {len(rows)} flights, seeds 0..{seeds - 1}; mean ± spread (std) over the seeds. "
              "Angles: the largest over roll, pitch, yaw (max) or their RMS; deviations from the reference "
              "model (ref) and from the command (cmd); motor variation: RMS change per control period of the "
              "applied motor commands (Ω/Ω_max); — where the law does not estimate that rate.\n\n")
    (out / "compare_table.md").write_text(header + format_markdown(aggs), encoding="utf-8")
    return format_text(aggs)
