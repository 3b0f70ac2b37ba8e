"""Figures of a flight, like the paper's Figures 3–5, from the flight log and (optionally) the truth log.

Used by `companion demo` and meant for any tool that plots a flight log (``companion plot LOG``).
Two steps, so that the numbers can be tested without drawing:

- :func:`flight_series` (pure: columns in, arrays out) lines up, from arming to the end of the log,
  the command, the reference model, the measurement the companion received, the HGO estimates and,
  with a truth log, the true state; it marks the scenario, the landing, touchdown and disarm.
- :func:`save_flight_figures` draws one figure per channel (roll, pitch, yaw, altitude) with
  matplotlib and saves them as PNG; :func:`flight_figures` returns the figures without saving.

One unit per quantity, as people read them: angles in degrees, angle rates in degrees per second,
altitude in metres up and climb rate in metres per second up (the logs stay SI, z down). Each figure's
panels, against time since arming:

1. the channel: command, reference model, measured (the noisy samples the observer was given), true;
2. its rate: the HGO estimate against the truth (with no truth log, the estimate alone);
3. the rate-estimate error, estimate − true (the quantity the HGO exists for), with its RMS over the
   rows the metrics use (DESIGN §3a: scenario rows, 0.5 s after each command change skipped);
4. the tracking error true − reference model, beside the angle-estimate error estimate − true and
   the sensor noise measured − true (with no truth log: measured − reference and estimate − measured).

The landing (AUTO.LAND, flown by the vehicle's own controller, not by the HGO) is shaded, with
touchdown and disarm marked; the reference model is drawn over the scenario only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import ControllerConfig
from companion.metrics import CHANNELS, SKIP_AFTER_CHANGE, compute_metrics, truth_at, wrap

FIGURE_NUMBERS = {"roll": 3, "pitch": 4, "yaw": 5, "z": 6}   # the paper's Figs. 3–5; altitude after them
NAMES = {"roll": "roll", "pitch": "pitch", "yaw": "yaw", "z": "altitude"}
AFTER_DISARM = 0.5   # s of truth drawn after the disarm


def _col(table: Mapping[str, Sequence[Any]], name: str) -> np.ndarray:
    return np.asarray(table[name], dtype=float)


def flight_series(flight: Mapping[str, Sequence[Any]], truth: Mapping[str, Sequence[Any]] | None,
                  controller: ControllerConfig) -> dict[str, Any]:
    """Everything the figures draw, in SI (rad, rad/s; z in m, down), from arming to the end of the log.

    Parameters
    ----------
    flight : mapping of column name to values
        The companion's flight log (``t``, ``phase``, ``cmd_*``, ``meas_*``, ``est_*``, ``ref_*``,
        ``landed``).
    truth : mapping of column name to values, optional
        The simulator's truth log; None for a flight without one (a real vehicle).
    controller : ControllerConfig
        For the reference model of the metrics (started at the true state at the first scenario row).

    Returns
    -------
    dict
        ``t0`` (s, vehicle time of arming), ``t`` (shape (n,), s since arming, every row from arming),
        ``scenario`` (bool (n,)), ``rate_mask`` (bool (n,), rows of the rate-estimate metric), and per
        channel ``cmd_``, ``meas_``, ``est_``, ``est_rate_``, ``ref_`` (NaN outside the scenario) and,
        with a truth log, ``true_``, ``true_rate_``; ``truth_t``, ``truth_`` and ``truth_rate_`` extend
        the truth to the disarm. Marks: ``t_land``, ``t_touchdown``, ``t_disarm`` (s since arming, or
        None). ``rms_rate_error`` per channel (rad/s or m/s, None without truth). ``has_truth``.
    """
    phase = list(flight["phase"])
    flown = np.array([p in ("scenario", "land") for p in phase], dtype=bool)
    scenario_all = np.array([p == "scenario" for p in phase], dtype=bool)
    if not scenario_all.any():
        raise ValueError("the flight log has no scenario rows (the vehicle never flew the scenario)")
    t_all = _col(flight, "t")
    t0 = float(t_all[scenario_all][0])
    t = t_all[flown]
    out: dict[str, Any] = {"t0": t0, "t": t - t0, "scenario": scenario_all[flown], "has_truth": truth is not None}
    landed = _col(flight, "landed")[flown] if "landed" in flight else np.zeros(len(t))
    land_rows = np.flatnonzero(~out["scenario"])
    out["t_land"] = float(out["t"][land_rows[0]]) if land_rows.size else None
    touch = [i for i in land_rows if landed[i] >= 0.5]
    out["t_touchdown"] = float(out["t"][touch[0]]) if touch else None
    out["t_disarm"] = None
    for ch in CHANNELS:
        out[f"cmd_{ch}"] = _col(flight, f"cmd_{ch}")[flown]   # (held, unused, while the vehicle lands)
        out[f"meas_{ch}"] = _col(flight, f"meas_{ch}")[flown]
        out[f"est_{ch}"] = _col(flight, f"est_{ch}")[flown]
        out[f"est_rate_{ch}"] = _col(flight, f"est_{ch}_rate")[flown]
        out[f"ref_{ch}"] = np.where(out["scenario"], _col(flight, f"ref_{ch}")[flown], np.nan)
        out[f"rms_rate_error_{ch}"] = None
    # the metrics' rows: the scenario, minus 0.5 s after each command change
    cmd = np.column_stack([out[f"cmd_{ch}"] for ch in CHANNELS])
    changed = np.zeros(len(t), dtype=bool)
    changed[0] = True
    changed[1:] = np.any(cmd[1:] != cmd[:-1], axis=1)
    mask = out["scenario"].copy()
    for tc in out["t"][changed & out["scenario"]]:
        mask &= ~((out["t"] >= tc) & (out["t"] < tc + SKIP_AFTER_CHANGE))
    out["rate_mask"] = mask
    if truth is None:
        return out
    m = compute_metrics(flight, truth, controller)
    tr = truth_at(truth, t)
    # the true yaw on the branch of the (continuous) command, as the metrics put it
    turns = 2.0 * np.pi * np.round((out["cmd_yaw"][0] - tr["yaw"][0]) / (2.0 * np.pi))
    tr["yaw"] = tr["yaw"] + turns
    truth_rate = {"roll": "roll_rate", "pitch": "pitch_rate", "yaw": "yaw_rate", "z": "vz"}
    n_scn = int(out["scenario"].sum())
    assert out["scenario"][:n_scn].all(), "scenario rows come first, then the landing"
    for ch in CHANNELS:
        out[f"true_{ch}"] = tr[ch]
        out[f"true_rate_{ch}"] = tr[truth_rate[ch]]
        ref = np.full(len(t), np.nan)
        ref[:n_scn] = m.series[f"ref_{ch}"]   # the metrics' reference, started at the true state
        out[f"ref_{ch}"] = ref
        out[f"rms_rate_error_{ch}"] = m.channels[ch]["rms_rate_estimate_error"]
    # the truth beyond the flight log: the rest of the landing, to the disarm
    tt = _col(truth, "t")
    armed = _col(truth, "armed")
    after = np.flatnonzero((tt > t0) & (armed < 0.5))
    t_disarm = float(tt[after[0]]) if after.size else None
    out["t_disarm"] = None if t_disarm is None else t_disarm - t0
    end = (t_disarm + AFTER_DISARM) if t_disarm is not None else float(tt[-1])
    keep = (tt >= t0) & (tt <= end)
    out["truth_t"] = tt[keep] - t0
    for ch in CHANNELS:
        values = _col(truth, ch)[keep]
        if ch == "yaw":
            values = np.unwrap(values) + turns
        out[f"truth_{ch}"] = values
        out[f"truth_rate_{ch}"] = _col(truth, truth_rate[ch])[keep]
    return out


def _scale(ch: str) -> tuple[float, str, str, str]:
    """Factor from SI to the plotted unit (altitude up: −1), value unit, rate unit, rate name."""
    if ch == "z":
        return -1.0, "m", "m/s", "climb rate"
    return 180.0 / math.pi, "deg", "deg/s", "rate"


def flight_figures(series: Mapping[str, Any], label: str) -> list[tuple[str, Any]]:
    """One matplotlib figure per channel: ``[(file name, figure), ...]``.

    Parameters
    ----------
    series : mapping
        From :func:`flight_series`.
    label : str
        Names the flight in titles and file names (e.g. the output, ``rates``).

    Raises
    ------
    ImportError
        Without matplotlib (the ``plot`` extra).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = series
    t = s["t"]
    truth = bool(s["has_truth"])
    figures = []
    for ch in CHANNELS:
        k, unit, rate_unit, rate_name = _scale(ch)
        name = NAMES[ch]
        value_name = "altitude up" if ch == "z" else name
        fig, axes = plt.subplots(4 if truth else 3, 1, figsize=(9.5, 12 if truth else 9.5), sharex=True)
        ax = axes[0]
        ax.plot(t, k * s[f"meas_{ch}"], color="0.6", lw=0.6, label="measured (as received, noisy)")
        ax.plot(t, k * np.where(s["scenario"], s[f"cmd_{ch}"], np.nan), "k:", lw=1, label="command")
        ax.plot(t, k * s[f"ref_{ch}"], "C1--", lw=1.5, label="reference model")
        if truth:
            ax.plot(s["truth_t"], k * s[f"truth_{ch}"], "C0", lw=1, label="true")
        ax.set_ylabel(f"{value_name} ({unit})")
        ax.set_title(f"{name.capitalize()} (as the paper's Fig. {FIGURE_NUMBERS[ch]})" if ch != "z"
                     else "Altitude", loc="left")
        ax.set_title(f"flight: {label}", loc="right", fontsize=9)
        ax = axes[1]
        ax.plot(t, k * s[f"est_rate_{ch}"], "C3", lw=0.6, alpha=0.7, label="HGO estimate")
        if truth:
            ax.plot(s["truth_t"], k * s[f"truth_rate_{ch}"], "C0", lw=1.2, label="true")
        ax.set_ylabel(f"{rate_name} ({rate_unit})" if ch == "z" else f"{name} {rate_name} ({rate_unit})")
        row = 2
        if truth:
            ax = axes[row]
            err = k * (s[f"est_rate_{ch}"] - s[f"true_rate_{ch}"])
            used = np.where(s["rate_mask"], err, np.nan)
            rms = s[f"rms_rate_error_{ch}"]
            ax.plot(t, err, color="0.75", lw=0.5, label="estimate − true (not in the metric)")
            ax.plot(t, used, "C3", lw=0.5,
                    label="estimate − true" + ("" if rms is None else f", RMS {abs(k) * rms:.3g} {rate_unit}"))
            ax.set_ylabel(f"{rate_name if ch == 'z' else name + ' ' + rate_name} estimate error ({rate_unit})")
            row += 1
        ax = axes[row]
        if truth:
            dev = s[f"true_{ch}"] - s[f"ref_{ch}"]
            est_err = s[f"est_{ch}"] - s[f"true_{ch}"]
            dev_label, est_label = "true − reference model", "HGO estimate − true"
        else:
            dev = s[f"meas_{ch}"] - s[f"ref_{ch}"]
            est_err = s[f"est_{ch}"] - s[f"meas_{ch}"]
            dev_label, est_label = "measured − reference model", "HGO estimate − measured"
        if ch == "yaw":
            dev, est_err = wrap(dev), wrap(est_err)
        if truth:  # the sensor noise the observer was given, beside what it made of it
            noise = s[f"meas_{ch}"] - s[f"true_{ch}"]
            ax.plot(t, k * (wrap(noise) if ch == "yaw" else noise), color="0.6", lw=0.5, alpha=0.6,
                    label="measured − true (sensor noise)")
        ax.plot(t, k * est_err, "C4", lw=0.5, alpha=0.6, label=est_label)
        ax.plot(t, k * dev, "C2", lw=1.5, label=dev_label)
        ax.set_ylabel(f"{value_name} error ({unit})")
        ax.set_xlabel("time since arming (s)")
        for i, a in enumerate(axes):
            if s["t_land"] is not None:
                end = s["t_disarm"] if s["t_disarm"] is not None else t[-1]
                a.axvspan(s["t_land"], end, color="0.9", zorder=0,
                          label="AUTO.LAND (the vehicle's own controller)" if i == 0 else None)
            for when, style, what in ((s["t_touchdown"], "-.", "touchdown"), (s["t_disarm"], ":", "disarmed")):
                if when is not None:
                    a.axvline(when, color="0.4", ls=style, lw=0.8, label=what if i == 0 else None)
            a.grid(True, lw=0.3, alpha=0.5)
            a.legend(loc="best", fontsize=7)
        fig.tight_layout()
        figures.append((f"fig{FIGURE_NUMBERS[ch]}_{name}_{label}.png", fig))
    return figures


def save_flight_figures(series: Mapping[str, Any], out_dir: str | Path, label: str, dpi: int = 110) -> list[str]:
    """Draw and save the figures of :func:`flight_figures` into ``out_dir``; returns the file names.

    Raises
    ------
    ImportError
        Without matplotlib (the ``plot`` extra).
    """
    figures = flight_figures(series, label)   # selects the Agg backend before pyplot is imported here
    import matplotlib.pyplot as plt

    names = []
    for name, fig in figures:
        fig.savefig(Path(out_dir) / name, dpi=dpi)
        plt.close(fig)
        names.append(name)
    return names
