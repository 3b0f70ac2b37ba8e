"""The flight: start-up, the offboard sequence, the control loop and the safety checks.

Sequence, as an offboard API user expects (MAVSDK-like): wait for the vehicle's heartbeat, ask for
the telemetry rates, read the hover thrust parameter, stream neutral setpoints, request OFFBOARD,
arm (``--arm``) or wait to be armed, fly the scenario, then ask for AUTO.LAND and wait until the
vehicle has disarmed itself. Every step's outcome is printed.

Clocks (DESIGN §3): on the vehicle clock the controller steps once per tick and answers it; a command
is sent and its acknowledgement awaited before the tick is answered, so a lockstep run is
deterministic. On the wall clock the loop runs on absolute monotonic deadlines and commands resolve in
later periods.

Safety (issue 4): samples older than their maximum age are not used (the observer predicts); the
rates output holds its last setpoint without fresh attitude, the motors output stops sending after
0.05 s; no telemetry for the link-loss timeout (wall) or no attitude for that long (loop time) stops
commanding, asks for hold and exits 3; leaving OFFBOARD exits 4 at once; the envelope aborts to hold
with 5.
"""

from __future__ import annotations

import math
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from companion.config import Config
from companion.core.angles import wrap_pi
from companion.core.controller import AttitudeController, Measurement
from companion.core.reference import ReferenceModel
from companion.runtime import (
    EXIT_ENVELOPE,
    EXIT_INTERRUPTED,
    EXIT_LINK,
    EXIT_MODE,
    EXIT_OK,
    EXIT_START,
)
from companion.runtime.flight_log import FlightLog
from companion.runtime.link import (
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_LAND,
    PX4_SUB_LOITER,
    CommandTransaction,
    LinkError,
    MavLink,
)
from companion.runtime.loop import (
    ALTITUDE_MESSAGE_IDS,
    ALTITUDE_MESSAGES,
    FixedRateScheduler,
    Inbox,
    LoopStats,
    Telemetry,
    TickSource,
)
from companion.scenario import Scenario

ATTITUDE_MSG_ID = 30
MOTOR_STALE_LIMIT = 0.05    # s without fresh attitude before motor commands stop (DESIGN §3)
HOVER_MEASURE_WINDOW = (4.0, 7.5)  # s of scenario time: the hover after the takeoff step settles
HOVER_PARAM = "MPC_THR_HOVER"
_NAN8 = [math.nan] * 8
_NAN3 = (math.nan, math.nan, math.nan)
MAX_SKIP = 12  # periods a late wall-clock step may cover with a pre-computed discretization


@dataclass
class RunSettings:
    """What `companion run` was asked to do (flags merged over the configuration).

    Times in s; ``rate_hz`` is the loop rate; ``duration`` overrides the scenario's when set.
    """

    url: str = "udpin:0.0.0.0:14540"
    output: str = "rates"
    rate_hz: float = 250.0
    clock: str = "auto"
    duration: float | None = None
    arm: bool = False
    hover_source: str = "auto"       # auto (param, else measure) | param | measure | config
    preflight_time: float = 0.5      # s of neutral setpoints before OFFBOARD is requested
    heartbeat_timeout: float = 10.0
    link_loss_timeout: float = 0.5
    land_timeout: float = 60.0       # s of loop time from the land request to disarm
    altitude_source: str = "local_position_ned"
    quiet: bool = False


@dataclass
class StepOutput:
    """What one control step decided to send."""

    kind: str                      # "rates", "motors" or "none"
    values: tuple[float, ...] = ()
    armed_flag: bool = False


@dataclass
class FlightResult:
    """Exit status and reason of a run, with the summary written beside the log."""

    code: int
    reason: str
    summary: dict[str, Any] = field(default_factory=dict)


class FlightAbort(Exception):  # noqa: N818 - a control-flow signal, not an error
    """Ends the run with an exit status and a reason."""

    def __init__(self, code: int, reason: str, hold: bool = False) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason
        self.hold = hold


class Flight:
    """One run of `companion run`.

    Parameters
    ----------
    settings : RunSettings
    cfg : Config
        The loaded configuration (``controller.output`` and ``loop_rate_hz`` already overridden).
    scenario : Scenario
    link : MavLink
        Not yet opened.
    log : FlightLog
    printer : callable
        Where progress lines go (``print`` to stderr by default in the command).
    """

    def __init__(self, settings: RunSettings, cfg: Config, scenario: Scenario, link: MavLink,
                 log: FlightLog, printer: Callable[[str], None] = print,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.s = settings
        self.cfg = cfg
        self.scenario = scenario
        self.link = link
        self.log = log
        self.printer = printer
        self.say = (lambda _msg: None) if settings.quiet else printer
        self.clock = clock
        self.ctrl = AttitudeController(cfg.vehicle, cfg.controller)
        self.ref = ReferenceModel(cfg.controller)
        self.envelope = cfg.controller.envelope
        self.period = 1.0 / settings.rate_hz
        self.tel = Telemetry(altitude_source=settings.altitude_source)
        self.inbox = Inbox(link, self.tel, clock)
        self.stats = LoopStats()
        self.vehicle_clock = False
        self.stop_requested = 0
        # sequence state
        self.state = "preflight"
        self.t_first: float | None = None
        self.wall_first: float | None = None
        self.t_touchdown: float | None = None
        self.t0: float | None = None          # scenario start (arming), vehicle s
        self.t_land: float | None = None
        self.yaw0 = 0.0
        self.z0 = 0.0
        self.tr: CommandTransaction | None = None
        self.offboard_ack_at: float | None = None
        self.arm_ack_at: float | None = None
        self.land_ack_at: float | None = None
        self.hover_from = "config"
        self.hover_samples: list[float] = []
        self.measure_hover = False
        # measurement bookkeeping
        self.yaw_cont: float | None = None
        self.last_att: tuple[float, float, float] | None = None
        self.last_z: float | None = None
        self.att_fresh_t: float | None = None   # loop time of the last fresh attitude
        self.att_fresh_wall: float | None = None
        self.last_rates: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self.last_answer: Callable[[], None] | None = None
        self.t_prev: float | None = None
        self.cmd: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.ref_started = False
        self.events: list[str] = []
        self.sat_counts = [0, 0, 0, 0]
        self.dev: dict[str, list[float]] = {k: [] for k in ("roll", "pitch", "yaw", "z")}
        self.granted_alt_interval = self.period
        self.rate_check_counts: dict[str, int] | None = None
        self.logged_landed = False
        self.loop_started = False
        self.setpoint_ms: int | None = None

    # ------------------------------------------------------------------ printing
    def note(self, text: str) -> None:
        """Print and remember one line of progress."""
        self.events.append(text)
        self.say(f"companion: {text}")

    # ------------------------------------------------------------------ start-up
    def _wait(self, done: Callable[[], bool], timeout: float) -> bool:
        """Pump the link (heartbeat, retries, receive into the inbox) until ``done()`` or timeout (wall)."""
        give_up = self.clock() + timeout
        while not done():
            now = self.clock()
            if now >= give_up:
                return False
            self.link.heartbeat(now)
            self.link.service(now)
            self.link.wait_readable(min(0.02, give_up - now))
            self.inbox.fill()
            if not (self.vehicle_clock and self.loop_started):
                # before the first tick is answered nothing is tick-bound: take it all in
                self.inbox.process_all()
            if self.stop_requested >= 2:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted twice", hold=True)
            if self.stop_requested and not self.loop_started:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted during start-up")
        return True

    def _command_blocking(self, tr: CommandTransaction) -> CommandTransaction:
        budget = self.link.command_timeout * (self.link.command_retries + 2) * 2 + 1.0
        self._wait(lambda: tr.done, budget)
        return tr

    def _measure_vehicle_clock_rate(self, span: float = 0.5) -> float:
        """Vehicle seconds per wall second over ``span`` s of wall time (1.0 when it cannot tell)."""
        self._wait(lambda: self.tel.vehicle_time is not None, 2.0)
        if self.tel.vehicle_time is None:
            return 1.0
        v0, w0 = self.tel.vehicle_time, self.tel.vehicle_time_received
        self._wait(lambda: self.clock() - w0 >= span and self.tel.vehicle_time_received > w0, 2.0 * span + 1.0)
        dw = self.tel.vehicle_time_received - w0
        return (self.tel.vehicle_time - v0) / dw if dw > 0 else 1.0

    def _warm_caches(self) -> None:
        """Discretize the observer and the reference model for 1..MAX_SKIP periods before flying.

        On the wall clock a late wake-up steps over k periods at once; a first-time discretization
        (matrix exponential, and scipy's import) inside the loop would cost tens of ms and cause the
        very overruns it is meant to absorb.
        """
        for k in range(1, MAX_SKIP + 1):
            self.ctrl.observer.prepare(k * self.period)
            self.ref.prepare(k * self.period)

    def _startup(self) -> None:
        try:
            self.link.open()
        except LinkError as exc:
            raise FlightAbort(EXIT_START, f"could not open the link: {exc}") from None
        self.note(f"listening on {self.s.url}; waiting for the vehicle's heartbeat "
                  f"(system {self.link.ids.vehicle_system_id}, component {self.link.ids.vehicle_component_id})")
        self.link.heartbeat(force=True)

        def have_heartbeat() -> bool:
            # the heartbeat may still sit in the inbox queue (vehicle clock not chosen yet)
            self.inbox.process_all()
            return self.tel.heartbeats > 0

        if not self._wait(have_heartbeat, self.s.heartbeat_timeout):
            raise FlightAbort(EXIT_START, f"no vehicle heartbeat on {self.s.url} within "
                                          f"{self.s.heartbeat_timeout:g} s")
        lockstep = self.tel.lockstep
        self.vehicle_clock = self.s.clock == "vehicle" or (self.s.clock == "auto" and lockstep)
        self.vehicle_rate = 1.0
        if self.s.clock == "auto" and not lockstep:
            # DESIGN §3: a simulator running faster or slower than real time needs the vehicle clock
            self.vehicle_rate = self._measure_vehicle_clock_rate()
            if abs(self.vehicle_rate - 1.0) > 0.1:
                self.vehicle_clock = True
        pace = "lockstep" if lockstep else ("real time" if abs(self.vehicle_rate - 1.0) <= 0.1
                                            else f"{self.vehicle_rate:.2f}x real time")
        self.note(f"vehicle found: mode {self.tel.mode_name}, {'armed' if self.tel.armed else 'disarmed'}, "
                  f"{pace}; running on the "
                  f"{'vehicle' if self.vehicle_clock else 'wall'} clock at {self.s.rate_hz:g} Hz, "
                  f"output {self.s.output}")
        interval_us = round(1e6 / self.s.rate_hz)
        alt_id = ALTITUDE_MESSAGE_IDS[self.s.altitude_source]
        for msg_id, name in ((ATTITUDE_MSG_ID, "ATTITUDE"), (alt_id, ALTITUDE_MESSAGES[self.s.altitude_source])):
            tr = self._command_blocking(self.link.set_message_interval(msg_id, interval_us))
            if not tr.accepted:
                hint = ""
                if tr.result == CommandTransaction.TIMEOUT:
                    hint = ("; the vehicle signs its frames: give the companion its --signing-key"
                            if self.tel.signed and self.link.signing_key is None
                            else "; it does not answer commands from us")
                raise FlightAbort(EXIT_START, f"vehicle refused {name} at {self.s.rate_hz:g} Hz "
                                              f"(SET_MESSAGE_INTERVAL: {tr.result_name}{hint})")
            self.note(f"{name} every {interval_us} us: {tr.result_name}"
                      + (f" after {tr.confirmation} retries" if tr.confirmation else ""))
        self.granted_alt_interval = interval_us * 1e-6
        # the altitude messages we do not use are switched off (−1): less to encode, send and parse
        for source, msg_id in ALTITUDE_MESSAGE_IDS.items():
            if source == self.s.altitude_source:
                continue
            tr = self._command_blocking(self.link.set_message_interval(msg_id, -1))
            if not tr.accepted:
                self.note(f"warning: could not switch {ALTITUDE_MESSAGES[source]} off ({tr.result_name})")
        if self.s.output == "rates" and self.s.hover_source in ("auto", "param"):
            got = False
            for _ in range(2):
                self.link.request_param(HOVER_PARAM)
                if self._wait(lambda: HOVER_PARAM in self.tel.params, 0.5):
                    got = True
                    break
            if got and 0.0 < self.tel.params[HOVER_PARAM] < 1.0:
                self.ctrl.hover_thrust = self.tel.params[HOVER_PARAM]
                self.hover_from = "param"
                self.note(f"hover thrust {self.ctrl.hover_thrust:.4f} from the vehicle's {HOVER_PARAM}")
            elif self.s.hover_source == "auto":
                self.measure_hover = True
                self.hover_from = "config (to be measured)"
                self.note(f"no {HOVER_PARAM} from the vehicle: hover thrust {self.ctrl.hover_thrust:.4f} "
                          "from the configuration, measured in the hover after takeoff")
            else:
                self.note(f"no {HOVER_PARAM} from the vehicle: hover thrust {self.ctrl.hover_thrust:.4f} "
                          "from the configuration")
        elif self.s.output == "rates" and self.s.hover_source == "measure":
            self.measure_hover = True
            self.hover_from = "config (to be measured)"
        elif self.s.output == "rates":
            self.note(f"hover thrust {self.ctrl.hover_thrust:.4f} from the configuration")

    # ------------------------------------------------------------------ measurement
    def _measurement(self, t: float, now: float) -> tuple[Measurement, bool, bool]:
        """Fresh samples for this step (None where none arrived or too old), updating staleness."""
        tel = self.tel
        att = None
        z = None
        max_att_age = 3.0 * self.period
        max_alt_age = 3.0 * self.granted_alt_interval
        if tel.attitude_new and tel.attitude is not None:
            sample = tel.attitude
            age = (t - sample.t) if self.vehicle_clock else (now - sample.received)
            roll, pitch, yaw = sample.values[:3]
            if self.yaw_cont is None:
                self.yaw_cont = yaw
            else:
                self.yaw_cont += wrap_pi(yaw - wrap_pi(self.yaw_cont))
            self.last_att = (roll, pitch, self.yaw_cont)
            if age <= max_att_age + 1e-9:
                att = self.last_att
                self.att_fresh_t = t
                self.att_fresh_wall = now
            else:
                self.stats.late_attitude += 1
        else:
            self.stats.missing_attitude += 1
        if tel.altitude_new and tel.altitude is not None:
            sample = tel.altitude
            age = (t - sample.t) if self.vehicle_clock else (now - sample.received)
            self.last_z = sample.values[0]
            if age <= max_alt_age + 1e-9:
                z = self.last_z
            else:
                self.stats.late_altitude += 1
        else:
            self.stats.missing_altitude += 1
        tel.mark_consumed()
        return Measurement(attitude=att, z=z), att is not None, z is not None

    def _attitude_stale_for(self, t: float, now: float) -> float:
        """Time since the last fresh attitude (since the first step before any), loop clock."""
        if self.vehicle_clock:
            ref = self.att_fresh_t if self.att_fresh_t is not None else self.t_first
            return 0.0 if ref is None else t - ref
        ref = self.att_fresh_wall if self.att_fresh_wall is not None else self.wall_first
        return 0.0 if ref is None else now - ref

    # ------------------------------------------------------------------ sequence
    def _heartbeat_after(self, when: float | None) -> bool:
        """True when a heartbeat newer than the event at wall time ``when`` has been processed."""
        return when is not None and self.tel.heartbeat_received > when

    def _start_scenario(self, t: float) -> None:
        self.state = "scenario"
        self.t0 = t
        if self.last_att is not None:
            self.yaw0 = self.last_att[2]
        if self.last_z is not None:
            self.z0 = self.last_z
        self.note(f"t={t:.3f} s: armed; flying the scenario ({self._duration():g} s) from "
                  f"heading {math.degrees(self.yaw0):.1f} deg, z {self.z0:.3f} m")

    def _duration(self) -> float:
        return self.s.duration if self.s.duration is not None else self.scenario.duration

    def _sequence(self, t: float) -> None:
        """Advance the flight sequence at loop time ``t``; may send commands (never waits)."""
        tel = self.tel
        link = self.link
        st = self.state
        if st == "preflight":
            if self.stop_requested:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted before takeoff")
            if self.t_first is not None and t - self.t_first >= self.s.preflight_time:
                self._check_rates(t)
                self.tr = link.set_mode_px4(PX4_MAIN_OFFBOARD, label="OFFBOARD")
                self.state = "wait_offboard"
                self.note(f"t={t:.3f} s: streaming setpoints; requesting OFFBOARD")
        elif st == "wait_offboard":
            tr = self.tr
            if tr is not None and tr.done:
                if not tr.accepted:
                    raise FlightAbort(EXIT_START, f"vehicle refused OFFBOARD ({tr.result_name})")
                self.offboard_ack_at = tr.acked_at
                self.note(f"t={t:.3f} s: OFFBOARD accepted")
                if self.stop_requested:
                    raise FlightAbort(EXIT_INTERRUPTED, "interrupted before takeoff", hold=True)
                if self.s.arm:
                    self.tr = link.arm(True)
                    self.state = "wait_arm"
                    self.note(f"t={t:.3f} s: arming")
                else:
                    self.state = "wait_armed"
                    self.note("waiting for the vehicle to be armed (use --arm to arm it from here)")
        elif st == "wait_arm":
            tr = self.tr
            if tr is not None and tr.done:
                if not tr.accepted:
                    raise FlightAbort(EXIT_START, f"vehicle refused to arm ({tr.result_name})", hold=True)
                self.arm_ack_at = tr.acked_at
                self._start_scenario(t)
        elif st == "wait_armed":
            if self.stop_requested:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted before takeoff", hold=True)
            if tel.armed and self._heartbeat_after(self.offboard_ack_at):
                self.arm_ack_at = self.tel.heartbeat_received - 1e-9
                self._start_scenario(t)
        elif st == "scenario":
            self._check_mode()
            assert self.t0 is not None
            if self.stop_requested or t - self.t0 >= self._duration() - 1e-9:
                why = "interrupted" if self.stop_requested else "scenario done"
                self.tr = link.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_LAND, label="AUTO.LAND")
                self.state = "wait_land"
                self.t_land = t
                self.note(f"t={t:.3f} s: {why}; requesting AUTO.LAND")
        elif st == "wait_land":
            tr = self.tr
            if tr is None or not tr.done:
                self._check_mode()  # still ours until the vehicle accepts the land request
            elif tr.done:
                if tr.accepted:
                    self.land_ack_at = tr.acked_at
                    self.state = "landing"
                    self.note(f"t={t:.3f} s: AUTO.LAND accepted; waiting for touchdown and disarm")
                elif tr.command != 21:
                    self.note(f"t={t:.3f} s: AUTO.LAND refused ({tr.result_name}); trying MAV_CMD_NAV_LAND")
                    self.tr = link.command(21, (), label="NAV_LAND")
                else:
                    raise FlightAbort(EXIT_START, f"vehicle refused to land ({tr.result_name})", hold=True)
        elif st == "landing":
            if tel.landed and not self.logged_landed:
                self.logged_landed = True
                self.t_touchdown = t
                self.note(f"t={t:.3f} s: touchdown")
            if not tel.armed and self._heartbeat_after(self.land_ack_at):
                self.state = "done"
                self.note(f"t={t:.3f} s: vehicle disarmed itself")
            elif self.t_land is not None and t - self.t_land > self.s.land_timeout:
                raise FlightAbort(EXIT_LINK, f"vehicle did not disarm within {self.s.land_timeout:g} s "
                                             "of the land request")

    def _check_mode(self) -> None:
        """Exit 4 at once when a heartbeat received after arming shows the vehicle left OFFBOARD."""
        tel = self.tel
        if not self._heartbeat_after(max(self.offboard_ack_at or 0.0, self.arm_ack_at or 0.0)):
            return
        if tel.main_mode != PX4_MAIN_OFFBOARD:
            raise FlightAbort(EXIT_MODE, f"vehicle left OFFBOARD (now {tel.mode_name}): "
                                         "pilot takeover or its own failsafe; stopped commanding")
        if not tel.armed:
            raise FlightAbort(EXIT_MODE, "vehicle disarmed in flight; stopped commanding")

    def _check_rates(self, t: float) -> None:
        """Warn when the telemetry came slower than asked over the preflight."""
        assert self.t_first is not None
        span = t - self.t_first
        if span <= 0 or self.rate_check_counts is None:
            return
        for name in ("ATTITUDE", ALTITUDE_MESSAGES[self.s.altitude_source]):
            got = (self.tel.message_counts.get(name, 0) - self.rate_check_counts.get(name, 0)) / span
            if got < 0.8 * self.s.rate_hz:
                self.note(f"warning: {name} arrives at {got:.1f} Hz, asked for {self.s.rate_hz:g} Hz")

    # ------------------------------------------------------------------ control step
    def _command(self, t: float) -> tuple[float, float, float, float]:
        if self.t0 is None:
            return (0.0, 0.0, self.yaw_cont or 0.0, self.last_z or 0.0)
        if self.state in ("scenario", "wait_land", "landing", "done"):
            ts = min(t, (self.t_land if self.t_land is not None else t)) - self.t0
            return self.scenario.command_at(ts, self.yaw0, self.z0)
        return self.cmd

    def _control(self, t: float, dt: float, now: float) -> StepOutput:
        meas, att_fresh, z_fresh = self._measurement(t, now)
        flying = self.state in ("scenario", "wait_land")
        airborne_est = self.state == "landing" and self.tel.armed and not self.tel.landed
        active = flying or airborne_est
        cmd = self._command(t)
        self.cmd = cmd
        if flying:
            tilt_cmd = max(abs(cmd[0]), abs(cmd[1]))
            if tilt_cmd > self.envelope.max_cmd_tilt + 1e-9:
                raise FlightAbort(EXIT_ENVELOPE, f"commanded tilt {math.degrees(tilt_cmd):.1f} deg beyond "
                                                 f"the envelope ({math.degrees(self.envelope.max_cmd_tilt):.1f} deg)",
                                  hold=True)
            if self.last_att is not None:
                tilt = max(abs(self.last_att[0]), abs(self.last_att[1]))
                if tilt > self.envelope.max_meas_tilt:
                    raise FlightAbort(EXIT_ENVELOPE, f"measured tilt {math.degrees(tilt):.1f} deg beyond the "
                                                     f"envelope ({math.degrees(self.envelope.max_meas_tilt):.1f} deg)",
                                      hold=True)
        out = self.ctrl.step(meas, cmd, dt, active)
        est = out.estimate
        # reference model (companion's view): started from the estimate at the first scenario row
        if flying and not self.ref_started:
            self.ref.reset(np.array(est, dtype=float))
            self.ref_started = True
        ref_x = self.ref.x.tolist() if self.ref_started else _NAN8
        if self.ref_started and self.state in ("scenario", "wait_land", "landing"):
            self.ref.step(cmd, dt)
        # what to send
        if self.s.output == "motors":
            values = tuple(out.motors.tolist()) if out.motors is not None else (0.0,) * 4
        else:
            rates = out.rates.tolist() if out.rates is not None else [0.0, 0.0, 0.0]
            values = (rates[0], rates[1], rates[2], float(out.thrust if out.thrust is not None else 0.0))
        stale = self._attitude_stale_for(t, now)
        if flying:
            if self.s.output == "rates":
                if not att_fresh and self.state == "scenario":
                    values = self.last_rates  # hold the last rate setpoint without fresh attitude
                self.last_rates = values
                send = StepOutput("rates", values)
            else:
                send = StepOutput("motors", values, armed_flag=True) if stale <= MOTOR_STALE_LIMIT + 1e-9 \
                    else StepOutput("none", values)
            if any(out.saturated):
                for i, flag in enumerate(out.saturated):
                    self.sat_counts[i] += int(bool(flag))
            if self.state == "scenario" and self.measure_hover and self.t0 is not None:
                self._measure_hover(t - self.t0, values, est)
        else:
            values = (0.0, 0.0, 0.0, 0.0)
            send = StepOutput(self.s.output if self.vehicle_clock or self.state in ("preflight", "wait_offboard",
                                                                                     "wait_arm", "wait_armed")
                              else "none", values)
        phase = "preflight" if self.t0 is None or self.state in ("preflight", "wait_offboard", "wait_arm",
                                                                 "wait_armed") \
            else ("scenario" if self.state == "scenario" else "land")
        if phase == "scenario" and self.last_att is not None and self.last_z is not None and self.ref_started:
            if att_fresh:
                self.dev["roll"].append(self.last_att[0] - ref_x[0])
                self.dev["pitch"].append(self.last_att[1] - ref_x[2])
                self.dev["yaw"].append(wrap_pi(self.last_att[2] - ref_x[4]))
            if z_fresh:
                self.dev["z"].append(self.last_z - ref_x[6])
        if self.log.flight is not None:
            la = self.last_att or _NAN3
            self._row = (t, phase,
                         [*cmd, la[0], la[1], la[2], self.last_z if self.last_z is not None else math.nan,
                          *est.tolist(), ref_x[0], ref_x[2], ref_x[4], ref_x[6], *out.u.tolist(), *values],
                         (att_fresh, z_fresh, *out.saturated, send.kind != "none", self.tel.landed))
        return send

    def _measure_hover(self, ts: float, values: tuple[float, ...], est: Any) -> None:
        lo, hi = HOVER_MEASURE_WINDOW
        if lo <= ts < hi and abs(float(est[7])) < 0.1:
            self.hover_samples.append(values[3])
        elif ts >= hi:
            self.measure_hover = False
            if len(self.hover_samples) >= 50:
                old = self.ctrl.hover_thrust
                self.ctrl.hover_thrust = float(np.mean(self.hover_samples))
                self.hover_from = "measured"
                self.note(f"hover thrust measured in the hover: {self.ctrl.hover_thrust:.4f} (was {old:.4f})")
            else:
                self.note("hover thrust not measured (the hover was not steady); keeping "
                          f"{self.ctrl.hover_thrust:.4f}")

    # ------------------------------------------------------------------ sending
    def _send(self, out: StepOutput, t: float, tick_ms: int | None) -> None:
        link = self.link
        if out.kind == "none":
            self.last_answer = None
            return
        # On the wall clock a setpoint carries the vehicle time of the attitude it was computed from.
        if tick_ms is None and self.setpoint_ms is not None:
            tick_ms = self.setpoint_ms
        if out.kind == "rates":
            ms = tick_ms if tick_ms is not None else round(t * 1000)
            v = out.values

            def answer() -> None:
                link.send_rates(ms, (v[0], v[1], v[2]), v[3])
        else:
            usec = tick_ms * 1000 if tick_ms is not None else round(t * 1e6)  # µs
            v = out.values
            armed = out.armed_flag
            lockstep = self.vehicle_clock

            def answer() -> None:
                link.send_motors(usec, v, armed, lockstep)
        answer()
        self.last_answer = answer

    # ------------------------------------------------------------------ the loop
    def _one_step(self, t: float, dt: float, now: float, tick_ms: int | None) -> None:
        if self.t_first is None:
            self.t_first = t
            self.wall_first = now
            self.loop_started = True
            self.rate_check_counts = dict(self.tel.message_counts)
        self.link.heartbeat(now)
        self.link.service(now)
        self._sequence(t)
        if self.vehicle_clock:
            # commands are acknowledged before the tick is answered (deterministic lockstep)
            while self.link.pending:
                before = self.state
                self._wait(lambda: not self.link.pending, self.link.command_timeout
                           * (self.link.command_retries + 2) * 2 + 1.0)
                self._sequence(t)
                if self.state == before and self.link.pending:
                    break
        out = self._control(t, dt, now)
        self._send(out, t, tick_ms)
        # On the vehicle clock the log ends at touchdown: the disarm is seen in a wall-clock heartbeat,
        # and rows up to it would make two lockstep runs differ.
        if self.log.flight is not None and not (self.vehicle_clock and self.t_touchdown is not None
                                                and t > self.t_touchdown):
            self.log.row_fast(*self._row)
        if self.state == "done":
            raise FlightAbort(EXIT_INTERRUPTED if self.stop_requested else EXIT_OK,
                              "interrupted; landed and disarmed" if self.stop_requested
                              else "scenario flown; landed and disarmed")

    def _loop_vehicle(self) -> None:
        ticks = TickSource(self.inbox, self.clock)
        ticks.catch_up = not self.tel.lockstep
        self.ticks = ticks
        t_prev: float | None = None
        last_start: float | None = None
        while True:
            tick, dup = ticks.next_tick(self.s.link_loss_timeout, self._service)
            now = self.clock()
            if tick is None:
                raise FlightAbort(EXIT_LINK, f"link lost: no tick from the vehicle for "
                                             f"{self.s.link_loss_timeout:g} s (wall)", hold=True)
            if dup:
                self.stats.duplicate_ticks += 1
                if self.last_answer is not None:
                    self.last_answer()
                continue
            t = tick / 1000.0
            dt = self.period if t_prev is None else t - t_prev
            if dt <= 0:
                continue
            t_prev = t
            start = self.clock()
            self._one_step(t, dt, now, tick)
            end = self.clock()
            self.stats.steps += 1
            self.stats.compute.append(end - start)
            if last_start is not None:
                self.stats.periods.append(start - last_start)
            last_start = start
            self.log.timing_row([t, self.stats.steps, math.nan, math.nan if len(self.stats.periods) == 0
                                 else self.stats.periods[-1] * 1e6, (end - start) * 1e6, 1,
                                 self._age_ms(t, "att"), self._age_ms(t, "z")])
            self._check_stale_after_step(t, now)

    def _age_ms(self, t: float, which: str) -> float:
        sample = self.tel.attitude if which == "att" else self.tel.altitude
        if sample is None:
            return math.nan
        return (t - sample.t) * 1e3

    def _check_stale_after_step(self, t: float, now: float) -> None:
        if self._attitude_stale_for(t, now) > self.s.link_loss_timeout:
            raise FlightAbort(EXIT_LINK, f"stale data: no fresh attitude for {self.s.link_loss_timeout:g} s",
                              hold=True)

    def _service(self) -> None:
        now = self.clock()
        self.link.heartbeat(now)
        self.link.service(now)
        if self.stop_requested >= 2:
            raise FlightAbort(EXIT_INTERRUPTED, "interrupted twice", hold=True)

    def _loop_wall(self) -> None:
        sched = FixedRateScheduler(self.period, self.clock)
        last_start: float | None = None
        t_fallback0 = self.clock()

        def fresh() -> bool:
            # the period's attitude is in (the phase lock puts the deadline just after it)
            return self.tel.attitude_new or self.inbox.has("ATTITUDE") or not self.loop_started
        while True:
            lateness, periods = sched.wait(self.inbox, self.stats, fresh=fresh, grace=0.25 * self.period)
            self.inbox.process_all()
            now = self.clock()
            last_rx = self.link.last_rx
            if last_rx is not None and now - last_rx > self.s.link_loss_timeout:
                raise FlightAbort(EXIT_LINK, f"link lost: no telemetry from the vehicle for "
                                             f"{self.s.link_loss_timeout:g} s", hold=True)
            att = self.tel.attitude
            if self.tel.attitude_new and att is not None:
                sched.align(att.received)
                self.setpoint_ms = round(att.t * 1000)
            vt = self.tel.vehicle_time_now(now)
            t = vt if vt is not None else now - t_fallback0
            if self.t_prev is not None and t <= self.t_prev:
                t = self.t_prev + 1e-6
            dt = periods * self.period
            self.t_prev = t
            start = now
            self._one_step(t, dt, now, None)
            end = self.clock()
            self.stats.steps += 1
            self.stats.compute.append(end - start)
            self.stats.jitter.append(lateness)
            if last_start is not None:
                self.stats.periods.append(start - last_start)
            last_start = start
            self.log.timing_row([t, self.stats.steps, lateness * 1e6,
                                 math.nan if len(self.stats.periods) == 0 else self.stats.periods[-1] * 1e6,
                                 (end - start) * 1e6, periods,
                                 (now - self.tel.attitude.received) * 1e3 if self.tel.attitude else math.nan,
                                 (now - self.tel.altitude.received) * 1e3 if self.tel.altitude else math.nan])
            self._check_stale_after_step(t, now)

    # ------------------------------------------------------------------ run
    def _hold(self, wait: bool) -> None:
        """Ask the vehicle for hold (AUTO.LOITER); wait for the answer only when the link is alive."""
        if self.link.conn is None:
            return
        self.link.abandon_commands()
        tr = self.link.set_mode_px4(PX4_MAIN_AUTO, PX4_SUB_LOITER, label="AUTO.LOITER")
        if wait:
            try:
                self._wait(lambda: tr.done, self.link.command_timeout * (self.link.command_retries + 1) + 0.5)
            except FlightAbort:
                pass
        self.note(f"hold (AUTO.LOITER) requested: {tr.result_name}")

    def request_stop(self, signum: int, _frame: Any = None) -> None:
        """Signal handler: the first SIGINT/SIGTERM lands the vehicle, the second holds and exits."""
        self.stop_requested += 1
        name = signal.Signals(signum).name
        airborne = self.state not in ("preflight", "wait_offboard", "wait_arm", "wait_armed")
        self.say(f"companion: {name} received"
                 + ("; landing (again to hold and exit at once)" if self.stop_requested == 1 and airborne
                    else "; stopping" if self.stop_requested == 1 else ""))

    def run(self) -> FlightResult:
        """Fly; always closes the link and the logs and writes the summary."""
        code, reason = EXIT_OK, ""
        try:
            self._startup()
            if self.vehicle_clock:
                if not self.tel.lockstep:
                    self._warm_caches()  # catching up steps over several ticks at once
                self._loop_vehicle()
            else:
                self._warm_caches()  # in lockstep every step is one tick: nothing to warm
                self._loop_wall()
        except FlightAbort as stop:
            code, reason = stop.code, stop.reason
            if stop.hold and self.t_first is not None and (self.tel.armed or self.state != "preflight"):
                link_alive = code != EXIT_LINK
                self._hold(wait=link_alive)
        except KeyboardInterrupt:
            code, reason = EXIT_INTERRUPTED, "interrupted"
            self._hold(wait=False)
        finally:
            summary = self.summary(code, reason)
            self.log.write_summary(summary)
            self.log.close()
            self.link.close()
        if code == EXIT_OK:
            self.note(f"done ({code}): {reason}")
        else:
            # a failure is always said, --quiet or not
            self.events.append(f"exit ({code}): {reason}")
            self.printer(f"companion run: exit {code}: {reason}")
        return FlightResult(code, reason, summary)

    def summary(self, code: int, reason: str) -> dict[str, Any]:
        """The summary (DESIGN §3a): the companion's own view of the flight."""
        channels: dict[str, Any] = {}
        names = self.ctrl.saturation_names
        for ch, values in self.dev.items():
            a = np.asarray(values, dtype=float)
            channels[ch] = {
                "max_meas_deviation": float(np.max(np.abs(a))) if a.size else None,
                "rms_meas_deviation": float(np.sqrt(np.mean(a * a))) if a.size else None,
                "samples": int(a.size),
            }
        loop = self.stats.summary()
        loop["clock"] = "vehicle" if self.vehicle_clock else "wall"
        ticks = getattr(self, "ticks", None)
        loop["ticks_caught_up"] = ticks.caught_up if ticks is not None else 0
        loop["rate_hz"] = self.s.rate_hz
        return {
            "exit_code": code,
            "exit_reason": reason,
            "output": self.s.output,
            "clock": "vehicle" if self.vehicle_clock else "wall",
            "channels": channels,
            "saturation_counts": {n: int(c) for n, c in zip(names, self.sat_counts, strict=True)},
            "loop": loop,
            "link": self.link.counters.as_dict(),
            "hover_thrust": float(self.ctrl.hover_thrust),
            "hover_thrust_source": self.hover_from,
            "scenario": {"source": self.scenario.source, "duration": self._duration(),
                         "start_t": self.t0, "land_t": self.t_land},
            "statustext": [f"{'' if t is None else f'{t:.3f} s '}{text}" for t, _sev, text in self.tel.statustext],
            "events": self.events,
        }
