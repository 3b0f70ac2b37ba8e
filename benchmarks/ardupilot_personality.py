"""The ArduPilot personality against DESIGN §5's independent SITL flights, side by side.

DESIGN §5 flew the paper's controller on ArduPilot Copter's own SITL at 100 Hz, rates output, with
the companion's own tilt compensation, ATC_ANGLE_BOOST 0, GUID_OPTIONS 8 and one rate-loop gain k
for all axes without delay, and reports the largest deviation from the reference model per axis.
This script flies the same on ``sim-bridge --autopilot ardupilot`` (lockstep, separate processes over
UDP, default noise, the bundled scenario; ``companion run --set-params`` sets the parameters) for
k = 10, 15, 30, and once with the companion's model equal to the personality's configured per-axis
loop (gain and delay), and prints a table. The figures are truth-based (simulator truth log against the
reference model driven by the logged commands, as ``companion demo`` computes them).

It needs the companion's ArduPilot flow (``companion run --autopilot ardupilot --set-params``).

Usage: python benchmarks/ardupilot_personality.py [--gains 10,15,30] [--rate HZ] [--seed N]
       [--set KEY=VALUE ...] (simulator-side overrides of the ardupilot profile, e.g.
       --set autopilot.rate_loop.first_order.gain.roll=150)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

from companion.config import load_config, read_config_tree, resolve_autopilot_section
from companion.metrics import compute_metrics
from companion.runtime.flight_log import read_csv

ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")

#: DESIGN §5: max deviation from the reference model on the real SITL (deg): roll/pitch range, yaw.
DESIGN_TABLE = {10: ((0.63, 0.63), 0.90), 15: ((0.37, 0.43), 1.27), 30: ((0.32, 0.37), 1.91)}


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _sim_config(directory: Path, overrides: list[str], seed: int) -> Path:
    tree = read_config_tree()
    tree["autopilot"], _ = resolve_autopilot_section("ardupilot", "ardupilot")
    tree["sim"]["seed"] = seed
    for item in overrides:
        key, _, value = item.partition("=")
        node = tree
        parts = key.split(".")
        for p in parts[:-1]:
            node = node[p]
        node[parts[-1]] = yaml.safe_load(value)
    path = directory / "sim.yaml"
    path.write_text(yaml.safe_dump(tree))
    return path


def fly(directory: Path, name: str, sim_config: Path, model: dict[str, Any], rate: float = 100.0) -> dict[str, Any]:
    """One lockstep flight; returns max deviations (deg, m), exit code, fallbacks and wall time."""
    port = _free_udp_port()
    truth, log = directory / f"{name}.truth.csv", directory / f"{name}.csv"
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--config", str(sim_config),
                            "--mavlink", f"udpout:127.0.0.1:{port}", "--truth-log", str(truth)],
                           env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if "compensation" not in model:  # DESIGN §5's flights: one effective gain, no preview, the paper's law
        model = {**model, "compensation": "effective_gain", "preview": False}
        sets = [f"controller.rate_loop_model={json.dumps(model)}", "controller.disturbance.rates=none"]
    else:
        sets = [f"controller.rate_loop_model={json.dumps(model)}"]
    start = time.monotonic()
    try:
        comp = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}",
                               "--arm", "--output", "rates", "--rate", f"{rate:g}", "--set-params", "--log", str(log),
                               "--quiet", *[a for s in sets for a in ("--set", s)]],
                              env=ENV, capture_output=True, text=True, timeout=900)
    finally:
        if sim.poll() is None:
            sim.send_signal(2)
        _, sim_err = sim.communicate(timeout=60)
    wall = time.monotonic() - start
    controller = load_config(None, sections=("controller",)).controller
    m = compute_metrics(read_csv(log), read_csv(truth), controller)
    dev = {ch: m.channels[ch]["max_ref_deviation"] for ch in ("roll", "pitch", "yaw", "z")}
    fallbacks = sim_err.split("lockstep fallbacks ")[-1].split(",")[0] if "lockstep fallbacks" in sim_err else "?"
    return {"code": comp.returncode, "roll": math.degrees(dev["roll"]), "pitch": math.degrees(dev["pitch"]),
            "yaw": math.degrees(dev["yaw"]), "z": dev["z"], "fallbacks": fallbacks, "wall": wall,
            "stderr": comp.stderr.strip().splitlines()[-1:] if comp.returncode else []}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--gains", default="10,15,30", help="one-gain models to fly (1/s), comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rate", type=float, default=100.0, help="the companion's loop rate, Hz (§5: 100)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a key of the simulator's configuration (the ardupilot profile)")
    args = ap.parse_args()
    gains = [float(g) for g in args.gains.split(",") if g]
    with tempfile.TemporaryDirectory(prefix="ardupilot_personality_") as tmp:
        d = Path(tmp)
        sim_config = _sim_config(d, args.set, args.seed)
        loop = load_config(sim_config, sections=("vehicle", "autopilot", "sim")).autopilot.rate_loop.first_order
        print(f"sim-bridge --autopilot ardupilot, lockstep, {args.rate:g} Hz, rates output, --set-params "
              "(GUID_OPTIONS 8, ATC_ANGLE_BOOST 0, GUID_TIMEOUT 1 s), bundled scenario, seed "
              f"{args.seed}")
        print(f"personality's rate loop: gain roll/pitch/yaw {loop.gain.roll:g}/{loop.gain.pitch:g}/"
              f"{loop.gain.yaw:g} 1/s, delay {loop.delay.roll * 1e3:g}/{loop.delay.pitch * 1e3:g}/"
              f"{loop.delay.yaw * 1e3:g} ms")
        print()
        header = (f"{'companion model':<28} {'roll deg':>9} {'pitch deg':>9} {'yaw deg':>8} {'z m':>7}   "
                  f"{'DESIGN §5 roll/pitch':>20} {'yaw':>5}   exit fallbacks wall s")
        print(header)
        print("-" * len(header))
        rows: list[tuple[str, dict[str, float]]] = []
        for k in gains:
            model = {"gain": {"roll": k, "pitch": k, "yaw": k}, "delay": {"roll": 0.0, "pitch": 0.0, "yaw": 0.0}}
            rows.append((f"one gain k={k:g}, no delay", _fly_clean(d, f"k{k:g}", sim_config, model, args.rate)))
            ref = DESIGN_TABLE.get(round(k))
            _print(rows[-1], ref)
        model = {"gain": {"roll": loop.gain.roll, "pitch": loop.gain.pitch, "yaw": loop.gain.yaw},
                 "delay": {"roll": loop.delay.roll, "pitch": loop.delay.pitch, "yaw": loop.delay.yaw}}
        rows.append(("per axis = configured loop", _fly_clean(d, "per_axis", sim_config, model, args.rate)))
        _print(rows[-1], None)
        # the same model with the companion's defaults (Smith predictor, preview, extended HGO)
        bundled = load_config(None, sections=("controller",)).controller.rate_loop_model
        model = {**model, "compensation": bundled.compensation.roll, "preview": bundled.preview}
        rows.append(("per axis, defaults", _fly_clean(d, "per_axis_defaults", sim_config, model, args.rate)))
        _print(rows[-1], None)
    return 0


def _fly_clean(d: Path, name: str, sim_config: Path, model: dict[str, Any], rate: float) -> dict[str, Any]:
    """A flight without lockstep fallbacks (a busy machine can stall a process for 0.5 s, which makes a
    run real-time for a while and not comparable): flown again, at most three times."""
    for _ in range(3):
        r = fly(d, name, sim_config, model, rate)
        if r["fallbacks"] == "0" and r["code"] == 0:
            break
    return r


def _print(row: tuple[str, dict[str, Any]], ref: Any) -> None:
    name, r = row
    if ref is None:
        design = f"{'-':>20} {'-':>5}"
    else:
        (lo, hi), yaw = ref
        rp = f"{lo:.2f}" if lo == hi else f"{lo:.2f}-{hi:.2f}"
        design = f"{rp:>20} {yaw:>5.2f}"
    print(f"{name:<28} {r['roll']:>9.3f} {r['pitch']:>9.3f} {r['yaw']:>8.3f} {r['z']:>7.3f}   {design}   "
          f"{r['code']:>4} {r['fallbacks']:>9} {r['wall']:>6.0f}" + (f"  {r['stderr']}" if r["stderr"] else ""),
          flush=True)


if __name__ == "__main__":
    sys.exit(main())
