"""`companion demo`: start `sim-bridge --lockstep` on a free port and fly the bundled scenario with it.

For each output (motors, rates or both) it launches the simulator as a separate process, runs the
companion in this process on the vehicle clock, then computes the truth-based figures of DESIGN §3a
(:mod:`companion.metrics`) into ``OUT/summary.json``, prints a short table and, with matplotlib
installed, saves plots like the paper's Figures 3–5 (estimates against truth, tracking against the
reference model) and the altitude.

Files in the output folder, per output X: ``flight_X.csv`` (+ ``.timing.csv``, ``.summary.json``),
``truth_X.csv``, ``sim_X.log`` (the simulator's stderr), ``fig3_roll_X.png`` ... and ``summary.json``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from companion.config import ConfigError, load_config
from companion.metrics import FlightMetrics, compute_metrics, metrics_table
from companion.runtime.flight_log import log_paths, read_csv, strict_json


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Register the flags of `companion demo`."""
    parser.add_argument("--config", metavar="FILE", help="configuration for both programs (default: bundled)")
    parser.add_argument("--scenario", metavar="FILE", help="scenario YAML (default: the bundled one)")
    parser.add_argument("--output", choices=("motors", "rates", "both"), default="both",
                        help="which output to fly (default both, one flight each)")
    parser.add_argument("--out-dir", metavar="DIR", default="demo_out", help="output folder (default ./demo_out)")
    parser.add_argument("--seed", type=int, metavar="N", help="simulator noise seed")
    parser.add_argument("--no-plots", action="store_true", help="skip the figures")
    parser.add_argument("--quiet", action="store_true", help="no progress lines from the companion")


def free_udp_port() -> int:
    """A UDP port on loopback that nobody uses right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _run_args(args: argparse.Namespace, port: int, output: str, log: Path) -> argparse.Namespace:
    from companion.runtime import run_command

    parser = argparse.ArgumentParser()
    run_command.configure_parser(parser)
    argv = ["--connect", f"udpin:127.0.0.1:{port}", "--arm", "--output", output, "--log", str(log),
            "--clock", "vehicle"]
    if args.config:
        argv += ["--config", args.config]
    if args.scenario:
        argv += ["--scenario", args.scenario]
    if args.quiet:
        argv.append("--quiet")
    return parser.parse_args(argv)


def fly_one(args: argparse.Namespace, output: str, out_dir: Path) -> dict[str, Any]:
    """One lockstep flight; returns its part of the demo summary."""
    from companion.runtime import run_command

    port = free_udp_port()
    log = out_dir / f"flight_{output}.csv"
    truth = out_dir / f"truth_{output}.csv"
    sim_log = out_dir / f"sim_{output}.log"
    cmd = [sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--mavlink", f"udpout:127.0.0.1:{port}",
           "--truth-log", str(truth)]
    if args.config:
        cmd += ["--config", args.config]
    if args.seed is not None:
        cmd += ["--seed", str(args.seed)]
    run_args = _run_args(args, port, output, log)
    flight = run_command.build_flight(run_args)  # ConfigError before anything is started
    print(f"demo: {output}: sim-bridge --lockstep on udp {port}, companion on the vehicle clock", flush=True)
    env = dict(os.environ, MAVLINK20="1")
    with open(sim_log, "w", encoding="utf-8") as err:
        sim = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err)
        start = time.monotonic()
        try:
            result = flight.run()
        finally:
            wall = time.monotonic() - start
            if sim.poll() is None:
                sim.send_signal(signal.SIGINT)
            try:
                sim.wait(timeout=30)
            except subprocess.TimeoutExpired:
                sim.kill()
                sim.wait()
    sim_text = sim_log.read_text(encoding="utf-8", errors="replace")
    fallbacks = re.search(r"lockstep fallbacks (\d+)", sim_text)
    part: dict[str, Any] = {"exit_code": result.code, "exit_reason": result.reason, "wall_s": wall,
                            "sim_exit_code": sim.returncode,
                            "lockstep_fallbacks": int(fallbacks.group(1)) if fallbacks else None,
                            "files": {"flight": log.name, "truth": truth.name, "sim_log": sim_log.name}}
    if not truth.exists() or result.code != 0:
        print(f"demo: {output}: companion exit {result.code}: {result.reason}", file=sys.stderr)
        return part
    flight_cols, truth_cols = read_csv(log), read_csv(truth)
    cfg = load_config(args.config, sections=("vehicle", "controller"))
    m = compute_metrics(flight_cols, truth_cols, cfg.controller)
    sim_t = float(truth_cols["t"][-1])
    part["sim_s"] = sim_t
    part["real_time_factor"] = sim_t / wall if wall > 0 else math.nan
    part["channels"] = m.channels
    companion_summary = json.loads(log_paths(log)[2].read_text())
    part["companion"] = {k: companion_summary.get(k) for k in ("channels", "saturation_counts", "loop",
                                                               "hover_thrust", "hover_thrust_source")}
    print(f"\n{output}: {sim_t:.1f} s simulated in {wall:.1f} s ({part['real_time_factor']:.1f}x real time), "
          f"lockstep fallbacks {part['lockstep_fallbacks']}")
    print(metrics_table(m))
    if not args.no_plots:
        part["plots"] = save_plots(m, output, out_dir)
    return part


def save_plots(m: FlightMetrics, output: str, out_dir: Path) -> list[str]:
    """Figures 3–5 of the paper (roll, pitch, yaw) and the altitude, as PNG; [] without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("demo: matplotlib is not installed (pip install 'hgo-companion[plot]'): no plots")
        return []
    s = m.series
    t = s["t"] - s["t"][0]
    names = []
    for fig_no, ch in ((3, "roll"), (4, "pitch"), (5, "yaw"), (6, "z")):
        angle = ch != "z"
        k = (180.0 / math.pi) if angle else 1.0
        sign = 1.0 if angle else -1.0  # altitude up for people
        unit = "deg" if angle else "m"
        rate_unit = "deg/s" if angle else "m/s"
        label = ch if angle else "altitude"
        fig, axes = plt.subplots(3, 1, figsize=(9, 9), sharex=True)
        ax = axes[0]
        ax.plot(t, sign * k * s[f"cmd_{ch}"], "k:", lw=1, label="command")
        ax.plot(t, sign * k * s[f"ref_{ch}"], "C1--", lw=1.5, label="reference model")
        ax.plot(t, sign * k * s[f"true_{ch}"], "C0", lw=1, label="true")
        ax.set_ylabel(f"{label} ({unit})")
        ax.legend(loc="best", fontsize=8)
        ax.set_title(f"Fig. {fig_no}-like: {label}, output {output}")
        ax = axes[1]
        ax.plot(t, sign * k * s[f"est_{ch}_rate"], "C3", lw=0.6, alpha=0.6, label="HGO estimate")
        ax.plot(t, sign * k * s[f"true_{ch}_rate"], "C0", lw=1.2, label="true rate")
        ax.set_ylabel(f"{label} rate ({rate_unit})")
        ax.legend(loc="best", fontsize=8)
        ax = axes[2]
        dev = s[f"true_{ch}"] - s[f"ref_{ch}"]
        if ch == "yaw":
            dev = (dev + math.pi) % (2 * math.pi) - math.pi
        ax.plot(t, sign * k * (s[f"est_{ch}"] - s[f"true_{ch}"]), "C4", lw=0.5, alpha=0.5,
                label="estimate − true")
        ax.plot(t, sign * k * dev, "C2", lw=1.5, label="true − reference")
        ax.set_ylabel(f"error ({unit})")
        ax.set_xlabel("time since arming (s)")
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        name = f"fig{fig_no}_{label}_{output}.png"
        fig.savefig(out_dir / name, dpi=110)
        plt.close(fig)
        names.append(name)
    return names


def run(args: argparse.Namespace) -> int:
    """Entry point of `companion demo`; returns 0 when every flight ended well."""
    out_dir = Path(args.out_dir)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(str(out_dir), "--out-dir", f"cannot create: {exc.strerror or exc}") from None
    outputs = ("motors", "rates") if args.output == "both" else (args.output,)
    summary: dict[str, Any] = {"scenario": args.scenario or "bundled", "config": args.config or "bundled",
                               "outputs": {}}
    code = 0
    for output in outputs:
        part = fly_one(args, output, out_dir)
        summary["outputs"][output] = part
        if part["exit_code"] != 0:
            code = part["exit_code"]
    (out_dir / "summary.json").write_text(json.dumps(strict_json(summary), indent=2, sort_keys=True,
                                                     default=float, allow_nan=False) + "\n", encoding="utf-8")
    print(f"\ndemo: logs, summary.json and plots in {out_dir}/")
    return code
