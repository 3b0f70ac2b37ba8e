"""The offboard sequence as a state machine of phases, advanced once per control step (never waits).

preflight (neutral setpoints streamed) → wait_control (OFFBOARD / GUIDED_NOGPS requested) → wait_arm
(``--arm``) or wait_armed (a person arms) → the airborne phases (``before_scenario``, then the
scenario) → wait_land (the land request) → landing (touchdown, the autopilot's own disarm) → done;
a vehicle still armed ``disarm_wait`` s after touchdown is asked to disarm (disarming), and one that
still does not is exit 4 (DESIGN §3a). After its disarm PX4 shows OFFBOARD again: only the armed
flag ends the landing, never the mode.
Commands go through the autopilot dialect; on the vehicle clock the caller waits for their
acknowledgement before it answers the tick, on the wall clock they resolve in later periods.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from companion.runtime import EXIT_INTERRUPTED, EXIT_MODE, EXIT_START
from companion.runtime.autopilots import AutopilotDialect
from companion.runtime.link import CommandTransaction
from companion.runtime.measurements import MeasurementTracker
from companion.runtime.outcome import FlightAbort, RunSettings
from companion.runtime.phases import FlightPhase, heading_text
from companion.runtime.safety import check_in_control
from companion.runtime.session import Session

PREFLIGHT, WAIT_CONTROL, WAIT_ARM, WAIT_ARMED = "preflight", "wait_control", "wait_arm", "wait_armed"
AIRBORNE, WAIT_LAND, LANDING, DISARMING, DONE = "airborne", "wait_land", "landing", "disarming", "done"
GROUND_STATES = (PREFLIGHT, WAIT_CONTROL, WAIT_ARM, WAIT_ARMED)


class FlightSequence:
    """The states of one flight.

    Parameters
    ----------
    session : Session
    dialect : AutopilotDialect
    settings : RunSettings
    phases : list of FlightPhase
        Flown in order after arming; the scenario is the last.
    meas : MeasurementTracker
        Gives the heading and z at arming.
    note : callable
        Prints and records one progress line.
    on_streaming_done : callable
        Called with the loop time once the preflight's neutral setpoints have been streamed (the
        rate check of the samples received meanwhile).
    """

    def __init__(self, session: Session, dialect: AutopilotDialect, settings: RunSettings,
                 phases: list[FlightPhase], meas: MeasurementTracker, note: Callable[[str], None],
                 on_streaming_done: Callable[[float], None] = lambda _t: None) -> None:
        self.session = session
        self.dialect = dialect
        self.s = settings
        self.phases = phases
        self.meas = meas
        self.note = note
        self.on_streaming_done = on_streaming_done
        self.state = PREFLIGHT
        self.index = 0                       # the airborne phase flying (or the last one, after it)
        self.tr: CommandTransaction | None = None
        self.t_first: float | None = None    # the loop's first step, vehicle s
        self.t_armed: float | None = None
        self.t_land: float | None = None
        self.t_touchdown: float | None = None
        self.control_ack_at: float | None = None   # wall times of the acknowledgements
        self.arm_ack_at: float | None = None
        self.land_ack_at: float | None = None
        self.disarm_sent_at: float | None = None   # wall time the disarm request went out
        self.request_sent_at: float | None = None  # wall time the current control/arm/land request went out
        self.yaw0 = 0.0
        self.z0 = 0.0

    # ------------------------------------------------------------------ queries
    @property
    def phase(self) -> FlightPhase:
        return self.phases[self.index]

    @property
    def flying(self) -> bool:
        """The companion commands the vehicle: airborne phases, and until the land request is accepted."""
        return self.state in (AIRBORNE, WAIT_LAND)

    @property
    def on_ground(self) -> bool:
        """Not yet armed by the sequence (nothing to hand back)."""
        return self.state in GROUND_STATES

    def log_phase(self) -> str:
        """The flight log's ``phase``: preflight, a phase's name (scenario), or land."""
        if self.state in GROUND_STATES:
            return "preflight"
        return self.phase.name if self.state == AIRBORNE else "land"

    def command(self, t: float, preflight: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """The command at loop time ``t``: ``preflight`` before arming, the phase's, frozen at the land request."""
        if self.state in GROUND_STATES:
            return preflight
        return self.phase.command(t if self.t_land is None else min(t, self.t_land))

    def command_ahead(self, t: float, horizons: Sequence[float]) -> tuple[float, ...]:
        """Airborne: each channel's command ``horizons[i]`` s after loop time ``t``: channel i of
        :meth:`command` at ``t + horizons[i]`` (the rates output's preview of a known phase)."""
        phase_command = self.phase.command
        t_land = self.t_land
        if t_land is None:
            return tuple([phase_command(t + h)[i] for i, h in enumerate(horizons)])
        return tuple([phase_command(min(t + h, t_land))[i] for i, h in enumerate(horizons)])

    def _heartbeat_after(self, when: float | None) -> bool:
        """True when a heartbeat newer than the event at wall time ``when`` has been processed."""
        return when is not None and self.session.tel.heartbeat_received > when

    def _shown_by_heartbeat(self, tr: CommandTransaction | None, mode: str, armed: bool) -> bool:
        """The current request ``tr``, not yet acknowledged (or its acknowledgements all lost), is
        shown taken by a heartbeat sent since: the vehicle in ``mode`` (and armed, if ``armed``).

        The vehicle's heartbeat on a mode change or an arm can come before the acknowledgement, and
        on a lossy link the acknowledgement may never come: then what the vehicle shows it is doing
        is the answer. A refusal is never overridden; the request's own retries still run.
        """
        tel = self.session.tel
        unanswered = tr is not None and (not tr.done or tr.result == CommandTransaction.TIMEOUT)
        return (unanswered and self._heartbeat_after(self.request_sent_at) and tel.mode_name == mode
                and (tel.armed or not armed))

    def _check_control(self) -> None:
        check_in_control(self.session.tel, self.dialect.control_mode,
                         max(self.control_ack_at or 0.0, self.arm_ack_at or 0.0),
                         self.session.clock(), self.s.link_loss_timeout)

    def shift_heading(self, step: float) -> None:
        """Follow an estimator's heading reset: the heading at arming, hence every phase's yaw command,
        moved by ``step`` (rad), as the measured yaw moved (:mod:`companion.core.heading_reset`)."""
        self.yaw0 += step
        for p in self.phases:
            if hasattr(p, "yaw0"):
                p.yaw0 += step  # type: ignore[attr-defined]

    # ------------------------------------------------------------------ transitions
    def _armed(self, t: float) -> None:
        meas = self.meas
        if meas.last_att is not None:
            self.yaw0 = meas.last_att[2]
        if meas.last_z is not None:
            self.z0 = meas.last_z
        self.t_armed = t
        self.state = AIRBORNE
        self.index = 0
        self.phase.start(t, self.yaw0, self.z0)
        self.note(f"t={t:.3f} s: armed; flying the {self.phase.title()} from {heading_text(self.yaw0, self.z0)}")

    def _next_phase(self, t: float) -> bool:
        """Start the next airborne phase; False when the last one is finished."""
        if self.index + 1 >= len(self.phases):
            return False
        self.index += 1
        self.phase.start(t, self.yaw0, self.z0)
        self.note(f"t={t:.3f} s: flying the {self.phase.title()}")
        return True

    def _request_land(self, t: float, why: str) -> None:
        self.request_sent_at = self.session.clock()
        self.tr = self.dialect.request_land(self.session.link)
        self.state = WAIT_LAND
        self.t_land = t
        self.note(f"t={t:.3f} s: {why}; requesting {self.dialect.land_mode}")

    def advance(self, t: float) -> None:
        """Advance at loop time ``t`` (s); may send commands, never waits."""
        if self.t_first is None:
            self.t_first = t
        session = self.session
        tel = session.tel
        link = session.link
        dialect = self.dialect
        stop = session.stop_requests
        st = self.state
        if st == PREFLIGHT:
            if stop:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted before takeoff")
            if t - self.t_first >= self.s.preflight_time:
                self.on_streaming_done(t)
                self.request_sent_at = session.clock()
                self.tr = dialect.request_control(link)
                self.state = WAIT_CONTROL
                self.note(f"t={t:.3f} s: streaming setpoints; requesting {dialect.control_mode}")
        elif st == WAIT_CONTROL:
            tr = self.tr
            taken = False
            if self._shown_by_heartbeat(tr, dialect.control_mode, armed=False):
                assert tr is not None
                self.control_ack_at, taken = tel.heartbeat_received - 1e-9, True
                self.note(f"t={t:.3f} s: {dialect.control_mode} shown by the heartbeat (acknowledgement: "
                          f"{tr.outcome()})")
            elif tr is not None and tr.done:
                if not tr.accepted:
                    raise FlightAbort(EXIT_START, f"vehicle refused {dialect.control_mode} ({tr.result_name})")
                self.control_ack_at, taken = tr.acked_at, True
                self.note(f"t={t:.3f} s: {dialect.control_mode} accepted")
            if taken:
                if stop:
                    raise FlightAbort(EXIT_INTERRUPTED, "interrupted before takeoff", hold=True)
                if self.s.arm:
                    self.request_sent_at = session.clock()
                    self.tr = link.arm(True)
                    self.state = WAIT_ARM
                    self.note(f"t={t:.3f} s: arming")
                else:
                    self.state = WAIT_ARMED
                    self.note("waiting for the vehicle to be armed (use --arm to arm it from here)")
        elif st == WAIT_ARM:
            tr = self.tr
            if self._shown_by_heartbeat(tr, dialect.control_mode, armed=True):
                assert tr is not None
                self.arm_ack_at = tel.heartbeat_received - 1e-9
                self.note(f"t={t:.3f} s: armed, as the heartbeat shows (acknowledgement: {tr.outcome()})")
                self._armed(t)
            elif tr is not None and tr.done:
                if not tr.accepted:
                    raise FlightAbort(EXIT_START, f"vehicle refused to arm ({tr.result_name})", hold=True)
                self.arm_ack_at = tr.acked_at
                self._armed(t)
        elif st == WAIT_ARMED:
            if stop:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted before takeoff", hold=True)
            if tel.armed and self._heartbeat_after(self.control_ack_at):
                self.arm_ack_at = tel.heartbeat_received - 1e-9
                self._armed(t)
        elif st == AIRBORNE:
            self._check_control()
            if stop:
                self._request_land(t, "interrupted")
            elif self.phase.finished(t) and not self._next_phase(t):
                self._request_land(t, f"{self.phase.name} done")
        elif st == WAIT_LAND:
            tr = self.tr
            if self._shown_by_heartbeat(tr, dialect.land_mode, armed=True):
                assert tr is not None
                self.land_ack_at = tel.heartbeat_received - 1e-9
                self.state = LANDING
                self.note(f"t={t:.3f} s: {dialect.land_mode} shown by the heartbeat (acknowledgement: "
                          f"{tr.outcome()}); waiting for touchdown and disarm")
            elif tr is None or not tr.done:
                self._check_control()  # still ours until the vehicle accepts the land request
            elif tr.accepted:
                self.land_ack_at = tr.acked_at
                self.state = LANDING
                self.note(f"t={t:.3f} s: {dialect.land_mode} accepted; waiting for touchdown and disarm")
            else:
                fallback = dialect.land_fallback(link, tr)
                if fallback is None:
                    raise FlightAbort(EXIT_START, f"vehicle refused to land ({tr.result_name})", hold=True)
                self.note(f"t={t:.3f} s: {tr.label} refused ({tr.result_name}); trying {fallback.label}")
                self.tr = fallback
        elif st == LANDING:
            if tel.landed and self.t_touchdown is None:
                self.t_touchdown = t
                self.note(f"t={t:.3f} s: touchdown")
            if not tel.armed and self._heartbeat_after(self.land_ack_at):
                self.state = DONE
                self.note(f"t={t:.3f} s: vehicle disarmed itself")
            elif self.t_touchdown is not None and t - self.t_touchdown > self.s.disarm_wait:
                self._ask_disarm(t, f"still armed {t - self.t_touchdown:.1f} s after touchdown")
            elif self.t_land is not None and t - self.t_land > self.s.land_timeout:
                self._ask_disarm(t, f"no disarm {self.s.land_timeout:g} s after the land request")
        elif st == DISARMING:
            tr = self.tr
            assert tr is not None and self.disarm_sent_at is not None
            if not tel.armed and self._heartbeat_after(self.disarm_sent_at):
                self.state = DONE
                self.note(f"t={t:.3f} s: vehicle disarmed when asked")
            elif tr.done and not tr.accepted:
                raise FlightAbort(EXIT_MODE, "vehicle did not disarm after landing, even when asked "
                                             f"(disarm: {tr.outcome()})")
            elif session.clock() - self.disarm_sent_at > self.s.disarm_answer_wait:
                raise FlightAbort(EXIT_MODE, "vehicle did not disarm after landing, even when asked "
                                             f"(still armed {self.s.disarm_answer_wait:g} s after the request)")

    def _ask_disarm(self, t: float, why: str) -> None:
        self.tr = self.dialect.request_disarm(self.session.link)
        self.disarm_sent_at = self.session.clock()
        self.state = DISARMING
        self.note(f"t={t:.3f} s: {why}; asking it to disarm")
