"""The campaign's report: success rate, percentiles, sensitivity ranking, worst flights, figures.

* Success rate with its 95 % Wilson interval.
* Percentiles (5, 50, 95, 99, max) of the key metrics.
* Sensitivity: Spearman's rank correlation of every drawn parameter with every key metric (and with
  success), ranked by the largest |ρ| over the metrics (DESIGN §6).
* The worst flights (failures first, then by the largest deviation from the reference model), each
  with what reproduces it: ``companion campaign --replay ID`` in process, and for a flight over
  MAVLink two configuration files (the simulator's drawn vehicle, the companion's model) and the two
  commands, written by :func:`write_replay_files`.
"""

from __future__ import annotations

import math
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from companion.config import Config
from companion.evaluation.campaign_spec import PARAMETERS, CampaignSpec, apply, draw
from companion.evaluation.config_edit import config_tree

DEG = 180.0 / math.pi
#: (column, label, scale to the unit shown)
KEY_METRICS: tuple[tuple[str, str, float], ...] = (
    ("att_max_ref", "max roll/pitch/yaw dev. from reference (°)", DEG),
    ("max_ref_roll", "max roll dev. (°)", DEG),
    ("max_ref_pitch", "max pitch dev. (°)", DEG),
    ("max_ref_yaw", "max yaw dev. (°)", DEG),
    ("max_ref_z", "max altitude dev. (m)", 1.0),
    ("rate_err", "rate-estimate RMS error (rad/s)", 1.0),
    ("climb_err", "climb-rate estimate RMS error (m/s)", 1.0),
    ("motor_variation", "motor-command variation (RMS per period)", 1.0),
    ("max_tilt", "max tilt (°)", DEG),
)
PERCENTILES = (5, 50, 95, 99, 100)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a proportion k/n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def column(rows: Sequence[dict[str, Any]], name: str) -> np.ndarray:
    """One column as floats (NaN where missing)."""
    return np.array([float(r.get(name, math.nan)) if r.get(name) is not None else math.nan for r in rows])


def drawn_parameters(rows: Sequence[dict[str, Any]]) -> list[str]:
    """The spec parameters present in the rows, in the spec's order."""
    return [p for p in PARAMETERS if rows and p in rows[0]]


def sensitivity(rows: Sequence[dict[str, Any]], rank_by: str = "att_max_ref") -> list[tuple[str, dict[str, float]]]:
    """Spearman ρ of each parameter with each key metric and with success, ranked by |ρ| with ``rank_by``
    (default the largest deviation from the reference model, which decides success)."""
    from scipy.stats import spearmanr

    metrics = [m for m, _, _ in KEY_METRICS] + ["success"]
    out = []
    for p in drawn_parameters(rows):
        x = column(rows, p)
        rhos: dict[str, float] = {}
        for m in metrics:
            y = column(rows, m)
            ok = np.isfinite(x) & np.isfinite(y)
            if ok.sum() < 3 or np.all(y[ok] == y[ok][0]) or np.all(x[ok] == x[ok][0]):
                rhos[m] = math.nan
            else:
                rhos[m] = float(spearmanr(x[ok], y[ok]).statistic)
        out.append((p, rhos))
    out.sort(key=lambda item: -(abs(item[1][rank_by]) if math.isfinite(item[1][rank_by]) else 0.0))
    return out


#: Under this many flights a rank correlation says nothing (its 5 % chance band is |ρ| ≳ 0.7).
MIN_FLIGHTS_FOR_RANKING = 10


def chance_rho(n: int) -> float:
    """|ρ| that n independent flights exceed by chance with probability 5 % (two-sided), ≈ 1.96 / √(n − 1)."""
    return 1.96 / math.sqrt(n - 1) if n > 1 else math.inf


def sensitivity_caveat(n: int) -> str:
    """What a Spearman ranking of ``n`` flights can mean, in one sentence."""
    if n < MIN_FLIGHTS_FOR_RANKING:
        return (f"caveat: {n} flights are too few for a rank correlation to mean anything (by chance alone "
                f"|ρ| exceeds {min(chance_rho(n), 1.0):.2f} one time in 20); fly {MIN_FLIGHTS_FOR_RANKING * 3} or "
                "more before reading the ranking")
    return (f"with {n} flights, |ρ| under {chance_rho(n):.2f} is within chance (two-sided 5 %)"
            + ("; few flights: read the ranking as a hint" if n < 3 * MIN_FLIGHTS_FOR_RANKING else ""))


def worst_flights(rows: Sequence[dict[str, Any]], n: int = 5) -> list[dict[str, Any]]:
    """Failures first (not completed, then not upright, then out of bounds), then by att_max_ref."""
    def key(r: dict[str, Any]) -> tuple[int, float]:
        dev = r.get("att_max_ref")
        dev = dev if dev is not None and math.isfinite(dev) else math.inf
        return (0 if not r["completed"] else 1 if not r["upright"] else 2 if not r["success"] else 3, -dev)
    return sorted(rows, key=key)[:n]


def replay_commands(folder: Path, flight_id: int, sim_seed: int, output: str, law: str, out: Path) -> list[str]:
    """The two commands that fly flight ``flight_id`` over MAVLink (run from anywhere), then the check."""
    f = shlex.quote
    return [
        f"sim-bridge --config {f(str(folder / 'sim.yaml'))} --lockstep --seed {sim_seed} "
        f"--mavlink udpout:127.0.0.1:14540 --truth-log {f(str(folder / 'truth.csv'))}",
        f"companion run --config {f(str(folder / 'companion.yaml'))} --connect udpin:127.0.0.1:14540 --arm "
        f"--clock vehicle --output {output} --log {f(str(folder / 'flight.csv'))}"
        + ("" if law == "hgo" else f" --set controller.law={law}"),
        f"companion campaign --out-dir {f(str(out))} --replay {flight_id} --mavlink-logs "
        f"{f(str(folder / 'flight.csv'))} {f(str(folder / 'truth.csv'))}",
    ]


def write_replay_files(out: Path, spec: CampaignSpec, base: Config, scenario_path: str | None,
                       flight_id: int) -> tuple[Path, list[str]]:
    """Write ``OUT/replay/flight_ID/{sim.yaml, companion.yaml, commands.sh}``; returns the folder and the commands.

    ``sim.yaml`` is the simulator's configuration of the flight (the drawn vehicle, sensors, wind,
    rate loop), ``companion.yaml`` the companion's (its model, with the spec's law and output).
    """
    draws = draw(spec, flight_id)
    sim, model = apply(draws, base, spec)
    folder = out / "replay" / f"flight_{flight_id}"
    folder.mkdir(parents=True, exist_ok=True)
    header = f"# campaign {out}, flight {flight_id} (spec seed {spec.seed}); written by companion campaign\n"
    (folder / "sim.yaml").write_text(header + "# the simulator's side: the drawn vehicle, sensors, environment\n"
                                     + yaml.safe_dump(config_tree(sim), sort_keys=False), encoding="utf-8")
    (folder / "companion.yaml").write_text(header + "# the companion's side: its model of the vehicle\n"
                                           + yaml.safe_dump(config_tree(model), sort_keys=False), encoding="utf-8")
    cmds = replay_commands(folder, flight_id, int(draws["sim_seed"]), spec.output, spec.law, out)
    if scenario_path is not None:
        cmds[1] += f" --scenario {shlex.quote(scenario_path)}"
    script = ["#!/bin/sh", f"# Fly campaign flight {flight_id} over MAVLink in lockstep, then compare it with the "
              "in-process flight.", "set -e", cmds[0] + " &", "sim=$!", cmds[1], "kill -INT $sim; wait $sim || true",
              cmds[2], ""]
    (folder / "commands.sh").write_text("\n".join(script), encoding="utf-8")
    return folder, cmds


def _fmt(v: float, scale: float = 1.0) -> str:
    if v is None or not math.isfinite(v):
        return "—"
    x = v * scale
    return f"{x:.4g}"


def report_markdown(rows: Sequence[dict[str, Any]], spec: CampaignSpec, worst: Sequence[dict[str, Any]],
                    replays: dict[int, list[str]], wall: float | None, workers: int | None) -> str:
    """The report as Markdown."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson(k, n)
    lines = [f"# Campaign report ({n} flights, spec {spec.source}, seed {spec.seed})", ""]
    lines.append(f"Law `{spec.law}`, output `{spec.output}`. Success: upright (< {spec.success['max_tilt_deg']:g}°), "
                 f"no failsafe, within {spec.success['roll_pitch_deg']:g}° (roll, pitch), "
                 f"{spec.success['yaw_deg']:g}° (yaw) and {spec.success['altitude_m']:g} m of the reference model.")
    lines.append("")
    lines.append(f"**Success rate: {k}/{n} = {100 * k / max(n, 1):.1f} %** (95 % interval "
                 f"{100 * lo:.1f}–{100 * hi:.1f} %). Completed (landed, disarmed): "
                 f"{sum(bool(r['completed']) for r in rows)}; upright: {sum(bool(r['upright']) for r in rows)}.")
    outcomes: dict[str, int] = {}
    for r in rows:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    lines.append("Outcomes: " + ", ".join(f"{o} {c}" for o, c in sorted(outcomes.items())) + ".")
    if wall is not None:
        per_min = n / wall * 60 if wall > 0 else math.nan
        lines.append(f"Wall time of the flights flown in this run: {wall:.0f} s"
                     + (f" on {workers} workers" if workers else "")
                     + f" ({per_min:.1f} flights/min"
                     + (f", {per_min / workers:.1f} per worker" if workers else "") + ").")
    lines += ["", "## Percentiles", "", "| metric | p5 | p50 | p95 | p99 | max |",
              "| --- | --- | --- | --- | --- | --- |"]
    for m, label, scale in KEY_METRICS:
        v = column(rows, m)
        v = v[np.isfinite(v)]
        if v.size == 0:
            continue
        ps = np.percentile(v, PERCENTILES)
        lines.append(f"| {label} | " + " | ".join(_fmt(p, scale) for p in ps) + " |")
    lines += ["", "## Sensitivity (Spearman ρ, ranked by |ρ| with att_max_ref, the largest deviation)", ""]
    lines += [sensitivity_caveat(n)[0].upper() + sensitivity_caveat(n)[1:] + ".", ""]
    sens = sensitivity(rows)
    metrics = [m for m, _, _ in KEY_METRICS] + ["success"]
    lines.append("| parameter | " + " | ".join(metrics) + " |")
    lines.append("| --- | " + " | ".join("---" for _ in metrics) + " |")
    for p, rhos in sens:
        lines.append(f"| {p} | " + " | ".join(_fmt(rhos[m]) for m in metrics) + " |")
    lines += ["", "## Worst flights", ""]
    for r in worst:
        fid = int(r["flight_id"])
        lines.append(f"### flight {fid}: {r['outcome']}, {'success' if r['success'] else 'failure'}")
        lines.append("")
        lines.append(f"max deviation from the reference: roll {_fmt(r['max_ref_roll'], DEG)}°, pitch "
                     f"{_fmt(r['max_ref_pitch'], DEG)}°, yaw {_fmt(r['max_ref_yaw'], DEG)}°, altitude "
                     f"{_fmt(r['max_ref_z'])} m; max tilt {_fmt(r['max_tilt'], DEG)}°; rate-estimate error "
                     f"{_fmt(r['rate_err'])} rad/s.")
        drawn = ", ".join(f"{p} {_fmt(r[p])}" for p in drawn_parameters(rows))
        lines.append(f"Drawn: {drawn}; simulator seed {r['sim_seed']}.")
        lines.append("")
        lines.append(f"In process: `companion campaign --out-dir OUT --replay {fid}`. Over MAVLink (lockstep), with "
                     "the files written beside the report:")
        lines.append("")
        lines.append("```sh")
        lines += replays.get(fid, [])
        lines.append("```")
        lines.append("")
    lines += ["## Figures", "", "- `campaign_histograms.png`: the key metrics over the flights.",
              "- `campaign_sensitivity.png`: the largest deviation against the three parameters it depends on most.",
              ""]
    return "\n".join(lines)


def report_text(rows: Sequence[dict[str, Any]], spec: CampaignSpec) -> str:
    """A short printed summary: success, percentiles and the top of the ranking."""
    n = len(rows)
    k = sum(bool(r["success"]) for r in rows)
    lo, hi = wilson(k, n)
    out = [f"campaign: {n} flights, success {k}/{n} = {100 * k / max(n, 1):.1f} % "
           f"(95 % {100 * lo:.1f}–{100 * hi:.1f} %)"]
    out.append(f"{'metric':44s} " + " ".join(f"{'p' + str(p) if p < 100 else 'max':>9s}" for p in PERCENTILES))
    for m, label, scale in KEY_METRICS:
        v = column(rows, m)
        v = v[np.isfinite(v)]
        if v.size:
            out.append(f"{label:44s} " + " ".join(f"{_fmt(p, scale):>9s}" for p in np.percentile(v, PERCENTILES)))
    out.append("most sensitive, by Spearman ρ with the largest deviation (att_max_ref); ρ with success; and the "
               f"metric each moves most ({sensitivity_caveat(n)}):")
    for p, rhos in sensitivity(rows)[:6]:
        top = max((m for m in rhos if m != "success" and math.isfinite(rhos[m])), key=lambda m: abs(rhos[m]),
                  default="att_max_ref")
        out.append(f"  {p:26s} ρ {_fmt(rhos['att_max_ref']):>7s}, success {_fmt(rhos['success']):>7s}; "
                   f"most: {top} {_fmt(rhos[top])}")
    return "\n".join(out)


def figures(rows: Sequence[dict[str, Any]], out: Path) -> list[str]:
    """Histograms of the key metrics and the largest deviation against the most sensitive parameters."""
    from companion.evaluation.plots import histograms, scatter

    values = {m: column(rows, m) * scale for m, _, scale in KEY_METRICS}
    labels = {m: label for m, label, _ in KEY_METRICS}
    names = histograms(values, labels, out / "campaign_histograms.png")
    top = [p for p, _ in sensitivity(rows)[:3]]
    ok = np.array([bool(r["success"]) for r in rows])
    names += scatter({p: column(rows, p) for p in top}, column(rows, "att_max_ref") * DEG,
                     "max roll/pitch/yaw dev. (°)", ok, out / "campaign_sensitivity.png", {})
    return names
