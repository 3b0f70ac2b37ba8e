"""How the wall-clock loop is paced against what the vehicle really delivers (issue 11, DESIGN §5b).

A real PX4 ACCEPTS a 250 Hz ATTITUDE request and then delivers 197–214 Hz on its 4 ms grid, with gaps
of 4, 8 and 12 ms. A fixed-rate loop at 250 Hz then steps without a fresh attitude on 15–26 % of its
periods, where the observer predicts. The alternatives are to step on each ATTITUDE as it arrives (dt
from the samples' own times) or to run the loop at a rate the vehicle serves in full (100 Hz: 96 Hz
delivered). All were flown against the calibrated PX4, on the wall clock and in lockstep, and judged
from the log (docs/usage.md, "Timing on the wall clock"; benchmarks/timing_comparison.py): they fly
alike (within ±0.15° roll and pitch, ±0.25° yaw of each other and of the lockstep flight), so the
simplest stays the default, the fixed loop at the asked rate, and the start-up says what the vehicle
delivers and what that means. Pure: numbers in, numbers and words out.

Timing modes of the wall-clock loop (``--timing``):

``fixed`` (default)
    one step per period of the loop rate, on absolute deadlines phase-locked to the samples (the
    loop of :class:`~companion.runtime.loop.FixedRateScheduler`);
``sample``
    one step per ATTITUDE sample as it arrives (:class:`~companion.runtime.loop.SampleScheduler`),
    dt from the samples' vehicle times; without a sample for ``max_gap`` s it steps on the observer's
    prediction, once per period, until samples come again.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

FIXED, SAMPLE = "fixed", "sample"
TIMING_CHOICES = (FIXED, SAMPLE)
#: A delivery at least this share of the asked rate counts as the asked rate (no remark made)
FULL_RATE_SHARE = 0.95


def _quantile(values: Sequence[float], p: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, math.ceil(p * len(s)) - 1))]


@dataclass(frozen=True)
class Delivery:
    """ATTITUDE as it arrived over a measurement window.

    Attributes
    ----------
    samples : int
        Samples received.
    rate_hz : float
        Samples per vehicle second over the window (NaN with fewer than two).
    gap_median, gap_p99, gap_max : float
        Gaps between consecutive samples' vehicle times, s.
    gap_shares : tuple of (float, float)
        (gap in s rounded to 0.1 ms, share of the gaps) for the most common gaps, commonest first.
    delay_jitter_p99 : float
        p99 of the receive delay (wall receive time − vehicle time) above its minimum, s: the jitter
        a wall-clock loop sees.
    pace : float
        Vehicle seconds per wall second over the window (1.0 for a vehicle in real time).
    """

    samples: int
    rate_hz: float
    gap_median: float
    gap_p99: float
    gap_max: float
    gap_shares: tuple[tuple[float, float], ...]
    delay_jitter_p99: float
    pace: float

    def gaps_text(self, limit: int = 3) -> str:
        """``4/8/12 ms`` (the commonest gaps, in ms)."""
        gaps = sorted(g for g, _ in self.gap_shares[:limit])
        return "/".join(f"{g * 1e3:.3g}" for g in gaps) + " ms"


def delivery_from_arrivals(arrivals: Sequence[tuple[float, float]]) -> Delivery:
    """The figures of ATTITUDE's delivery from (wall receive time s, vehicle time s) per sample.

    Samples must be new ones in vehicle-time order (a resend or an older sample left out), as
    :attr:`companion.runtime.telemetry.Telemetry.attitude_arrivals` keeps them.
    """
    n = len(arrivals)
    if n < 2:
        nan = math.nan
        return Delivery(n, nan, nan, nan, nan, (), nan, nan)
    times = [t for _, t in arrivals]
    walls = [w for w, _ in arrivals]
    span = times[-1] - times[0]
    rate = (n - 1) / span if span > 0 else math.nan
    gaps = [b - a for a, b in itertools.pairwise(times)]
    counts: dict[float, int] = {}
    for g in gaps:
        key = round(g, 4)
        counts[key] = counts.get(key, 0) + 1
    shares = tuple(sorted(((g, c / len(gaps)) for g, c in counts.items()), key=lambda x: -x[1]))
    delays = [w - t for w, t in arrivals]
    base = min(delays)
    wall_span = walls[-1] - walls[0]
    return Delivery(n, rate, _quantile(gaps, 0.5), _quantile(gaps, 0.99), max(gaps), shares,
                    _quantile([d - base for d in delays], 0.99),
                    span / wall_span if wall_span > 0 else math.nan)


@dataclass(frozen=True)
class TimingChoice:
    """How the wall-clock loop runs, and why (one line for the log and the summary)."""

    mode: str            # fixed | sample
    reason: str
    max_gap: float       # sample mode: s without a sample before a step on the prediction

    def text(self, rate_hz: float) -> str:
        what = (f"a fixed {rate_hz:g} Hz loop" if self.mode == FIXED
                else "one step per ATTITUDE sample as it arrives")
        return f"timing: {what} ({self.reason})"


def choose_timing(requested: str, rate_hz: float, delivery: Delivery | None) -> TimingChoice:
    """The wall-clock loop's timing (``--timing``), with the delivery measured at start-up in words.

    Parameters
    ----------
    requested : str
        ``fixed`` or ``sample``.
    rate_hz : float
        The loop rate asked for (ATTITUDE was asked for at it), Hz.
    delivery : Delivery or None
        What arrived (None when it was not measured).

    Returns
    -------
    TimingChoice
        The mode asked for; its reason says what was delivered and, for a vehicle that delivers less
        than the asked rate, what share of the fixed loop's periods fly on the observer's prediction.
    """
    period = 1.0 / rate_hz
    gap = 3.0 * period
    measured = delivery is not None and delivery.samples >= 2 and math.isfinite(delivery.rate_hz)
    if not measured:
        return TimingChoice(requested, "ATTITUDE's delivery not measured", gap)
    assert delivery is not None
    # a sample later than twice the longest usual gap is missing: the per-sample loop predicts then
    gap = max(gap, 2.0 * delivery.gap_p99)
    seen = f"ATTITUDE at {delivery.rate_hz:.1f} Hz of the {rate_hz:g} Hz asked, gaps {delivery.gaps_text()}"
    if delivery.rate_hz >= FULL_RATE_SHARE * rate_hz:
        return TimingChoice(requested, f"{seen}: the vehicle serves the asked rate", gap)
    if requested == SAMPLE:
        return TimingChoice(SAMPLE, f"{seen}: the vehicle does not serve the asked rate", gap)
    missing = max(0.0, 1.0 - delivery.rate_hz / rate_hz)
    return TimingChoice(FIXED, f"{seen}: about {missing:.0%} of the periods fly on the observer's prediction, "
                               "which flies as well as one step per sample (measured: docs/usage.md)", gap)
