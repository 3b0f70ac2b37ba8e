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
  held meanwhile. **Yaw held** is the same from the first scenario row (the takeoff included).
* **The takeoff is judged from liftoff**: where the vehicle is still on the ground at the first
  scenario row (a companion that did not wait for liftoff, ArduCopter's 2.6 s on the ground after
  arming), the altitude's reference starts at the liftoff seen in ``meas_z`` (the companion's own
  rule, :class:`companion.core.takeoff.LiftoffDetector`, run from arming) and z is judged from there,
  when the reference started at the first row was by then more than ``LATE_LIFTOFF`` ahead.
  A companion that waits for liftoff starts the scenario at it (phase ``takeoff`` before it).
* **Heading resets followed**: the flight log's ``heading_shift`` (rad, the sum of the estimator's heading
  steps the companion followed by moving its yaw command) is taken out of ``cmd_yaw`` and ``meas_yaw``,
  so that a followed reset is neither a command change nor a deviation. Logs without the column: 0.
  The companion learns of a reset from ODOMETRY, up to 20 ms after ATTITUDE showed the step, and
  logs the shift from then; the measurement carries it from the sample that showed it, found as the
  fresh sample up to ``RESET_LOOKBACK`` s before whose change from the sample before it is nearest
  the step (within half of it), and the step is taken out of ``meas_yaw`` from there.
* **ATTITUDE received**: steps with a fresh attitude per second of scenario, and the share of steps
  without one.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import ControllerConfig
from companion.core.reference import ReferenceModel
from companion.core.takeoff import LiftoffDetector

__all__ = ["LogFigures", "figures_table", "judge_flight"]

CHANNELS = ("roll", "pitch", "yaw", "z")
#: m the altitude's reference (started at the first scenario row) must be ahead of the measurement at
#: liftoff for the takeoff to be judged from the liftoff: a vehicle held on the ground
LATE_LIFTOFF = 0.05
#: s: how far before the row that logs a heading shift the stepped sample may lie (the companion holds
#: a suspected reset's yaw up to 0.1 s, companion.core.heading_reset)
RESET_LOOKBACK = 0.1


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
    yaw_held : float
        rad: the largest ``|meas_yaw − cmd_yaw|`` from the first scenario row to the first yaw command
        change (the takeoff, its heading reset and the roll and pitch doublets of the bundled scenario).
    liftoff_t : float
        s from the first scenario row at which the altitude's reference was started, where the vehicle
        lifted off after the scenario began; NaN otherwise.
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
    yaw_held: float = math.nan
    liftoff_t: float = math.nan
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


def measurement_shift(t: np.ndarray, yaw: np.ndarray, fresh: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """The heading shift the measured yaw carries at each row (rad): ``shift`` (as the companion logged
    it, from the row it learnt of each reset), each step moved back to the fresh sample that showed it
    (module docstring).

    Parameters
    ----------
    t, yaw, fresh, shift : numpy.ndarray, shape (n,)
        A flight log's ``t`` (s), ``meas_yaw`` (rad), ``att_fresh`` (bool) and ``heading_shift`` (rad).

    Returns
    -------
    numpy.ndarray, shape (n,)
        rad.
    """
    out = shift.copy()
    rows = np.flatnonzero(fresh & np.isfinite(yaw))
    for b in np.flatnonzero(np.diff(shift)) + 1:
        step = float(shift[b] - shift[b - 1])
        cand = rows[(rows <= b) & (t[rows] >= t[b] - RESET_LOOKBACK)]
        best, best_err = None, 0.5 * abs(step)
        for k_prev, k in itertools.pairwise(cand):
            err = abs(math.remainder(float(yaw[k] - yaw[k_prev]), 2.0 * math.pi) - step)
            if err < best_err:
                best, best_err = int(k), err
        if best is not None and best < b:
            out[best:b] += step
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


def _liftoff_row(flight: Mapping[str, Sequence[Any]], rows: np.ndarray, first_row: int) -> int | None:
    """The scenario row (index among the scenario rows, > 0) at which the vehicle lifted off, when it
    was still on the ground at the first one; None otherwise.

    :class:`companion.core.takeoff.LiftoffDetector` (the companion's defaults) over ``meas_z`` from the
    first row after the preflight (arming).
    """
    phase = flight["phase"]
    start = next((k for k, p in enumerate(phase) if p != "preflight"), None)
    if start is None or start > first_row:
        return None
    z = np.asarray(flight["meas_z"], dtype=float)
    fresh = np.asarray(flight["z_fresh"], dtype=float) > 0.5
    tt = np.asarray(flight["t"], dtype=float)
    det = LiftoffDetector()
    for k in range(start, len(phase)):
        if fresh[k] and math.isfinite(z[k]) and det.update(float(tt[k]), float(z[k])):
            if k <= first_row or not rows[k]:
                return None        # lifted off before the scenario (or after it)
            return int(np.count_nonzero(rows[:k]) - np.count_nonzero(rows[:first_row]))
    return None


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
    shift_all = (np.nan_to_num(np.asarray(flight["heading_shift"], dtype=float)) if "heading_shift" in flight
                 else np.zeros(len(rows)))
    # the shift the measurement carries: from the sample that showed each step, before it was logged
    meas_shift_all = measurement_shift(_col(flight, "t", everything), _col(flight, "meas_yaw", everything),
                                        _col(flight, "att_fresh", everything) > 0.5, shift_all)
    for ch, flag in (("roll", "att_fresh"), ("pitch", "att_fresh"), ("yaw", "att_fresh"), ("z", "z_fresh")):
        m = _col(flight, f"meas_{ch}", everything)
        if ch == "yaw":
            m = m - meas_shift_all
        f = (_col(flight, flag, everything) > 0.5) & np.isfinite(m)
        held_all[ch] = _held(m, f)[rows]
    t = _col(flight, "t", rows)
    t = t - t[0]
    # the heading resets the companion followed, taken out of the yaw command and measurement
    shift = shift_all[rows]
    out.duration = float(t[-1])
    cmd = np.column_stack([_col(flight, f"cmd_{ch}", rows) for ch in CHANNELS])
    cmd[:, 2] -= shift
    att_fresh = _col(flight, "att_fresh", rows) > 0.5
    z_fresh = _col(flight, "z_fresh", rows) > 0.5
    fresh = {"roll": att_fresh, "pitch": att_fresh, "yaw": att_fresh, "z": z_fresh}
    meas = {ch: _col(flight, f"meas_{ch}", rows) for ch in CHANNELS}
    meas["yaw"] = meas["yaw"] - meas_shift_all[rows]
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
        before[2] -= shift_all[first_row - 1]
        cmd_change[0] = cmd[0] != before
    else:
        cmd_change[0] = True
    changed = np.zeros(len(t), dtype=bool)
    changed[0] = True
    changed[1:] = np.any(cmd_change[1:], axis=1)
    own = _own_steps(cmd_change)

    def reference(lift: int | None) -> np.ndarray:
        ref = ReferenceModel(controller)
        xr = np.full((len(t), 8), np.nan)
        for k in range(len(t)):
            if changed[k] or k == lift:
                x = ref.x.copy()
                for i, ch in enumerate(CHANNELS):
                    if changed[k] or i == 3:   # at liftoff only the altitude's reference restarts
                        v = held[ch][k]
                        x[2 * i], x[2 * i + 1] = (v if math.isfinite(v) else cmd[k, i]), 0.0
                ref.reset(x)
            if lift is not None and k < lift:
                # on the ground: the altitude's reference waits at the measured ground
                x = ref.x.copy()
                v = held["z"][k]
                x[6], x[7] = (v if math.isfinite(v) else x[6]), 0.0
                ref.reset(x)
            xr[k] = ref.x
            if k + 1 < len(t):
                ref.step(cmd[k], float(t[k + 1] - t[k]))
        return xr

    xr = reference(None)
    # a late liftoff: the vehicle still on the ground while its reference had left (by LATE_LIFTOFF)
    lift = _liftoff_row(flight, rows, first_row)
    if lift is not None and abs(xr[lift, 6] - held["z"][lift]) > LATE_LIFTOFF:
        out.liftoff_t = float(t[lift])
        xr = reference(lift)
    else:
        lift = None
    series: dict[str, np.ndarray] = {"t": t}
    for i, ch in enumerate(CHANNELS):
        ok = fresh[ch] & np.isfinite(meas[ch])
        dev = np.full(len(t), np.nan)
        dev[ok] = meas[ch][ok] - xr[ok, 2 * i]
        if ch == "yaw":
            dev[ok] = _wrap(dev[ok])
        out.max_deviation_whole[ch] = float(np.max(np.abs(dev[ok]))) if ok.any() else math.nan
        mine = ok & own[:, i] if own[:, i].any() else ok
        if ch == "z" and lift is not None:
            mine = mine & (np.arange(len(t)) >= lift)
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
    # yaw held from the first row to the first yaw command change
    yaw_change = np.flatnonzero(cmd[1:, 2] != cmd[:-1, 2])
    end = int(yaw_change[0]) + 1 if yaw_change.size else len(t)
    held_rows = yaw_ok.copy()
    held_rows[end:] = False
    if held_rows.any():
        out.yaw_held = float(np.max(np.abs(_wrap(meas["yaw"][held_rows] - cmd[held_rows, 2]))))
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
    row("yaw held from the first scenario row (deg)", [f"{math.degrees(f.yaw_held):.2f}" for f in figs])
    return "\n".join(lines)
