"""What one control step costs on this computer, against the loop period (`companion preflight`, issue 8).

A few thousand steps of the configured control law (``controller.law``, the HGO's observer + law +
output stage by default: :func:`companion.core.laws.build_runtime_law`) in a hover with the default angle noise, each
followed by the encoding of the setpoint it produced (the MAVLink frame `companion run` sends, packed,
not sent). Timed two ways per step: CPU time of this process (what the step costs; a busy machine does
not change it) and wall time (what a loop sees, preemption by other programs included).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass

import numpy as np

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported (COMMON.md)

from pymavlink.dialects.v20 import common as mavlink

from companion.config import Config
from companion.core.controller import Measurement
from companion.core.laws import build_runtime_law, prepare_law


def _quantile(values: list[int], p: float) -> float:
    s = sorted(values)
    return float(s[min(len(s) - 1, max(0, math.ceil(p * len(s)) - 1))])


@dataclass(frozen=True)
class StepCost:
    """Per-step cost, s: CPU time (median, p99) and wall time (median, p99, max), over ``steps`` steps."""

    steps: int
    cpu_median: float
    cpu_p99: float
    wall_median: float
    wall_p99: float
    wall_max: float


def measure_step_cost(config: Config, output: str, steps: int = 3000, seed: int = 0) -> StepCost:
    """Time ``steps`` control steps with the output stage of ``output`` (rates or motors).

    The vehicle hovers at 2 m while the command holds a 10° roll (the law, the output stage and its
    saturation checks all do their work); measurements carry the default noise σ 0.001 rad / 0.005 m.
    """
    ctrl = build_runtime_law(dataclasses.replace(config, controller=dataclasses.replace(config.controller,
                                                                                        output=output)))
    dt = 1.0 / config.controller.loop_rate_hz
    prepare_law(ctrl, dt)
    packer = mavlink.MAVLink(None, srcSystem=config.controller.link.system_id,
                             srcComponent=config.controller.link.component_id)
    rng = np.random.default_rng(seed)
    noise = rng.normal(0.0, 1.0, size=(steps, 4)) * (0.001, 0.001, 0.001, 0.005)
    gyro = rng.normal(0.0, 0.005, size=(steps, 3))   # ATTITUDE's rates, for the laws that fly on them
    command = (math.radians(10.0), 0.0, 0.0, -2.0)
    ctrl.step(Measurement((0.0, 0.0, 0.0), -2.0, body_rates=(0.0, 0.0, 0.0)), command, dt, True)
    cpu_clock, wall_clock = time.process_time_ns, time.perf_counter_ns
    cpu: list[int] = []
    wall: list[int] = []
    for k in range(steps):
        n = noise[k]
        g = gyro[k]
        meas = Measurement((float(n[0]), float(n[1]), float(n[2])), -2.0 + float(n[3]),
                           body_rates=(float(g[0]), float(g[1]), float(g[2])))
        c0, w0 = cpu_clock(), wall_clock()
        out = ctrl.step(meas, command, dt, True)
        if output == "rates":
            r = out.rates if out.rates is not None else (0.0, 0.0, 0.0)
            msg = mavlink.MAVLink_set_attitude_target_message(
                k, 1, 1, 128, (1.0, 0.0, 0.0, 0.0), float(r[0]), float(r[1]), float(r[2]), float(out.thrust or 0.0))
        else:
            motors = [float(m) for m in out.motors] if out.motors is not None else [0.0] * 4
            msg = mavlink.MAVLink_hil_actuator_controls_message(k * 1000, motors + [0.0] * 12, 129, 1)
        msg.pack(packer)
        w1, c1 = wall_clock(), cpu_clock()
        cpu.append(c1 - c0)
        wall.append(w1 - w0)
    return StepCost(steps, _quantile(cpu, 0.5) * 1e-9, _quantile(cpu, 0.99) * 1e-9, _quantile(wall, 0.5) * 1e-9,
                    _quantile(wall, 0.99) * 1e-9, max(wall) * 1e-9)
