"""The rates output's delay forms and disturbance rejection, measured in process against a personality.

Flies the bundled scenario with the core against the in-process simulator (tests/inprocess_flight.py:
the runtime's sequence in lockstep, float32 on the wire) and prints a Markdown table per study:

- ``forms``: each delay compensation (effective_gain, smith) with and without the command preview,
  the paper's law (no disturbance rejection);
- ``disturbance``: the paper's law, the extended HGO and the integral action, each delay form;
- ``mismatch``: DESIGN §6's conditions (noise ×5, mass and inertia +20 %, 20 ms latency, rate-loop
  gain −30 %) for the formula flown before, the paper's law with the Smith form, and the default;
- ``model``: the companion's rate-loop model wrong (gain ×0.7, ×1.3, delay ×0, ×2);
- ``takeoff-floor``: how far behind the reference the 2 m takeoff step falls with full thrust from the
  arming instant (the rotors at rest), the least deviation any controller can have there, and the same
  after a 1 s spool-up at 80 % of the hover thrust (``controller.spoolup``);
- ``default``: one row, the default (with ``--set``'s companion keys);
- ``yaw-gain``: the default with the companion's yaw model gain scaled (×1, 0.8, 0.7, 0.625, 0.55), the
  yaw held while roll and pitch fly against the yaw doublet.

Columns: max |true − reference| (truth, DESIGN §3a) and the flight-log judge of issue 11 (measured
angle against the reference restarted at the measured angle at each command change; takeoff; yaw held
while roll and pitch fly), and two parts of the log's yaw figure: over the yaw doublet alone (from the
first yaw command change on) and the largest one-sample step of the measured yaw during the takeoff (on
the calibrated PX4, EKF2's in-flight heading alignment at 1.5 m). ``--seeds`` flies each row with each
simulator seed given. Personalities: ``px4_ideal`` (the bundled PID loop), ``ardupilot`` and
``px4_first_order`` (the simulator's first-order loop at DESIGN §5's and §5b's values, motor lag
cancelled by setting it to zero), or ``--sim-config FILE`` (e.g. the calibrated PX4's
sih_vehicle.yaml where it exists). ``--model`` sets the companion's model: ``bundled``, ``personality``
(the loop's own values) or ``identify`` (an identification flight first).

Run: ``python benchmarks/rates_output_study.py --personality px4_ideal --study disturbance``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from _machine import print_machine
from companion.config import ConfigError, load_config, parse_override_items
from companion.core.identification import fit_report, rate_loop_model_yaml
from companion.log_metrics import judge_flight
from inprocess_flight import fly, identification_flight, judged_figures, truth_figures

AXES = ("roll", "pitch", "yaw")
M = "controller.rate_loop_model."
D = "controller.disturbance."
LOOPS = {"ardupilot": ((150.0, 150.0, 14.0), (0.018, 0.018, 0.12)),
         "px4_first_order": ((21.0, 21.0, 3.2), (0.04, 0.04, 0.12))}
#: the companion's model with ``--model personality``: each loop's own values; the idealized PX4's PID
#: loop its first-order fit (``benchmarks/identify_rate_loop.py --autopilot px4_ideal``), not the bundled
#: model (which is the calibrated PX4's on the paper's vehicle)
PERSONALITY_MODELS = {**LOOPS, "px4_ideal": ((30.3, 30.3, 21.4), (0.0195, 0.0195, 0.0013))}


def first_order_loop(gain, delay) -> dict[str, Any]:
    o: dict[str, Any] = {"autopilot.rate_loop.type": "first_order", "vehicle.motor_time_constant": 0.0}
    for axis, k, tau in zip(AXES, gain, delay, strict=True):
        o[f"autopilot.rate_loop.first_order.gain.{axis}"] = k
        o[f"autopilot.rate_loop.first_order.delay.{axis}"] = tau
    return o


def companion_model(gain, delay) -> dict[str, Any]:
    o: dict[str, Any] = {}
    for axis, k, tau in zip(AXES, gain, delay, strict=True):
        o[M + f"gain.{axis}"] = k
        o[M + f"delay.{axis}"] = tau
    return o


SIH_FILE = Path(__file__).resolve().parents[1] / "src" / "companion" / "data" / "sih_vehicle.yaml"
#: The companion for PX4 SIH's quadrotor (sih_vehicle.yaml; docs/usage.md): the rate-loop model 21 / 21 /
#: 2.0 1/s, 40 / 40 / 120 ms (docs/design.md, "The calibrated PX4"), a 1 s spool-up at 80 % of the
#: hover thrust, and the observer's ε scaled for angles noisier than the 0.001 rad it was designed for.
SIH_COMPANION: dict[str, Any] = {**companion_model((21.0, 21.0, 2.0), (0.04, 0.04, 0.12)),
                                 "controller.spoolup.duration": 1.0, "controller.spoolup.thrust": 0.8,
                                 "controller.observer.design_noise": 0.001}


def sim_config(sim_file: str | None, sim_o: dict[str, Any]):
    """The simulator's configuration: a file, a bundled autopilot profile (``sim_o["autopilot"]``), overrides."""
    o = dict(sim_o)
    profile = o.pop("autopilot", None)
    return load_config(sim_file, overrides=o, autopilot_profile=profile)


def conditions(sim_file: str | None, sim_o: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """DESIGN §6's mismatch conditions as simulator overrides on top of ``sim_o``."""
    b = sim_config(sim_file, sim_o)
    s, v, rl = b.sim.sensors, b.vehicle, b.autopilot.rate_loop
    gain: dict[str, Any] = {}
    for a in AXES:
        if rl.type == "pid":
            p = getattr(rl.pid, a)
            gain.update({f"autopilot.rate_loop.pid.{a}.p": 0.7 * p.p, f"autopilot.rate_loop.pid.{a}.i": 0.7 * p.i,
                         f"autopilot.rate_loop.pid.{a}.d": 0.7 * p.d})
        elif rl.type == "first_order":
            gain[f"autopilot.rate_loop.first_order.gain.{a}"] = 0.7 * getattr(rl.first_order.gain, a)
        else:  # PX4's rate controller: MC_*RATE_K scales its whole PID
            gain[f"autopilot.rate_loop.{rl.type}.{a}.k"] = 0.7 * getattr(getattr(rl, rl.type), a).k
    return {
        "nominal": {},
        "noise ×5": {"sim.sensors.attitude.noise_std": 5 * s.attitude.noise_std,
                     "sim.sensors.rates.noise_std": 5 * s.rates.noise_std,
                     "sim.sensors.altitude.noise_std": 5 * s.altitude.noise_std},
        "mass, inertia +20 %": {"vehicle.mass": 1.2 * v.mass, "vehicle.inertia.xx": 1.2 * v.inertia.xx,
                                "vehicle.inertia.yy": 1.2 * v.inertia.yy, "vehicle.inertia.zz": 1.2 * v.inertia.zz},
        "latency +20 ms": {"sim.sensors.attitude.latency": s.attitude.latency + 0.02,
                           "sim.sensors.altitude.latency": s.altitude.latency + 0.02},
        "rate-loop gain ×0.7": gain,
    }


OPTIONS = {
    "before": {M + "compensation": "effective_gain", M + "preview": False, D + "rates": "none"},
    "smith": {M + "compensation": "smith", M + "preview": False, D + "rates": "none"},
    "smith+preview": {M + "compensation": "smith", M + "preview": True, D + "rates": "none"},
    "default": {},
}


def yaw_parts(flight: dict[str, Any], series: dict[str, Any]) -> tuple[float, float]:
    """The log's yaw figure in two parts, deg: over the yaw doublet alone, and the takeoff's heading step.

    ``series`` is the judge's (:func:`companion.log_metrics.judge_flight` of ``flight``).

    Returns
    -------
    doublet : float
        max |measured yaw − reference| from the first yaw command change to the end (the judge's own
        yaw rows, the takeoff left out).
    heading_step : float
        Largest |change| of the measured yaw (the log's ``meas_yaw``, as the vehicle sent it) between
        consecutive fresh samples before the first roll or pitch command change (the takeoff): an
        estimator's heading reset shows as one such step (the judge takes a followed one out of its
        series).
    """
    import numpy as np

    s = series
    rows = np.array([p == "scenario" for p in flight["phase"]], dtype=bool)
    cmd = np.asarray(flight["cmd_yaw"], dtype=float)[rows]
    if "heading_shift" in flight:   # the yaw command moved with an estimator's heading reset: not a command change
        cmd = cmd - np.asarray(flight["heading_shift"], dtype=float)[rows]
    rp = np.column_stack([np.asarray(flight[f"cmd_{c}"], dtype=float)[rows] for c in ("roll", "pitch")])
    yaw_moves = np.flatnonzero(np.abs(np.diff(cmd)) > 1e-9)   # (a ulp of the heading shift is none)
    rp_moves = np.flatnonzero(np.any(np.diff(rp, axis=0) != 0.0, axis=1))
    dev = np.abs(s["dev_yaw"])
    doublet = float(np.nanmax(dev[yaw_moves[0] + 1:])) if yaw_moves.size else float("nan")
    end = rp_moves[0] + 1 if rp_moves.size else len(cmd)
    y = np.asarray(flight["meas_yaw"], dtype=float)[rows][:end]
    y = y[(np.asarray(flight["att_fresh"], dtype=float)[rows][:end] > 0.5) & np.isfinite(y)]
    step = float(np.max(np.abs(np.diff(y)))) if y.size > 1 else float("nan")
    return float(np.degrees(doublet)), float(np.degrees(step))


def row(label: str, sim_file: str | None, sim_o: dict[str, Any], comp_o: dict[str, Any],
        seeds: list[int | None] | None = None) -> str:
    lines = []
    for seed in seeds or [None]:
        sim = sim_config(sim_file, sim_o)
        comp = load_config(None, overrides=comp_o)
        name = label if seed is None else f"{label}, seed {seed}"
        try:
            f = fly(sim, comp, seed=seed)
        except Exception as exc:  # a physics termination is a result too
            lines.append(f"| {name} | {type(exc).__name__}: {exc} |")
            continue
        t = truth_figures(f, comp)
        judged = judge_flight(f.flight, comp.controller)   # once: the figures and the yaw's two parts
        lg = judged_figures(judged)
        doublet, step = yaw_parts(f.flight, judged.series)
        lines.append(f"| {name} | {t['roll']:.3f} | {t['pitch']:.3f} | {t['yaw']:.3f} | {t['z']:.3f} | "
                     f"{lg['roll']:.3f} | {lg['pitch']:.3f} | {lg['yaw']:.3f} | {lg['z']:.3f} | "
                     f"{lg['yaw_hold']:.3f} | {doublet:.3f} | {step:.3f} |")
    return "\n".join(lines)


def takeoff_floor(sim, spoolup: tuple[float, float] = (0.0, 0.0)) -> float:
    """Largest (reference − altitude) over the first 0.8 s of the 2 m takeoff step with full thrust, m.

    ``spoolup``: (s, fraction of the vehicle's hover thrust) held after arming before the step, the
    rotors turning and the vehicle on the ground (``controller.spoolup``); (0, 0): full thrust from the
    arming instant, the rotors at rest.
    """
    import numpy as np

    from companion.core.reference import ReferenceModel
    from sim_bridge.simulator import MSG_ATTITUDE, Simulator

    s = Simulator(sim, lockstep=True)
    s.set_message_interval(MSG_ATTITUDE, 4000)
    s.rate_setpoint((0.0, 0.0, 0.0), 0.0)
    s.command(176, [1, 6, 0, 0, 0, 0, 0])
    s.command(400, [1, 0, 0, 0, 0, 0, 0])
    duration, fraction = spoolup
    for _ in range(round(duration / 0.004)):
        s.sample_tick()
        s.rate_setpoint((0.0, 0.0, 0.0), fraction * s.hover_thrust)
        s.advance_period()
    ref = ReferenceModel(load_config(None).controller)
    ref.reset(np.zeros(8))
    worst = 0.0
    for _ in range(200):
        worst = max(worst, -ref.x[6] - (-s.sample_tick().truth["z"]))
        s.rate_setpoint((0.0, 0.0, 0.0), 1.0)
        s.advance_period()
        ref.step([0.0, 0.0, 0.0, -2.0], 0.004)
    return worst


HEADER = ("| flight | roll ° | pitch ° | yaw ° | z m | log roll ° | log pitch ° | log yaw ° | log takeoff m | "
          "log yaw hold ° | log yaw doublet ° | takeoff heading step ° |\n"
          "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
YAW_GAIN_FACTORS = (1.0, 0.8, 0.7, 0.625, 0.55)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--personality", default="px4_ideal", choices=["px4_ideal", *LOOPS])
    ap.add_argument("--sim-config", default=None, help="simulator configuration file instead of a personality")
    ap.add_argument("--model", default="personality", choices=["bundled", "personality", "identify"],
                    help="the companion's rate-loop model (default: the personality's own loop values)")
    ap.add_argument("--gain", type=float, nargs=3, metavar="K", help="companion model gains roll pitch yaw, 1/s")
    ap.add_argument("--delay", type=float, nargs=3, metavar="S", help="companion model delays roll pitch yaw, s")
    ap.add_argument("--study", default="disturbance",
                    choices=["forms", "disturbance", "mismatch", "model", "takeoff-floor", "yaw-gain", "default"])
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="a companion configuration key for every row, e.g. "
                         "controller.disturbance.observer_pole.yaw=20")
    ap.add_argument("--seeds", type=int, nargs="+", metavar="N",
                    help="fly every row with each of these simulator seeds (default: the configuration's)")
    ap.add_argument("--sih", action="store_true",
                    help="the calibrated PX4 on PX4 SIH's quadrotor (--sim-config sih_vehicle) with the "
                         "companion set for it (SIH_COMPANION: rate-loop model 21/21/2.0 1/s, 40/40/120 ms, the "
                         "1 s spool-up, the observer's ε for the measured noise); --gain, --delay, --set on top")
    args = ap.parse_args(argv)
    print_machine()
    seeds: list[int | None] = list(args.seeds) if args.seeds else [None]
    sim_file = str(SIH_FILE) if args.sih else args.sim_config
    if sim_file is not None:
        sim_o: dict[str, Any] = {}
    elif args.personality == "px4_ideal":
        sim_o = {"autopilot": "px4_ideal"}
    else:
        sim_o = first_order_loop(*LOOPS[args.personality])
    try:
        sim_config(sim_file, sim_o)
    except ConfigError as exc:
        print(f"rates_output_study: {exc}", file=sys.stderr)
        return 2
    model: dict[str, Any] = dict(SIH_COMPANION) if args.sih else {}
    if args.model == "personality" and sim_file is None:
        model = companion_model(*PERSONALITY_MODELS[args.personality])
    elif args.model == "identify":
        _, _, fit = identification_flight(sim_config(sim_file, sim_o), load_config(None))
        snippet = rate_loop_model_yaml(fit, load_config(None).controller)
        model["controller.rate_loop_model"] = yaml.safe_load(snippet)["rate_loop_model"]
        print("identified: " + "; ".join(fit_report(fit)))
    if args.gain or args.delay:
        base = load_config(None, overrides=model).controller.rate_loop_model
        model.update(companion_model(args.gain or base.gain.as_tuple(), args.delay or base.delay.as_tuple()))
        args.model = f"gain {args.gain or 'bundled'}, delay {args.delay or 'bundled'}"
    if args.sih:
        args.model = f"SIH_COMPANION ({args.model})"
    try:
        extra = parse_override_items(args.overrides)
        load_config(None, overrides={**model, **extra})
    except ConfigError as exc:
        print(f"rates_output_study: {exc}", file=sys.stderr)
        return 2
    model.update(extra)
    if extra:
        args.model += ", " + " ".join(args.overrides)
    where = sim_file or args.personality
    if args.study == "takeoff-floor":
        sim = sim_config(sim_file, sim_o)
        print(f"takeoff floor against {where}: from rest {takeoff_floor(sim):.4f} m; after a 1 s spool-up at 80 % "
              f"of the hover thrust {takeoff_floor(sim, (1.0, 0.8)):.4f} m")
        return 0
    print(f"{args.study} against {where}, companion model {args.model}; deg, m\n")
    print(HEADER)
    if args.study == "forms":
        for comp in ("effective_gain", "smith"):
            for pv in (False, True):
                print(row(f"{comp}{' + preview' if pv else ''}", sim_file, sim_o,
                          {**model, M + "compensation": comp, M + "preview": pv, D + "rates": "none"}, seeds),
                      flush=True)
    elif args.study == "disturbance":
        for comp, pv in (("effective_gain", False), ("smith", False), ("smith", True)):
            for dist in ("none", "extended_observer", "integral"):
                print(row(f"{comp}{' + preview' if pv else ''}, {dist}", sim_file, sim_o,
                          {**model, M + "compensation": comp, M + "preview": pv, D + "rates": dist}, seeds), flush=True)
    elif args.study == "mismatch":
        for cname, co in conditions(sim_file, sim_o).items():
            for oname in ("before", "smith+preview", "default"):
                print(row(f"{cname}, {oname}", sim_file, {**sim_o, **co}, {**model, **OPTIONS[oname]}, seeds),
                      flush=True)
    elif args.study == "default":
        print(row("default", sim_file, sim_o, model, seeds), flush=True)
    elif args.study == "yaw-gain":
        base = load_config(None, overrides=model).controller.rate_loop_model
        for factor in YAW_GAIN_FACTORS:
            k = factor * base.gain.yaw
            print(row(f"yaw model gain {k:.3g} 1/s (×{factor:g})", sim_file, sim_o, {**model, M + "gain.yaw": k},
                      seeds), flush=True)
    else:
        base = load_config(None, overrides=model).controller.rate_loop_model
        g0, d0 = base.gain.as_tuple(), base.delay.as_tuple()
        for cname, (gs, ds) in {"model right": (1, 1), "gain ×0.7": (0.7, 1), "gain ×1.3": (1.3, 1),
                                "delay ×0": (1, 0), "delay ×2": (1, 2)}.items():
            wrong = companion_model([g * gs for g in g0], [d * ds for d in d0])
            for oname in ("before", "smith+preview", "default"):
                print(row(f"{cname}, {oname}", sim_file, sim_o, {**wrong, **OPTIONS[oname]}, seeds), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
