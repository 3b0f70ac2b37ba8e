"""In-process flights: the bundled scenario flown through the simulator's Python interface.

The same sequence as ``companion run --arm`` on the vehicle clock against ``sim-bridge --lockstep``
(:mod:`companion.runtime.flight`), without sockets: ATTITUDE and LOCAL_POSITION_NED at the loop rate
(ALTITUDE and GLOBAL_POSITION_INT off), 0.5 s of neutral setpoints, OFFBOARD, arm (with the HGO's ε
for the angle noise measured meanwhile, where ``controller.observer.design_noise`` asks), the spool-up
(``controller.spoolup``), the scenario, AUTO.LAND, and ticks answered until the vehicle has disarmed
itself. Each period the law's ``step()`` gets the tick's samples (and, for ``cascade``, ATTITUDE's
body rates; for ``true_rates`` the truth's rates), and its setpoint goes to the simulator before the
period is advanced, exactly where a lockstep answer would arrive. The runtime's safety checks that
can fire in lockstep are here too: the envelope (commanded and measured tilt, exit 5 there), leaving
OFFBOARD (exit 4), and the motors output stopping 0.05 s after the last fresh attitude.

What differs from a flight over MAVLink: values are not rounded to float32 on the wire (the hover
thrust parameter is, as PARAM_VALUE carries it), and nothing is written unless asked. The simulator
(``sim_bridge``) is imported lazily: this is an evaluation tool, not part of the flight path.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from companion.config import Config, ConfigError
from companion.core.angles import wrap_pi
from companion.core.controller import Measurement
from companion.core.laws import build_law, law_estimates, prepare_law
from companion.core.observer_noise import fitted_to_noise
from companion.runtime.flight import HOLD_AFTER_PERIODS, MOTOR_STALE_LIMIT
from companion.runtime.phases import TakeoffPhase
from companion.scenario import Scenario

PREFLIGHT_TIME = 0.5         # s of neutral setpoints before OFFBOARD, as RunSettings.preflight_time
LAND_TIMEOUT = 60.0          # s from the land request to disarm
MSG_ATTITUDE, MSG_LOCAL_POSITION_NED, MSG_GLOBAL_POSITION_INT, MSG_ALTITUDE = 30, 32, 33, 141
CMD_DO_SET_MODE, CMD_ARM = 176, 400
MAV_RESULT_ACCEPTED = 0
PX4_OFFBOARD = (1, 6, 0)
PX4_LAND = (1, 4, 6)

#: Per-step columns kept by a flight (SI; angles rad, z NED m).
STEP_COLUMNS = ("t", "cmd_roll", "cmd_pitch", "cmd_yaw", "cmd_z",
                "meas_roll", "meas_pitch", "meas_yaw", "meas_z",
                "est_roll", "est_roll_rate", "est_pitch", "est_pitch_rate", "est_yaw", "est_yaw_rate",
                "est_z", "est_z_rate", "u1", "u2", "u3", "u4", "out1", "out2", "out3", "out4",
                "applied1", "applied2", "applied3", "applied4", "sat1", "sat2", "sat3", "sat4", "att_fresh", "z_fresh")


def float32(x: float) -> float:
    """``x`` as a MAVLink float field carries it."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


@dataclass
class FlightRecord:
    """One in-process flight.

    Attributes
    ----------
    outcome : str
        ``landed`` (flown, landed and disarmed), ``envelope`` (the runtime would exit 5),
        ``failsafe`` (the vehicle left OFFBOARD: exit 4), ``physics`` (the simulation terminated),
        ``refused`` (OFFBOARD or arming refused) or ``land_timeout``.
    reason : str
        One line saying why the flight ended.
    law, output : str
    steps : dict of str to ndarray
        :data:`STEP_COLUMNS`, one entry per control step; ``phase`` separately.
    phase : list of str
        ``preflight``, ``scenario`` or ``land`` per step.
    truth : dict of str to list
        The truth rows (TRUTH_COLUMNS) per step, the state when the step's samples were taken.
    saturation_names : tuple of 4 str
    estimates : tuple of 4 bool
        Which rates the law estimates (roll, pitch, yaw, altitude).
    hover_thrust : float
        The hover thrust the law flew with (rates output: the vehicle's MPC_THR_HOVER).
    """

    outcome: str
    reason: str
    law: str
    output: str
    steps: dict[str, np.ndarray]
    phase: list[str]
    truth: dict[str, list[Any]]
    saturation_names: tuple[str, str, str, str]
    estimates: tuple[bool, bool, bool, bool]
    hover_thrust: float
    events: list[str] = field(default_factory=list)

    @property
    def completed(self) -> bool:
        """Flown, landed and disarmed (the runtime's exit 0)."""
        return self.outcome == "landed"

    def flight_table(self) -> dict[str, Any]:
        """The steps as a flight-log-like table (``t``, ``phase``, ``cmd_*``, ``est_*``) for the metrics."""
        table: dict[str, Any] = {k: v for k, v in self.steps.items()}
        table["phase"] = self.phase
        return table

    def write_logs(self, flight_path: Path, truth_path: Path) -> None:
        """Write the flight log (the runtime's columns) and the truth log (the simulator's)."""
        from companion.runtime.flight_log import OUTPUT_COLUMNS, STATE_COLUMNS, CsvWriter
        from sim_bridge.simulator import TRUTH_COLUMNS

        out_cols = OUTPUT_COLUMNS[self.output]
        cols = (*STATE_COLUMNS, *out_cols, "att_fresh", "z_fresh", *self.saturation_names)
        s = self.steps
        n = len(self.phase)
        w = CsvWriter(flight_path, cols, flush_every_row=False)
        try:
            for k in range(n):
                row: list[Any] = [float(s["t"][k]), self.phase[k]]
                for c in STATE_COLUMNS[2:]:
                    row.append(float(s[c][k]) if c in s else math.nan)
                row += [float(s[f"out{i}"][k]) for i in range(1, 5)]
                row += [int(s["att_fresh"][k]), int(s["z_fresh"][k])]
                row += [int(s[f"sat{i}"][k]) for i in range(1, 5)]
                w.write(row)
        finally:
            w.close()
        with open(truth_path, "w", encoding="utf-8", newline="") as f:
            f.write(",".join(TRUTH_COLUMNS) + "\n")
            for k in range(len(self.truth["t"])):
                f.write(",".join(repr(self.truth[c][k]) if isinstance(self.truth[c][k], float)
                                 else str(self.truth[c][k]) for c in TRUTH_COLUMNS) + "\n")


def _ok(result: tuple[int, list[int]]) -> bool:
    return result[0] == MAV_RESULT_ACCEPTED


def fly(sim_config: Config, model: Config, scenario: Scenario, seed: int, *, keep_truth: bool = True
        ) -> FlightRecord:
    """Fly ``scenario`` once, in process.

    Parameters
    ----------
    sim_config : Config
        What the simulator flies: its ``vehicle``, ``autopilot`` and ``sim`` sections (the true vehicle).
    model : Config
        The companion's side: its ``vehicle`` (the controller's model) and ``controller`` sections
        (law, output, loop rate).
    scenario : Scenario
    seed : int
        The simulator's noise seed.
    keep_truth : bool
        Keep every truth column (False keeps only what the metrics use).

    Returns
    -------
    FlightRecord

    Raises
    ------
    ConfigError
        The loop rate is not one the simulator's ATTITUDE stream can run at.
    """
    from sim_bridge.physics import PhysicsTermination
    from sim_bridge.simulator import Simulator

    c = model.controller
    rate = c.loop_rate_hz
    sim = Simulator(sim_config, seed=seed, lockstep=True)
    interval_us = round(1e6 / rate)
    for msg_id, interval in ((MSG_ATTITUDE, interval_us), (MSG_LOCAL_POSITION_NED, interval_us),
                             (MSG_ALTITUDE, -1), (MSG_GLOBAL_POSITION_INT, -1)):
        if sim.set_message_interval(msg_id, interval) != MAV_RESULT_ACCEPTED:
            raise ConfigError(model.source_of("controller.loop_rate_hz"), "controller.loop_rate_hz",
                              f"the simulator cannot run its control period at {rate:g} Hz "
                              f"(physics {sim_config.sim.physics_rate_hz:g} Hz)")
    dt_nominal = sim.control_period
    truth_now: dict[str, Any] = {}

    def true_rates() -> tuple[float, float, float, float]:
        return (truth_now["roll_rate"], truth_now["pitch_rate"], truth_now["yaw_rate"], truth_now["vz"])

    law = build_law(model.vehicle, c, true_rates=true_rates)
    prepare_law(law, dt_nominal)
    output = c.output
    if output == "rates":
        law.hover_thrust = float32(sim.hover_thrust)  # MPC_THR_HOVER, as PARAM_VALUE carries it
    # as Flight: the HGO law's rates output previews the scenario's command one delay ahead per axis
    preview = c.rate_loop_model.preview and output == "rates" and hasattr(law, "preview_horizons")
    env = c.envelope
    duration = scenario.duration
    omega_max = sim_config.vehicle.omega_max
    physics = sim.vehicle.physics
    autopilot = sim.autopilot
    rows: list[tuple[float, ...]] = []
    phases: list[str] = []
    truth_rows: list[dict[str, Any]] = []
    events: list[str] = []
    state = "preflight"
    t_first: float | None = None
    t0: float | None = None
    t_land: float | None = None
    t_touchdown: float | None = None
    yaw_cont: float | None = None
    last_att: tuple[float, float, float] | None = None
    last_z: float | None = None
    att_fresh_t: float | None = None
    last_rates = (0.0, 0.0, 0.0, 0.0)
    yaw0 = z0 = 0.0
    spool = c.spoolup
    t_armed = 0.0
    # the wait for liftoff after the spool-up, the runtime's own phase: no law, the collective open loop
    wait = TakeoffPhase(c.takeoff, spool.thrust) if c.takeoff.timeout > 0.0 else None
    ground: tuple[list[float], list[float]] = ([], [])   # the preflight's roll and pitch samples
    outcome, reason = "landed", "scenario flown; landed and disarmed"
    t_prev: float | None = None
    while True:
        tick = sim.sample_tick()
        # the loop time as the runtime's vehicle clock has it (the tick's whole ms), so that a phase
        # boundary t − t0 rounds the same way in process and over MAVLink
        t = tick.time_boot_ms / 1000.0
        dt = dt_nominal if t_prev is None else t - t_prev
        t_prev = t
        if t_first is None:
            t_first = t
        truth_now = tick.truth
        # -- measurement (as Flight._measurement: continuous yaw, fresh samples only)
        att_s = tick.attitude
        att = None
        body_rates = None
        if att_s is not None:
            yaw_cont = att_s.yaw if yaw_cont is None else yaw_cont + wrap_pi(att_s.yaw - wrap_pi(yaw_cont))
            last_att = (att_s.roll, att_s.pitch, yaw_cont)
            att = last_att
            body_rates = (att_s.p, att_s.q, att_s.r)
            att_fresh_t = t
        z = None
        pos = tick.position
        if tick.send_local_position and pos is not None:
            z = last_z = pos.z
        if state == "preflight" and att is not None:
            ground[0].append(att[0])
            ground[1].append(att[1])
        # -- sequence (as Flight._sequence on the vehicle clock: commands resolve within the tick)
        if state == "preflight" and t - t_first >= PREFLIGHT_TIME - 1e-9:
            if not _ok(sim.command(CMD_DO_SET_MODE, PX4_OFFBOARD)):
                outcome, reason = "refused", "vehicle refused OFFBOARD"
                break
            if not _ok(sim.command(CMD_ARM, (1.0,))):
                outcome, reason = "refused", "vehicle refused to arm"
                break
            # as Flight at the end of streaming: the HGO's ε for the angle noise measured meanwhile
            fitted, _ = fitted_to_noise(c, *ground)
            if fitted is not c and c.law == "hgo":
                events.append(f"observer: ε {c.observer.epsilon:g} -> {fitted.observer.epsilon:.3g} for the "
                              "angle noise on the ground")
                c = fitted
                hover = law.hover_thrust
                law = build_law(model.vehicle, c, true_rates=true_rates)
                prepare_law(law, dt_nominal)
                law.hover_thrust = hover
            state, t_armed = ("spoolup" if spool.duration > 0.0 else "scenario"), t
            yaw0 = last_att[2] if last_att is not None else 0.0
            z0 = last_z if last_z is not None else 0.0
            events.append(f"t={t:.3f} s: armed; flying the {'spool-up' if spool.duration > 0.0 else 'scenario'}")
        if state == "spoolup" and t - t_armed >= spool.duration - 1e-9:
            state = "takeoff" if wait is not None else "scenario"
            if wait is not None:
                wait.start(t, yaw0, z0)
            events.append(f"t={t:.3f} s: " + ("waiting for liftoff" if state == "takeoff" else "flying the scenario"))
        if state == "takeoff" and wait is not None and wait.finished(t):
            state = "scenario"
            events.append(f"t={t:.3f} s: flying the scenario")
        if state == "scenario" and t0 is None:
            t0 = t
        elif state == "scenario":
            if autopilot.mode_name != "OFFBOARD" or not autopilot.armed:
                outcome, reason = "failsafe", f"vehicle left OFFBOARD (now {autopilot.mode_name}) at t={t:.3f} s"
                break
            assert t0 is not None
            if t - t0 >= duration - 1e-9:
                if not _ok(sim.command(CMD_DO_SET_MODE, PX4_LAND)):
                    outcome, reason = "refused", "vehicle refused to land"
                    break
                state, t_land = "landing", t
                events.append(f"t={t:.3f} s: scenario done; AUTO.LAND")
        elif state == "landing":
            if sim.landed and t_touchdown is None:
                t_touchdown = t
            if not autopilot.armed:
                events.append(f"t={t:.3f} s: vehicle disarmed itself")
                break
            assert t_land is not None
            if t - t_land > LAND_TIMEOUT:
                outcome = "land_timeout"
                reason = f"vehicle did not disarm within {LAND_TIMEOUT:g} s of the land request"
                break
        # -- command
        if state in ("spoolup", "takeoff"):
            cmd = (0.0, 0.0, yaw0, z0)
        elif t0 is None:
            cmd = (0.0, 0.0, yaw_cont or 0.0, last_z or 0.0)
        else:
            ts = min(t, t_land if t_land is not None else t) - t0
            cmd = scenario.command_at(ts, yaw0, z0)
        flying = state == "scenario"
        active = flying or (state == "landing" and autopilot.armed and not sim.landed)
        law.idle_thrust = spool.thrust if state == "spoolup" else 0.0   # no law: the rotors at its thrust
        if state == "takeoff" and wait is not None:
            if z is not None:
                wait.altitude(t, z)   # seen at this tick, the scenario from the next (as the runtime)
            law.idle_thrust = wait.thrust(t)
        if flying:
            if max(abs(cmd[0]), abs(cmd[1])) > env.max_cmd_tilt + 1e-9:
                outcome, reason = "envelope", f"commanded tilt beyond the envelope at t={t:.3f} s"
                break
            if last_att is not None and max(abs(last_att[0]), abs(last_att[1])) > env.max_meas_tilt:
                tilt = math.degrees(max(abs(last_att[0]), abs(last_att[1])))
                outcome, reason = "envelope", f"measured tilt {tilt:.1f} deg beyond the envelope at t={t:.3f} s"
                sim.command(CMD_DO_SET_MODE, (1, 4, 3))  # hold, as the runtime asks
                break
        kwargs: dict[str, Any] = {}
        if preview and flying:
            assert t0 is not None
            kwargs["command_ahead"] = tuple(scenario.command_at(t - t0 + h, yaw0, z0)[i]
                                            for i, h in enumerate(law.preview_horizons))
        # as Flight: a few periods without a fresh attitude fly on the prediction, then the last
        # setpoint holds, and the HGO's delay model sees what is sent
        stale_for = t - (att_fresh_t if att_fresh_t is not None else t_first)
        hold = (flying and output == "rates" and att is None
                and stale_for > HOLD_AFTER_PERIODS * dt_nominal + 1e-9)
        if hold and hasattr(law, "set_rate_loop_model"):
            kwargs["rate_override"] = last_rates[:3]
        out = law.step(Measurement(att, z, body_rates), cmd, dt, active, **kwargs)
        # -- send (as Flight._control / _send)
        if output == "motors":
            values = tuple(out.motors.tolist()) if out.motors is not None else (0.0,) * 4
        else:
            r = out.rates.tolist() if out.rates is not None else [0.0, 0.0, 0.0]
            values = (r[0], r[1], r[2], float(out.thrust if out.thrust is not None else 0.0))
        if flying:
            if output == "rates":
                if hold:
                    values = last_rates
                last_rates = values
                sim.rate_setpoint(values[:3], values[3])
            elif att_fresh_t is not None and t - att_fresh_t <= MOTOR_STALE_LIMIT + 1e-9:
                sim.motor_setpoint(values)
        elif state in ("spoolup", "takeoff"):
            if output == "rates":
                sim.rate_setpoint(values[:3], values[3])
            else:
                sim.motor_setpoint(values)
        else:
            values = (0.0, 0.0, 0.0, 0.0)
            if output == "rates":
                sim.rate_setpoint((0.0, 0.0, 0.0), 0.0)
            else:
                sim.motor_setpoint(values)
        phase = state if state in ("preflight", "spoolup", "takeoff") else ("scenario" if flying else "land")
        est = out.estimate.tolist()
        u = out.u.tolist()
        la = last_att or (math.nan, math.nan, math.nan)
        applied = physics.omega_cmd
        if t_touchdown is None or t <= t_touchdown:  # the runtime's lockstep log ends at touchdown
            rows.append((t, *cmd, la[0], la[1], la[2], last_z if last_z is not None else math.nan, *est, *u, *values,
                         applied[0] / omega_max, applied[1] / omega_max, applied[2] / omega_max,
                         applied[3] / omega_max, *(float(bool(f)) for f in out.saturated),
                         float(att is not None), float(z is not None)))
            phases.append(phase)
            truth_rows.append(tick.truth if keep_truth else
                              {k: tick.truth[k] for k in ("t", "roll", "pitch", "yaw", "z", "roll_rate",
                                                          "pitch_rate", "yaw_rate", "vz")})
        try:
            sim.advance_period()
        except PhysicsTermination as exc:
            outcome, reason = "physics", f"simulation terminated at t={sim.t:.3f} s: {exc}"
            break
    arr = np.array(rows, dtype=float).reshape(-1, len(STEP_COLUMNS))
    steps = {name: arr[:, i] for i, name in enumerate(STEP_COLUMNS)}
    truth: dict[str, list[Any]] = {}
    if truth_rows:
        for key in truth_rows[0]:
            truth[key] = [r[key] for r in truth_rows]
    return FlightRecord(outcome=outcome, reason=reason, law=c.law, output=output, steps=steps, phase=phases,
                        truth=truth, saturation_names=tuple(law.saturation_names),  # type: ignore[arg-type]
                        estimates=law_estimates(law), hover_thrust=float(law.hover_thrust), events=events)
