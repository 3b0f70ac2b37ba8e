"""The simulated ArduPilot's GUIDED_NOGPS angle path against the real ArduCopter's, from the angles.

The recorded identification phase of ArduCopter 4.7-dev SITL (tests/data/real_sitl/
arducopter_4.7dev_identify.csv.gz: the companion's setpoints ``rate_p/q/r`` and the ATTITUDE angles
it received) is fitted with the companion's own fitter (:func:`companion.core.identification.
fit_rate_loop`, first order + delay per axis, the unexplained share beyond the noise). Then the same
setpoints are replayed, open loop, through the simulator's ``ardupilot`` profile in process (the
vehicle hovering in GUIDED_NOGPS, GUID_OPTIONS 8, ATC_ANGLE_BOOST 0, as the real flight; altitude held
by a small PD on collective thrust), one setpoint per 4 ms period, and the simulated ATTITUDE angles
are fitted the same way. Printed per axis: both fits (k, τ, unexplained share) and the RMS difference
between the simulated and the recorded angle over each axis's fit window (each window's angle offset
and rate drift removed: the replay is open loop). The profile's tilt-estimate wander makes each
simulated flight one draw: the table gives the median and range over several seeds. Yaw, which is
second order on both (DESIGN §5), is also fitted as second order + delay.

Run: ``PYTHONPATH=src python benchmarks/ardupilot_angle_path.py [--seeds N ...] [--set KEY=VALUE ...]``
(``--set`` overrides the profile's ``autopilot`` keys, e.g.
``--set autopilot.ardupilot.attitude_control.acro_rp_rate_tc=0.02``).
"""

from __future__ import annotations

import argparse
import csv
import gzip
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.optimize
import scipy.signal
import yaml

from companion.config import Config, load_config
from companion.core.identification import (
    AXES,
    RateLoopFit,
    axis_window,
    doublet_schedule,
    fit_rate_loop,
    sensor_noise,
    window_from_log,
)
from companion.runtime.identify import uniform_steps

REAL_LOG = Path(__file__).resolve().parents[1] / "tests" / "data" / "real_sitl" / "arducopter_4.7dev_identify.csv.gz"
#: The step period of the recorded companion (250 Hz) and of the replay, s.
PERIOD = 0.004
#: Hover altitude of the replay, m.
ALTITUDE = 10.0


@dataclass(frozen=True)
class Recording:
    """A companion's per-step record: times (s), measured angles (rad, yaw unwrapped, NaN where no fresh
    sample), body-rate setpoints sent (rad/s); shapes (N,), (N, 3), (N, 3)."""

    t: np.ndarray
    angles: np.ndarray
    sent: np.ndarray


def read_recording(path: Path = REAL_LOG, phase: str = "identify") -> Recording:
    """The ``phase`` rows of a recorded flight log (the real_sitl files' columns)."""
    with gzip.open(path, "rt") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == phase]
    t = np.array([float(r["t"]) for r in rows])
    angles = np.array([[float(r["meas_roll"]), float(r["meas_pitch"]), float(r["meas_yaw"])] for r in rows])
    angles[:, 2] = np.unwrap(angles[:, 2])
    angles[np.array([r["att_fresh"] != "1" for r in rows])] = np.nan
    sent = np.array([[float(r["rate_p"]), float(r["rate_q"]), float(r["rate_r"])] for r in rows])
    return Recording(t, angles, sent)


def schedule_of(rec: Recording, config: Config) -> tuple[Any, ...]:
    """The doublet schedule flown: the configured one, from the first roll doublet's setpoint."""
    amp = config.controller.identification.amplitude.roll
    first = int(np.flatnonzero(np.abs(np.abs(rec.sent[:, 0]) - amp) < 1e-6)[0])
    return doublet_schedule(config.controller.identification, float(rec.t[first]))


def fit(rec: Recording, config: Config) -> RateLoopFit:
    """The companion's fit of a recording (on the uniform step grid, as ``companion identify`` fits)."""
    t, angles, sent = uniform_steps(rec.t, rec.angles, rec.sent, 1.0 / config.controller.loop_rate_hz)
    return fit_rate_loop(t, angles, sent, schedule_of(rec, config), config.controller)


@dataclass(frozen=True)
class SecondOrderFit:
    """ω̈ = ωn²·(u(t − τ) − ω) − 2·ζ·ωn·ω̇, θ̇ = ω fitted on one axis's angle (with an offset and a drift).

    ``unexplained`` is the companion's measure (the residual beyond the noise over the excursion's
    RMS), ``unexplained_first`` the same for first order + delay fitted with the same offset and drift.
    """

    wn: float
    zeta: float
    delay: float
    unexplained: float
    unexplained_first: float


def _angle_model(num: list[float], den: list[float], delay: float, t: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The angle response (rad) at times ``t`` (s, from 0) to the held setpoints ``u`` (rad/s, one per
    :data:`PERIOD`) of ``num/den`` (the rate's transfer function) integrated once, delayed by ``delay``."""
    fine = 4
    tf = np.arange(len(u) * fine) * (PERIOD / fine)
    system = scipy.signal.lti(num, np.polymul(den, [1.0, 0.0]))
    _, y, _ = scipy.signal.lsim(system, np.repeat(u, fine), tf)
    return np.interp(t - delay, tf, y, left=0.0)


def fit_second_order(rec: Recording, config: Config, axis: int) -> SecondOrderFit:
    """Second order + delay (and first order + delay) on one axis's fit window, on the uniform grid."""
    t, angles, sent = uniform_steps(rec.t, rec.angles, rec.sent, PERIOD)
    start, end = axis_window(schedule_of(rec, config), config.controller.identification, axis)
    w = window_from_log(t, angles[:, axis], sent[:, axis], start, end, PERIOD, 0.3)
    u = w.setpoints
    ok = np.isfinite(w.angles)
    ts = (w.history + np.flatnonzero(ok)) * PERIOD
    y = w.angles[ok]
    basis = np.column_stack((np.ones(ts.size), ts - ts[0]))
    scale = float(np.sqrt(np.mean((y - y.mean()) ** 2)))
    noise = sensor_noise([w])

    def residual(model: np.ndarray) -> np.ndarray:
        d = y - model
        coef, *_ = np.linalg.lstsq(basis, d, rcond=None)
        return d - basis @ coef

    def share(r: np.ndarray) -> float:
        return math.sqrt(max(float(np.mean(r * r)) - noise * noise, 0.0)) / scale

    second = scipy.optimize.least_squares(
        lambda p: residual(_angle_model([p[0] ** 2], [1.0, 2.0 * p[1] * p[0], p[0] ** 2], p[2], ts, u)),
        x0=[6.0, 0.6, 0.03], bounds=([0.5, 0.05, 0.0], [100.0, 3.0, 0.3]), diff_step=1e-3)
    first = scipy.optimize.least_squares(
        lambda p: residual(_angle_model([p[0]], [1.0, p[0]], p[1], ts, u)),
        x0=[9.0, 0.15], bounds=([0.5, 0.0], [500.0, 0.3]), diff_step=1e-3)
    return SecondOrderFit(float(second.x[0]), float(second.x[1]), float(second.x[2]), share(second.fun),
                          share(first.fun))


def sim_config(overrides: dict[str, Any] | None = None, seed: int = 0) -> Config:
    """The bundled file with the ``ardupilot`` profile, hovering at :data:`ALTITUDE` from the start."""
    o = {"sim.initial.altitude": ALTITUDE, "sim.seed": seed, **(overrides or {})}
    return load_config(None, sections=("vehicle", "autopilot", "controller", "sim"), overrides=o,
                       autopilot_profile="ardupilot")


def replay(rec: Recording, config: Config, seed: int = 0) -> Recording:
    """The recording's setpoints flown open loop by the simulated ArduPilot (module docstring).

    Returns the simulator's record on the uniform grid of the recording's span: its ATTITUDE angles
    (yaw unwrapped) and the setpoints replayed (the recorded one in force at each grid time).
    """
    from sim_bridge.simulator import Simulator

    sim = Simulator(config, seed=seed)
    ap = sim.autopilot
    ap.params.set("GUID_OPTIONS", 8.0)
    ap.params.set("ATC_ANGLE_BOOST", 0.0)
    assert sim.set_message_interval(30, PERIOD * 1e6) == 0
    assert sim.command(176, [1, 20, 0, 0, 0, 0, 0])[0] == 0
    hover = sim.vehicle.hover_thrust
    grid = rec.t[0] + PERIOD * np.arange(math.floor((rec.t[-1] - rec.t[0]) / PERIOD) + 1)
    idx = np.searchsorted(rec.t, grid, side="right") - 1
    sent = rec.sent[idx]
    angles = np.full((len(grid), 3), np.nan)
    for k in range(len(grid)):
        tick = sim.sample_tick()
        a = tick.attitude
        if a is not None:
            angles[k] = (a.roll, a.pitch, a.yaw)
        truth = tick.truth
        thrust = hover * (1.0 + 0.2 * (-truth["z"] - ALTITUDE) * -1.0 + 0.3 * truth["vz"])
        sim.rate_setpoint(tuple(sent[k]), min(max(thrust, 0.0), 1.0))
        sim.advance_period()
    ok = np.isfinite(angles[:, 2])
    angles[ok, 2] = np.unwrap(angles[ok, 2])
    return Recording(grid, angles, sent)


def angle_difference(real: Recording, simulated: Recording, config: Config) -> tuple[float, float, float]:
    """Per axis the RMS of simulated − recorded angle (rad) over its fit window, after removing each
    window's best offset and linear drift (the replay is open loop: it keeps what it started with)."""
    sched = schedule_of(real, config)
    out = []
    for i in range(3):
        start, end = axis_window(sched, config.controller.identification, i)
        sel = (simulated.t >= start) & (simulated.t < end)
        t = simulated.t[sel]
        recorded = np.interp(t, real.t[np.isfinite(real.angles[:, i])], real.angles[np.isfinite(real.angles[:, i]), i])
        d = simulated.angles[sel, i] - recorded
        ok = np.isfinite(d)
        basis = np.column_stack((np.ones(ok.sum()), t[ok] - t[0]))
        coef, *_ = np.linalg.lstsq(basis, d[ok], rcond=None)
        r = d[ok] - basis @ coef
        out.append(float(np.sqrt(np.mean(r * r))))
    return out[0], out[1], out[2]


def compare(overrides: dict[str, Any] | None = None, seed: int = 0, second_order: bool = True) -> dict[str, Any]:
    """Both fits and the angle difference per axis (a dict for tests and the table); with
    ``second_order`` also yaw's second-order fits (``yaw_real``, ``yaw_sim``)."""
    config = sim_config(overrides, seed)
    real = read_recording()
    simulated = replay(real, config, seed)
    return {"real": fit(real, config), "sim": fit(simulated, config),
            "difference": angle_difference(real, simulated, config), "recorded": real, "replayed": simulated,
            "yaw_real": fit_second_order(real, config, 2) if second_order else None,
            "yaw_sim": fit_second_order(simulated, config, 2) if second_order else None}


#: DESIGN §5's angle-path figures of the real ArduCopter 4.7-dev SITL: first order + delay per axis
#: (k 1/s, τ s, unexplained share) and yaw's second order (ωn rad/s, ζ, τ range s).
DESIGN_FIRST_ORDER = ((43.2, 0.0116, 0.175), (43.7, 0.0127, 0.195), (9.14, 0.192, 0.172))
DESIGN_YAW_SECOND_ORDER = (6.0, 0.5, (0.023, 0.033))
#: The seeds the simulated figures are the median of (one flight is one draw of the wander).
SEEDS = (0, 1, 2, 3, 4)


def simulated_fits(overrides: dict[str, Any] | None = None, seeds: Sequence[int] = SEEDS) -> dict[str, Any]:
    """:func:`compare` over ``seeds``: per axis the arrays (over seeds) of k (1/s), τ (s), unexplained
    share and angle difference (rad), yaw's second-order fits (of the first seed's flight), and the real
    log's fits."""
    runs = [compare(overrides, seed, second_order=j == 0) for j, seed in enumerate(seeds)]
    out: dict[str, Any] = {"real": runs[0]["real"], "yaw_real": runs[0]["yaw_real"], "seeds": tuple(seeds),
                           "yaw_sim": runs[0]["yaw_sim"]}
    for key, get in (("gain", lambda a: a.gain), ("delay", lambda a: a.delay),
                     ("unexplained", lambda a: a.relative_residual)):
        out[key] = np.array([[get(r["sim"].axes[i]) for i in range(3)] for r in runs])
    out["difference"] = np.array([r["difference"] for r in runs])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS))
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    overrides = {}
    for item in args.set:
        key, _, value = item.partition("=")
        overrides[key] = yaml.safe_load(value)
    r = simulated_fits(overrides, args.seeds)
    print(f"First order + delay from the angles (the companion's fitter); simulated: median [min, max] over "
          f"seeds {', '.join(map(str, r['seeds']))}")
    print()
    print("| axis | §5 k 1/s | §5 τ ms | §5 unexplained | real log k / τ / unexplained | sim k 1/s | sim τ ms | "
          "sim unexplained | sim − recorded angle RMS ° |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for i, axis in enumerate(AXES):
        k5, tau5, u5 = DESIGN_FIRST_ORDER[i]
        a = r["real"].axes[i]
        g, d, u = r["gain"][:, i], r["delay"][:, i] * 1e3, r["unexplained"][:, i]
        diff = np.degrees(r["difference"][:, i])
        print(f"| {axis} | {k5:.1f} | {tau5 * 1e3:.1f} | {u5:.1%} | {a.gain:.1f} / {a.delay * 1e3:.1f} / "
              f"{a.relative_residual:.1%} | {np.median(g):.1f} [{g.min():.1f}, {g.max():.1f}] | "
              f"{np.median(d):.1f} [{d.min():.1f}, {d.max():.1f}] | "
              f"{np.median(u):.1%} [{u.min():.1%}, {u.max():.1%}] | "
              f"{np.median(diff):.3f} [{diff.min():.3f}, {diff.max():.3f}] |")
    wn5, z5, (lo5, hi5) = DESIGN_YAW_SECOND_ORDER
    print()
    print("Yaw, second order + delay (offset and drift free; unexplained: second order / first order, "
          "same fit)")
    print()
    print("| yaw | ωn rad/s | ζ | τ ms | unexplained 2nd / 1st order |")
    print("| --- | --- | --- | --- | --- |")
    print(f"| §5 | {wn5:.1f} | {z5:.2f} | {lo5 * 1e3:.0f}-{hi5 * 1e3:.0f} | (first order leaves 11x the noise) |")
    y = r["yaw_real"]
    print(f"| real log | {y.wn:.2f} | {y.zeta:.2f} | {y.delay * 1e3:.1f} | "
          f"{y.unexplained:.1%} / {y.unexplained_first:.1%} |")
    y = r["yaw_sim"]
    print(f"| sim seed {r['seeds'][0]} | {y.wn:.2f} | {y.zeta:.2f} | {y.delay * 1e3:.1f} | "
          f"{y.unexplained:.1%} / {y.unexplained_first:.1%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
