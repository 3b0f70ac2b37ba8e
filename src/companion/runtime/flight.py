"""One run of `companion run`: start-up, then the loop on the chosen clock, then the hand-back.

The pieces, each in its own module: :mod:`~companion.runtime.startup` (the checked start-up steps),
:mod:`~companion.runtime.sequence` (the offboard sequence, through the autopilot dialect of
:mod:`~companion.runtime.autopilots`), :mod:`~companion.runtime.vehicle_clock` and
:mod:`~companion.runtime.wall_clock` (the two loop drivers), :mod:`~companion.runtime.measurements`
(samples to the controller's Measurement), :mod:`~companion.runtime.safety` (the checks that end a
flight) and :mod:`~companion.runtime.summary`. This module holds what they share: the control step
(the configured law's ``step()``, the only control step: the HGO's by default), the setpoint sent, the log row.

Safety (issue 4): samples older than their maximum age are not used (the observer predicts); the
rates output flies on the prediction for up to three periods without fresh attitude and then holds
its last setpoint, the motors output stops sending after 0.05 s; no telemetry for the link-loss
timeout (wall) or no attitude for that long (loop time) stops commanding, asks for hold and exits 3;
leaving the control mode exits 4 at once; the envelope aborts to hold with 5.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from companion.config import Config
from companion.core.angles import wrap_pi
from companion.core.controller import YAW_HISTORY
from companion.core.laws import ControlLaw, build_runtime_law, prepare_law
from companion.core.observer_noise import fitted_to_noise
from companion.core.reference import ReferenceModel
from companion.runtime import EXIT_INTERRUPTED, EXIT_LINK, EXIT_LOG, EXIT_MODE, EXIT_OK, EXIT_START
from companion.runtime.autopilots import AutopilotDialect
from companion.runtime.flight_log import FlightLog
from companion.runtime.frames import VehicleEvent
from companion.runtime.identify import IdentifyPhase, doublet_config
from companion.runtime.link import MavLink
from companion.runtime.loop import LoopStats, TickSource
from companion.runtime.measurements import MeasurementTracker
from companion.runtime.outcome import FlightAbort, FlightResult, RunSettings
from companion.runtime.phases import FlightPhase, ScenarioPhase, SpoolUpPhase, TakeoffPhase
from companion.runtime.safety import (
    SampleRateWatch,
    SetpointOwnerWatch,
    check_attitude_fresh,
    check_envelope,
    check_link_alive,
    check_not_restarted,
)
from companion.runtime.sequence import AIRBORNE, DONE, LANDING, PREFLIGHT, FlightSequence
from companion.runtime.session import Session
from companion.runtime.startup import (
    ATTITUDE_MSG_ID,
    SET_PARAMS_HINT,
    WARN,
    Check,
    await_heartbeat,
    check_motor_setpoints,
    check_params,
    check_signing,
    choose_clock,
    hover_thrust,
    identify_autopilot,
    open_link,
    read_params,
    request_streams,
    sample_rate_check,
    serial_budget_warnings,
)
from companion.runtime.summary import build_summary
from companion.runtime.telemetry import ALTITUDE_MESSAGES, Telemetry
from companion.runtime.timing import FIXED, SAMPLE, Delivery, TimingChoice, choose_timing, delivery_from_arrivals
from companion.runtime.vehicle_clock import run_vehicle_clock
from companion.runtime.wall_clock import run_wall_clock
from companion.scenario import Scenario

__all__ = ["Flight", "FlightAbort", "FlightResult", "RunSettings"]

ODOMETRY_MSG_ID = 331       # its reset_counter signals the estimator's resets (DESIGN §3, §5b)
MOTOR_STALE_LIMIT = 0.05    # s without fresh attitude before motor commands stop (DESIGN §3)
FIT_WAIT = 30.0             # s (wall) the vehicle clock waits for the identification's fit at most
# s (wall) between the requests that keep a lockstep simulator waiting while the fit runs: sim-bridge
# falls back to real-time pacing after autopilot.lockstep_fallback_timeout (0.5 s) without an answer
# unless a command is handled meanwhile (docs/simulator.md, "Ticks and lockstep")
FIT_KEEPALIVE = 0.2
MAV_CMD_REQUEST_MESSAGE = 512
MSG_EXTENDED_SYS_STATE = 245
# rates output: periods without a fresh attitude flown on the observer's prediction before the last
# setpoint is held (the maximum age of a sample; measured: benchmarks/timing_comparison.py, lockstep)
HOLD_AFTER_PERIODS = 3.0
HOVER_MEASURE_WINDOW = (4.0, 7.5)  # s of scenario time: the hover after the takeoff step settles
_NAN8 = [math.nan] * 8
#: EXTENDED_SYS_STATE.landed_state (MAV_LANDED_STATE) in words
LANDED_STATE_WORDS = {1: "on the ground", 2: "in the air", 3: "taking off", 4: "landing"}
_NAN3 = (math.nan, math.nan, math.nan)
MAX_SKIP = 12  # periods a late wall-clock step may cover with a pre-computed discretization
DELIVERY_SPAN = 1.0  # s of wall time over which start-up measures ATTITUDE's delivery (wall clock)
SECOND_REQUEST_GAP = 0.5  # s (wall): a stop signal sooner after the one before is the same request


def _entries_since(times: Sequence[float | None], since: float) -> int:
    """How many of the latest ``times`` (vehicle s, in order; None where none) are from the first one at
    or after ``since`` on: the entries that carry a heading reset shown from ``since``. ATTITUDE's
    time_boot_ms is truncated to the ms, so a sample up to 1 ms before ``since`` may be at it."""
    for k, ts in enumerate(times):
        if ts is not None and ts >= since - 1e-3:
            return len(times) - k
    return 0


class StepOutput(NamedTuple):
    """What one control step decided to send."""

    kind: str                      # "rates", "motors" or "none"
    values: tuple[float, ...] = ()
    armed_flag: bool = False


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
    clock : callable
        Monotonic wall clock, s.
    before_scenario : list of FlightPhase
        Airborne phases flown after arming and before the scenario (none by default).
    law : ControlLaw, optional
        The control law (``controller.law``); built from ``cfg`` when not given.
    fly_scenario : bool
        False: only the ``before_scenario`` phases are flown, then the landing (`companion identify`).
    """

    def __init__(self, settings: RunSettings, cfg: Config, scenario: Scenario, link: MavLink,
                 log: FlightLog, printer: Callable[[str], None] = print,
                 clock: Callable[[], float] = time.monotonic,
                 before_scenario: list[FlightPhase] | None = None, law: ControlLaw | None = None,
                 fly_scenario: bool = True) -> None:
        self.s = settings
        self.cfg = cfg
        self.scenario = scenario
        self.log = log
        self.printer = printer
        self.say = (lambda _msg: None) if settings.quiet else printer
        self.clock = clock
        spool = cfg.controller.spoolup
        #: the spool-up after arming (controller.spoolup), when configured; its length may come from the
        #: vehicle at start-up (spoolup_from says where it came from)
        self.spoolup = SpoolUpPhase(spool.duration, spool.thrust) if spool.duration > 0.0 else None
        self.spoolup_from = "config"
        #: the wait for liftoff after it (controller.takeoff), unless its timeout is 0
        takeoff = cfg.controller.takeoff
        self.takeoff = TakeoffPhase(takeoff, spool.thrust) if takeoff.timeout > 0.0 else None
        self.liftoff_t: float | None = None     # loop time the liftoff was seen
        #: the heading resets followed (:mod:`companion.core.heading_reset`): their sum (rad), logged
        self.heading_shift = 0.0
        # the ATTITUDE sample time (vehicle s) each recent control step took, None without one
        self._att_taken: deque[float | None] = deque(maxlen=YAW_HISTORY)
        phases: list[FlightPhase] = [*([self.spoolup] if self.spoolup is not None else []),
                                     *([self.takeoff] if self.takeoff is not None else []), *(before_scenario or [])]
        #: the in-flight identification of the rate loop (issue 7), when one is flown before the scenario
        self.identify: IdentifyPhase | None = next((p for p in phases if isinstance(p, IdentifyPhase)), None)
        if self.identify is not None:
            self.identify.on_result = self._identified
        # with an identification the doublets are flown without disturbance rejection (doublet_config);
        # a law given is built so by the caller
        self.ctrl = law if law is not None else build_runtime_law(
            doublet_config(cfg) if self.identify is not None else cfg)
        #: roll and pitch of the samples streamed in the preflight (the ground noise for the observer's ε),
        #: None once it is measured
        self.ground_angles: tuple[list[float], list[float]] | None = ([], [])
        #: the observer's ε flown and the angle noise measured on the ground (rad), for the summary
        self.observer_noise: dict[str, float | None] = {"epsilon": cfg.controller.observer.epsilon,
                                                        "attitude_noise": None}
        self.identification: dict[str, Any] | None = None   # the summary's, once the fit is in
        # the scenario is known ahead: the rates output's HGO law may take each axis's command one delay
        # ahead (the comparison laws take the command as it is)
        self.preview = (cfg.controller.rate_loop_model.preview and cfg.controller.output == "rates"
                        and hasattr(self.ctrl, "preview_horizons"))
        self.ref = ReferenceModel(cfg.controller)
        self.envelope = cfg.controller.envelope
        self.period = 1.0 / settings.rate_hz
        self.session = Session(link, Telemetry(altitude_source=settings.altitude_source), clock)
        self.stats = LoopStats()
        self.meas = MeasurementTracker(self.period, self.period, vehicle_clock=False)
        self.duration = settings.duration if settings.duration is not None else scenario.duration
        self.scenario_phase = ScenarioPhase(scenario, self.duration)
        self.fly_scenario = fly_scenario
        self.command = "companion run" if fly_scenario else "companion identify"   # for the lines printed
        self.phases: list[FlightPhase] = [*phases, *([self.scenario_phase] if fly_scenario else [])]
        self.vehicle_clock = False
        self.dialect: AutopilotDialect | None = None
        self.seq: FlightSequence | None = None
        self.ticks: TickSource | None = None
        self.events: list[str] = []
        self.hover_from = "config"
        self.hover_samples: list[float] = []
        self.measure_hover = False
        self.sat_counts = [0, 0, 0, 0]
        self.dev: dict[str, list[float]] = {k: [] for k in ("roll", "pitch", "yaw", "z")}
        # the vehicle times of the samples of dev["yaw"]'s latest entries (a heading reset known late
        # takes its step out of those that carry it)
        self._dev_yaw_t: deque[float] = deque(maxlen=YAW_HISTORY)
        self.rate_check_counts: dict[str, int] | None = None
        self.ref_started = False
        self.last_rates: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)
        self.last_answer: Callable[[], None] | None = None
        self.setpoint_ms: int | None = None   # wall clock: vehicle time of the attitude a setpoint is from
        self._row: tuple[Any, ...] | None = None
        self.vehicle_events: list[str] = []
        link.on_notice = self.note
        link.on_event = self._on_event
        log.on_error = self._log_failed
        link.on_tlog_error = log.report_error
        self.rate_watch = SampleRateWatch(settings.rate_hz, settings.min_sample_rate)
        self._stop_requested_at = -math.inf   # wall time of the stop request counted last, s
        #: the rate setpoints sent, against the vehicle's echo of what it flies (another source: exit 4)
        self.owner_watch = SetpointOwnerWatch()
        self.t_last_step: float | None = None
        self.altitude_source = settings.altitude_source   # resolved at start-up when "auto"
        # the wall-clock loop's timing (timing.py), chosen at start-up from the delivery measured
        self.timing = TimingChoice(FIXED, "not chosen yet", 3.0 * self.period)
        self.delivery: Delivery | None = None
        self.streamed_rate: float | None = None   # vehicle clock: ATTITUDE Hz while the preflight streamed
        # timing sample: loop time − the samples' vehicle time (s), grown when prediction steps ran past
        # a sample that came later (wall_clock.py), and how often that happened
        self.time_offset = 0.0
        self.time_rebases = 0

    @property
    def link(self) -> MavLink:
        return self.session.link

    @property
    def tel(self) -> Telemetry:
        return self.session.tel

    # ------------------------------------------------------------------ printing
    def note(self, text: str) -> None:
        """Print and remember one line of progress."""
        self.events.append(text)
        self.say(f"companion: {text}")

    def _log_failed(self, text: str) -> None:
        """A log file could not be written: said once (even --quiet), the flight goes on."""
        self.events.append(f"warning: {text}")
        self.printer(f"{self.command}: warning: {text}")

    def _on_event(self, event: VehicleEvent) -> None:
        """An EVENT (#410) from the vehicle: said when the dialect names it, always listed in the summary."""
        text = self.dialect.event_text(event.event_id) if self.dialect is not None else None
        line = f"{event.time_boot_ms / 1000:.3f} s {text or f'event 0x{event.event_id:08x}'}"
        if len(self.vehicle_events) < 200:
            self.vehicle_events.append(line)
        if text is not None:
            self.note(f"vehicle event at {line}")

    def _require(self, check: Check, say_pass: bool = True) -> None:
        """Say a start-up step's line; a FAIL ends the run with its exit status."""
        if check.failed:
            raise FlightAbort(check.code, check.detail)
        if check.status == WARN:
            self.note(f"warning: {check.detail}")
        elif say_pass:
            self.note(check.detail)

    # ------------------------------------------------------------------ start-up
    def prepare(self, dialect: AutopilotDialect, vehicle_clock: bool) -> None:
        """Fix the dialect and the clock: the sequence can be built (start-up, or a benchmark)."""
        self.dialect = dialect
        self.session.tel.dialect = dialect
        self.vehicle_clock = vehicle_clock
        self.meas.vehicle_clock = vehicle_clock
        self.seq = FlightSequence(self.session, dialect, self.s, self.phases, self.meas, self.note,
                                  on_streaming_done=self._streaming_done)

    def _wait_for_fit(self, done: Callable[[], bool]) -> None:
        """Vehicle clock: wait (pumping the link) for the identification's fit before this tick is answered.

        A lockstep simulator waits for the answer only so long (sim-bridge: 0.5 s wall, then real-time
        pacing: the vehicle would fly on, unanswered, and a loaded machine's fit takes longer), but
        restarts that wait whenever it handles a command, as for a companion waiting for an
        acknowledgement. So every FIT_KEEPALIVE s of the wait the companion asks for EXTENDED_SYS_STATE
        (MAV_CMD_REQUEST_MESSAGE: harmless on PX4 and ArduPilot, answered and acknowledged).
        """
        link = self.session.link
        next_at = self.session.clock()

        def fitted() -> bool:
            nonlocal next_at
            if done():
                return True
            now = self.session.clock()
            if now >= next_at:
                link.command(MAV_CMD_REQUEST_MESSAGE, (MSG_EXTENDED_SYS_STATE,),
                             label="REQUEST_MESSAGE EXTENDED_SYS_STATE (waiting for the fit)")
                next_at = now + FIT_KEEPALIVE
            return False

        self.session.wait(fitted, FIT_WAIT)

    def _identified(self, result: Any) -> None:
        """The identification's fit is in: say it, fly on with its model, keep it for the summary."""
        from companion.core.identification import AXES, fit_report, rate_loop_model_yaml

        old = self.ctrl
        if isinstance(result, BaseException):
            self.note(f"identification: the fit failed ({type(result).__name__}: {result}); flying on with the "
                      "configured rate-loop model")
            self.identification = {"error": f"{type(result).__name__}: {result}", "model": None}
            # rare: the configured controller is discretized here, in the loop (one long step)
            ctrl = build_runtime_law(self.cfg)
            for dt in self._step_lengths():
                prepare_law(ctrl, dt)
        else:
            fit, ctrl = result
            for line in fit_report(fit):
                self.note(f"identification: {line}")
        # the new controller (built and discretized in the worker) continues from this one's state: the
        # estimate, the setpoints held in the delay model; its disturbance estimate starts at zero
        ctrl.continue_from(old)
        self.ctrl = ctrl
        if isinstance(result, BaseException):
            return
        from companion.core.identification import model_words

        words = ", ".join(f"{a} {model_words(m)}" for a, m in zip(AXES, fit.models, strict=True))
        going_on = "flying on with" if self.fly_scenario else "landing;"
        if all(fit.accepted):
            self.note(f"identification: {going_on} the identified model: {words}")
        elif any(fit.accepted):
            self.note(f"identification: {going_on} the model {words} (the configured values where the fit "
                      "was refused)")
        else:
            self.note(f"identification: every fit refused; {going_on} the configured model: {words}")
        snippet = rate_loop_model_yaml(fit, self.cfg.controller)
        written = self._write_snippet(snippet)
        self.identification = {**fit.as_dict(), "snippet": snippet, "snippet_file": written}

    def _write_snippet(self, snippet: str) -> str | None:
        """Write the controller.rate_loop_model snippet beside the flight log (FLIGHT.rate_loop_model.yaml)."""
        path = self.s.snippet_path
        if path is None:
            return None
        try:
            Path(path).write_text(snippet, encoding="utf-8")
        except OSError as exc:
            self._log_failed(f"cannot write {path}: {exc.strerror or exc}")
            return None
        self.note(f"identification: the model as a configuration snippet in {path}")
        return str(path)

    def _warm_caches(self) -> None:
        """Discretize the observer and the reference model for 1..MAX_SKIP periods before flying.

        On the wall clock a late wake-up steps over k periods at once; a first-time discretization
        (matrix exponential, and scipy's import) inside the loop would cost tens of ms and cause the
        very overruns it is meant to absorb.
        """
        for dt in self._step_lengths():
            prepare_law(self.ctrl, dt)
            self.ref.prepare(dt)

    def _step_lengths(self) -> list[float]:
        """The step lengths (s) the loop may take: 1..MAX_SKIP periods, or any whole ms per sample."""
        if not self.vehicle_clock and self.timing.mode == SAMPLE:
            # one step per sample: dt is any whole number of ms up to MAX_SKIP periods (time_boot_ms)
            return [k * 1e-3 for k in range(1, round(MAX_SKIP * self.period * 1e3) + 1)]
        if self.vehicle_clock and self.tel.lockstep:
            return [self.period]
        return [k * self.period for k in range(1, MAX_SKIP + 1)]

    def _startup(self) -> None:
        s = self.s
        session = self.session
        self._require(open_link(session, s.url))
        self._require(await_heartbeat(session, s.url, s.heartbeat_timeout), say_pass=False)
        check, dialect = identify_autopilot(session, s.autopilot)
        self._require(check, say_pass=False)
        assert dialect is not None
        personality = self.cfg.autopilot.personality
        if personality != dialect.name:
            self.note(f"the configuration's autopilot.personality is {personality}; flying {dialect.title}'s "
                      f"flow ({'the heartbeat' if s.autopilot == 'auto' else '--autopilot'} decides)")
        choice = choose_clock(session, s.clock)
        self.prepare(dialect, choice.vehicle_clock)
        tel = self.tel
        if tel.armed and not s.take_over:
            raise FlightAbort(EXIT_START, self._already_armed_text())
        self.note(f"vehicle found: {dialect.title}, mode {tel.mode_name}, "
                  f"{'armed' if tel.armed else 'disarmed'}, {choice.pace_text}; running on the "
                  f"{'vehicle' if self.vehicle_clock else 'wall'} clock at {s.rate_hz:g} Hz, output {s.output}")
        signing = check_signing(session)
        if signing.failed:  # nothing else would be answered
            self._require(signing)
        if s.output == "motors":
            self._require(check_motor_setpoints(session, dialect), say_pass=False)
        granted_at = session.clock()
        checks, chosen = request_streams(session, dialect, s.rate_hz, s.altitude_source)
        for check in checks:
            self._require(check)
        assert chosen is not None
        self.altitude_source = chosen
        for text in serial_budget_warnings(session, s.rate_hz, s.output, chosen, dialect.heading_reset_rate_hz or 0.0):
            self.events.append(f"warning: {text}")
            self.printer(f"{self.command}: warning: {text}")  # said with --quiet too: the link cannot carry it
        self.meas.altitude_interval = round(1e6 / s.rate_hz) * 1e-6
        param_checks = check_params(session, dialect.param_rules(self.cfg.controller, s.output), s.set_params)
        for check in param_checks:
            if not check.failed:
                self._require(check, say_pass=check.item != dialect.hover_param)
        refused = [check for check in param_checks if check.failed]
        if refused:   # every parameter at fault in one line, as preflight lists them
            text = "; ".join(check.detail.removesuffix(SET_PARAMS_HINT) for check in refused)
            if all(check.detail.endswith(SET_PARAMS_HINT) for check in refused):   # the fix said once
                text += SET_PARAMS_HINT.replace("set it", "set them") if len(refused) > 1 else SET_PARAMS_HINT
            raise FlightAbort(refused[0].code, text)
        self._spoolup_from_vehicle(dialect)
        if dialect.heading_reset_rate_hz is not None:
            self._watch_heading_resets(dialect.heading_reset_rate_hz)
        if s.output == "rates":
            h = hover_thrust(session, dialect, s.hover_source, self.ctrl.hover_thrust)
            if h.value is not None:
                self.ctrl.hover_thrust = h.value
            self.hover_from, self.measure_hover = h.source, h.measure
            if h.note:
                self.note(h.note)
        if not self.vehicle_clock:
            self._choose_timing(granted_at)
        if self.identify is not None:
            self.identify.periods = tuple(self._step_lengths())
            if self.vehicle_clock:
                # lockstep stays deterministic: the phase ends at the same tick however long the fit takes
                self.identify.wait_for = lambda done: self._wait_for_fit(done)

    def _already_armed_text(self) -> str:
        """The refusal of a vehicle found armed, naming what was seen (before anything is sent)."""
        tel = self.tel
        # EXTENDED_SYS_STATE may come slower than the heartbeat (PX4: 5 Hz on the onboard link)
        self.session.wait(lambda: tel.landed_state is not None, 1.0)
        where = LANDED_STATE_WORDS.get(tel.landed_state, "its landed state not reported")
        assert self.dialect is not None
        return (f"the vehicle is already armed (mode {tel.mode_name}, {where}): another companion, a pilot or a "
                f"mission is flying it; refusing to take it over and sending it nothing (--take-over flies it "
                f"from where it is)")

    def _check_setpoint_owner(self) -> None:
        """Exit 4 (hold) when the vehicle flies rate setpoints the companion did not send (rates output,
        an autopilot that echoes them: PX4's ATTITUDE_TARGET). Echoes before the airborne phases are
        only drained: the vehicle is not ours to watch yet."""
        targets = self.tel.rate_targets
        if not targets:
            return
        seq = self.seq
        watching = (seq is not None and seq.state == AIRBORNE and self.s.output == "rates"
                    and self.dialect is not None and self.dialect.echoes_rate_setpoint)
        while targets:
            _, rates = targets.popleft()
            if watching and self.owner_watch.echoed(rates):
                text = (f"another source is sending setpoints: the vehicle flies body rates we did not send "
                        f"(ATTITUDE_TARGET {rates[0]:.3f}/{rates[1]:.3f}/{rates[2]:.3f} rad/s, "
                        f"{sum(self.owner_watch.recent)} of the newest {len(self.owner_watch.recent)} echoes); "
                        "stopped commanding")
                self.note(f"warning: {text}; asking for {self.dialect.hold_mode}")
                raise FlightAbort(EXIT_MODE, text, hold=True)

    def _spoolup_from_vehicle(self, dialect: AutopilotDialect) -> None:
        """The spool-up's length from the vehicle's parameter (``controller.spoolup.from_vehicle``), said."""
        spool = self.spoolup
        if spool is None:
            return
        param = dialect.spoolup_param
        if self.cfg.controller.spoolup.from_vehicle and param is not None:
            got = read_params(self.session, [param]).get(param)
            if got is not None and 0.0 <= got <= 10.0:
                spool.duration, self.spoolup_from = float(got), param
                self.note(f"spool-up {spool.duration:g} s, the vehicle's {param}")
                return
            self.note(f"spool-up {spool.duration:g} s from the configuration (no usable {param} from the vehicle)")
            return
        self.note(f"spool-up {spool.duration:g} s from the configuration")

    def _watch_heading_resets(self, rate_hz: float) -> None:
        """Ask for ODOMETRY, whose reset_counter signals the estimator's heading resets; a refusal is a warning."""
        tr = self.session.command(self.link.set_message_interval(ODOMETRY_MSG_ID, round(1e6 / rate_hz)))
        if tr.accepted:
            self.note(f"ODOMETRY at {rate_hz:g} Hz: heading resets (its reset_counter) are followed")
        else:
            self.note(f"warning: ODOMETRY at {rate_hz:g} Hz not granted ({tr.outcome()}): heading resets of the "
                      "vehicle's estimator would be flown out as yaw errors")

    def _choose_timing(self, granted_at: float) -> None:
        """Measure ATTITUDE's delivery since its rate was granted (at least DELIVERY_SPAN s), choose the timing."""
        session = self.session
        session.wait(lambda: session.clock() - granted_at >= DELIVERY_SPAN + 0.1, DELIVERY_SPAN + 1.0)
        # the first 0.1 s may still carry the old rate
        arrivals = [(w, t) for w, t in self.tel.attitude_arrivals if w >= granted_at + 0.1]
        self.delivery = delivery_from_arrivals(arrivals)
        self.timing = choose_timing(self.s.timing, self.s.rate_hz, self.delivery)
        self.note(self.timing.text(self.s.rate_hz))
        # mid-flight, ATTITUDE is watched against what the vehicle delivers (DESIGN §7's 80 % rule)
        self.rate_watch.asked_hz = self.watched_rate

    def _streaming_done(self, t: float) -> None:
        """The preflight's neutral setpoints are streamed: check the rates, fit the observer to the noise."""
        self._check_rates(t)
        self._observer_for_noise()

    def _observer_for_noise(self) -> None:
        """Fly the HGO's ε for the angle noise measured on the ground (``controller.observer.design_noise``,
        :mod:`companion.core.observer_noise`); said in a line and kept for the summary."""
        angles, self.ground_angles = self.ground_angles, None
        o = self.cfg.controller.observer
        if angles is None or o.design_noise <= 0.0 or self.cfg.controller.law != "hgo":
            return
        controller, sigma = fitted_to_noise(self.cfg.controller, *angles)
        eps = controller.observer.epsilon
        self.observer_noise = {"epsilon": eps, "attitude_noise": sigma if math.isfinite(sigma) else None}
        if not math.isfinite(sigma):
            self.note(f"observer: too few attitude samples on the ground to measure their noise; ε {eps:g}")
            return
        noise = f"attitude noise on the ground {sigma:.2g} rad ({math.degrees(sigma):.2g} deg)"
        if eps == o.epsilon:
            self.note(f"observer: {noise}, at most the {o.design_noise:g} rad it was designed for: ε {eps:g}")
            return
        self.cfg = dataclasses.replace(self.cfg, controller=controller)
        hover = self.ctrl.hover_thrust
        self.ctrl = build_runtime_law(doublet_config(self.cfg) if self.identify is not None else self.cfg)
        self.ctrl.hover_thrust = hover
        if self.identify is not None:
            self.identify.config, self.identify.controller = self.cfg, self.cfg.controller
        self._warm_caches()   # on the ground, before arming: once
        self.note(f"observer: {noise}, above the {o.design_noise:g} rad it was designed for: "
                  f"ε {o.epsilon:g} -> {eps:.3g} (×√(σ/{o.design_noise:g}))")

    def _check_rates(self, t: float) -> None:
        """Warn when the telemetry came slower than asked over the preflight.

        ATTITUDE against 80 % of what the vehicle delivered at start-up (a PX4 delivers ~207 Hz of a
        250 Hz request: that is its rate, not a fault); the altitude message against a third of the
        loop rate (its samples are used up to three of its intervals old: faster adds nothing).
        """
        seq = self.seq
        if seq is None or seq.t_first is None or self.rate_check_counts is None:
            return
        span = t - seq.t_first
        if span <= 0:
            return
        for name, share in (("ATTITUDE", 0.8), (ALTITUDE_MESSAGES[self.altitude_source], 1.0 / 3.0)):
            count = self.tel.message_counts.get(name, 0) - self.rate_check_counts.get(name, 0)
            if name == "ATTITUDE" and self.delivery is None and span >= 0.25:
                # the vehicle clock measured nothing at start-up (a lockstep vehicle's time stands still
                # until answered): what came while streaming is what the vehicle delivers
                self.streamed_rate = min(count / span, self.s.rate_hz)
                self.rate_watch.asked_hz = self.watched_rate
            asked = self.watched_rate if name == "ATTITUDE" else self.s.rate_hz
            check = sample_rate_check(name, count, span, asked, share=share)
            if check.status == WARN:
                self.note(f"warning: {check.detail}")

    @property
    def watched_rate(self) -> float:
        """The ATTITUDE rate the flight expects (Hz): the asked rate, or less where the vehicle delivers less."""
        d = self.delivery
        if d is not None and math.isfinite(d.rate_hz) and d.rate_hz < self.s.rate_hz:
            return d.rate_hz
        if self.streamed_rate is not None and self.streamed_rate > 0.0:
            return self.streamed_rate
        return self.s.rate_hz

    # ------------------------------------------------------------------ one step
    def begin_step(self, t: float, now: float) -> None:
        """The first half of a step at loop time ``t``: heartbeat, retries, the sequence."""
        session = self.session
        if not session.loop_started:
            session.loop_started = True
            self.meas.start(t, now)
            self.rate_check_counts = dict(self.tel.message_counts)
        if session.stop_requests >= 2:  # both clocks: hold and exit at once
            raise FlightAbort(EXIT_INTERRUPTED, "interrupted twice", hold=True)
        check_not_restarted(self.tel)
        self._check_setpoint_owner()
        self.t_last_step = t
        self.link.heartbeat(now)
        self.link.service(now)
        assert self.seq is not None
        self.seq.advance(t)

    def finish_step(self, t: float, dt: float, now: float, tick_ms: int | None) -> None:
        """The second half: control, send (answering tick ``tick_ms`` on the vehicle clock), log."""
        seq = self.seq
        assert seq is not None
        out = self._control(t, dt, now)
        self._send(out, t, tick_ms)
        # On the vehicle clock the log ends at touchdown: the disarm is seen in a wall-clock heartbeat,
        # and rows up to it would make two lockstep runs differ.
        if self.log.flight is not None and self._row is not None and not (
                self.vehicle_clock and seq.t_touchdown is not None and t > seq.t_touchdown):
            self.log.row_fast(*self._row)
        if seq.state == DONE:
            stopped = self.session.stop_requests > 0
            flown = "scenario" if self.fly_scenario else "identification"
            raise FlightAbort(EXIT_INTERRUPTED if stopped else EXIT_OK,
                              "interrupted; landed and disarmed" if stopped else f"{flown} flown; landed and disarmed")

    def after_step(self, t: float, now: float) -> None:
        """Checks once the step's answer is out: attitude staleness, the attitude rate while flying."""
        check_attitude_fresh(self.meas.attitude_stale_for(t, now), self.s.link_loss_timeout)
        seq = self.seq
        if seq is not None and seq.flying:
            low = self.rate_watch.update(t, self.tel.attitude_samples)
            if low is not None:
                interval_us = round(1e6 / self.s.rate_hz)
                watched = self.watched_rate
                expected = "" if watched == self.s.rate_hz else f", delivered {watched:.0f} Hz at start-up"
                self.note(f"warning: t={t:.3f} s: ATTITUDE arrives at {low:.1f} Hz, asked for {self.s.rate_hz:g} Hz"
                          f"{expected}; asking for it again")
                self.link.set_message_interval(ATTITUDE_MSG_ID, interval_us)

    def sample_age_ms(self, t: float, which: str) -> float:
        """Vehicle-clock age of the newest attitude (``att``) or altitude (``z``) sample at ``t``, ms."""
        sample = self.tel.attitude if which == "att" else self.tel.altitude
        return math.nan if sample is None else (t - sample.t) * 1e3

    def _control(self, t: float, dt: float, now: float) -> StepOutput:
        seq = self.seq
        assert seq is not None
        meas = self.meas
        tel = self.session.tel
        measurement, att_fresh, z_fresh = meas.take(tel, t, now, self.stats)
        step, since = tel.heading.take_timed()
        if step != 0.0:
            # control steps that have already taken a measurement with the step in it
            self._follow_heading_reset(t, step, _entries_since(self._att_taken, since) if since is not None else 0)
            if since is not None:
                self._unstep_deviations(since, step)
        yaw_held = tel.heading.holding and measurement.attitude is not None
        if yaw_held:
            # a suspected heading reset not yet answered by ODOMETRY: the yaw is not used meanwhile
            roll, pitch, _ = measurement.attitude
            measurement = dataclasses.replace(measurement, attitude=(roll, pitch, None))
        self._att_taken.append(tel.attitude.t if att_fresh and not yaw_held and tel.attitude is not None else None)
        state = seq.state   # the sequence advanced in begin_step: it holds for this whole step
        last_att = meas.last_att
        if att_fresh and self.ground_angles is not None and state == PREFLIGHT and last_att is not None:
            self.ground_angles[0].append(last_att[0])
            self.ground_angles[1].append(last_att[1])
        flying = seq.flying
        airborne = state == AIRBORNE
        airborne_est = state == LANDING and tel.armed and not tel.landed
        phase_now = seq.phase if airborne else None
        # the spool-up and the wait for liftoff fly no law: the rotors at their thrust, the observer held
        # at the measurement (nothing integrates on the ground), the z reference at the ground
        ctrl = self.ctrl
        spooling = airborne and phase_now is self.spoolup
        takeoff = self.takeoff
        waiting = airborne and takeoff is not None and phase_now is takeoff
        if waiting:
            assert takeoff is not None
            if z_fresh and meas.last_z is not None and takeoff.altitude(t, meas.last_z):
                self.liftoff_t = t
                self.note(f"t={t:.3f} s: liftoff, z {meas.last_z:.3f} m (collective {takeoff.thrust(t):.0%} "
                          "of the hover)")
            ctrl.idle_thrust = takeoff.thrust(t)
        else:
            ctrl.idle_thrust = self.spoolup.thrust if spooling else 0.0
        spooling = spooling or waiting
        active = (flying and not spooling) or airborne_est
        cmd = seq.command(t, (0.0, 0.0, meas.yaw_cont or 0.0, meas.last_z or 0.0))
        if flying:
            check_envelope(cmd, last_att, self.envelope)
        rates_output = self.s.output == "rates"
        # rates output: stale attitude holds the last setpoint (DESIGN §7); a period or three without a
        # sample (a PX4 delivering 207 of 250 Hz) is flown on the observer's prediction instead
        hold = (flying and rates_output and not att_fresh and airborne and not spooling
                and meas.attitude_stale_for(t, now) > HOLD_AFTER_PERIODS * self.period + 1e-9)
        override = None
        if hold:
            override = self.last_rates[:3]
        elif phase_now is not None and isinstance(phase_now, IdentifyPhase):
            override = phase_now.rate_override(t)   # the doublet's rate on its axis, the law's elsewhere
        if override is not None and hasattr(ctrl, "set_rate_loop_model"):
            # the HGO's delay model and observer see what is sent
            if self.preview and airborne:
                out = ctrl.step(measurement, cmd, dt, active, command_ahead=seq.command_ahead(
                    t, ctrl.preview_horizons), rate_override=override)
            else:
                out = ctrl.step(measurement, cmd, dt, active, rate_override=override)
        elif self.preview and airborne:
            # the phase's command is known ahead: each channel's one delay ahead (rates output)
            out = ctrl.step(measurement, cmd, dt, active, command_ahead=seq.command_ahead(t, ctrl.preview_horizons))
        else:
            out = ctrl.step(measurement, cmd, dt, active)
        est = out.estimate
        # reference model (companion's view): started from the estimate at the first airborne row
        ref = self.ref
        if flying and not self.ref_started:
            ref.reset(np.array(est, dtype=float))
            self.ref_started = True
        ref_x = ref.values if self.ref_started else _NAN8   # before this step (step() makes a new list)
        if self.ref_started and state != DONE:
            ref.step(cmd, dt)
        # what to send
        if self.s.output == "motors":
            values = tuple(out.motors.tolist()) if out.motors is not None else (0.0,) * 4
        else:
            rates = out.rates.tolist() if out.rates is not None else [0.0, 0.0, 0.0]
            values = (rates[0], rates[1], rates[2], float(out.thrust if out.thrust is not None else 0.0))
        phase = seq.log_phase()
        if flying:
            if rates_output:
                if hold:
                    values = self.last_rates
                self.last_rates = values
                send = StepOutput("rates", values)
                if phase_now is not None and isinstance(phase_now, IdentifyPhase):
                    phase_now.record(t, meas.new_samples, values)
            else:
                stale = meas.attitude_stale_for(t, now)
                send = StepOutput("motors", values, True) if stale <= MOTOR_STALE_LIMIT + 1e-9 \
                    else StepOutput("none", values)
            if any(out.saturated):
                for i, flag in enumerate(out.saturated):
                    self.sat_counts[i] += int(bool(flag))
            if phase == "scenario" and self.measure_hover and self.scenario_phase.t0 is not None:
                self._measure_hover(t - self.scenario_phase.t0, values, est)
        else:
            values = (0.0, 0.0, 0.0, 0.0)
            send = StepOutput(self.s.output if self.vehicle_clock or seq.on_ground else "none", values)
        last_z = meas.last_z
        if phase == "scenario" and last_att is not None and last_z is not None and self.ref_started:
            dev = self.dev
            if att_fresh:
                dev["roll"].append(last_att[0] - ref_x[0])
                dev["pitch"].append(last_att[1] - ref_x[2])
                dev["yaw"].append(wrap_pi(last_att[2] - ref_x[4]))
                self._dev_yaw_t.append(tel.attitude.t if tel.attitude is not None else math.nan)
            if z_fresh:
                dev["z"].append(last_z - ref_x[6])
        if self.log.flight is not None:
            la = last_att or _NAN3
            self._row = (t, phase,
                         [*cmd, la[0], la[1], la[2], last_z if last_z is not None else math.nan,
                          *est.tolist(), ref_x[0], ref_x[2], ref_x[4], ref_x[6], *out.u.tolist(), self.heading_shift,
                          *values],
                         (att_fresh, z_fresh, *out.saturated, send.kind != "none", tel.landed))
        return send

    def _follow_heading_reset(self, t: float, step: float, steps_ago: int = 0) -> None:
        """The vehicle's estimator reset its heading by ``step`` rad: the yaw command, the reference and
        the observer's yaw move with the measurement, as PX4's own controllers do; ``steps_ago`` control
        steps have taken the stepped measurement already (the reset known late)."""
        self.heading_shift += step
        seq = self.seq
        if seq is not None and not seq.on_ground:
            seq.shift_heading(step)
        shift = getattr(self.ctrl, "shift_heading", None)
        if shift is not None:
            shift(step, steps_ago)
        if self.ref_started:
            self.ref.shift(4, step)
        late = f" (known {steps_ago} steps late)" if steps_ago else ""
        self.note(f"t={t:.3f} s: the vehicle's estimator reset its heading by {math.degrees(step):+.2f} deg{late}: "
                  "yaw command and estimate moved with it")

    def _unstep_deviations(self, since: float, step: float) -> None:
        """The yaw deviations already kept from samples that carried a reset's step (from vehicle time
        ``since`` s), while the reference did not: the step taken out of them, as the log judge does
        (:func:`companion.log_metrics.measurement_shift`)."""
        yaw = self.dev["yaw"]
        for i in range(len(yaw) - _entries_since(self._dev_yaw_t, since), len(yaw)):
            yaw[i] = wrap_pi(yaw[i] - step)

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
        v = out.values
        fresh = self._still_fresh
        if out.kind == "rates":
            ms = tick_ms if tick_ms is not None else round(t * 1000)

            def answer() -> None:
                link.send_rates(ms, (v[0], v[1], v[2]), v[3], fresh)
            self.owner_watch.sent((v[0], v[1], v[2]))
        else:
            usec = tick_ms * 1000 if tick_ms is not None else round(t * 1e6)  # µs
            armed = out.armed_flag
            lockstep = self.vehicle_clock

            def answer() -> None:
                link.send_motors(usec, v, armed, lockstep, fresh)
        answer()
        self.last_answer = answer

    def _still_fresh(self) -> None:
        """Exit 3 (nothing sent) when the link went quiet since this step read it: the process was
        stopped (SIGSTOP) or descheduled between reading and sending, and a setpoint computed from
        before must not go out after it resumes (DESIGN §7). Checked just before the socket write."""
        check_link_alive(self.link.last_rx, self.clock(), self.s.link_loss_timeout)

    def resend_answer(self) -> None:
        """Send the last answer again (a lockstep simulator resent its tick)."""
        if self.last_answer is not None:
            self.last_answer()

    # ------------------------------------------------------------------ run
    def _hold(self, wait: bool) -> None:
        """Hand the vehicle to its hold; wait for the answer only when the link is alive."""
        if self.link.conn is None or self.dialect is None:
            return
        self.link.abandon_commands()
        tr = self.dialect.request_hold(self.link)
        waited = None
        if wait:
            waited = self.link.command_timeout * (self.link.command_retries + 1) + 0.5
            try:
                self.session.wait(lambda: tr.done, waited)
            except FlightAbort:
                pass
        self.note(f"hold ({self.dialect.hold_mode}) requested: {tr.outcome(waited)}")

    def request_stop(self, signum: int, _frame: Any = None) -> None:
        """Signal handler: the first SIGINT/SIGTERM lands the vehicle, the second holds and exits.

        A signal within :data:`SECOND_REQUEST_GAP` s (wall) of the request before is the same request:
        a wrapper that forwards Ctrl-C to the process group (``timeout --foreground``, some service
        managers) delivers one Ctrl-C twice, microseconds apart; a person takes longer.
        """
        session = self.session
        name = signal.Signals(signum).name
        now = self.clock()
        if session.stop_requests and now - self._stop_requested_at < SECOND_REQUEST_GAP:
            self.say(f"companion: {name} received {now - self._stop_requested_at:.3f} s after the one before: "
                     f"the same request (a second one counts from {SECOND_REQUEST_GAP:g} s on)")
            return
        self._stop_requested_at = now
        session.stop_requests += 1
        airborne = self.seq is not None and not self.seq.on_ground
        first = session.stop_requests == 1
        self.say(f"companion: {name} received"
                 + ("; landing (again to hold and exit at once)" if first and airborne
                    else "; stopping" if first else ""))

    def run(self) -> FlightResult:
        """Fly; always closes the link and the logs and writes the summary."""
        code, reason = EXIT_OK, ""
        try:
            self._startup()
            if self.vehicle_clock:
                if not self.tel.lockstep:
                    self._warm_caches()  # catching up steps over several ticks at once
                run_vehicle_clock(self)
            else:
                self._warm_caches()  # in lockstep every step is one tick: nothing to warm
                run_wall_clock(self)
        except FlightAbort as stop:
            code, reason = stop.code, stop.reason
            seq = self.seq
            if stop.hold and seq is not None and seq.t_first is not None and (
                    self.tel.armed or seq.state != PREFLIGHT):
                self._hold(wait=code != EXIT_LINK)
        except KeyboardInterrupt:
            code, reason = EXIT_INTERRUPTED, "interrupted"
            self._hold(wait=False)
        finally:
            if self.identify is not None:
                self.identify.close()
            self.link.close()
            self.log.close()
            if code == EXIT_OK and not self.log.complete:
                # flown and landed, but a file of the flight is cut short (DESIGN §3a: only instead of 0)
                code, reason = EXIT_LOG, f"{reason}; but the log is incomplete: {self.log.errors[0]}"
            summary = self.summary(code, reason)
            self.log.write_summary(summary)
        if code == EXIT_OK:
            self.note(f"done ({code}): {reason}")
        else:
            # a failure is always said, --quiet or not
            self.events.append(f"exit ({code}): {reason}")
            self.printer(f"{self.command}: exit {code}: {reason}")
        return FlightResult(code, reason, summary)

    def summary(self, code: int, reason: str) -> dict[str, Any]:
        """The summary (DESIGN §3a): the companion's own view of the flight."""
        return build_summary(self, code, reason)
