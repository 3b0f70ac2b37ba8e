"""The wall-clock driver: a fixed-rate loop on absolute monotonic deadlines, phase-locked to the samples.

Each period it drains the socket, steps once with the fresh samples and sends one setpoint; commands
resolve in later periods. Time in the log is the vehicle's (its newest time_boot_ms advanced by the
wall time since), so that the log lines up with the vehicle's own records.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from companion.runtime.loop import FixedRateScheduler
from companion.runtime.safety import check_link_alive

if TYPE_CHECKING:
    from companion.runtime.flight import Flight


def run_wall_clock(flight: Flight) -> None:
    """Step ``flight`` once per period until it ends (a FlightAbort)."""
    session = flight.session
    tel = session.tel
    inbox = session.inbox
    stats = flight.stats
    period = flight.period
    sched = FixedRateScheduler(period, flight.clock)
    last_start: float | None = None
    t_fallback0 = flight.clock()
    t_prev: float | None = None

    def fresh() -> bool:
        # the period's attitude is in (the phase lock puts the deadline just after it)
        return tel.attitude_new or inbox.has("ATTITUDE") or not session.loop_started

    while True:
        lateness, periods = sched.wait(inbox, stats, fresh=fresh, grace=0.25 * period)
        inbox.process_all()
        now = flight.clock()
        check_link_alive(session.link.last_rx, now, flight.s.link_loss_timeout)
        att = tel.attitude
        if tel.attitude_new and att is not None:
            sched.align(att.received)
            flight.setpoint_ms = round(att.t * 1000)
        vt = tel.vehicle_time_now(now)
        t = vt if vt is not None else now - t_fallback0
        if t_prev is not None and t <= t_prev:
            t = t_prev + 1e-6
        dt = periods * period
        t_prev = t
        start = now
        flight.begin_step(t, now)
        flight.finish_step(t, dt, now, None)
        end = flight.clock()
        stats.steps += 1
        stats.compute.append(end - start)
        stats.jitter.append(lateness)
        if last_start is not None:
            stats.periods.append(start - last_start)
        last_start = start
        flight.log.timing_row([t, stats.steps, lateness * 1e6,
                               math.nan if not stats.periods else stats.periods[-1] * 1e6,
                               (end - start) * 1e6, periods,
                               (now - tel.attitude.received) * 1e3 if tel.attitude else math.nan,
                               (now - tel.altitude.received) * 1e3 if tel.altitude else math.nan])
        flight.after_step(t, now)
