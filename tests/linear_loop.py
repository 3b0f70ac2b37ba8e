"""In-process closed loop for the core's tests: the controller at its loop rate driving an exactly
discretized linear hover plant, with the default measurement noise of DESIGN §3a."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from companion.config import Config
from companion.core.angles import wrap_pi
from companion.core.controller import AttitudeController, ControlOutput, Measurement
from companion.core.design import zoh
from companion.core.reference import ReferenceModel

ANGLE_NOISE = 0.001  # rad, DESIGN §3a default
ALTITUDE_NOISE = 0.005  # m


@dataclass
class LoopTrace:
    t: np.ndarray           # (n,) s
    x: np.ndarray           # (n, 8) true state at each step, before the step's command is applied
    ref: np.ndarray | None  # (n, 8) continuous reference model from the true state at the step, or None
    demand: np.ndarray      # (n, 4) what the law asked for
    estimate: np.ndarray    # (n, 8)


def linear_controller(config: Config, nominal_model: bool = True, **controller_changes) -> AttitudeController:
    """Motors output, no tilt compensation: the linear plant has no tilt to compensate."""
    c = config.controller
    c = dataclasses.replace(c, output="motors", tilt_compensation=False,
                            observer=dataclasses.replace(c.observer, nominal_model=nominal_model),
                            **controller_changes)
    return AttitudeController(config.vehicle, c)


def run_loop(ctrl: AttitudeController, config: Config, command: Callable[[float], np.ndarray], duration: float,
             x0: np.ndarray, step_time: float | None = None, noise: bool = True, seed: int = 1,
             before_first_step: Callable[[AttitudeController], None] | None = None) -> LoopTrace:
    """Run the loop for ``duration`` s. The reference model starts from the true state at ``step_time``."""
    dt = ctrl.design.sample_period
    plant = zoh(ctrl.design.model.A, ctrl.design.model.B, dt)
    ref_model = ReferenceModel(config.controller)
    rng = np.random.default_rng(seed)
    weight = config.vehicle.mass * config.vehicle.gravity
    n = round(duration / dt)
    k_step = round(step_time / dt) if step_time is not None else None
    xs, refs, demands, estimates = [], [], [], []
    x = np.array(x0, dtype=float)
    if before_first_step is not None:
        before_first_step(ctrl)
    for k in range(n):
        t = k * dt
        y = x[[0, 2, 4, 6]].copy()
        if noise:
            y += rng.normal(0.0, [ANGLE_NOISE, ANGLE_NOISE, ANGLE_NOISE, ALTITUDE_NOISE])
        y[2] = wrap_pi(y[2])  # ATTITUDE carries yaw in (−π, π]
        r = np.asarray(command(t), dtype=float)
        if k_step is not None and k == k_step:
            ref_model.reset(x)
        xs.append(x.copy())
        refs.append(ref_model.x.copy() if k_step is not None and k >= k_step else np.full(8, np.nan))
        out: ControlOutput = ctrl.step(Measurement((y[0], y[1], y[2]), float(y[3])), r, dt, True)
        demands.append(out.demand)
        estimates.append(out.estimate)
        u = out.u.copy()
        u[0] -= weight  # the model input is the deviation from hover trim
        x = plant.Phi @ x + plant.Gamma @ u
        if k_step is not None and k >= k_step:
            ref_model.step(r, dt)
    return LoopTrace(t=np.arange(n) * dt, x=np.array(xs), ref=np.array(refs) if k_step is not None else None,
                     demand=np.array(demands), estimate=np.array(estimates))
