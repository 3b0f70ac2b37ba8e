"""FLIGHT.summary.json (DESIGN §3a): the companion's own view of a flight, from what the run counted."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from companion.core.angles import wrap_pi
from companion.log_metrics import measurement_shift
from companion.runtime.flight_view import FlightFacts


def deviation_stats(values: list[float]) -> dict[str, Any]:
    """max and rms of |measured − reference| (rad or m) and the sample count; None without samples."""
    a = np.asarray(values, dtype=float)
    return {"max_meas_deviation": float(np.max(np.abs(a))) if a.size else None,
            "rms_meas_deviation": float(np.sqrt(np.mean(a * a))) if a.size else None,
            "samples": int(a.size)}


def deviations_from_log(flight: Mapping[str, Sequence[Any]]) -> dict[str, dict[str, Any]] | None:
    """The summary's ``channels`` (:func:`deviation_stats`) recomputed from a flight log's columns.

    The run collects, on the scenario rows with a fresh sample (``att_fresh``, ``z_fresh``), the
    measured value minus its own reference model (``meas_*`` − ``ref_*``, yaw wrapped to (−π, π]);
    the log holds both, so the figures are the run's to the last digit.

    Parameters
    ----------
    flight : mapping of column name to values
        A flight log (``phase``, ``meas_*``, ``ref_*``, ``att_fresh``, ``z_fresh``).

    Returns
    -------
    dict or None
        Per channel ``roll, pitch, yaw`` (rad) and ``z`` (m) as :func:`deviation_stats`; None when the
        log lacks one of those columns.
    """
    names = [f"{kind}_{ch}" for kind in ("meas", "ref") for ch in ("roll", "pitch", "yaw", "z")]
    if any(c not in flight for c in ("phase", "att_fresh", "z_fresh", *names)):
        return None
    scenario = np.array([p == "scenario" for p in flight["phase"]], dtype=bool)
    out: dict[str, dict[str, Any]] = {}
    for ch, fresh in (("roll", "att_fresh"), ("pitch", "att_fresh"), ("yaw", "att_fresh"), ("z", "z_fresh")):
        meas = np.asarray(flight[f"meas_{ch}"], dtype=float)
        ref = np.asarray(flight[f"ref_{ch}"], dtype=float)
        if ch == "yaw" and "heading_shift" in flight and "t" in flight:
            # a reset known late: its step is in the samples from the one that showed it, the reference
            # moved only from the row that logged it (the run takes it out of those samples too)
            shift = np.nan_to_num(np.asarray(flight["heading_shift"], dtype=float))
            meas = meas - (measurement_shift(np.asarray(flight["t"], dtype=float), meas,
                                             np.asarray(flight["att_fresh"], dtype=float) > 0.5, shift) - shift)
        rows = scenario & (np.asarray(flight[fresh], dtype=float) > 0.5) & np.isfinite(meas) & np.isfinite(ref)
        dev = meas[rows] - ref[rows]
        if ch == "yaw":
            dev = np.array([wrap_pi(float(d)) for d in dev])   # as the run wraps it
        out[ch] = deviation_stats(dev.tolist())
    return out


def deviation_lines(channels: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The summary's table of ``max |meas-ref|`` and RMS per channel (deg, z in m); [] without figures."""
    if not any(v.get("max_meas_deviation") is not None for v in channels.values()):
        return []
    lines = [f"{'channel':8s} {'max |meas-ref|':>15s} {'rms':>11s}"]
    for name, v in channels.items():
        mx, rms = v.get("max_meas_deviation"), v.get("rms_meas_deviation")
        if mx is None:
            continue
        if name == "z":
            lines.append(f"{name:8s} {mx:13.4f} m  {rms:9.4f} m")
        else:
            lines.append(f"{name:8s} {math.degrees(mx):11.3f} deg {math.degrees(rms):9.3f} deg")
    return lines


def build_summary(flight: FlightFacts, code: int, reason: str) -> dict[str, Any]:
    """The summary of ``flight`` ending with exit status ``code`` and ``reason``."""
    clock = "vehicle" if flight.vehicle_clock else "wall"
    loop = flight.stats.summary()
    loop["clock"] = clock
    ticks = flight.ticks
    loop["ticks_caught_up"] = ticks.caught_up if ticks is not None else 0
    loop["rate_hz"] = flight.s.rate_hz
    if flight.vehicle_clock:
        # steps per vehicle second (the wall-clock figure would be the simulator's pace, not a rate)
        first, last = flight.meas.first_t, flight.t_last_step
        steps = flight.stats.steps
        loop["achieved_rate_hz"] = ((steps - 1) / (last - first)
                                    if first is not None and last is not None and last > first and steps > 1
                                    else None)
    if not flight.vehicle_clock:
        d = flight.delivery
        loop["timing"] = {
            "mode": flight.timing.mode, "reason": flight.timing.reason,
            "time_rebases": flight.time_rebases, "time_offset_s": flight.time_offset,
            "delivery": None if d is None else {
                "samples": d.samples, "rate_hz": d.rate_hz, "gap_median_s": d.gap_median, "gap_p99_s": d.gap_p99,
                "gap_max_s": d.gap_max, "delay_jitter_p99_s": d.delay_jitter_p99,
                "gaps": {f"{g * 1e3:g} ms": share for g, share in d.gap_shares[:6]}}}
    else:
        loop["timing"] = None   # one step per tick
    names = flight.ctrl.saturation_names
    seq = flight.seq
    scenario = flight.scenario_phase
    tel = flight.session.tel
    return {
        "exit_code": code,
        "exit_reason": reason,
        "output": flight.s.output,
        "clock": clock,
        "channels": {ch: deviation_stats(values) for ch, values in flight.dev.items()},
        "saturation_counts": {n: int(c) for n, c in zip(names, flight.sat_counts, strict=True)},
        "loop": loop,
        "link": flight.session.link.counters.as_dict(),
        "hover_thrust": float(flight.ctrl.hover_thrust),
        "hover_thrust_source": flight.hover_from,
        "scenario": {"source": flight.scenario.source, "duration": flight.duration,
                     "start_t": scenario.t0, "land_t": seq.t_land if seq is not None else None},
        "statustext": [f"{'' if t is None else f'{t:.3f} s '}{text}" for t, _sev, text in tel.statustext],
        "vehicle_events": flight.vehicle_events,
        "takeoff": {"spoolup_s": flight.spoolup.duration if flight.spoolup is not None else 0.0,
                    "spoolup_from": flight.spoolup_from, "liftoff_t": flight.liftoff_t,
                    "waited_s": (flight.takeoff.duration if flight.liftoff_t is None else
                                 flight.liftoff_t - flight.takeoff.t0)
                    if flight.takeoff is not None and flight.takeoff.t0 is not None else None},
        "heading_resets": [{"t": t, "step": step} for t, step in tel.heading.resets],
        "heading_reset_holds": tel.heading.holds,
        "identification": flight.identification,
        "observer": flight.observer_noise,
        "log": flight.log.status(),
        "events": flight.events,
    }
