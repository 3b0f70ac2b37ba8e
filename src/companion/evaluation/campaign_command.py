"""`companion campaign`: a Monte Carlo robustness campaign of seeded in-process flights on Dask.

    companion campaign [--flights N] [--spec FILE] [--scheduler ADDRESS] [--out-dir DIR] [--resume]
    companion campaign --out-dir DIR --replay ID [--mavlink-logs FLIGHT TRUTH]
    companion campaign --sweep epsilon,loop_rate [--out-dir DIR]

Each flight draws the vehicle, sensors, environment and (rates output) rate loop from the spec
(:mod:`companion.evaluation.campaign_spec`, the bundled DESIGN §6 default), flies the scenario in
process and records its metrics. Batches of flights run as tasks on a Dask LocalCluster (one
single-threaded worker process per core) or on the cluster whose scheduler ``--scheduler`` names;
each finished batch becomes a Parquet part file in ``OUT/flights/``. ``--resume`` flies only the
batches without one. The report (printed, and ``OUT/report.md``) and its figures follow the flights.

Exit status: 0 done; 1 a replay over MAVLink differed beyond the tolerance, or a task failed on the
cluster; 2 usage or configuration error (also: the campaign extra is missing, the scheduler cannot be
reached); 130 interrupted (the finished batches are kept).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import io
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from companion.config import Config, ConfigError, load_config, resolve_input_file
from companion.config.command_line import (
    add_config_flag,
    add_jobs,
    add_out_dir,
    add_quiet,
    add_set_flag,
    config_overrides,
)
from companion.config.output_paths import check_output_dir, create_output_dir
from companion.evaluation.campaign_spec import CampaignSpec, load_spec
from companion.evaluation.config_edit import config_tree
from companion.evaluation.stop_signals import sigterm_as_interrupt
from companion.runtime import EXIT_INTERRUPTED
from companion.scenario import load_scenario

EXIT_DIFFERS = 1
EXIT_TASK_FAILED = 1
#: A flight over MAVLink matches its in-process replay when every compared figure is within
#: max(REL_TOL × the in-process value, the absolute tolerance of its unit): values cross the wire
#: as float32, and the deviations are maxima of small differences.
REL_TOL = 0.05
ABS_TOL = {"angle": math.radians(0.01), "z": 0.001, "rate": 0.002}


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Register the flags of `companion campaign`."""
    parser.description = (
        "Monte Carlo robustness campaign: seeded in-process flights whose vehicle, sensors, environment and rate "
        "loop are drawn from a spec (default: DESIGN §6's, bundled), run as Dask tasks (a LocalCluster, or "
        "--scheduler), written as Parquet part files per finished batch, then a report with the success rate, "
        "percentiles, a Spearman sensitivity ranking and the worst flights with what reproduces each.")
    parser.add_argument("--flights", type=int, metavar="N", help="number of flights (default: the spec's)")
    parser.add_argument("--spec", metavar="FILE", help="campaign spec YAML (default: the bundled DESIGN §6 spec)")
    add_config_flag(parser, "the companion's configuration, and the simulator's before the draws")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. "
                        "tcp://10.0.0.5:8786 (default: a LocalCluster on this machine)")
    add_set_flag(parser, "the configuration (kept in campaign.json: --resume flies with the same)")
    add_jobs(parser, "LocalCluster worker processes", old="--workers")
    parser.add_argument("--batch-size", type=int, metavar="N", help="flights per Parquet part file (default: the "
                        "spec's batch_size; auto: about four part files per worker, at most 25). Each flight is a "
                        "task of its own, so every worker has work and the progress moves with each flight; an "
                        "interrupted campaign writes the flights that finished")
    parser.add_argument("--output", choices=("rates", "motors"), help="the companion's output (default: the spec's)")
    add_out_dir(parser, "campaign_out", old="--out")
    parser.add_argument("--resume", action="store_true", help="continue the campaign in --out-dir: fly only the "
                        "batches that have no part file")
    parser.add_argument("--report", action="store_true", help="write the report of the flights in --out-dir as "
                        "they are (a partial campaign too) without flying any")
    parser.add_argument("--replay", type=int, metavar="ID", help="fly flight ID of the campaign in --out-dir again in "
                        "process, compare with its row, and write the files that fly it over MAVLink")
    parser.add_argument("--mavlink-logs", nargs=2, metavar=("FLIGHT", "TRUTH"),
                        help="with --replay: the flight and truth logs of that flight flown over MAVLink; "
                             "compared with the in-process flight within the stated tolerance")
    parser.add_argument("--sweep", metavar="AXES", help="instead of a campaign: the ε × loop-rate sweep "
                        "(AXES must be epsilon,loop_rate)")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    add_quiet(parser, "no progress bar (the report and the files are still printed)")


def _config_digest(cfg: Config) -> str:
    return hashlib.sha256(json.dumps(config_tree(cfg), sort_keys=True, default=str).encode()).hexdigest()[:16]


def _need_extra() -> None:
    try:
        import dask.distributed  # noqa: F401
        import pyarrow  # noqa: F401
    except ImportError as exc:
        # one line: companion campaign: error: campaign extra: dask is not installed (pip install ...)
        raise ConfigError("campaign extra", f"{(exc.name or 'dask').split('.')[0]} is not installed",
                          "pip install 'hgo-companion[campaign]'") from None


def _load(args: argparse.Namespace, manifest: dict[str, Any] | None) -> tuple[CampaignSpec, Config, Any, str | None]:
    """Spec, configuration and scenario: from the flags, or from the manifest of --out."""
    spec_path = args.spec
    config_path = args.config
    if manifest is not None:
        if args.spec is None:
            spec_path = manifest["spec"]
        if args.config is None:
            config_path = manifest["config"]
    spec = load_spec(spec_path)
    output = args.output if args.output is not None else (manifest or {}).get("output")
    if output is not None and output != spec.output:
        spec = dataclasses.replace(spec, output=output)
    base = load_config(config_path, **_set_overrides(args, manifest))
    scenario = load_scenario(spec.scenario, base.controller.envelope, base.source_of)
    if manifest is not None:
        if spec.digest != manifest["spec_digest"]:
            raise ConfigError(spec.source, "spec", f"differs from the one the campaign in {args.out_dir} was flown "
                              f"with ({manifest['spec']}); a campaign continues only with the same spec")
        if _config_digest(base) != manifest["config_digest"]:
            raise ConfigError(config_path or "bundled configuration", "--config",
                              f"differs from the configuration the campaign in {args.out_dir} was flown with"
                              + (" (and its --set)" if (manifest or {}).get("set") else ""))
    return spec, base, scenario, spec.scenario


def _set_overrides(args: argparse.Namespace, manifest: dict[str, Any] | None) -> dict[str, Any]:
    """load_config's overrides from ``--set``; without any, those campaign.json keeps (the campaign's own)."""
    overrides, labels = config_overrides(args.set or (manifest or {}).get("set", []))
    return {"overrides": overrides, "override_labels": labels}


def run(args: argparse.Namespace) -> int:
    """Entry point of `companion campaign`."""
    with sigterm_as_interrupt():
        return _run(args)


def _run(args: argparse.Namespace) -> int:
    if args.sweep is not None:
        return _run_sweep(args)
    if args.mavlink_logs and args.replay is None:
        raise ConfigError("--mavlink-logs", "--replay", "compares a replayed flight: give --replay ID too")
    if args.replay is not None:
        return _run_replay(args)
    if args.report:
        return _run_report(args)
    return _run_campaign(args)


def _run_report(args: argparse.Namespace) -> int:
    from companion.evaluation import campaign_store as store

    out = Path(args.out_dir)
    manifest = store.read_manifest(out)
    if manifest is None:
        raise ConfigError(str(out), "--out-dir", "holds no campaign (no campaign.json) to report on")
    spec, base, _, scenario_path = _load(args, manifest)
    _need_extra()
    rows = store.read_rows(out)
    if not rows:
        raise ConfigError(str(out), "--report", "no flight has finished yet (no part file)")
    print(f"campaign: report of {len(rows)} of {manifest['flights']} flights"
          + ("" if len(rows) == manifest["flights"] else " (partial: --resume flies the rest)"))
    _report(out, rows, spec, base, scenario_path, None, None, args.no_plots)
    return 0


# ------------------------------------------------------------------------------------ campaign

def _run_campaign(args: argparse.Namespace) -> int:
    from companion.evaluation import campaign_store as store

    out = check_output_dir(args.out_dir, "--out-dir")   # created once everything is checked
    manifest = store.read_manifest(out)
    done = store.finished_batches(out)
    if done and not args.resume:
        raise ConfigError(str(out), "--out-dir", "already holds a campaign: --resume to finish it, or another "
                          "--out-dir")
    if args.resume and manifest is None:
        raise ConfigError(str(out), "--resume", "holds no campaign to resume (no campaign.json)")
    if not args.resume:
        manifest = None  # a campaign that never finished a batch starts afresh
    spec, base, scenario, scenario_path = _load(args, manifest)
    flights = args.flights if args.flights is not None else (manifest["flights"] if manifest else spec.flights)
    if flights < 1:
        raise ConfigError("--flights", "N", f"must be at least 1, got {flights}")
    if manifest is not None and flights != manifest["flights"]:
        raise ConfigError("--flights", "N", f"the campaign in {out} has {manifest['flights']} flights; --resume "
                          "continues it with the same number")
    if args.jobs is not None and args.jobs < 1:
        raise ConfigError("--jobs", "N", f"must be at least 1, got {args.jobs}")
    if args.batch_size is not None and args.batch_size < 1:
        raise ConfigError("--batch-size", "N", f"must be at least 1, got {args.batch_size}")
    _need_extra()
    from companion.evaluation.campaign_run import Progress, open_client, run_flights

    already = sum(1 for i in store.finished_flights(out) if i < flights)
    # a scheduler that cannot be reached is an error before anything is written (no campaign.json left behind)
    client, cluster = open_client(args.scheduler, args.jobs) if already < flights else (None, None)
    try:
        create_output_dir(out, "--out-dir")
        store.write_manifest(out, {"spec": str(Path(spec.source).resolve()), "spec_digest": spec.digest,
                                   "config": str(resolve_input_file(args.config).resolve()) if args.config else
                                   (manifest["config"] if manifest else None),
                                   "config_digest": _config_digest(base), "flights": flights,
                                   "batch_size": args.batch_size or spec.batch_size, "law": spec.law,
                                   "output": spec.output, "seed": spec.seed,
                                   "set": list(args.set or (manifest or {}).get("set", []))})
    except BaseException:
        _close(client, cluster)
        raise
    removed = store.clean_temporary(out)
    print(f"campaign: {flights} flights of {spec.source} (seed {spec.seed}, law {spec.law}, output {spec.output}); "
          f"{already} already flown" + (f"; removed {removed} half-written part files" if removed else ""), flush=True)
    wall = None
    workers = None
    if client is not None:
        try:
            workers = len(client.scheduler_info()["workers"])
            batch = args.batch_size or spec.batch_size or store.default_batch_size(flights - already, workers)
            where = args.scheduler or "a LocalCluster"
            print(f"campaign: {workers} Dask workers on {where}; one task per flight, a part file per "
                  f"{batch} finished flights", flush=True)
            progress = Progress(flights, already, stream=io.StringIO() if args.quiet else sys.stderr)
            start = time.monotonic()
            try:
                used = run_flights(client, spec, base, scenario, flights, out, batch, on_done=progress.update)
            except KeyboardInterrupt:
                progress.close()
                kept = sum(1 for i in store.finished_flights(out) if i < flights)
                print(f"campaign: interrupted; {kept} of {flights} flights kept in {out}/flights (every flight "
                      "that finished); --resume flies the rest", file=sys.stderr)
                return EXIT_INTERRUPTED
            except Exception as exc:  # a task failed on a worker (e.g. companion not installed there)
                progress.close()
                kept = sum(1 for i in store.finished_flights(out) if i < flights)
                print(f"companion campaign: a task failed on the cluster: {type(exc).__name__}: {exc}; "
                      f"{kept} of {flights} flights kept in {out}/flights (--resume flies the rest)", file=sys.stderr)
                return EXIT_TASK_FAILED
            wall = time.monotonic() - start
            progress.close()
        finally:
            _close(client, cluster)
        flown = flights - already
        on = f"{len(used)} workers" + (f" (of {workers})" if len(used) != workers else "")
        print(f"campaign: {flown} flights in {wall:.0f} s ({flown / wall * 60:.1f} flights/min on {on}, "
              f"{flown / wall * 60 / max(len(used), 1):.1f} per worker)")
        workers = len(used)
    rows = store.read_rows(out)
    _report(out, rows, spec, base, scenario_path, wall if already == 0 else None, workers, args.no_plots)
    return 0


def _close(client: Any, cluster: Any) -> None:
    if client is not None:
        client.close()
    if cluster is not None:
        cluster.close()


def _report(out: Path, rows: list[dict[str, Any]], spec: CampaignSpec, base: Config, scenario_path: str | None,
            wall: float | None, workers: int | None, no_plots: bool) -> None:
    from companion.evaluation.campaign_report import (
        figures,
        report_markdown,
        report_text,
        worst_flights,
        write_replay_files,
    )

    worst = worst_flights(rows)
    replays = {}
    for r in worst:
        _, cmds = write_replay_files(out, spec, base, scenario_path, int(r["flight_id"]))
        replays[int(r["flight_id"])] = cmds
    (out / "report.md").write_text(report_markdown(rows, spec, worst, replays, wall, workers), encoding="utf-8")
    print(report_text(rows, spec))
    print("worst flights: " + ", ".join(f"{int(r['flight_id'])} ({r['outcome']}, "
                                        f"{math.degrees(r['att_max_ref']):.2f}°)" for r in worst))
    names = ["report.md"]
    if not no_plots:
        from companion.evaluation.plots import PlotsUnavailable
        try:
            names += figures(rows, out)
        except PlotsUnavailable as exc:
            print(f"campaign: {exc}")
    print(f"campaign: wrote {', '.join(names)}, replay/flight_ID/ for the worst flights, in {out}/")


# ------------------------------------------------------------------------------------ replay

_COMPARED = (("max_ref_roll", "angle"), ("max_ref_pitch", "angle"), ("max_ref_yaw", "angle"), ("max_ref_z", "z"),
             ("rms_ref_roll", "angle"), ("rms_ref_pitch", "angle"), ("rms_ref_yaw", "angle"), ("rms_ref_z", "z"),
             ("rms_rate_err_roll", "rate"), ("rms_rate_err_pitch", "rate"), ("rms_rate_err_yaw", "rate"),
             ("rms_rate_err_z", "rate"))


def _run_replay(args: argparse.Namespace) -> int:
    from companion.evaluation import campaign_store as store

    out = Path(args.out_dir)
    manifest = store.read_manifest(out)
    if manifest is None:
        raise ConfigError(str(out), "--out-dir", "holds no campaign (no campaign.json) to replay a flight of")
    spec, base, scenario, scenario_path = _load(args, manifest)
    fid = args.replay
    if not 0 <= fid < manifest["flights"]:
        raise ConfigError("--replay", "ID", f"the campaign has flights 0..{manifest['flights'] - 1}, got {fid}")
    from companion.evaluation.campaign_report import write_replay_files
    from companion.evaluation.campaign_run import fly_flight

    row = fly_flight(spec, base, scenario, fid)
    stored = None
    if store.finished_batches(out):
        try:
            stored = next((r for r in store.read_rows(out) if r["flight_id"] == fid), None)
        except ImportError:
            stored = None
    print(f"replay: flight {fid}: {row['outcome']}, {'success' if row['success'] else 'failure'}")
    code = 0
    if stored is not None:
        diffs = [k for k in row if k in stored and not _same(row[k], stored[k])]
        if diffs:
            print(f"replay: differs from the campaign's row in {', '.join(diffs)}")
            code = EXIT_DIFFERS
        else:
            print(f"replay: the same numbers as the campaign's row ({len(row)} values, bit for bit)")
    folder, cmds = write_replay_files(out, spec, base, scenario_path, fid)
    print(f"replay: files in {folder}/ (sim.yaml, companion.yaml, commands.sh); over MAVLink:")
    for c in cmds[:2]:
        print(f"  {c}")
    if args.mavlink_logs:
        code = max(code, _compare_mavlink(row, args.mavlink_logs, base, spec))
    return code


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def _compare_mavlink(row: dict[str, Any], logs: list[str], base: Config, spec: CampaignSpec) -> int:
    from companion.evaluation.plot_command import _REQUIRED, _TRUTH_REQUIRED, ESTIMATE_COLUMNS, _read
    from companion.metrics import compute_metrics

    flight = _read(logs[0], "--mavlink-logs", _REQUIRED + ESTIMATE_COLUMNS)
    truth = _read(logs[1], "--mavlink-logs", _TRUTH_REQUIRED)
    m = compute_metrics(flight, truth, base.controller)
    if m.rows < 2:
        raise ConfigError(logs[0], "--mavlink-logs", "no scenario rows: the flight over MAVLink did not fly")
    key = {"max_ref": "max_ref_deviation", "rms_ref": "rms_ref_deviation", "rms_rate_err": "rms_rate_estimate_error"}
    print(f"{'figure':22s} {'in process':>12s} {'over MAVLink':>13s} {'|diff|':>10s} {'tolerance':>10s}")
    worst_ok = True
    for name, unit in _COMPARED:
        prefix, ch = name.rsplit("_", 1)
        a = row[name]
        b = m.channels[ch][key[prefix]]
        if not math.isfinite(a):
            continue
        tol = max(REL_TOL * abs(a), ABS_TOL[unit])
        ok = abs(a - b) <= tol
        worst_ok &= ok
        scale = 180.0 / math.pi if unit == "angle" else 1.0
        print(f"{name:22s} {a * scale:12.5f} {b * scale:13.5f} {abs(a - b) * scale:10.5f} {tol * scale:10.5f}"
              + ("" if ok else "  beyond"))
    print("replay: over MAVLink " + ("the same within the tolerance" if worst_ok else "DIFFERS beyond the tolerance")
          + f" (max(±{REL_TOL:.0%}, 0.01°, 1 mm, 0.002 rad/s or m/s); angles in degrees)")
    return 0 if worst_ok else EXIT_DIFFERS


# ------------------------------------------------------------------------------------ sweep

def _run_sweep(args: argparse.Namespace) -> int:
    from companion.evaluation.sweep import EPSILONS, LOOP_RATES, OUTPUTS, SWEEP_AXES, fly_cells, grid

    if args.sweep.replace(" ", "") != SWEEP_AXES:
        raise ConfigError("--sweep", "AXES", f"the sweep is over {SWEEP_AXES}, got {args.sweep!r}")
    if args.replay is not None or args.resume:
        raise ConfigError("--sweep", "--replay/--resume", "a sweep is flown whole; leave --replay and --resume out "
                          "(--report redraws it from its sweep.csv)")
    out = check_output_dir(args.out_dir, "--out-dir")
    spec = load_spec(args.spec)
    base = load_config(args.config, **_set_overrides(args, None))
    scenario = load_scenario(spec.scenario)
    _need_extra()
    from companion.evaluation.campaign_run import Progress, open_client

    outputs = (args.output,) if args.output is not None else OUTPUTS
    if args.report:
        from companion.evaluation.sweep import read_sweep_csv
        rows = read_sweep_csv(out / "sweep.csv")
        present = tuple(o for o in OUTPUTS if any(r["output"] == o for r in rows))
        return _sweep_summary(args, out, rows, present, f"sweep: {len(rows)} flights from {out / 'sweep.csv'}")
    cells = [c for c in grid() if c[2] in outputs]
    print(f"sweep: ε {', '.join(f'{e:g}' for e in EPSILONS)} × loop rate {', '.join(f'{r:g}' for r in LOOP_RATES)} Hz "
          f"× outputs {', '.join(outputs)}: {len(cells)} flights, seed {spec.seed}", flush=True)
    client, cluster = open_client(args.scheduler, args.jobs)
    rows: list[dict[str, Any]] = []
    try:
        from dask.distributed import as_completed
        base_f, scen_f = client.scatter([base, scenario], broadcast=True)
        futures = [client.submit(fly_cells, base_f, scen_f, [c], spec.seed, pure=False) for c in cells]
        progress = Progress(len(cells), 0, stream=io.StringIO() if args.quiet else sys.stderr)
        start = time.monotonic()
        try:
            for fut in as_completed(futures):
                rows.extend(fut.result())
                progress.update(1)
        except KeyboardInterrupt:
            progress.close()
            print("sweep: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        progress.close()
        wall = time.monotonic() - start
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows.sort(key=lambda r: (r["output"], r["loop_rate_hz"], r["epsilon"]))
    from companion.evaluation.compare import write_csv
    create_output_dir(out, "--out-dir")   # only now: a sweep that did not fly leaves no folder
    write_csv(out / "sweep.csv", rows)
    return _sweep_summary(args, out, rows, outputs, f"sweep: {len(rows)} flights in {wall:.0f} s")


def _sweep_summary(args: argparse.Namespace, out: Path, rows: list[dict[str, Any]], outputs: tuple[str, ...],
                   head: str) -> int:
    from companion.evaluation.sweep import LOOP_RATES, best_epsilon

    lines = [head]
    for output in outputs:
        best_max = best_epsilon(rows, output, "att_max_ref")
        best_rms = best_epsilon(rows, output, "att_rms_ref")
        lines.append(f"{output}: per loop rate, the ε with the smallest max (and RMS) deviation from the reference "
                     "model; below it a smaller ε stops helping")
        for rate in LOOP_RATES:
            cells_r = [r for r in rows if r["output"] == output and r["loop_rate_hz"] == rate]
            unstable = [r["epsilon"] for r in cells_r if r["design_unstable"]]
            failed = [r["epsilon"] for r in cells_r if not r["flew"]]
            bm, br = best_max.get(rate), best_rms.get(rate)
            cm = next((r for r in cells_r if r["epsilon"] == bm), None)
            cr = next((r for r in cells_r if r["epsilon"] == br), None)
            lines.append(f"  {rate:6g} Hz: ε {bm if bm is not None else '—'}"
                         + (f" ({math.degrees(cm['att_max_ref']):.3f}° max)" if cm else "")
                         + f"; by RMS ε {br if br is not None else '—'}"
                         + (f" ({math.degrees(cr['att_rms_ref']):.3f}° rms)" if cr else "")
                         + (f"; design check unstable at ε {', '.join(f'{e:g}' for e in unstable)}"
                            if unstable else "; design check stable at every ε")
                         + (f"; did not fly upright to the end at ε {', '.join(f'{e:g}' for e in failed)}"
                            if failed else ""))
    text = "\n".join(lines)
    print(text)
    (out / "sweep.md").write_text("```\n" + text + "\n```\n", encoding="utf-8")
    if not args.no_plots:
        from companion.evaluation.plots import PlotsUnavailable
        from companion.evaluation.sweep import sweep_figure
        try:
            sweep_figure(rows, outputs, out / "sweep_heatmap.png")
            print(f"sweep: wrote sweep.csv, sweep.md, sweep_heatmap.png in {out}/")
        except PlotsUnavailable as exc:
            print(f"sweep: {exc}")
    return 0
