"""Truth-based figures of a flight (DESIGN §3a), shared by `companion demo` and the end-to-end tests.

Pure: arrays in, numbers out (no files; :func:`companion.runtime.flight_log.read_csv` reads the logs).

Definitions, on the scenario rows of the flight log only (``phase == "scenario"``):

- *Deviation from the reference model*: the true response (truth log, at the flight log's times) minus
  the reference model's response to the logged commands, the reference started at the true state
  [φ φ̇ θ θ̇ ψ ψ̇ z ż] at the first scenario row and stepped exactly (ZOH) with each row's command held
  until the next row; yaw differences wrapped to (−π, π].
- *Rate-estimate error*: ``est_*_rate`` minus the truth's Euler-angle rate (``roll_rate``, ``pitch_rate``,
  ``yaw_rate``) or ``vz`` for the climb rate, skipping 0.5 s after each command change (the first
  scenario row counts as one: the takeoff step).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import ControllerConfig
from companion.core.reference import ReferenceModel

CHANNELS = ("roll", "pitch", "yaw", "z")
SKIP_AFTER_CHANGE = 0.5  # s
# state index of each channel's value and rate in x = [φ φ̇ θ θ̇ ψ ψ̇ z ż]
_STATE_INDEX = {"roll": (0, 1), "pitch": (2, 3), "yaw": (4, 5), "z": (6, 7)}
_TRUTH_VALUE = {"roll": "roll", "pitch": "pitch", "yaw": "yaw", "z": "z"}
_TRUTH_RATE = {"roll": "roll_rate", "pitch": "pitch_rate", "yaw": "yaw_rate", "z": "vz"}
_EST_RATE = {"roll": "est_roll_rate", "pitch": "est_pitch_rate", "yaw": "est_yaw_rate", "z": "est_z_rate"}
_EST_VALUE = {"roll": "est_roll", "pitch": "est_pitch", "yaw": "est_yaw", "z": "est_z"}
_CMD = {"roll": "cmd_roll", "pitch": "cmd_pitch", "yaw": "cmd_yaw", "z": "cmd_z"}


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π] (elementwise)."""
    w = np.mod(np.asarray(a, dtype=float) + np.pi, 2.0 * np.pi)
    w[w == 0.0] = 2.0 * np.pi
    return w - np.pi


@dataclass
class FlightMetrics:
    """Per-channel figures (rad, rad/s; m, m/s for z) and the series behind them (for plots).

    ``channels[ch]`` has ``max_ref_deviation``, ``rms_ref_deviation``, ``rms_rate_estimate_error``,
    ``max_rate_estimate_error`` and ``rate_samples``. ``series`` holds arrays over the scenario rows:
    ``t``, ``ref_<ch>``, ``true_<ch>``, ``true_<ch>_rate``, ``est_<ch>``, ``est_<ch>_rate``, ``cmd_<ch>``,
    ``rate_mask`` (rows used for the rate-estimate error).
    """

    channels: dict[str, dict[str, float]] = field(default_factory=dict)
    series: dict[str, np.ndarray] = field(default_factory=dict)
    rows: int = 0


def _col(table: Mapping[str, Sequence[Any]], name: str) -> np.ndarray:
    if name not in table:
        raise KeyError(f"log has no column {name!r}")
    return np.asarray(table[name], dtype=float)


def truth_at(truth: Mapping[str, Sequence[Any]], t: np.ndarray) -> dict[str, np.ndarray]:
    """Truth columns at times ``t`` (s): exact rows where the times match to the µs, else interpolated.

    Yaw is unwrapped before interpolation and returned continuous.
    """
    tt = _col(truth, "t")
    order = np.argsort(tt, kind="stable")
    tt = tt[order]
    out: dict[str, np.ndarray] = {}
    idx = np.searchsorted(tt, t)
    idx_c = np.clip(idx, 0, len(tt) - 1)
    exact = np.abs(tt[idx_c] - t) < 1e-6
    for name in ("roll", "pitch", "yaw", "z", "roll_rate", "pitch_rate", "yaw_rate", "vz"):
        v = _col(truth, name)[order]
        if name == "yaw":
            v = np.unwrap(v)
        interp = np.interp(t, tt, v)
        out[name] = np.where(exact, v[idx_c], interp)
    return out


def compute_metrics(flight: Mapping[str, Sequence[Any]], truth: Mapping[str, Sequence[Any]],
                    controller: ControllerConfig) -> FlightMetrics:
    """Deviation from the reference model and rate-estimate errors of one flight.

    Parameters
    ----------
    flight : mapping of column name to values
        The companion's flight log (``t``, ``phase``, ``cmd_*``, ``est_*``).
    truth : mapping of column name to values
        The simulator's truth log (``t``, angles, ``z``, Euler-angle rates, ``vz``).
    controller : ControllerConfig
        For the reference model (damping and natural frequency per channel).

    Returns
    -------
    FlightMetrics
    """
    phase = list(flight["phase"])
    rows = np.array([p == "scenario" for p in phase], dtype=bool)
    result = FlightMetrics(rows=int(rows.sum()))
    if result.rows < 2:
        return result
    t = _col(flight, "t")[rows]
    cmd = np.column_stack([_col(flight, _CMD[ch])[rows] for ch in CHANNELS])
    tr = truth_at(truth, t)
    # put the true yaw on the command's branch so the reference (driven by continuous commands) matches
    tr["yaw"] = tr["yaw"] + 2.0 * np.pi * np.round((cmd[0, 2] - tr["yaw"][0]) / (2.0 * np.pi))
    x0 = [tr["roll"][0], tr["roll_rate"][0], tr["pitch"][0], tr["pitch_rate"][0],
          tr["yaw"][0], tr["yaw_rate"][0], tr["z"][0], tr["vz"][0]]
    ref = ReferenceModel(controller)
    ref.reset(np.array(x0))
    n = len(t)
    xr = np.empty((n, 8))
    for k in range(n):
        xr[k] = ref.x
        if k + 1 < n:
            ref.step(cmd[k], float(t[k + 1] - t[k]))
    changed = np.zeros(n, dtype=bool)
    changed[0] = True
    changed[1:] = np.any(cmd[1:] != cmd[:-1], axis=1)
    mask = np.ones(n, dtype=bool)
    for tc in t[changed]:
        mask &= ~((t >= tc) & (t < tc + SKIP_AFTER_CHANGE))
    series: dict[str, np.ndarray] = {"t": t, "rate_mask": mask}
    for i, ch in enumerate(CHANNELS):
        vi, ri = _STATE_INDEX[ch]
        true_v = tr[_TRUTH_VALUE[ch]]
        dev = true_v - xr[:, vi]
        if ch == "yaw":
            dev = wrap(dev)
        est_rate = _col(flight, _EST_RATE[ch])[rows]
        err = est_rate - tr[_TRUTH_RATE[ch]]
        used = err[mask & np.isfinite(err)]
        result.channels[ch] = {
            "max_ref_deviation": float(np.max(np.abs(dev))),
            "rms_ref_deviation": float(np.sqrt(np.mean(dev * dev))),
            "rms_rate_estimate_error": float(np.sqrt(np.mean(used * used))) if used.size else math.nan,
            "max_rate_estimate_error": float(np.max(np.abs(used))) if used.size else math.nan,
            "rate_samples": int(used.size),
        }
        series[f"ref_{ch}"] = xr[:, vi]
        series[f"ref_{ch}_rate"] = xr[:, ri]
        series[f"true_{ch}"] = true_v
        series[f"true_{ch}_rate"] = tr[_TRUTH_RATE[ch]]
        series[f"est_{ch}"] = _col(flight, _EST_VALUE[ch])[rows]
        series[f"est_{ch}_rate"] = est_rate
        series[f"cmd_{ch}"] = cmd[:, i]
    result.series = series
    return result


def metrics_table(m: FlightMetrics) -> str:
    """A short human table, one unit per quantity: angles in deg and their rates in deg/s, z in m and m/s.

    (The summary files keep SI: rad, rad/s, m, m/s.)
    """
    lines = [f"{'channel':8s} {'max |true-ref|':>15s} {'rms':>11s} {'rms rate-est err':>17s}"]
    for ch, v in m.channels.items():
        if ch == "z":
            lines.append(f"{'z':8s} {v['max_ref_deviation']:12.4f} m  {v['rms_ref_deviation']:9.4f} m  "
                         f"{v['rms_rate_estimate_error']:11.4f} m/s")
        else:
            lines.append(f"{ch:8s} {math.degrees(v['max_ref_deviation']):11.3f} deg "
                         f"{math.degrees(v['rms_ref_deviation']):9.3f} deg"
                         f"{math.degrees(v['rms_rate_estimate_error']):11.3f} deg/s")
    return "\n".join(lines)
