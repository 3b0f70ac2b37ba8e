"""`companion preflight`'s checks: everything short of arming, each ending in a PASS / WARN / FAIL line.

For the first power-up on the bench (issue 8). The same start-up steps `companion run` makes
(:mod:`~companion.runtime.startup`), in order, collected instead of stopping at the first FAIL where
the later ones still mean something: link and ids, heartbeat, autopilot, the vehicle's state, signing,
its clock, the stream rates granted, the samples as they arrive (rate, gaps, delay jitter; the timing
a wall-clock flight would choose), the parameters that matter (read only), motor setpoints taken
(``--output motors``), the serial budget, and the control step's cost on this computer.

Read only: it never arms, never sends a setpoint, never changes a mode or a parameter. It asks for
the streams at the loop rate (SET_MESSAGE_INTERVAL, per link) and hands them back to the vehicle's
defaults (interval 0) at the end.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from companion.config import Config
from companion.runtime.autopilots import AutopilotDialect
from companion.runtime.autopilots.px4 import Px4
from companion.runtime.session import Session
from companion.runtime.startup import (
    ATTITUDE_MSG_ID,
    FAIL,
    PASS,
    WARN,
    Check,
    await_heartbeat,
    check_motor_setpoints,
    check_params,
    check_signing,
    delivery_check,
    hover_thrust,
    identify_autopilot,
    measure_delivery,
    open_link,
    read_params,
    request_streams,
    sample_rate_check,
    vehicle_clock_rate,
)
from companion.runtime.step_cost import StepCost, measure_step_cost
from companion.runtime.telemetry import ALTITUDE_MESSAGE_IDS, ALTITUDE_MESSAGES
from companion.runtime.timing import choose_timing

MAV_TYPE_NAMES = {1: "FIXED_WING", 2: "QUADROTOR", 3: "COAXIAL", 4: "HELICOPTER", 13: "HEXAROTOR", 14: "OCTOROTOR",
                  15: "TRICOPTER"}
# PX4's offboard-loss action, COM_OBL_RC_ACT (commander's failsafe action values, v1.14 and later)
PX4_OFFBOARD_LOSS_ACTIONS = {0: "Position", 1: "Altitude", 2: "Manual", 3: "Return", 4: "Land", 5: "Hold",
                             6: "Terminate", 7: "Disarm"}
MAX_OFFBOARD_LOSS_TIMEOUT = 1.0   # s: the companion's safety bounds assume PX4's default (DESIGN §3)


@dataclass(frozen=True)
class PreflightSettings:
    """What `companion preflight` was asked to check (times s, rates Hz)."""

    url: str
    autopilot: str = "auto"
    output: str = "rates"
    rate_hz: float = 250.0
    hover_source: str = "auto"
    heartbeat_timeout: float = 10.0
    span: float = 2.0             # s of samples measured
    altitude_source: str = "auto"
    min_sample_rate: float = 50.0
    timing: str = "fixed"


def px4_offboard_loss_checks(session: Session) -> list[Check]:
    """PX4's offboard-loss parameters: COM_OF_LOSS_T (≤ 1 s, DESIGN §3) and COM_OBL_RC_ACT (what follows)."""
    got = read_params(session, ["COM_OF_LOSS_T", "COM_OBL_RC_ACT"])
    checks = []
    timeout = got.get("COM_OF_LOSS_T")
    if timeout is None:
        checks.append(Check("COM_OF_LOSS_T", WARN, "the vehicle did not report COM_OF_LOSS_T (the offboard-loss "
                                                   "timeout)"))
    elif timeout <= MAX_OFFBOARD_LOSS_TIMEOUT + 1e-6:
        checks.append(Check("COM_OF_LOSS_T", PASS, f"COM_OF_LOSS_T {timeout:g} s: PX4 flies the last setpoint that "
                                                   "long after the companion goes silent, then its failsafe"))
    else:
        checks.append(Check("COM_OF_LOSS_T", WARN, f"COM_OF_LOSS_T {timeout:g} s: PX4 flies the last rate setpoint "
                                                   f"that long after the companion goes silent; the companion's "
                                                   f"safety bounds assume {MAX_OFFBOARD_LOSS_TIMEOUT:g} s"))
    action = got.get("COM_OBL_RC_ACT")
    if action is None:
        checks.append(Check("COM_OBL_RC_ACT", WARN, "the vehicle did not report COM_OBL_RC_ACT (what it does after "
                                                    "the offboard-loss timeout)"))
    else:
        name = PX4_OFFBOARD_LOSS_ACTIONS.get(int(action), f"value {action:g}")
        falls = int(action) in (6, 7)   # Terminate, Disarm: the vehicle drops
        checks.append(Check("COM_OBL_RC_ACT", WARN if falls else PASS,
                            f"COM_OBL_RC_ACT {name} ({action:g}): the vehicle's own action after losing the companion"
                            + ("; it falls out of the sky there: Hold (5) or Land (4) is safer" if falls else "")))
    return checks


def hover_check(session: Session, dialect: AutopilotDialect, hover_source: str, configured: float) -> Check:
    """The rates output's hover thrust as `companion run` would take it (``--hover-thrust``)."""
    param = dialect.hover_param or "hover thrust"
    h = hover_thrust(session, dialect, hover_source, configured)
    if h.source == "param":
        return Check(param, PASS, h.note or "")
    if hover_source == "param":
        return Check(param, FAIL, f"--hover-thrust param: {h.note}")
    if hover_source in ("config", "measure"):
        return Check(param, PASS, h.note or f"hover thrust measured in the hover after takeoff (--hover-thrust "
                                             f"{hover_source})")
    return Check(param, WARN, h.note or "")


def clock_check(session: Session) -> Check:
    """The vehicle's clock: lockstep, real time or another pace; its UTC clock against ours (SYSTEM_TIME)."""
    tel = session.tel
    if tel.lockstep:
        text = "lockstep (the vehicle waits for answers, HIL_ENABLED): a flight runs on the vehicle clock"
    else:
        pace = vehicle_clock_rate(session)
        text = (f"real time (vehicle {pace:.3f} s per second of ours)" if abs(pace - 1.0) <= 0.1
                else f"{pace:.2f}x real time: a flight runs on the vehicle clock")
    if tel.vehicle_time is not None:
        text += f"; booted {tel.vehicle_time:.1f} s ago (vehicle time)"
    if tel.unix_offset is not None:
        off = tel.unix_offset
        text += (f"; its UTC clock {abs(off) * 1e3:.1f} ms {'ahead of' if off >= 0 else 'behind'} ours"
                 if abs(off) < 10.0 else f"; its UTC clock {off:+.0f} s from ours")
    else:
        text += "; its UTC clock not set (no SYSTEM_TIME with time_unix_usec)"
    return Check("clock", PASS, text)


def step_cost_check(config: Config, output: str, rate_hz: float) -> Check:
    """The control step's cost (CPU time) against the loop period; a busy computer shows in its wall p99."""
    return step_cost_verdict(measure_step_cost(config, output), output, rate_hz)


def step_cost_verdict(cost: StepCost, output: str, rate_hz: float) -> Check:
    """FAIL when the CPU median takes half the period, WARN when the CPU p99 takes a quarter of it
    ("little room") or the wall p99 a whole period ("busy"), else PASS."""
    period = 1.0 / rate_hz
    text = (f"control step ({output} output, {cost.steps} steps): CPU median {cost.cpu_median * 1e6:.0f} us, "
            f"p99 {cost.cpu_p99 * 1e6:.0f} us ({100 * cost.cpu_median / period:.1f} % / "
            f"{100 * cost.cpu_p99 / period:.1f} % of the {period * 1e3:g} ms period); wall p99 "
            f"{cost.wall_p99 * 1e6:.0f} us, max {cost.wall_max * 1e3:.1f} ms")
    if cost.cpu_median >= 0.5 * period:
        return Check("step cost", FAIL, f"{text}: this computer cannot run the loop at {rate_hz:g} Hz")
    if cost.cpu_p99 >= 0.25 * period:
        return Check("step cost", WARN, f"{text}: little room left in the period")
    if cost.wall_p99 >= period:
        return Check("step cost", WARN, f"{text}: this computer is busy (1 % of the steps took longer than a period)")
    return Check("step cost", PASS, text)


def serial_check(session: Session, rate_hz: float, output: str, altitude_source: str) -> Check | None:
    """On a serial link, whether the streams fit the baud rate (:mod:`companion.runtime.bandwidth`)."""
    ep = session.link.endpoint
    if ep.kind != "serial":
        return None
    from companion.runtime import bandwidth

    budget = bandwidth.companion_link_budget(ep.baud, rate_hz, output, altitude_source,
                                             signed=session.link.signing_key is not None)
    worst = max(budget.directions, key=lambda d: d.utilisation)
    if budget.warnings:
        return Check("serial", WARN, budget.warnings[0])
    return Check("serial", PASS, f"{ep.baud} baud carries {budget.capacity / 1e3:.1f} kB/s each way; at {rate_hz:g} Hz "
                                 f"{worst.name} needs {worst.bytes_per_s / 1e3:.1f} kB/s "
                                 f"({100 * worst.utilisation:.0f} %)")


def restore_streams(session: Session) -> list[str]:
    """Hand ATTITUDE and the altitude messages back to the vehicle's default rates; what was refused."""
    refused = []
    streams = [("ATTITUDE", ATTITUDE_MSG_ID), *((ALTITUDE_MESSAGES[k], i) for k, i in ALTITUDE_MESSAGE_IDS.items())]
    for name, msg_id in streams:
        tr = session.command(session.link.set_message_interval(msg_id, 0))
        if not tr.accepted:
            refused.append(f"{name} ({tr.result_name})")
    return refused


def run_checks(session: Session, s: PreflightSettings, config: Config,
               on_check: Callable[[Check], None] = lambda _c: None) -> tuple[list[Check], list[str]]:
    """Every check in order; returns the lines and notes (what was not checked, and why).

    ``on_check`` sees each line as it is made (progress on a terminal). The link is opened here; the
    caller closes it.
    """
    checks: list[Check] = []
    notes: list[str] = []

    def add(check: Check | None) -> Check | None:
        if check is not None:
            checks.append(check)
            on_check(check)
        return check

    link = session.link
    tel = session.tel
    opened = add(open_link(session, s.url))
    assert opened is not None
    if opened.failed:
        return checks, ["nothing else checked: no link"]
    ids = link.ids
    checks[-1] = Check("link", PASS, f"{link.endpoint} open; companion {ids.system_id}/{ids.component_id}, "
                                     f"vehicle expected as {ids.vehicle_system_id}/{ids.vehicle_component_id}")
    hb = await_heartbeat(session, s.url, s.heartbeat_timeout)
    if hb.failed:
        add(hb)
        return checks, ["nothing else checked: no vehicle"]
    where = f" from {link.vehicle_address[0]}:{link.vehicle_address[1]}" if link.vehicle_address else ""
    add(Check("heartbeat", PASS, f"vehicle {ids.vehicle_system_id}/{ids.vehicle_component_id}{where}: "
                                 f"{MAV_TYPE_NAMES.get(tel.vehicle_type or -1, f'type {tel.vehicle_type}')}"))
    check, dialect = identify_autopilot(session, s.autopilot)
    add(check)
    if dialect is None:
        return checks, ["nothing else checked: the autopilot's dialect is unknown"]
    add(Check("vehicle", WARN if tel.armed else PASS,
              f"mode {tel.mode_name}, {'ARMED: a preflight is for a disarmed vehicle' if tel.armed else 'disarmed'}"))
    signing = add(check_signing(session))
    assert signing is not None
    if signing.failed:
        return checks, ["nothing else checked: the vehicle would answer nothing unsigned"]
    add(clock_check(session))
    if s.output == "motors":
        add(check_motor_setpoints(session, dialect))
    stream_checks, chosen = request_streams(session, dialect, s.rate_hz, s.altitude_source)
    for c in stream_checks:
        add(c)
    attitude_granted = not stream_checks[0].failed
    if attitude_granted:
        before = dict(tel.message_counts)
        delivery = measure_delivery(session, s.span)
        add(delivery_check(delivery, s.rate_hz, s.span, s.min_sample_rate))
        if delivery is not None and chosen is not None:
            name = ALTITUDE_MESSAGES[chosen]
            got = tel.message_counts.get(name, 0) - before.get(name, 0)
            pace = delivery.pace if math.isfinite(delivery.pace) else 1.0
            # its samples are used up to three of its intervals old: a third of the asked rate suffices
            rate = sample_rate_check(name, got, s.span * pace, s.rate_hz, share=1.0 / 3.0)
            add(Check("altitude", rate.status, rate.detail + (" (a third of it suffices: its samples are used "
                                                                "up to three intervals old)" if rate.status == PASS
                                                                else "")))
        if delivery is None:
            add(Check("timing", PASS, "lockstep: a flight steps once per tick, on the vehicle clock"))
        else:
            add(Check("timing", PASS, choose_timing(s.timing, s.rate_hz, delivery).text(s.rate_hz)
                      + " on the wall clock"))
    else:
        notes.append("samples and timing not checked: ATTITUDE was not granted")
    if isinstance(dialect, Px4) and s.output == "rates":
        for c in px4_offboard_loss_checks(session):
            add(c)
    else:
        for c in check_params(session, dialect.param_rules(config.controller, s.output), set_params=False):
            add(c)
    if s.output == "rates":
        add(hover_check(session, dialect, s.hover_source, config.controller.hover_thrust))
    add(serial_check(session, s.rate_hz, s.output, chosen or "local_position_ned"))
    add(step_cost_check(config, s.output, s.rate_hz))
    refused = restore_streams(session)
    if refused:
        notes.append("the vehicle refused its default rates back for " + ", ".join(refused))
    else:
        notes.append("streams handed back to the vehicle's default rates")
    return checks, notes


def format_table(checks: list[Check]) -> str:
    """The checks as a table, one line each (detail last, unwrapped)."""
    width = max([len(c.item) for c in checks] + [5])
    lines = [f"{'check':<{width}}  status  detail"]
    lines += [f"{c.item:<{width}}  {c.status:<6}  {c.detail}" for c in checks]
    return "\n".join(lines)


def verdict(checks: list[Check]) -> tuple[int, str]:
    """Exit status (0 no FAIL, 1 any FAIL) and the closing line."""
    fails = sum(c.status == FAIL for c in checks)
    warns = sum(c.status == WARN for c in checks)
    if fails:
        return 1, f"{fails} FAIL, {warns} WARN: not ready to fly (exit 1)"
    return 0, f"0 FAIL, {warns} WARN: nothing stops a flight (exit 0)"
