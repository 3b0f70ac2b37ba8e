"""The conditions of ``companion compare`` (DESIGN §6), as edits of the simulator's configuration.

The companion's configuration (its model of the vehicle and of the rate loop) never changes: every
condition is something the simulated vehicle does differently from what the companion was told.

For the rates output every condition flies the simulator's first-order rate loop
(``autopilot.rate_loop.type: first_order``) set to the companion's own rate-loop model, so that the
nominal model is exact and the ``rate_gain`` condition changes one thing: the gains ×0.7.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from companion.config import Config
from companion.evaluation.config_edit import with_values


@dataclass(frozen=True)
class Condition:
    """One comparison condition.

    Attributes
    ----------
    name : str
        Short name used on the command line and in the tables.
    title : str
        What it is, for people.
    outputs : tuple of str
        Outputs it applies to.
    edit : callable
        ``edit(sim_config, model)`` → the simulator's configuration under this condition.
    """

    name: str
    title: str
    outputs: tuple[str, ...]
    edit: Callable[[Config, Config], Config]


def _nominal(sim: Config, model: Config) -> Config:
    return sim


def _noise_x5(sim: Config, model: Config) -> Config:
    s = sim.sim.sensors
    return with_values(sim, {"sim.sensors.attitude.noise_std": 5.0 * s.attitude.noise_std,
                             "sim.sensors.rates.noise_std": 5.0 * s.rates.noise_std,
                             "sim.sensors.altitude.noise_std": 5.0 * s.altitude.noise_std})


def _mass_inertia(sim: Config, model: Config) -> Config:
    v = sim.vehicle
    return with_values(sim, {"vehicle.mass": 1.2 * v.mass, "vehicle.inertia.xx": 1.2 * v.inertia.xx,
                             "vehicle.inertia.yy": 1.2 * v.inertia.yy, "vehicle.inertia.zz": 1.2 * v.inertia.zz})


def _latency(sim: Config, model: Config) -> Config:
    s = sim.sim.sensors
    return with_values(sim, {"sim.sensors.attitude.latency": s.attitude.latency + 0.020,
                             "sim.sensors.altitude.latency": s.altitude.latency + 0.020})


def _rate_gain(sim: Config, model: Config) -> Config:
    # the loop the simulator flies, whichever it is (for compare's rates flights the first-order loop
    # set to the companion's model): first-order gains, the PID's gains, or PX4's MC_*RATE_K ×0.7
    rl = sim.autopilot.rate_loop
    values: dict[str, float] = {}
    for axis in ("roll", "pitch", "yaw"):
        if rl.type == "first_order":
            values[f"autopilot.rate_loop.first_order.gain.{axis}"] = 0.7 * getattr(rl.first_order.gain, axis)
        elif rl.type == "pid":
            p = getattr(rl.pid, axis)
            values.update({f"autopilot.rate_loop.pid.{axis}.{k}": 0.7 * getattr(p, k) for k in ("p", "i", "d")})
        else:
            values[f"autopilot.rate_loop.{rl.type}.{axis}.k"] = 0.7 * getattr(getattr(rl, rl.type), axis).k
    return with_values(sim, values)


CONDITIONS: dict[str, Condition] = {c.name: c for c in (
    Condition("nominal", "nominal", ("motors", "rates"), _nominal),
    Condition("noise_x5", "sensor noise ×5", ("motors", "rates"), _noise_x5),
    Condition("mass_inertia", "mass and inertia +20 % (simulator)", ("motors", "rates"), _mass_inertia),
    Condition("latency_20ms", "20 ms extra measurement latency", ("motors", "rates"), _latency),
    Condition("rate_gain", "rate-loop gain −30 % (simulator ×0.7)", ("rates",), _rate_gain),
)}


def rates_model_loop(sim: Config, model: Config) -> Config:
    """The simulator's rate loop made the first-order loop of the companion's model (rates output)."""
    m = model.controller.rate_loop_model
    return with_values(sim, {"autopilot.rate_loop.type": "first_order",
                             "autopilot.rate_loop.first_order.gain": m.gain,
                             "autopilot.rate_loop.first_order.delay": m.delay})


def simulator_config(condition: Condition, sim: Config, model: Config, output: str) -> Config:
    """The simulator's configuration for ``condition`` and ``output``."""
    if output == "rates":
        sim = rates_model_loop(sim, model)
    return condition.edit(sim, model)
