"""`companion plot LOG [--truth TRUTH] [--out-dir DIR]`: the demo's figures from any flight log.

With the simulator's truth log (``sim-bridge --truth-log``, or a replay's), the figures are the demo's:
command, reference model and true response; the rate estimate against the true rate; the estimate's
error and the deviation from the reference model (truth-based, DESIGN §3a), on the scenario rows.
Without a truth log (a real vehicle), the same layout from the flight log alone: the measurement
stands in for the truth and the companion's own reference model is shown (so the figures say how
the companion saw the flight, not how it was).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import numpy as np

from companion.cli_flags import add_config_flag, add_out_dir, add_set_flag, config_overrides
from companion.config import ConfigError, load_config
from companion.metrics import CHANNELS, FlightMetrics, compute_metrics
from companion.output_paths import check_output_dir, create_output_dir

_REQUIRED = ("t", "phase", "cmd_roll", "cmd_pitch", "cmd_yaw", "cmd_z", "est_roll", "est_roll_rate",
             "est_pitch", "est_pitch_rate", "est_yaw", "est_yaw_rate", "est_z", "est_z_rate")
_TRUTH_REQUIRED = ("t", "roll", "pitch", "yaw", "z", "roll_rate", "pitch_rate", "yaw_rate", "vz")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Register the flags of `companion plot`."""
    parser.add_argument("log", metavar="LOG",
                        help="flight log (companion run --log FLIGHT.csv, or a demo's flight_X.csv)")
    parser.add_argument("--truth", metavar="TRUTH", help="the simulator's truth log of the same flight "
                        "(sim-bridge --truth-log): truth-based figures")
    add_out_dir(parser, None, old="--out")
    add_config_flag(parser, "the companion's configuration, for the reference model")
    add_set_flag(parser, "the vehicle or controller section")
    parser.add_argument("--label", metavar="NAME", help="names the figures (default: LOG's file name)")


def _read(path: str, flag: str, required: tuple[str, ...]) -> dict[str, list[Any]]:
    from companion.runtime.flight_log import read_csv

    p = Path(path)
    try:
        cols = read_csv(p)
    except FileNotFoundError:
        raise ConfigError(path, flag, "no such file") from None
    except (OSError, UnicodeDecodeError, StopIteration) as exc:
        raise ConfigError(path, flag, f"cannot read: {getattr(exc, 'strerror', None) or exc or 'empty file'}") from None
    missing = [c for c in required if c not in cols]
    if missing:
        raise ConfigError(path, flag, f"not a {'truth' if flag == '--truth' else 'flight'} log "
                                      f"(no column {missing[0]!r})")
    return cols


def log_only_metrics(flight: dict[str, list[Any]]) -> FlightMetrics:
    """The series of :class:`FlightMetrics` from a flight log alone (measurement for the truth).

    Rows of every phase are kept; ``ref_*`` is the companion's own reference model (NaN before it
    started) and ``true_*_rate`` the difference of the measurement (noisy, for orientation only).
    """
    t = np.asarray(flight["t"], dtype=float)
    series: dict[str, np.ndarray] = {"t": t}
    for ch in CHANNELS:
        meas = np.asarray(flight.get(f"meas_{ch}", flight[f"est_{ch}"]), dtype=float)
        series[f"true_{ch}"] = meas
        series[f"true_{ch}_rate"] = np.gradient(meas, t) if len(t) > 1 else np.zeros_like(meas)
        series[f"ref_{ch}"] = np.asarray(flight.get(f"ref_{ch}", [math.nan] * len(t)), dtype=float)
        series[f"est_{ch}"] = np.asarray(flight[f"est_{ch}"], dtype=float)
        series[f"est_{ch}_rate"] = np.asarray(flight[f"est_{ch}_rate"], dtype=float)
        series[f"cmd_{ch}"] = np.asarray(flight[f"cmd_{ch}"], dtype=float)
    return FlightMetrics(series=series, rows=len(t))


def run(args: argparse.Namespace) -> int:
    """Entry point of `companion plot`; 0 when the figures were written, 1 without matplotlib."""
    out_dir = args.out_dir or Path(args.log).resolve().parent
    check_output_dir(out_dir, "--out-dir")
    flight = _read(args.log, "LOG", _REQUIRED)
    if len(flight["t"]) < 2:
        raise ConfigError(args.log, "LOG", "fewer than two rows: nothing to plot")
    overrides, labels = config_overrides(args.set)
    cfg = load_config(args.config, sections=("vehicle", "controller"), overrides=overrides, override_labels=labels)
    label = args.label or Path(args.log).stem
    if args.truth:
        truth = _read(args.truth, "--truth", _TRUTH_REQUIRED)
        m = compute_metrics(flight, truth, cfg.controller)
        if m.rows < 2:
            raise ConfigError(args.log, "LOG", "no scenario rows (phase = scenario): the flight never flew its "
                                               "scenario; plot it without --truth")
        what = "truth-based, scenario rows"
    else:
        m = log_only_metrics(flight)
        what = "from the log alone: measurement for the truth, the companion's reference"
    from companion.evaluation.plots import PlotsUnavailable, flight_figures
    out = create_output_dir(out_dir, "--out-dir")
    try:
        names = flight_figures(m, label, out, estimate_label="estimate")
    except PlotsUnavailable as exc:
        print(f"companion plot: {exc}")
        return 1
    if args.truth:
        from companion.metrics import metrics_table
        print(metrics_table(m))
    print(f"companion plot: {len(names)} figures ({what}) in {out}/: {', '.join(names)}")
    return 0
