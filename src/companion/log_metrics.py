"""Judging a flight from the companion's own log alone (no truth: a real autopilot has none).

The figures of the "real PX4" issue, computed from a FLIGHT.csv (docs/usage.md) on its scenario rows
(``phase == "scenario"``). Pure: columns in, numbers out (``companion.runtime.flight_log.read_csv``
reads the file).

* **Deviation from the reference model**, per channel (roll, pitch, yaw, z): the measured value (what
  the companion saw, ``meas_*`` on steps with a fresh sample) minus the reference model's response to
  the logged commands, the reference *restarted at each command change* (of any channel, and at the
  first scenario row) at the measured values with zero rates, then stepped exactly with each row's
  command held to the next row; yaw differences wrapped to (−π, π]. The figure is the largest
  absolute deviation *while the channel flies its own steps*: from each change of its command to the
  next change of another channel's (for the bundled scenario: z the takeoff, roll the roll doublet,
  pitch the pitch doublet, yaw the yaw doublet), as the paper's figures show one channel each. A
  channel whose command never changes is judged over the whole scenario; ``max_deviation_whole``
  keeps every channel's largest deviation over the whole scenario. The real PX4's figures of issue 11
  can only have been taken per channel: their yaw deviation (3.1–3.8°) is smaller than the yaw's
  wander during the roll and pitch doublets (4.8–13.6°), and over the whole scenario a yaw held off
  its command for seconds deviates from the restarted reference by about that much.
* **Yaw wander**: the largest ``|meas_yaw − cmd_yaw|`` while roll and pitch fly their doublets, from
  the first roll or pitch command change to the next yaw command change (or the end), the yaw command
  held meanwhile.
* **ATTITUDE received**: steps with a fresh attitude per second of scenario, and the share of steps
  without one.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import ControllerConfig
from companion.core.reference import ReferenceModel

__all__ = ["LogFigures", "figures_table", "judge_flight"]

CHANNELS = ("roll", "pitch", "yaw", "z")


@dataclass
class LogFigures:
    """What a flight log alone says about a flight (rad, m, Hz; see the module docstring).

    Attributes
    ----------
    max_deviation : dict of str to float
        Per channel ``roll, pitch, yaw`` (rad) and ``z`` (m): the largest |measured − reference| while
        the channel flies its own steps (module docstring).
    max_deviation_whole : dict of str to float
        The same over the whole scenario.
    yaw_wander : float
        rad; NaN when the scenario has no roll or pitch command change.
    wander_window : tuple of 2 float
        Scenario times (s from its first row) the wander was taken over.
    attitude_rate_hz : float
        Steps with a fresh attitude per second.
    steps_without_attitude : float
        Share of the scenario's steps without a fresh attitude, 0..1.
    steps : int
        Scenario rows.
    duration : float
        s from the first to the last scenario row.
    series : dict of str to numpy.ndarray
        ``t`` (s from the first row), ``ref_<ch>``, ``meas_<ch>`` (NaN without a fresh sample),
        ``dev_<ch>``, for plots.
    """

    max_deviation: dict[str, float] = field(default_factory=dict)
    max_deviation_whole: dict[str, float] = field(default_factory=dict)
    yaw_wander: float = math.nan
    wander_window: tuple[float, float] = (math.nan, math.nan)
    attitude_rate_hz: float = math.nan
    steps_without_attitude: float = math.nan
    steps: int = 0
    duration: float = 0.0
    series: dict[str, np.ndarray] = field(default_factory=dict)


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def _col(table: Mapping[str, Sequence[Any]], name: str, rows: np.ndarray) -> np.ndarray:
    if name not in table:
        raise KeyError(f"flight log has no column {name!r}")
    return np.asarray(table[name], dtype=float)[rows]


def _held(values: np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """The latest fresh value at or before each row (NaN before the first)."""
    idx = np.where(fresh, np.arange(len(values)), -1)
    idx = np.maximum.accumulate(idx)
    out = np.full(len(values), np.nan)
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def _own_steps(cmd_change: np.ndarray) -> np.ndarray:
    """Rows × channels: the rows at which the latest command change (of any channel) was the channel's."""
    own = np.zeros(cmd_change.shape, dtype=bool)
    current = np.zeros(cmd_change.shape[1], dtype=bool)
    for k in range(len(cmd_change)):
        if cmd_change[k].any():
            current = cmd_change[k]
        own[k] = current
    return own


def judge_flight(flight: Mapping[str, Sequence[Any]], controller: ControllerConfig) -> LogFigures:
    """The log-only figures of one flight.

    Parameters
    ----------
    flight : mapping of column name to values
        The companion's flight log (``t``, ``phase``, ``cmd_*``, ``meas_*``, ``att_fresh``, ``z_fresh``).
    controller : ControllerConfig
        The reference model's damping and natural frequency per channel (the flight's own).

    Returns
    -------
    LogFigures
    """
    rows = np.array([p == "scenario" for p in flight["phase"]], dtype=bool)
    out = LogFigures(steps=int(rows.sum()))
    if out.steps < 2:
        return out
    everything = np.ones(len(rows), dtype=bool)
    # the latest measurement at each row, from the whole log (the first scenario rows may have none)
    held_all = {}
    for ch, flag in (("roll", "att_fresh"), ("pitch", "att_fresh"), ("yaw", "att_fresh"), ("z", "z_fresh")):
        m = _col(flight, f"meas_{ch}", everything)
        f = (_col(flight, flag, everything) > 0.5) & np.isfinite(m)
        held_all[ch] = _held(m, f)[rows]
    t = _col(flight, "t", rows)
    t = t - t[0]
    out.duration = float(t[-1])
    cmd = np.column_stack([_col(flight, f"cmd_{ch}", rows) for ch in CHANNELS])
    att_fresh = _col(flight, "att_fresh", rows) > 0.5
    z_fresh = _col(flight, "z_fresh", rows) > 0.5
    fresh = {"roll": att_fresh, "pitch": att_fresh, "yaw": att_fresh, "z": z_fresh}
    meas = {ch: _col(flight, f"meas_{ch}", rows) for ch in CHANNELS}
    # yaw on the command's (continuous) branch
    yaw_ok = att_fresh & np.isfinite(meas["yaw"])
    if yaw_ok.any():
        y = meas["yaw"].copy()
        y[yaw_ok] = np.unwrap(y[yaw_ok])
        first = int(np.argmax(yaw_ok))
        shift = 2.0 * np.pi * np.round((cmd[first, 2] - y[first]) / (2.0 * np.pi))
        y[yaw_ok] += shift
        meas["yaw"] = y
        hy = held_all["yaw"]
        # the held yaw on the same branch as the measurement it precedes
        held_all["yaw"] = hy + 2.0 * np.pi * np.round((cmd[:, 2] - hy) / (2.0 * np.pi))
    held = {ch: np.where(fresh[ch] & np.isfinite(meas[ch]), meas[ch], held_all[ch]) for ch in CHANNELS}
    # where nothing was measured yet (a log that starts at the scenario, a slow altitude stream), the
    # first sample that comes: restarting the reference at the command would judge a 2 m takeoff as 2 m
    for ch in CHANNELS:
        ok = fresh[ch] & np.isfinite(meas[ch])
        ahead = _held(meas[ch][::-1], ok[::-1])[::-1]
        held[ch] = np.where(np.isfinite(held[ch]), held[ch], ahead)
    # which channels' commands change at each row; at the first scenario row, against the row before
    # it in the log (the preflight's commands), all of them when there is none
    cmd_change = np.zeros((len(t), len(CHANNELS)), dtype=bool)
    cmd_change[1:] = cmd[1:] != cmd[:-1]
    first_row = int(np.argmax(rows))
    if first_row > 0:
        before = np.array([_col(flight, f"cmd_{ch}", everything)[first_row - 1] for ch in CHANNELS])
        cmd_change[0] = cmd[0] != before
    else:
        cmd_change[0] = True
    changed = np.zeros(len(t), dtype=bool)
    changed[0] = True
    changed[1:] = np.any(cmd_change[1:], axis=1)
    own = _own_steps(cmd_change)
    ref = ReferenceModel(controller)
    xr = np.full((len(t), 8), np.nan)
    for k in range(len(t)):
        if changed[k]:
            x0 = np.zeros(8)
            for i, ch in enumerate(CHANNELS):
                v = held[ch][k]
                x0[2 * i] = v if math.isfinite(v) else cmd[k, i]
            ref.reset(x0)
        xr[k] = ref.x
        if k + 1 < len(t):
            ref.step(cmd[k], float(t[k + 1] - t[k]))
    series: dict[str, np.ndarray] = {"t": t}
    for i, ch in enumerate(CHANNELS):
        ok = fresh[ch] & np.isfinite(meas[ch])
        dev = np.full(len(t), np.nan)
        dev[ok] = meas[ch][ok] - xr[ok, 2 * i]
        if ch == "yaw":
            dev[ok] = _wrap(dev[ok])
        out.max_deviation_whole[ch] = float(np.max(np.abs(dev[ok]))) if ok.any() else math.nan
        mine = ok & own[:, i] if own[:, i].any() else ok
        out.max_deviation[ch] = float(np.max(np.abs(dev[mine]))) if mine.any() else math.nan
        series[f"ref_{ch}"] = xr[:, 2 * i]
        series[f"meas_{ch}"] = np.where(ok, meas[ch], np.nan)
        series[f"dev_{ch}"] = dev
    out.series = series
    # yaw wander: from the first roll/pitch command change to the next yaw command change
    rp_change = np.zeros(len(t), dtype=bool)
    rp_change[1:] = np.any(cmd[1:, :2] != cmd[:-1, :2], axis=1)
    if rp_change.any():
        start = int(np.argmax(rp_change))
        yaw_change = np.zeros(len(t), dtype=bool)
        yaw_change[1:] = cmd[1:, 2] != cmd[:-1, 2]
        later = np.flatnonzero(yaw_change[start + 1:])
        end = start + 1 + int(later[0]) if later.size else len(t)
        win = np.zeros(len(t), dtype=bool)
        win[start:end] = True
        win &= yaw_ok
        if win.any():
            out.yaw_wander = float(np.max(np.abs(_wrap(meas["yaw"][win] - cmd[win, 2]))))
            out.wander_window = (float(t[start]), float(t[end - 1]))
    out.attitude_rate_hz = float(att_fresh.sum() / out.duration) if out.duration > 0 else math.nan
    out.steps_without_attitude = float(1.0 - att_fresh.mean())
    return out


def figures_table(columns: Mapping[str, LogFigures]) -> str:
    """The issue's table, one column per flight (degrees, m, Hz), and the yaw's deviation over the whole scenario."""
    names = list(columns)
    width = max(14, *(len(n) + 2 for n in names))
    lines = [f"{'figure':<44}" + "".join(f"{n:>{width}}" for n in names)]

    def row(label: str, values: Sequence[str]) -> None:
        lines.append(f"{label:<44}" + "".join(f"{v:>{width}}" for v in values))

    figs = [columns[n] for n in names]
    for ch, label in (("roll", "roll, max deviation from the reference (deg)"),
                      ("pitch", "pitch (deg)"), ("yaw", "yaw (deg)")):
        row(label, [f"{math.degrees(f.max_deviation.get(ch, math.nan)):.2f}" for f in figs])
    row("yaw held while roll/pitch fly doublets (deg)", [f"{math.degrees(f.yaw_wander):.2f}" for f in figs])
    row("takeoff step (m)", [f"{f.max_deviation.get('z', math.nan):.3f}" for f in figs])
    row("ATTITUDE received (Hz)", [f"{f.attitude_rate_hz:.0f}" for f in figs])
    row("steps without a fresh attitude", [f"{f.steps_without_attitude:.0%}" for f in figs])
    row("yaw over the whole scenario (deg)",
        [f"{math.degrees(f.max_deviation_whole.get('yaw', math.nan)):.2f}" for f in figs])
    return "\n".join(lines)
