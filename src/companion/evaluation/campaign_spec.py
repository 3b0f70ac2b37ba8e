"""The campaign's spec: what each flight draws, how the draws change the simulator, and success.

A flight ``i`` of a campaign with seed ``s`` draws its parameters, in the fixed order of
:data:`PARAMETERS`, from ``numpy.random.default_rng(SeedSequence([s, i]))``, then the disturbance
direction and the simulator's noise seed from the same generator. So a flight is a pure function of
(spec, configuration, i): any worker flies it the same, and ``--replay i`` flies it again.

Parameters (``scale`` ones multiply the configured value, the others are absolute, SI):

=========================  ====================================================================
``mass_scale``             vehicle mass
``inertia_xx_scale`` …     each principal inertia
``thrust_coefficient_scale``, ``torque_coefficient_scale``   b, d
``motor_time_constant``    s
``omega_max_scale``        Ω_max
``noise_scale``            every sensor's noise σ (angles, gyro, altitude)
``attitude_bias_roll``, ``attitude_bias_pitch``   rad; ``altitude_bias`` m (not in the default spec)
``latency``                s, attitude and altitude
``dropout``                probability per sample, attitude and altitude
``wind_speed``, ``wind_direction_deg``   horizontal wind, m/s and degrees from north
``disturbance_torque``     N·m, magnitude; the direction is drawn uniformly on the sphere
``rate_loop_gain_scale``   rates output: the simulator's first-order rate loop gain × the model's
``rate_loop_delay``        rates output: its pure delay, s
=========================  ====================================================================
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config, ConfigError, read_yaml_document, resolve_input_file
from companion.evaluation.config_edit import with_values

DEFAULT_SPEC = "campaign_default.yaml"
PARAMETERS: tuple[str, ...] = (
    "mass_scale", "inertia_xx_scale", "inertia_yy_scale", "inertia_zz_scale", "thrust_coefficient_scale",
    "torque_coefficient_scale", "motor_time_constant", "omega_max_scale", "noise_scale", "attitude_bias_roll",
    "attitude_bias_pitch", "altitude_bias", "latency", "dropout", "wind_speed", "wind_direction_deg",
    "disturbance_torque", "rate_loop_gain_scale", "rate_loop_delay")
DISTRIBUTIONS = ("uniform", "log_uniform")
_TOP_KEYS = {"seed", "flights", "batch_size", "output", "law", "scenario", "success", "parameters"}
_SUCCESS_KEYS = ("max_tilt_deg", "roll_pitch_deg", "yaw_deg", "altitude_m")


@dataclass(frozen=True)
class Distribution:
    """``uniform`` or ``log_uniform`` between ``low`` and ``high``."""

    dist: str
    low: float
    high: float

    def draw(self, rng: np.random.Generator) -> float:
        u = float(rng.random())
        if self.dist == "log_uniform":
            return math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


@dataclass(frozen=True)
class CampaignSpec:
    """A validated spec (see ``data/campaign_default.yaml``)."""

    seed: int
    flights: int
    batch_size: int | None   # flights per part file; None: the default from the flights and workers
    output: str
    law: str
    scenario: str | None
    success: dict[str, float]
    parameters: dict[str, Distribution]
    source: str
    text: str

    @property
    def digest(self) -> str:
        """A hash of what decides the flights (for ``--resume`` to check it continues the same campaign)."""
        # (not the batch size: a flight is the same whatever batch flies it)
        data = {"seed": self.seed, "output": self.output, "law": self.law,
                "scenario": self.scenario, "success": self.success,
                "parameters": {k: [d.dist, d.low, d.high] for k, d in self.parameters.items()}}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def success_limits(self) -> dict[str, float]:
        """Limits for :func:`companion.evaluation.flight_metrics.success` (rad, m)."""
        s = self.success
        return {"roll_pitch": math.radians(s["roll_pitch_deg"]), "yaw": math.radians(s["yaw_deg"]),
                "altitude": s["altitude_m"], "max_tilt": math.radians(s["max_tilt_deg"])}


def default_spec_path() -> Path:
    """The bundled default spec (DESIGN §6)."""
    return Path(str(resources.files("companion") / "data" / DEFAULT_SPEC))


def _number(raw: Any, source: str, key: str, *, integer: bool = False, positive: bool = False) -> float:
    if integer and isinstance(raw, float) and raw.is_integer():
        raw = int(raw)   # 1e3 is what a person writes for 1000
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or (integer and not isinstance(raw, int)):
        raise ConfigError(source, key, f"must be {'an integer' if integer else 'a number'}, got {raw!r}")
    if not math.isfinite(raw):
        raise ConfigError(source, key, f"must be finite, got {raw!r}")
    if positive and raw <= 0:
        raise ConfigError(source, key, f"must be positive, got {raw!r}")
    return raw


def load_spec(path: str | Path | None = None) -> CampaignSpec:
    """Read and validate a spec file (None: the bundled default).

    Raises
    ------
    ConfigError
        Naming the file and the key at fault.
    """
    p = resolve_input_file(path, "campaign spec") if path is not None else default_spec_path()
    src = str(p)
    data = read_yaml_document(p, src)
    if not isinstance(data, dict):
        raise ConfigError(src, "file", "must be a mapping (seed, flights, parameters, ...)")
    for k in data:
        if k not in _TOP_KEYS:
            raise ConfigError(src, str(k), "unknown key (expected one of " + ", ".join(sorted(_TOP_KEYS)) + ")")
    for k in ("seed", "flights", "output", "law", "success", "parameters"):
        if k not in data:
            raise ConfigError(src, k, "missing key")
    seed = int(_number(data["seed"], src, "seed", integer=True))
    if seed < 0:
        raise ConfigError(src, "seed", f"must be at least 0, got {seed}")
    flights = int(_number(data["flights"], src, "flights", integer=True, positive=True))
    raw_batch = data.get("batch_size", "auto")
    batch = None if raw_batch == "auto" else int(_number(raw_batch, src, "batch_size", integer=True, positive=True))
    if data["output"] not in ("rates", "motors"):
        raise ConfigError(src, "output", f"must be rates or motors, got {data['output']!r}")
    from companion.core.laws import LAW_NAMES
    if data["law"] not in LAW_NAMES:
        raise ConfigError(src, "law", f"must be one of {', '.join(LAW_NAMES)}, got {data['law']!r}")
    scenario = data.get("scenario")
    if scenario is not None and not isinstance(scenario, str):
        raise ConfigError(src, "scenario", f"must be a file name or null, got {scenario!r}")
    if scenario is not None and not Path(scenario).is_absolute():
        scenario = str((p.parent / scenario).resolve())
    succ = data["success"]
    if not isinstance(succ, dict):
        raise ConfigError(src, "success", "must be a mapping")
    for k in succ:
        if k not in _SUCCESS_KEYS:
            raise ConfigError(src, f"success.{k}", "unknown key (expected one of " + ", ".join(_SUCCESS_KEYS) + ")")
    success = {}
    for k in _SUCCESS_KEYS:
        if k not in succ:
            raise ConfigError(src, f"success.{k}", "missing key")
        success[k] = float(_number(succ[k], src, f"success.{k}", positive=True))
    params_raw = data["parameters"]
    if not isinstance(params_raw, dict):
        raise ConfigError(src, "parameters", "must be a mapping of parameter name to distribution")
    params: dict[str, Distribution] = {}
    for name, d in params_raw.items():
        key = f"parameters.{name}"
        if name not in PARAMETERS:
            raise ConfigError(src, key, "unknown parameter (expected one of " + ", ".join(PARAMETERS) + ")")
        if not isinstance(d, dict) or set(d) != {"dist", "low", "high"}:
            raise ConfigError(src, key, "must be {dist: uniform | log_uniform, low: X, high: Y}")
        if d["dist"] not in DISTRIBUTIONS:
            raise ConfigError(src, f"{key}.dist", f"must be uniform or log_uniform, got {d['dist']!r}")
        low = float(_number(d["low"], src, f"{key}.low"))
        high = float(_number(d["high"], src, f"{key}.high"))
        if high < low:
            raise ConfigError(src, f"{key}.high", f"must be at least low ({low:g}), got {high:g}")
        if d["dist"] == "log_uniform" and low <= 0:
            raise ConfigError(src, f"{key}.low", f"must be positive for log_uniform, got {low:g}")
        if name.endswith("_scale") and low <= 0:
            raise ConfigError(src, f"{key}.low", f"a scale must be positive, got {low:g}")
        if name in ("latency", "motor_time_constant", "wind_speed", "disturbance_torque", "rate_loop_delay",
                    "dropout") and low < 0:
            raise ConfigError(src, f"{key}.low", f"must be at least 0, got {low:g}")
        if name == "dropout" and high >= 1:
            raise ConfigError(src, f"{key}.high", f"a probability must be below 1, got {high:g}")
        params[name] = Distribution(d["dist"], low, high)
    text = p.read_text(encoding="utf-8")
    return CampaignSpec(seed=seed, flights=flights, batch_size=batch, output=data["output"], law=data["law"],
                        scenario=scenario, success=success, parameters=params, source=src, text=text)


def draw(spec: CampaignSpec, flight_id: int) -> dict[str, float]:
    """The drawn values of flight ``flight_id``: every spec parameter, the disturbance direction
    (``disturbance_x``, ``_y``, ``_z``, a unit vector) and ``sim_seed`` (the simulator's noise seed)."""
    rng = np.random.default_rng(np.random.SeedSequence([spec.seed, flight_id]))
    values: dict[str, float] = {}
    for name in PARAMETERS:
        d = spec.parameters.get(name)
        if d is not None:
            values[name] = d.draw(rng)
    v = rng.normal(size=3)
    v /= float(np.linalg.norm(v)) or 1.0
    values["disturbance_x"], values["disturbance_y"], values["disturbance_z"] = (float(x) for x in v)
    values["sim_seed"] = float(int(rng.integers(0, 2**31 - 1)))
    return values


def apply(draws: dict[str, float], base: Config, spec: CampaignSpec) -> tuple[Config, Config]:
    """(simulator configuration, the companion's) for one flight's draws.

    The companion's is ``base`` with the spec's law and output; the simulator's is ``base`` with the
    draws applied (and, for the rates output, the first-order rate loop of the drawn gain and delay).
    """
    model = with_values(base, {"controller.law": spec.law, "controller.output": spec.output})
    v, s = base.vehicle, base.sim.sensors
    g = draws.get
    edits: dict[str, Any] = {
        "vehicle.mass": v.mass * g("mass_scale", 1.0),
        "vehicle.inertia.xx": v.inertia.xx * g("inertia_xx_scale", 1.0),
        "vehicle.inertia.yy": v.inertia.yy * g("inertia_yy_scale", 1.0),
        "vehicle.inertia.zz": v.inertia.zz * g("inertia_zz_scale", 1.0),
        "vehicle.thrust_coefficient": v.thrust_coefficient * g("thrust_coefficient_scale", 1.0),
        "vehicle.torque_coefficient": v.torque_coefficient * g("torque_coefficient_scale", 1.0),
        "vehicle.motor_time_constant": g("motor_time_constant", v.motor_time_constant),
        "vehicle.omega_max": v.omega_max * g("omega_max_scale", 1.0),
        "sim.sensors.attitude.noise_std": s.attitude.noise_std * g("noise_scale", 1.0),
        "sim.sensors.rates.noise_std": s.rates.noise_std * g("noise_scale", 1.0),
        "sim.sensors.altitude.noise_std": s.altitude.noise_std * g("noise_scale", 1.0),
        "sim.sensors.attitude.bias.roll": g("attitude_bias_roll", s.attitude.bias.roll),
        "sim.sensors.attitude.bias.pitch": g("attitude_bias_pitch", s.attitude.bias.pitch),
        "sim.sensors.altitude.bias": g("altitude_bias", s.altitude.bias),
        "sim.sensors.attitude.latency": g("latency", s.attitude.latency),
        "sim.sensors.altitude.latency": g("latency", s.altitude.latency),
        "sim.sensors.attitude.dropout": g("dropout", s.attitude.dropout),
        "sim.sensors.altitude.dropout": g("dropout", s.altitude.dropout),
    }
    if "wind_speed" in draws:
        speed, direction = draws["wind_speed"], math.radians(g("wind_direction_deg", 0.0))
        edits["sim.wind"] = (speed * math.cos(direction), speed * math.sin(direction), 0.0)
    if "disturbance_torque" in draws:
        m = draws["disturbance_torque"]
        edits["sim.disturbance_torque"] = (m * draws["disturbance_x"], m * draws["disturbance_y"],
                                           m * draws["disturbance_z"])
    if spec.output == "rates":
        rl = model.controller.rate_loop_model
        k = g("rate_loop_gain_scale", 1.0)
        edits["autopilot.rate_loop.type"] = "first_order"
        edits["autopilot.rate_loop.first_order.gain"] = type(rl.gain)(rl.gain.roll * k, rl.gain.pitch * k,
                                                                      rl.gain.yaw * k)
        if "rate_loop_delay" in draws:
            d = draws["rate_loop_delay"]
            edits["autopilot.rate_loop.first_order.delay"] = type(rl.delay)(d, d, d)
        else:
            edits["autopilot.rate_loop.first_order.delay"] = rl.delay
    sim = with_values(base, edits)
    return sim, model
