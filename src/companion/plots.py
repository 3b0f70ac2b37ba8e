"""Figures of a flight, like the paper's Figures 3–5, from the flight log and (optionally) the truth log.

The one plotting module of a flight: `companion demo` and `companion plot LOG` both draw with it, and
any tool that plots a flight log can. Two steps, so that the numbers can be tested without drawing:

- :func:`flight_series` (pure: columns in, arrays out) lines up, from arming to the end of the log,
  the command, the reference model, the measurement the companion received, the HGO estimates and,
  with a truth log, the true state; it marks the phases, the landing, touchdown and disarm.
- :func:`flight_figures` draws one figure per channel (roll, pitch, yaw, altitude) with matplotlib;
  :func:`save_flight_figures` saves them as PNG.

:func:`truth_mismatch` says why a truth log does not belong to a flight log (None when it does).

One unit per quantity, as people read them: angles in degrees, angle rates in degrees per second,
altitude in metres up and climb rate in metres per second up (the logs stay SI, z down). Time is
from arming (the first row after ``preflight``). Each figure's panels:

With the simulator's truth log (the demo, ``companion plot LOG --truth TRUTH``), four panels:

1. the channel: command, reference model, measured (the samples the observer was given, dots) and true;
2. its rate: the HGO estimate against the truth;
3. the rate-estimate error, estimate − true (the quantity the HGO exists for), with its RMS over the
   rows the metrics use (DESIGN §3a: scenario rows, 0.5 s after each command change skipped);
4. the tracking error true − reference model (max and RMS in the legend), beside the angle-estimate
   error estimate − true and the sensor noise measured − true.

The reference is the metrics' (:func:`companion.metrics.compute_metrics`: started at the true state).

Without a truth log (a real vehicle's log, wall clock or not), what the log knows, in three panels:

1. command, reference model, measured (dots) and the HGO estimate;
2. the rate: the HGO estimate and the measured angle's rate, a least-squares slope of the samples
   over a centred window (:func:`measured_rate`: :data:`RATE_WINDOW` s, longer for a slow stream), so
   that uneven wall-clock sample times do not make it explode, labelled as such;
3. measured − reference model (max and RMS in the legend) and HGO estimate − measured.

The reference is then the companion's own, as flown (the log's ``ref_*``), and the max and RMS of
measured − reference on the scenario's fresh samples are the figures `companion run` printed at exit;
a log without ``ref_*`` (tests/data/real_sitl/) is drawn against the flight-log judge's reference
(:func:`companion.log_metrics.judge_flight`: restarted at each command change at the measured values).
A log without the HGO's columns (``est_*``: e.g. tests/data/real_sitl/) is drawn without them.

In both, the landing (AUTO.LAND, flown by the vehicle's own controller, not by the HGO) is shaded,
with touchdown and disarm marked; phases between arming and the scenario (the spool-up, the
identification) are shaded lighter and named; the reference model is drawn over the scenario only.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import ControllerConfig
from companion.log_metrics import LogFigures, judge_flight
from companion.metrics import CHANNELS, SKIP_AFTER_CHANGE, compute_metrics, truth_at, wrap

__all__ = ["FIGURE_NUMBERS", "RATE_WINDOW", "flight_figures", "flight_series", "measured_rate",
           "save_flight_figures", "truth_mismatch"]

FIGURE_NUMBERS = {"roll": 3, "pitch": 4, "yaw": 5, "z": 6}   # the paper's Figs. 3–5; altitude after them
NAMES = {"roll": "roll", "pitch": "pitch", "yaw": "yaw", "z": "altitude"}
AFTER_DISARM = 0.5   # s of truth drawn after the disarm
RATE_WINDOW = 0.1    # s: width of the centred window of the measured angle's slope (no truth)
FRESH = {"roll": "att_fresh", "pitch": "att_fresh", "yaw": "att_fresh", "z": "z_fresh"}
TRUTH_RATE = {"roll": "roll_rate", "pitch": "pitch_rate", "yaw": "yaw_rate", "z": "vz"}
#: A truth log belongs to a flight log when it covers the flight's times (within this, s) and the
#: flight's measurements are the truth plus sensor noise: |measured − true| under these (rad, m) on
#: 95 % of the flown rows' fresh samples and in the median of the first ones after arming, far above
#: any noise the simulator draws (σ 0.001 rad ×5 at most: 2σ 0.6°) and a 20 ms latency's lag. A
#: percentile, not the median: another flight of a different scenario differs for a few seconds only.
TRUTH_TIME_TOLERANCE = 0.05
TRUTH_MATCH = {"roll": math.radians(1.0), "pitch": math.radians(1.0), "yaw": math.radians(2.0), "z": 0.1}
TRUTH_MATCH_PERCENTILE = 95.0

#: The log's phase names before the scenario, as the legend says them.
PHASE_WORDS = {"spoolup": "spool-up", "takeoff": "wait for liftoff", "identify": "identification"}


def _col(table: Mapping[str, Sequence[Any]], name: str) -> np.ndarray:
    return np.asarray(table[name], dtype=float)


def _optional(table: Mapping[str, Sequence[Any]], name: str, n: int) -> np.ndarray:
    return _col(table, name) if name in table else np.full(n, np.nan)


def measured_rate(t: np.ndarray, values: np.ndarray, fresh: np.ndarray, at: np.ndarray,
                  window: float | None = None) -> tuple[np.ndarray, float]:
    """The rate of a sampled signal: the least-squares slope of its samples in a centred window.

    A finite difference of wall-clock samples divides noise by uneven (and sometimes near-zero) time
    steps; the slope of a straight line fitted over a window does not. Its noise is about
    σ·√12 / (window·√n) for n samples of noise σ in the window. A value repeated by fresh rows is one
    sample (an autopilot that resends its last altitude has not measured a zero climb rate).

    Parameters
    ----------
    t : ndarray, shape (n,)
        Row times, s, increasing.
    values : ndarray, shape (n,)
        The signal (rad or m; yaw unwrapped).
    fresh : ndarray of bool, shape (n,)
        Rows that carry a new sample (the others repeat an older one).
    at : ndarray, shape (m,)
        Times to evaluate the rate at, s.
    window : float, optional
        Width of the window, s; default :data:`RATE_WINDOW` or three median sample intervals,
        whichever is longer.

    Returns
    -------
    rate : ndarray, shape (m,)
        Unit of ``values`` per second; NaN where the window holds fewer than 3 samples.
    window : float
        The window used, s.
    """
    ok = fresh & np.isfinite(values) & np.isfinite(t)
    idx = np.flatnonzero(ok)
    if idx.size:
        keep = np.ones(idx.size, dtype=bool)
        keep[1:] = values[idx[1:]] != values[idx[:-1]]
        idx = idx[keep]
    ts, ys = t[idx], values[idx]
    if window is None:
        gaps = np.diff(ts)
        window = max(RATE_WINDOW, 3.0 * float(np.median(gaps))) if gaps.size else RATE_WINDOW
    out = np.full(len(at), np.nan)
    if ts.size < 3:
        return out, window
    origin, y0 = ts[0], ys[0]
    ts, ys = ts - origin, ys - y0   # centred sums keep float64's precision
    zero = np.zeros(1)
    c1 = np.arange(ts.size + 1, dtype=float)
    ct = np.concatenate([zero, np.cumsum(ts)])
    cy = np.concatenate([zero, np.cumsum(ys)])
    ctt = np.concatenate([zero, np.cumsum(ts * ts)])
    cty = np.concatenate([zero, np.cumsum(ts * ys)])
    lo = np.searchsorted(ts, at - origin - window / 2, side="left")
    hi = np.searchsorted(ts, at - origin + window / 2, side="right")
    n = c1[hi] - c1[lo]
    st, sy, stt, sty = ct[hi] - ct[lo], cy[hi] - cy[lo], ctt[hi] - ctt[lo], cty[hi] - cty[lo]
    den = n * stt - st * st
    good = (n >= 3) & (den > 1e-12 * np.maximum(n * n, 1.0))
    out[good] = (n[good] * sty[good] - st[good] * sy[good]) / den[good]
    return out, window


def truth_mismatch(flight: Mapping[str, Sequence[Any]], truth: Mapping[str, Sequence[Any]]) -> str | None:
    """Why ``truth`` is not the truth log of ``flight`` (a phrase), or None when it is.

    It is when it covers the times of the flight's rows from arming to the end of the log (within
    :data:`TRUTH_TIME_TOLERANCE`) and, on those rows' fresh samples, |measured − true| of every
    channel is under :data:`TRUTH_MATCH` on :data:`TRUTH_MATCH_PERCENTILE` % of them and in the median
    of the first 25. Another flight of the same scenario, seed and output on the same clock is
    indistinguishable by these (its truth differs from this one's by less than the sensor noise).
    """
    phase = list(flight["phase"])
    flown = np.array([p != "preflight" for p in phase], dtype=bool)
    if not flown.any():
        return None   # nothing flown, nothing to compare
    t = _col(flight, "t")[flown]
    tt = _col(truth, "t")
    if tt.size == 0:
        return "it has no rows"
    lo, hi = float(np.min(tt)), float(np.max(tt))
    if t[0] < lo - TRUTH_TIME_TOLERANCE or t[-1] > hi + TRUTH_TIME_TOLERANCE:
        return (f"its times {lo:.3f}–{hi:.3f} s do not cover the flight's {t[0]:.3f}–{t[-1]:.3f} s "
                "(from arming to the end of the log): the truth log of another flight?")
    tr = truth_at(truth, t)
    for ch in CHANNELS:
        meas = _col(flight, f"meas_{ch}")[flown]
        fresh = (_optional(flight, FRESH[ch], len(phase))[flown] > 0.5) | (FRESH[ch] not in flight)
        ok = fresh & np.isfinite(meas)
        if not ok.any():
            continue
        diff = meas[ok] - tr[ch][ok]
        if ch == "yaw":
            diff = wrap(diff)
        diff = np.abs(diff)
        scale, unit = (1.0, "m") if ch == "z" else (180.0 / math.pi, "deg")
        limit = TRUTH_MATCH[ch]
        first = diff[: min(25, diff.size)]
        for what, value in (("median over the first samples after arming", float(np.median(first))),
                            (f"95th percentile of {diff.size} samples from arming",
                             float(np.percentile(diff, TRUTH_MATCH_PERCENTILE)))):
            if value > limit:
                return (f"the flight's measured {NAMES[ch]} differs from it by {value * scale:.3g} {unit} "
                        f"({what}; noise is under {limit * scale:.3g} {unit}): the truth log "
                        "of another flight?")
    return None


def flight_series(flight: Mapping[str, Sequence[Any]], truth: Mapping[str, Sequence[Any]] | None,
                  controller: ControllerConfig) -> dict[str, Any]:
    """Everything the figures draw, in SI (rad, rad/s; z in m, down), from arming to the end of the log.

    Parameters
    ----------
    flight : mapping of column name to values
        The companion's flight log (``t``, ``phase``, ``cmd_*``, ``meas_*``; ``est_*``, ``ref_*``,
        ``att_fresh``, ``z_fresh``, ``landed`` where it has them).
    truth : mapping of column name to values, optional
        The simulator's truth log; None for a flight without one (a real vehicle).
    controller : ControllerConfig
        For the reference model (the metrics' with a truth log, the flight-log judge's without).

    Returns
    -------
    dict
        ``t0`` (s, log time of arming), ``t`` (shape (n,), s since arming, every row from arming),
        ``scenario`` (bool (n,)), ``rate_mask`` (bool (n,), rows of the rate-estimate metric), and per
        channel ``cmd_``, ``meas_``, ``fresh_`` (bool), ``est_``, ``est_rate_`` (NaN without the HGO's
        columns), ``ref_`` (NaN outside the scenario), ``meas_rate_`` (the measured angle's rate,
        :func:`measured_rate`; ``meas_rate_window_`` its window, s), ``max_dev_``, ``rms_dev_`` and
        ``rms_rate_error_`` (None where they do not exist). With a truth log ``true_``, ``true_rate_``;
        ``truth_t``, ``truth_`` and ``truth_rate_`` extend the truth to the disarm; ``metrics`` (the
        :class:`~companion.metrics.FlightMetrics`). Without one ``dev_`` (measured − reference: the
        companion's own reference on the fresh samples where the log has ``ref_*``, else the judge's),
        ``ref_source`` (``"companion"``, ``"judge"`` or None) and ``judged`` (the judge's
        :class:`~companion.log_metrics.LogFigures`, or None without scenario rows).
        Marks: ``t_land``, ``t_touchdown``, ``t_disarm`` (s since arming, or None);
        ``phases``: ``[(name, start, end), ...]`` of the airborne phases before the scenario.
        ``has_truth``, ``has_estimate``.

    Raises
    ------
    ValueError
        When the log has no row after ``preflight`` (the vehicle was never armed).
    """
    phase = list(flight["phase"])
    flown = np.array([p != "preflight" for p in phase], dtype=bool)
    if not flown.any():
        raise ValueError("the flight log has no row after preflight (the vehicle was never armed)")
    t_all = _col(flight, "t")
    n_all = len(t_all)
    t0 = float(t_all[flown][0])
    t = t_all[flown] - t0
    names = [p for p, f in zip(phase, flown, strict=True) if f]
    scenario = np.array([p == "scenario" for p in names], dtype=bool)
    landing = np.array([p == "land" for p in names], dtype=bool)
    has_estimate = all(f"est_{ch}" in flight and f"est_{ch}_rate" in flight for ch in CHANNELS)
    out: dict[str, Any] = {"t0": t0, "t": t, "scenario": scenario, "has_truth": truth is not None,
                           "has_estimate": has_estimate}
    landed = _optional(flight, "landed", n_all)[flown]
    land_rows = np.flatnonzero(landing)
    out["t_land"] = float(t[land_rows[0]]) if land_rows.size else None
    touch = [i for i in land_rows if landed[i] >= 0.5]
    out["t_touchdown"] = float(t[touch[0]]) if touch else None
    out["t_disarm"] = None
    spans: list[tuple[str, float, float]] = []
    for i, name in enumerate(names):   # the airborne phases other than the scenario and the landing
        if name in ("scenario", "land"):
            continue
        end = float(t[i + 1]) if i + 1 < len(t) else float(t[i])
        if spans and spans[-1][0] == name and i > 0 and names[i - 1] == name:
            spans[-1] = (name, spans[-1][1], end)
        else:
            spans.append((name, float(t[i]), end))
    out["phases"] = spans
    for ch in CHANNELS:
        out[f"cmd_{ch}"] = _col(flight, f"cmd_{ch}")[flown]   # (held, unused, while the vehicle lands)
        meas = _col(flight, f"meas_{ch}")[flown]
        fresh = (_optional(flight, FRESH[ch], n_all)[flown] > 0.5) if FRESH[ch] in flight else np.isfinite(meas)
        if ch == "yaw":   # on the (continuous) command's branch, as the judges put it
            ok = np.isfinite(meas)
            if ok.any():
                meas = meas.copy()
                meas[ok] = np.unwrap(meas[ok])
                first = int(np.argmax(ok))
                meas[ok] += 2.0 * np.pi * np.round((out["cmd_yaw"][first] - meas[first]) / (2.0 * np.pi))
        out[f"meas_{ch}"] = meas
        out[f"fresh_{ch}"] = fresh
        out[f"meas_rate_{ch}"], out[f"meas_rate_window_{ch}"] = measured_rate(t, meas, fresh, t)
        out[f"est_{ch}"] = _optional(flight, f"est_{ch}", n_all)[flown]
        out[f"est_rate_{ch}"] = _optional(flight, f"est_{ch}_rate", n_all)[flown]
        out[f"rms_rate_error_{ch}"] = None
    # the metrics' rows: the scenario, minus 0.5 s after each command change
    cmd = np.column_stack([out[f"cmd_{ch}"] for ch in CHANNELS])
    changed = np.zeros(len(t), dtype=bool)
    changed[0] = True
    changed[1:] = np.any(cmd[1:] != cmd[:-1], axis=1)
    first_scenario = int(np.argmax(scenario)) if scenario.any() else None
    if first_scenario is not None:
        changed[first_scenario] = True   # the takeoff step, as the metrics count it
    mask = scenario.copy()
    for tc in t[changed & scenario]:
        mask &= ~((t >= tc) & (t < tc + SKIP_AFTER_CHANGE))
    out["rate_mask"] = mask
    scen_idx = np.flatnonzero(scenario)
    if truth is None:
        _log_judged(out, flight, controller, scen_idx)
        return out
    if not has_estimate:
        raise ValueError("a truth-based figure needs the HGO's columns (est_*), which the flight log lacks")
    m = compute_metrics(flight, truth, controller)
    out["metrics"] = m
    tr = truth_at(truth, t + t0)
    # the true yaw on the branch of the (continuous) command, as the metrics put it
    turns = 2.0 * np.pi * np.round((out["cmd_yaw"][0] - tr["yaw"][0]) / (2.0 * np.pi))
    tr["yaw"] = tr["yaw"] + turns
    for ch in CHANNELS:
        out[f"true_{ch}"] = tr[ch]
        out[f"true_rate_{ch}"] = tr[TRUTH_RATE[ch]]
        ref = np.full(len(t), np.nan)
        if m.rows >= 2:
            ref[scen_idx] = m.series[f"ref_{ch}"]   # the metrics' reference, started at the true state
            c = m.channels[ch]
            out[f"rms_rate_error_{ch}"] = c["rms_rate_estimate_error"]
            out[f"max_dev_{ch}"], out[f"rms_dev_{ch}"] = c["max_ref_deviation"], c["rms_ref_deviation"]
        else:
            out[f"max_dev_{ch}"] = out[f"rms_dev_{ch}"] = None
        out[f"ref_{ch}"] = ref
    # the truth beyond the flight log: the rest of the landing, to the disarm
    tt = _col(truth, "t")
    armed = _col(truth, "armed") if "armed" in truth else np.ones(len(tt))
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
        out[f"truth_rate_{ch}"] = _col(truth, TRUTH_RATE[ch])[keep]
    return out


def _log_judged(out: dict[str, Any], flight: Mapping[str, Sequence[Any]], controller: ControllerConfig,
                scen_idx: np.ndarray) -> None:
    """The reference and the deviation on the scenario rows without truth, into ``out``.

    The companion's own reference model where the log has it (``ref_*``: what it flew against; the
    deviation measured − reference on the fresh samples, whose max and RMS are the figures
    `companion run` printed at exit), else the flight-log judge's (restarted at each command change;
    the real-SITL recordings have no ``ref_*``). The judge's figures (``judged``) either way.
    """
    n = len(out["t"])
    has_fresh = all(c in flight for c in ("att_fresh", "z_fresh"))
    judged: LogFigures | None = None
    if scen_idx.size >= 2 and has_fresh:
        judged = judge_flight(flight, controller)
    out["judged"] = judged
    own = all(f"ref_{ch}" in flight for ch in CHANNELS)
    out["ref_source"] = "companion" if own else ("judge" if judged is not None else None)
    rows = np.flatnonzero([p != "preflight" for p in flight["phase"]])   # the flight log's rows of ``t``
    for ch in CHANNELS:
        ref, dev = np.full(n, np.nan), np.full(n, np.nan)
        if own and scen_idx.size:
            ref[scen_idx] = _col(flight, f"ref_{ch}")[rows[scen_idx]]
            keep = np.zeros(n, dtype=bool)
            keep[scen_idx] = True
            if has_fresh:
                keep &= out[f"fresh_{ch}"]
            dev[keep] = out[f"meas_{ch}"][keep] - ref[keep]
            if ch == "yaw":
                dev = wrap(dev)
        elif judged is not None:
            ref[scen_idx] = judged.series[f"ref_{ch}"]
            dev[scen_idx] = judged.series[f"dev_{ch}"]
        out[f"ref_{ch}"] = ref
        out[f"dev_{ch}"] = dev
        finite = dev[np.isfinite(dev)]
        out[f"max_dev_{ch}"] = float(np.max(np.abs(finite))) if finite.size else None
        out[f"rms_dev_{ch}"] = float(np.sqrt(np.mean(finite * finite))) if finite.size else None


_REF_NOTE = {"companion": " (the companion's own, as flown)", "judge": " (restarted at each command change)"}


def _scale(ch: str) -> tuple[float, str, str, str]:
    """Factor from SI to the plotted unit (altitude up: −1), value unit, rate unit, rate name."""
    if ch == "z":
        return -1.0, "m", "m/s", "climb rate"
    return 180.0 / math.pi, "deg", "deg/s", "rate"


def _figures_text(value: float | None, k: float, unit: str, what: str) -> str:
    return "" if value is None or not math.isfinite(value) else f", {what} {abs(k) * value:.3g} {unit}"


def _legend(ax: Any, loc: str = "best") -> None:
    """A legend whose swatches show thin, faint traces at full strength."""
    if not ax.get_legend_handles_labels()[0]:
        return
    legend = ax.legend(loc=loc, fontsize=7, framealpha=0.9)
    handles = getattr(legend, "legend_handles", None) or getattr(legend, "legendHandles", [])
    for h in handles:
        if hasattr(h, "get_linewidth") and hasattr(h, "set_linewidth") and h.get_linewidth() < 1.5:
            h.set_linewidth(1.8)
        if hasattr(h, "set_alpha"):
            h.set_alpha(1.0)
        if hasattr(h, "get_markersize") and h.get_markersize() < 4:
            h.set_markersize(4)


def flight_figures(series: Mapping[str, Any], label: str) -> list[tuple[str, Any]]:
    """One matplotlib figure per channel: ``[(file name, figure), ...]`` (module docstring: the panels).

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
    est = bool(s["has_estimate"])
    scen = s["scenario"]
    figures = []
    for ch in CHANNELS:
        k, unit, rate_unit, rate_name = _scale(ch)
        name = NAMES[ch]
        value_name = "altitude up" if ch == "z" else name
        rate_label = rate_name if ch == "z" else f"{name} {rate_name}"
        fig, axes = plt.subplots(4 if truth else 3, 1, figsize=(9.5, 12 if truth else 9.5), sharex=True)
        fresh = s[f"fresh_{ch}"]
        # 1: the channel. The command is a step signal (solid, stepped); the measured samples are dots
        # drawn over the truth so that neither hides the other.
        ax = axes[0]
        if truth:
            ax.plot(s["truth_t"], k * s[f"truth_{ch}"], "C0", lw=1.6, alpha=0.8, label="true", zorder=2)
        ax.plot(t[fresh], k * s[f"meas_{ch}"][fresh], ".", color="0.25", ms=1.2, zorder=3,
                label="measured (as received, noisy)")
        if est and not truth:
            ax.plot(t, k * s[f"est_{ch}"], "C3", lw=0.7, alpha=0.8, label="HGO estimate", zorder=3)
        ax.plot(t, k * np.where(scen, s[f"cmd_{ch}"], np.nan), "k-", lw=0.9, drawstyle="steps-post",
                label="command", zorder=4)
        ax.plot(t, k * s[f"ref_{ch}"], "C1--", lw=1.5, zorder=5,
                label="reference model" + ("" if truth else _REF_NOTE.get(s.get("ref_source"), "")))
        ax.set_ylabel(f"{value_name} ({unit})")
        ax.set_title(f"{name.capitalize()} (as the paper's Fig. {FIGURE_NUMBERS[ch]})" if ch != "z"
                     else "Altitude", loc="left")
        ax.set_title(f"flight: {label}" + ("" if truth else " (from the log alone)"), loc="right", fontsize=9)
        # 2: the rate
        ax = axes[1]
        if est:
            ax.plot(t, k * s[f"est_rate_{ch}"], "C3", lw=0.6, alpha=0.7, label="HGO estimate")
        if truth:
            ax.plot(s["truth_t"], k * s[f"truth_rate_{ch}"], "C0", lw=1.2, label="true")
        else:
            ax.plot(t, k * s[f"meas_rate_{ch}"], "C2", lw=1.0,
                    label=f"from the measured {value_name}: its slope over {s[f'meas_rate_window_{ch}'] * 1e3:.0f} ms "
                          "(not the truth)")
        ax.set_ylabel(f"{rate_label} ({rate_unit})")
        row = 2
        # 3 (truth): the rate-estimate error
        if truth:
            ax = axes[row]
            err = k * (s[f"est_rate_{ch}"] - s[f"true_rate_{ch}"])
            used = np.where(s["rate_mask"], err, np.nan)
            ax.plot(t, err, color="0.7", lw=0.5, label="estimate − true (not in the metric)")
            ax.plot(t, used, "C3", lw=0.5, label="estimate − true"
                    + _figures_text(s[f"rms_rate_error_{ch}"], k, rate_unit, "RMS"))
            ax.set_ylabel(f"{rate_label} estimate error ({rate_unit})")
            row += 1
        # last: the tracking error, beside the estimate's error (and the sensor noise)
        ax = axes[row]
        figs = _figures_text(s[f"max_dev_{ch}"], k, unit, "max") + _figures_text(s[f"rms_dev_{ch}"], k, unit, "RMS")
        if truth:
            dev = s[f"true_{ch}"] - s[f"ref_{ch}"]
            est_err = s[f"est_{ch}"] - s[f"true_{ch}"]
            noise = s[f"meas_{ch}"] - s[f"true_{ch}"]
            if ch == "yaw":
                dev, est_err, noise = wrap(dev), wrap(est_err), wrap(noise)
            ax.plot(t[fresh], k * noise[fresh], color="0.55", lw=0.5, alpha=0.6, label="measured − true (sensor noise)")
            ax.plot(t, k * est_err, "C4", lw=0.5, alpha=0.6, label="HGO estimate − true")
            ax.plot(t, k * dev, "C2", lw=1.5, label="true − reference model" + figs)
        else:
            if est:
                est_err = s[f"est_{ch}"] - s[f"meas_{ch}"]
                est_err = wrap(est_err) if ch == "yaw" else est_err
                ax.plot(t[fresh], k * est_err[fresh], "C4", lw=0.5, alpha=0.6, label="HGO estimate − measured")
            dev = s[f"dev_{ch}"]
            good = np.isfinite(dev)
            if good.any():
                ax.plot(t[good], k * dev[good], "C2", lw=1.2,
                        label="measured − reference model" + (f" (whole scenario{figs})" if figs else ""))
            else:
                ax.text(0.5, 0.5, "no scenario rows: no reference model to judge against", ha="center",
                        va="center", transform=ax.transAxes, color="0.4")
        ax.set_ylabel(f"{value_name} error ({unit})")
        ax.set_xlabel("time since arming (s)")
        for i, a in enumerate(axes):
            first = i == 0
            # one swatch for every phase before the scenario, named in the legend together
            before = " and ".join(dict.fromkeys(PHASE_WORDS.get(name, name) for name, _, _ in s["phases"]))
            for n_phase, (_phase_name, start, end) in enumerate(s["phases"]):
                a.axvspan(start, end, color="C9", alpha=0.12, zorder=0,
                          label=f"{before} (before the scenario)" if first and n_phase == 0 else None)
            if s["t_land"] is not None:
                end = s["t_disarm"] if s["t_disarm"] is not None else t[-1]
                a.axvspan(s["t_land"], end, color="0.88", zorder=0,
                          label="AUTO.LAND (the vehicle's own controller)" if first else None)
            for when, color, style, what in ((s["t_touchdown"], "C5", "-.", "touchdown"),
                                             (s["t_disarm"], "C6", (0, (6, 2, 1, 2, 1, 2)), "disarmed")):
                if when is not None:
                    a.axvline(when, color=color, ls=style, lw=1.0, label=what if first else None)
            a.grid(True, lw=0.3, alpha=0.5)
            _legend(a)
        a = axes[0]
        a.set_xlim(float(t[0]), float(max(t[-1], s["truth_t"][-1] if truth and len(s["truth_t"]) else t[-1])))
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
