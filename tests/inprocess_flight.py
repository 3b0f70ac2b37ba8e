"""The companion's core flying the in-process simulator, tick by tick, as `companion run` does in lockstep.

Either output: rate setpoints (the setpoint columns logged) or motor commands.

No sockets: :class:`sim_bridge.simulator.Simulator` takes the setpoints directly. The sequence follows
the runtime's (DESIGN §3, runtime/flight.py): neutral setpoints for 0.5 s of preflight, OFFBOARD,
arm (with the observer's ε for the preflight's angle noise, ``controller.observer.design_noise``), the
spool-up where configured (``controller.spoolup``), the scenario, the rate setpoint held on a
tick without a fresh attitude; values cross "the wire" as float32. The hover thrust is the vehicle's
(MPC_THR_HOVER). The log has the preflight's rows and the scenario's, as the runtime's; flights end
with the scenario (no landing): the figures use scenario rows only.

Two judges:

- :func:`truth_figures`: :func:`companion.metrics.compute_metrics` (truth against the reference
  model started at the true state, DESIGN §3a), in degrees and metres;
- :func:`log_figures`: from the flight log alone, as issue 11 judges a real PX4
  (:func:`companion.log_metrics.judge_flight`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import Config
from companion.core.controller import AttitudeController, Measurement
from companion.core.observer_noise import fitted_to_noise
from companion.metrics import compute_metrics
from companion.scenario import Scenario, load_scenario
from sim_bridge.simulator import MSG_ALTITUDE, MSG_ATTITUDE, MSG_GLOBAL_POSITION_INT, MSG_LOCAL_POSITION_NED, Simulator

PREFLIGHT = 0.5  # s of neutral setpoints before OFFBOARD, as the runtime
ANGLES = ("roll", "pitch", "yaw")


def f32(v: float) -> float:
    """A value as it crosses MAVLink (float32)."""
    return float(np.float32(v))


@dataclass
class Flight:
    """Flight log columns (the runtime's names), truth columns, and the controller that flew."""

    flight: dict[str, list[Any]]
    truth: dict[str, list[Any]]
    controller: AttitudeController
    scenario: Scenario
    extra: dict[str, list[float]] = field(default_factory=dict)


def fly(sim_config: Config, companion_config: Config | None = None, *, scenario: Scenario | None = None,
        preview: bool | None = None, seed: int | None = None, rate_hz: float | None = None,
        on_step: Callable[[float, AttitudeController, Any], None] | None = None,
        rate_override: Callable[[float], Sequence[float | None]] | None = None,
        hover_thrust: float | None = None, hold_without_attitude: bool = True,
        log_preflight: bool = True) -> Flight:
    """Fly ``scenario`` (the bundled one by default) in process.

    Parameters
    ----------
    sim_config : Config
        The simulator's view (vehicle, autopilot, sim).
    companion_config : Config, optional
        The companion's view (vehicle, controller); ``sim_config`` by default.
    preview : bool, optional
        Pass the scenario's command ahead (the runtime's preview); default
        ``controller.rate_loop_model.preview``.
    rate_override : callable, optional
        Scenario time → per axis the body rate (rad/s) to send instead of the law's, or None
        (identification doublets; the controller is told, as the runtime would tell it).
    hover_thrust : float, optional
        The companion's hover thrust instead of the vehicle's MPC_THR_HOVER.
    hold_without_attitude : bool
        Resend the last rate setpoint on a tick without a fresh attitude, as the runtime does (True),
        or send what the core computed from its prediction (False).
    """
    comp = companion_config or sim_config
    scenario = scenario or load_scenario(None)
    rate = rate_hz or comp.controller.loop_rate_hz
    sim = Simulator(sim_config, seed=seed, lockstep=True)
    interval = round(1e6 / rate)
    sim.set_message_interval(MSG_ATTITUDE, interval)
    sim.set_message_interval(MSG_LOCAL_POSITION_NED, interval)
    sim.set_message_interval(MSG_ALTITUDE, -1)
    sim.set_message_interval(MSG_GLOBAL_POSITION_INT, -1)
    ctrl = AttitudeController(comp.vehicle, comp.controller)
    ctrl.hover_thrust = sim.hover_thrust if hover_thrust is None else hover_thrust
    use_preview = comp.controller.rate_loop_model.preview if preview is None else preview
    horizons = ctrl.preview_horizons
    names = ("t", "phase", "cmd_roll", "cmd_pitch", "cmd_yaw", "cmd_z", "meas_roll", "meas_pitch", "meas_yaw",
             "meas_z", "est_roll", "est_roll_rate", "est_pitch", "est_pitch_rate", "est_yaw", "est_yaw_rate",
             "est_z", "est_z_rate", "rate_p", "rate_q", "rate_r", "thrust", "att_fresh", "z_fresh")
    flight: dict[str, list[Any]] = {k: [] for k in names}
    truth: dict[str, list[Any]] = {}
    t_first: float | None = None
    t0: float | None = None       # the scenario's start
    t_armed = 0.0
    ground: tuple[list[float], list[float]] = ([], [])   # the preflight's roll and pitch samples
    spool = comp.controller.spoolup
    yaw0 = z0 = 0.0
    yaw_cont: float | None = None
    last_att: tuple[float, float, float] | None = None
    last_z: float | None = None
    last_sent = (0.0, 0.0, 0.0, 0.0)
    t_prev: float | None = None
    state = "preflight"
    while True:
        tick = sim.sample_tick()
        t = tick.time_boot_ms / 1000.0
        if t_first is None:
            t_first = t
        dt = 1.0 / rate if t_prev is None else t - t_prev
        t_prev = t
        # sequence (commands are applied while the tick's time is frozen, as in lockstep); as the
        # runtime's, it moves before the tick's samples are taken: the heading and z at arming are the
        # ones the last preflight row commands, so that only the altitude command changes at takeoff
        if state == "preflight" and t - t_first >= PREFLIGHT:
            # the runtime's end of streaming: the observer's ε for the angle noise measured meanwhile
            fitted, _ = fitted_to_noise(comp.controller, *ground)
            if fitted is not comp.controller:
                comp = dataclasses.replace(comp, controller=fitted)
                hover = ctrl.hover_thrust
                ctrl = AttitudeController(comp.vehicle, comp.controller)
                ctrl.hover_thrust = hover
            sim.command(176, [1, 6, 0, 0, 0, 0, 0])
            sim.command(400, [1, 0, 0, 0, 0, 0, 0])
            state = "spoolup" if spool.duration > 0.0 else "scenario"
            t_armed = t
            yaw0 = last_att[2] if last_att else 0.0
            z0 = last_z if last_z is not None else 0.0
        if state == "spoolup" and t - t_armed >= spool.duration - 1e-9:
            state = "scenario"
        if state == "scenario" and t0 is None:
            t0 = t
        att = tick.attitude
        att_fresh = att is not None
        if att is not None:
            yaw = f32(att.yaw)
            yaw_cont = yaw if yaw_cont is None else yaw_cont + _wrap(yaw - _wrap(yaw_cont))
            last_att = (f32(att.roll), f32(att.pitch), yaw_cont)
        z = None
        if tick.position is not None and tick.send_local_position:
            z = last_z = f32(tick.position.z)
        if state == "preflight" and last_att is not None and att_fresh:
            ground[0].append(last_att[0])
            ground[1].append(last_att[1])
        if state == "scenario" and t0 is not None and t - t0 >= scenario.duration - 1e-9:
            break
        active = state == "scenario"
        ctrl.idle_thrust = spool.thrust if state == "spoolup" else 0.0
        if state == "spoolup":
            cmd = (0.0, 0.0, yaw0, z0)
            ahead = None
        elif t0 is None:
            cmd = (0.0, 0.0, yaw_cont or 0.0, last_z or 0.0)
            ahead = None
        else:
            ts = t - t0
            cmd = scenario.command_at(ts, yaw0, z0)
            ahead = None
            if use_preview:
                ahead = tuple(scenario.command_at(ts + h, yaw0, z0)[i] for i, h in enumerate(horizons))
        meas = Measurement(attitude=last_att if att_fresh else None, z=z)
        override = rate_override(t - t0) if rate_override is not None and t0 is not None else None
        out = ctrl.step(meas, cmd, dt, active, command_ahead=ahead, rate_override=override)
        if on_step is not None:
            on_step(t, ctrl, out)
        motors = out.motors is not None
        if motors:  # the motors output: HIL_ACTUATOR_CONTROLS, never held open-loop
            values = tuple(out.motors.tolist())   # zero, or the spool-up's, while not active
            sim.motor_setpoint(tuple(f32(v) for v in values))
            values = (math.nan,) * 4
        elif active:
            rates = out.rates.tolist()
            values = (rates[0], rates[1], rates[2], float(out.thrust))
            if not att_fresh and hold_without_attitude:
                values = last_sent
            last_sent = values
        else:   # neutral: zero, or the spool-up's thrust
            values = (0.0, 0.0, 0.0, float(out.thrust or 0.0))
        if not motors:
            sim.rate_setpoint(tuple(f32(v) for v in values[:3]), f32(values[3]))
        if state != "preflight" or log_preflight:
            row = (t, state, *cmd, *(last_att or (math.nan,) * 3),
                   last_z if last_z is not None else math.nan, *out.estimate.tolist(), *values, int(att_fresh),
                   int(z is not None))
            for k, v in zip(names, row, strict=True):
                flight[k].append(v)
            for k, v in tick.truth.items():
                truth.setdefault(k, []).append(v)
        sim.advance_period()
    return Flight(flight=flight, truth=truth, controller=ctrl, scenario=scenario)


def identification_flight(sim_config: Config, companion_config: Config, *, seed: int | None = None,
                          hover_until: float = 4.0) -> tuple[Flight, Any, Any]:
    """Take off to 2 m, hover, fly the configured doublets, and fit the rate-loop model to them.

    Returns the flight, the schedule and the :class:`companion.core.identification.RateLoopFit`.
    """
    from companion.core.identification import (
        doublet_rates,
        doublet_schedule,
        fit_rate_loop,
        record_from_steps,
        schedule_end,
    )
    from companion.scenario import parse_scenario

    c = companion_config.controller
    schedule = doublet_schedule(c.identification, hover_until)
    end = schedule_end(schedule, c.identification)
    hover = parse_scenario({"duration": end, "segments": [{"at": 0.0, "channel": "altitude", "kind": "step",
                                                            "to": 2.0}]})
    # the doublets are flown with the paper's law alone: the extended observer's cancellation needs a
    # model of the loop that is not badly wrong, which is what is being identified
    safe = dataclasses.replace(companion_config, controller=dataclasses.replace(
        c, disturbance=dataclasses.replace(c.disturbance, rates="none")))
    f = fly(sim_config, safe, scenario=hover, seed=seed, preview=False,
            rate_override=lambda ts: doublet_rates(schedule, ts))
    rows = np.array([p == "scenario" for p in f.flight["phase"]], dtype=bool)
    t = np.asarray(f.flight["t"], dtype=float)[rows]
    t = t - t[0]
    fresh = np.asarray(f.flight["att_fresh"], dtype=bool)[rows]
    angles = np.column_stack([np.where(fresh, np.asarray(f.flight[f"meas_{a}"], dtype=float)[rows], np.nan)
                              for a in ANGLES])
    sent = np.column_stack([np.asarray(f.flight[k], dtype=float)[rows] for k in ("rate_p", "rate_q", "rate_r")])
    return f, schedule, fit_rate_loop(record_from_steps(t, angles, sent), schedule, c)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def truth_figures(f: Flight, companion_config: Config) -> dict[str, float]:
    """Max |true − reference| per channel (deg; z in m), DESIGN §3a's definition."""
    m = compute_metrics(f.flight, f.truth, companion_config.controller)
    out = {ch: math.degrees(m.channels[ch]["max_ref_deviation"]) for ch in ANGLES}
    out["z"] = m.channels["z"]["max_ref_deviation"]
    return out


def log_figures(flight: dict[str, Sequence[Any]], controller_config: Any) -> dict[str, float]:
    """Issue 11's judge from the flight log alone (:func:`companion.log_metrics.judge_flight`), in deg and m.

    ``roll``, ``pitch``, ``yaw``: the measured angle against the reference restarted at the measured
    values with zero rates at each command change; ``z``: the takeoff step's error; ``yaw_hold``: the
    largest |measured yaw − command| while roll and pitch fly their doublets.
    """
    from companion.log_metrics import judge_flight

    return judged_figures(judge_flight(flight, controller_config))


def judged_figures(f: Any) -> dict[str, float]:
    """:func:`log_figures` of a flight already judged (a :class:`companion.log_metrics.LogFigures`)."""
    out = {ch: math.degrees(f.max_deviation[ch]) for ch in ANGLES}
    out["z"] = f.max_deviation["z"]
    out["yaw_hold"] = math.degrees(f.yaw_wander)
    return out


def with_changes(config: Config, section: str, **changes: Any) -> Config:
    """A copy of ``config`` with fields of one section replaced (dataclasses.replace)."""
    return dataclasses.replace(config, **{section: dataclasses.replace(getattr(config, section), **changes)})
