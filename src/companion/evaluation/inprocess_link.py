"""The runtime's MAVLink link to a simulator in the same process: message objects, one virtual clock.

:class:`InProcessLink` is the :class:`companion.runtime.link.MavLink` that `companion run` flies,
with its socket replaced by a :class:`sim_bridge.inprocess.MessageLink` of a
:class:`sim_bridge.mavlink_server.MavlinkServer` (no sockets, no threads): what the companion sends
is handed to the server's own dispatch, what the server sends comes back through the companion's own
filtering (``_accept``: source ids, targets, acknowledgements). Both sides run on one
:class:`VirtualClock`: the server turns its loop (:meth:`MavlinkServer.pump`) whenever the companion
would wait for the socket, and the clock moves only there: by :data:`TRANSIT` when the server had
something to say (a datagram's way), by the whole wait when it had nothing. So the simulator's period
is advanced exactly where a lockstep answer arrives, nothing depends on how fast the machine is, and
the server's real-time fallback (0.5 s without an answer) never happens.

What differs from the same flight over UDP (``companion run --arm`` against ``sim-bridge --lockstep``),
in one place:

- values cross as on the wire (:func:`sim_bridge.inprocess.cross_wire`: every field packed and
  unpacked with its message's payload format, float32 rounding included) with the header a parser
  would give (source ids, sequence numbers); byte-level matters are not modelled: no CRC, no
  signing, no tlog, no malformed frames, no datagram boundaries;
- wall-clock figures are the virtual clock's: the log's timing file and the summary's compute times
  and receive ages are not the machine's; the 1 Hz heartbeats and SYS_STATUS come when the virtual
  clock says, i.e. almost never during a flight (a lockstep flight's log does not depend on them:
  arming and mode changes are sent at once, DESIGN §3);
- the identification's fit runs synchronously in the loop (no worker process): in lockstep the
  phase ends at the same tick either way.

The flight logs (flight and truth) of the two are the same, byte for byte
(tests/test_inprocess_flight.py checks it for both outputs).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as mavlink

from companion.runtime.link import LinkIds, MavLink

#: s (virtual) a message takes from one side to the other
TRANSIT = 1e-6


class VirtualClock:
    """A monotonic clock (s) that moves only when told (:meth:`advance`); call it for the time."""

    def __init__(self, start: float = 0.0) -> None:
        self.now = start

    def __call__(self) -> float:
        return self.now

    def advance(self, dt: float) -> None:
        self.now += max(0.0, dt)


class _Connection:
    """What :class:`MavLink` reads of a pymavlink connection in process: its encoder (``*_encode``)."""

    def __init__(self, ids: LinkIds) -> None:
        self.mav = mavlink.MAVLink(None, srcSystem=ids.system_id, srcComponent=ids.component_id)

    def close(self) -> None:
        pass


class InProcessLink(MavLink):
    """The companion's link to a :class:`~sim_bridge.mavlink_server.MavlinkServer` in this process.

    Parameters
    ----------
    server : MavlinkServer
        Built with one :class:`sim_bridge.inprocess.MessageLink` (``peer``) and ``clock`` as its
        ``monotonic``; :meth:`MavlinkServer.start` not yet called.
    peer : MessageLink
        The server's link to us.
    ids : LinkIds
    clock : VirtualClock
        The one clock of both sides.
    command_timeout, command_retries
        As :class:`MavLink`'s.
    """

    #: messages cross as objects (:meth:`send`): the setpoints are built as pymavlink messages
    frames_on_wire = False

    def __init__(self, server: Any, peer: Any, ids: LinkIds, clock: VirtualClock, *,
                 command_timeout: float = 0.5, command_retries: int = 3) -> None:
        super().__init__("udpin:127.0.0.1:0", ids, command_timeout=command_timeout,
                         command_retries=command_retries, clock=clock)
        self.url = "in-process"
        self.server = server
        self.peer = peer
        self.virtual = clock
        self._started = False
        self._failed = False   # the server raised (the physics terminated): it is not pumped again
        from sim_bridge.inprocess import cross_wire

        self._cross_wire: Callable[[Any, int, int, int], Any] = cross_wire

    def open(self) -> None:
        self.conn = _Connection(self.ids)
        if not self._started:
            self._started = True
            self.server.start(self.virtual())

    def close(self) -> None:
        """What was sent last still reaches the server (a socket would carry it), then the link is closed."""
        if self.conn is not None and not self._failed:
            self._pump()
        self.conn = None

    def _pump(self) -> None:
        """One :meth:`MavlinkServer.pump` at the clock's time; an error of the simulator (its physics
        terminated) stops the server for good and goes to the caller."""
        try:
            self.server.pump(self.virtual())
        except BaseException:
            self._failed = True
            raise

    def wait_readable(self, timeout: float) -> None:
        """The server turns; the clock moves by :data:`TRANSIT` when it sent something, else by ``timeout``."""
        if self.conn is None:
            self.virtual.advance(timeout)
            return
        if self._failed:
            self.virtual.advance(max(timeout, TRANSIT))
            return
        self._pump()
        if self.peer.outbox:
            self.virtual.advance(TRANSIT)
            return
        self.virtual.advance(max(timeout, TRANSIT))
        self._pump()

    def receive(self, max_datagrams: int = 10000) -> list[Any]:
        """What the server sent, through the link's own filters (no parsing: the objects themselves)."""
        out: list[Any] = []
        if self.conn is None:
            return out
        for msg in self.peer.take_outbox():
            self._accept(msg, out, None)
        if out:
            self.last_rx = self.clock()
        return out

    def send(self, msg: Any, before_write: Callable[[], None] | None = None) -> None:
        """Hand one message to the server as it would arrive (its next pump handles it)."""
        if self.conn is None:
            return
        if before_write is not None:
            before_write()
        mav = self.conn.mav
        self.peer.inbox.append(self._cross_wire(msg, mav.srcSystem, mav.srcComponent, mav.seq))
        mav.seq = (mav.seq + 1) % 256
        self.counters.tx_messages += 1
