"""Identify the simulator's body-rate loop as a first-order lag with a pure delay, per axis.

A step test in the simulator: the vehicle hovers at altitude in rates mode (hover thrust, zero
rates), then one axis gets a rate-setpoint step; the true body rate is fitted with the response of
``ω̇ = k·(ω_sp(t − delay) − ω)``, i.e. ``ω(t) = A·(1 − e^{−k·(t − delay)})`` for ``t > delay``
(least squares in k and delay, A the step). The motor lag of the physics lies in the way, so the
delay absorbs it. The results go into the bundled YAML as ``controller.rate_loop_model`` and
``autopilot.rate_loop.first_order``.

Run: ``python benchmarks/identify_rate_loop.py [--config FILE] [--step RAD_S] [--window S]``.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
from scipy.optimize import least_squares

from companion.config import ConfigError, load_config
from sim_bridge.vehicle import SimulatedVehicle

AXES = ("roll", "pitch", "yaw")


def step_response(config, axis: int, step: float, window: float, pre: float = 0.2
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Times since the step (s) and the body rate on ``axis`` (rad/s) for a rate-setpoint step."""
    v = SimulatedVehicle(config)
    v.reset_state(altitude=50.0)
    v.command_rates((0.0, 0.0, 0.0), v.hover_thrust)
    v.advance(round(pre / v.physics_dt))
    sp = [0.0, 0.0, 0.0]
    sp[axis] = step
    v.command_rates(sp, v.hover_thrust)
    n = round(window / v.physics_dt)
    t = np.empty(n + 1)
    w = np.empty(n + 1)
    t0 = v.t
    key = "pqr"[axis]
    t[0], w[0] = 0.0, v.truth()[key]
    for i in range(1, n + 1):
        v.advance(1)
        tr = v.truth()
        t[i], w[i] = tr["t"] - t0, tr[key]
    return t, w


def first_order_response(t: np.ndarray, gain: float, delay: float, step: float) -> np.ndarray:
    """Step response of ω̇ = k·(ω_sp(t − delay) − ω) from rest."""
    tau = np.clip(t - delay, 0.0, None)
    return step * (1.0 - np.exp(-gain * tau))


def fit(t: np.ndarray, w: np.ndarray, step: float) -> tuple[float, float, float]:
    """Least-squares (gain 1/s, delay s) and the RMS residual as a fraction of the step."""
    def resid(x: np.ndarray) -> np.ndarray:
        return first_order_response(t, x[0], x[1], step) - w
    sol = least_squares(resid, x0=[20.0, 0.02], bounds=([0.1, 0.0], [1000.0, 0.5]))
    k, d = float(sol.x[0]), float(sol.x[1])
    rms = math.sqrt(float(np.mean(resid(sol.x) ** 2))) / abs(step)
    return k, d, rms


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=None, help="configuration YAML (default: the bundled one)")
    ap.add_argument("--step", type=float, default=0.5, help="rate step, rad/s (default 0.5)")
    ap.add_argument("--window", type=float, default=0.5, help="fit window after the step, s")
    args = ap.parse_args(argv)
    try:
        cfg = load_config(args.config, sections=("vehicle", "autopilot", "sim"),
                          overrides={"autopilot.rate_loop.type": "pid"})
    except ConfigError as exc:
        print(f"identify_rate_loop: {exc}", file=sys.stderr)
        return 2
    print(f"PID rate loop, step {args.step:g} rad/s, fit window {args.window:g} s, "
          f"physics {cfg.sim.physics_rate_hz:g} Hz, motor tau {cfg.vehicle.motor_time_constant:g} s")
    print(f"{'axis':<6} {'gain k (1/s)':>13} {'delay (s)':>10} {'rms resid':>10} "
          f"{'t63 (s)':>8} {'overshoot':>10}")
    for i, name in enumerate(AXES):
        t, w = step_response(cfg, i, args.step, args.window)
        k, d, rms = fit(t, w, args.step)
        t63 = float(t[np.argmax(w >= 0.632 * args.step)])
        over = float(np.max(w) / args.step - 1.0)
        print(f"{name:<6} {k:13.2f} {d:10.4f} {rms:10.2%} {t63:8.3f} {over:10.2%}")
    print("fit: least squares of A·(1 − exp(−k·(t − delay))) over the window")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
