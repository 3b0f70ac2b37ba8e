"""The link and what the vehicle said, pumped together while the companion waits (wall clock).

Start-up, the flight's command waits and a future `companion preflight` all wait the same way: send
our heartbeat when due, resend unacknowledged commands, receive into the inbox and take it in, until
a condition holds or a wall-clock timeout passes. Signals are seen here too: a second SIGINT/SIGTERM
ends the run at once (hold), the first ends a start-up that has not flown yet.
"""

from __future__ import annotations

import time
from collections.abc import Callable

from companion.runtime import EXIT_INTERRUPTED
from companion.runtime.link import CommandTransaction, MavLink
from companion.runtime.outcome import FlightAbort
from companion.runtime.telemetry import Inbox, Telemetry


class Session:
    """One connection to one vehicle.

    Parameters
    ----------
    link : MavLink
        Not yet opened (:func:`companion.runtime.startup.open_link` opens it).
    telemetry : Telemetry
    clock : callable
        Monotonic wall clock, s.
    """

    def __init__(self, link: MavLink, telemetry: Telemetry,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.link = link
        self.tel = telemetry
        self.inbox = Inbox(link, telemetry, clock)
        self.stop_requests = 0       # SIGINT/SIGTERM received
        self.loop_started = False    # the control loop has stepped once
        self.tick_bound = False      # vehicle clock running: queued messages wait for their tick

    @property
    def command_budget(self) -> float:
        """Wall s a blocking command may take: every retry's timeout, twice, plus a margin."""
        return self.link.command_timeout * (self.link.command_retries + 2) * 2 + 1.0

    def wait(self, done: Callable[[], bool], timeout: float) -> bool:
        """Pump the link until ``done()`` or ``timeout`` s of wall time; False on timeout.

        Raises
        ------
        FlightAbort
            A second stop request (hold), or a first one before the loop has started.
        """
        give_up = self.clock() + timeout
        link = self.link
        while not done():
            now = self.clock()
            if now >= give_up:
                return False
            link.heartbeat(now)
            link.service(now)
            link.wait_readable(min(0.02, give_up - now))
            self.inbox.fill()
            if not self.tick_bound:
                # before the first tick is answered nothing is tick-bound: take it all in
                self.inbox.process_all()
            if self.stop_requests >= 2:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted twice", hold=True)
            if self.stop_requests and not self.loop_started:
                raise FlightAbort(EXIT_INTERRUPTED, "interrupted during start-up")
        return True

    def command(self, tr: CommandTransaction) -> CommandTransaction:
        """Wait for ``tr``'s final acknowledgement (or its timeout) and return it."""
        self.wait(lambda: tr.done, self.command_budget)
        return tr

    def service(self) -> None:
        """Heartbeat and command retries now; a second stop request ends the run (hold)."""
        now = self.clock()
        self.link.heartbeat(now)
        self.link.service(now)
        if self.stop_requests >= 2:
            raise FlightAbort(EXIT_INTERRUPTED, "interrupted twice", hold=True)
