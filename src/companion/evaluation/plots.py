"""Figures of the evaluation: the comparison's roll overlay, the campaign's histograms and sensitivity
scatter plots, and the ε × loop-rate heat map (a flight's own figures: :mod:`companion.plots`).

matplotlib (the ``plot`` extra) is imported only when a figure is drawn; without it every function
here says so once and returns no files. Angles are shown in degrees, altitude in metres up.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

DEG = 180.0 / math.pi


class PlotsUnavailable(RuntimeError):  # noqa: N818 - reads as the condition it reports
    """matplotlib is not installed."""


def _pyplot() -> Any:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotsUnavailable("matplotlib is not installed (pip install 'hgo-companion[plot]'): no figures") from None
    return plt


def roll_overlay(rows: Sequence[Mapping[str, Any]], conditions: Sequence[str], titles: Mapping[str, str],
                 path: Path, window: tuple[float, float] = (6.0, 20.0)) -> list[str]:
    """The laws' roll doublets overlaid, one panel per condition (true roll; command and reference dashed).

    Parameters
    ----------
    rows : sequence of mappings
        Comparison rows with ``law``, ``output``, ``condition`` and ``series`` (``t``, ``cmd_roll``,
        ``ref_roll``, ``true_roll``), one per law and output per condition (seed 0).
    conditions : sequence of str
    titles : mapping of str to str
        Condition name → title.
    path : Path
        The PNG to write.
    window : (float, float)
        Scenario time shown, s (the roll doublet is 8–20 s in the bundled scenario).
    """
    plt = _pyplot()
    n = len(conditions)
    fig, axes = plt.subplots(n, 2, figsize=(15, 2.8 * n + 0.6), sharex=True, squeeze=False,
                             gridspec_kw={"width_ratios": [3, 2]})
    styles = {("hgo", "motors"): ("C0", "-"), ("true_rates", "motors"): ("C2", "-"),
              ("finite_difference", "motors"): ("C3", "-"), ("cascade", "motors"): ("C1", "-"),
              ("hgo", "rates"): ("C0", "--"), ("cascade", "rates"): ("C1", "--")}
    for (ax, ax_dev), cond in zip(axes, conditions, strict=True):
        drawn_ref = False
        for r in rows:
            if r["condition"] != cond or "series" not in r:
                continue
            s = r["series"]
            t = np.asarray(s["t"]) - s["t"][0]
            sel = (t >= window[0]) & (t <= window[1])
            if not drawn_ref:
                ax.plot(t[sel], DEG * np.asarray(s["cmd_roll"])[sel], "k:", lw=1, label="command")
                ax.plot(t[sel], DEG * np.asarray(s["ref_roll"])[sel], color="0.4", ls="-.", lw=1.2,
                        label="reference model")
                drawn_ref = True
            color, ls = styles.get((r["law"], r["output"]), ("C7", "-"))
            label = f"{r['law']} ({r['output']})"
            ax.plot(t[sel], DEG * np.asarray(s["true_roll"])[sel], color=color, ls=ls, lw=1.1, label=label)
            dev = np.asarray(s["true_roll"])[sel] - np.asarray(s["ref_roll"])[sel]
            ax_dev.plot(t[sel], DEG * dev, color=color, ls=ls, lw=1.0, label=label)
        ax.set_title(titles.get(cond, cond), fontsize=10)
        ax.set_ylabel("roll (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=7, ncol=2)
        ax_dev.set_title(f"{titles.get(cond, cond)}: true − reference model", fontsize=10)
        ax_dev.set_ylabel("deg")
        ax_dev.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("scenario time (s)")
    axes[-1, 1].set_xlabel("scenario time (s)")
    fig.suptitle("Roll doublets per law and output (seed 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path.name]


def histogram_bins(n: int) -> int:
    """Bins of a histogram of ``n`` values: about √n (3 for a handful of flights, at most 40)."""
    return int(min(40, max(3, math.ceil(math.sqrt(max(n, 1))))))


def histograms(values: Mapping[str, np.ndarray], labels: Mapping[str, str], path: Path) -> list[str]:
    """One histogram per metric (a grid), e.g. the campaign's figures per flight: counts of flights on
    integer ticks, :func:`histogram_bins` bins."""
    plt = _pyplot()
    from matplotlib.ticker import MaxNLocator

    names = list(values)
    cols = 3
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names, strict=False):
        v = np.asarray(values[name], dtype=float)
        v = v[np.isfinite(v)]
        ax.hist(v, bins=histogram_bins(v.size), color="C0", alpha=0.8, edgecolor="white", linewidth=0.5)
        ax.set_title(labels.get(name, name), fontsize=9)
        ax.set_ylabel("flights", fontsize=8)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    n = max((np.isfinite(np.asarray(v, dtype=float)).sum() for v in values.values()), default=0)
    fig.suptitle(f"{n} flights", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path.name]


def scatter(x: Mapping[str, np.ndarray], y: np.ndarray, ylabel: str, ok: np.ndarray, path: Path,
            xlabels: Mapping[str, str]) -> list[str]:
    """A metric against each of a few parameters (successful flights blue, failed red)."""
    plt = _pyplot()
    names = list(x)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    y = np.asarray(y, dtype=float)
    for ax, name in zip(axes[0], names, strict=True):
        xv = np.asarray(x[name], dtype=float)
        ax.scatter(xv[ok], y[ok], s=6, color="C0", alpha=0.6, label="success")
        ax.scatter(xv[~ok], y[~ok], s=8, color="C3", alpha=0.8, label="failure")
        ax.set_xlabel(xlabels.get(name, name))
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return [path.name]


def sweep_heatmap(epsilons: Sequence[float], rates: Sequence[float], panels: Mapping[str, np.ndarray],
                  unstable: np.ndarray, failed: Mapping[str, np.ndarray], path: Path) -> list[str]:
    """Heat maps over ε (columns) × loop rate (rows), one panel per metric.

    Parameters
    ----------
    epsilons, rates : sequences
        The grid, ε (s) and loop rate (Hz).
    panels : mapping of title to ndarray, shape (len(rates), len(epsilons))
        The values (log colour scale); NaN cells are left blank.
    unstable : ndarray of bool, same shape
        Where ``companion design``'s sampled-loop check says unstable: marked ×.
    failed : mapping of title to ndarray of bool, same shape
        Per panel, where the flight did not complete upright: marked ○.
    """
    plt = _pyplot()
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.8), squeeze=False)
    for ax, (title, values) in zip(axes[0], panels.items(), strict=True):
        v = np.array(values, dtype=float)
        finite = v[np.isfinite(v) & (v > 0)]
        norm = LogNorm(vmin=finite.min(), vmax=finite.max()) if finite.size else None
        im = ax.imshow(np.ma.masked_invalid(v), origin="lower", aspect="auto", cmap="viridis", norm=norm)
        ax.set_xticks(range(len(epsilons)), [f"{e:g}" for e in epsilons], rotation=45, fontsize=8)
        ax.set_yticks(range(len(rates)), [f"{r:g}" for r in rates], fontsize=8)
        ax.set_xlabel("ε")
        ax.set_ylabel("loop rate (Hz)")
        ax.set_title(title, fontsize=10)
        for i in range(len(rates)):
            for j in range(len(epsilons)):
                if unstable[i, j]:
                    ax.text(j, i, "×", ha="center", va="center", color="red", fontsize=12, fontweight="bold")
                elif failed[title][i, j]:
                    ax.text(j, i, "○", ha="center", va="center", color="orange", fontsize=11)
        fig.colorbar(im, ax=ax)
    fig.suptitle("ε × loop rate: × unstable by the sampled-loop check, ○ flew but failed")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path.name]
