"""A null-modem cable for tests: two pseudo-terminals joined by a relay thread.

There is no socat here, so :class:`NullModem` opens two pseudo-terminal pairs (``os.openpty`` twice)
and copies every byte written to one pair's device to the other pair's device, both ways, like a
crossed serial cable. Each end is a device path (``/dev/pts/N``) that a program opens as it would
open ``/dev/ttyAMA0``: pyserial (through pymavlink) sets it raw at whatever baud rate it asks for.

A pseudo-terminal does not pace bytes: the baud rate a program sets is accepted and ignored, so the
link is as fast as the relay. With ``baud`` given, the relay paces each direction to ``baud / 10``
bytes per second (8N1: a start bit, 8 data bits and a stop bit per byte), as a UART would, and drops
what a full line would have lost.

Run it by itself to rehearse a serial setup on one machine (Ctrl-C to stop)::

    python tests/null_modem.py [--baud 921600]
"""

from __future__ import annotations

import argparse
import errno
import os
import select
import signal
import sys
import threading
import time
import tty
from dataclasses import dataclass

BITS_PER_BYTE = 10          # 8N1: start bit, 8 data bits, stop bit
MAX_BACKLOG = 64 * 1024     # bytes a direction may queue before it drops (a UART would overrun)


@dataclass
class DirectionCounters:
    """Bytes relayed and dropped in one direction."""

    relayed: int = 0
    dropped: int = 0


class _Direction:
    """One direction of the cable: bytes read from master ``src`` are written to master ``dst``."""

    def __init__(self, src: int, dst: int, baud: int | None) -> None:
        self.src = src
        self.dst = dst
        self.rate = None if baud is None else baud / BITS_PER_BYTE   # bytes/s
        # a paced line may send a short burst (2 ms worth, at least one frame's worth) after idling
        self.burst = None if self.rate is None else max(300.0, 0.002 * self.rate)
        self.backlog = bytearray()
        self.counters = DirectionCounters()
        self.credit = 0.0
        self.last = time.monotonic()

    def take(self, data: bytes) -> None:
        """Queue bytes read from ``src``; beyond MAX_BACKLOG they are dropped, as by a UART overrun."""
        room = max(MAX_BACKLOG - len(self.backlog), 0)
        if len(data) > room:
            self.counters.dropped += len(data) - room
            data = data[:room]
        self.backlog += data

    def refill(self, now: float) -> None:
        """Add the bytes the paced line could have sent since the last call."""
        if self.rate is not None:
            self.credit = min(self.credit + (now - self.last) * self.rate, self.burst)
        self.last = now

    def ready(self) -> bool:
        """True when bytes wait and the line may send one now."""
        return bool(self.backlog) and (self.rate is None or self.credit >= 1.0)

    def wait_time(self) -> float | None:
        """s until a paced line may send again (None: nothing waits, or not paced)."""
        if not self.backlog or self.rate is None or self.credit >= 1.0:
            return None
        return (1.0 - self.credit) / self.rate

    def flush(self) -> None:
        """Write what the line allows to ``dst`` (non-blocking; a full peer keeps the rest queued)."""
        n = len(self.backlog) if self.rate is None else min(len(self.backlog), int(self.credit))
        try:
            written = os.write(self.dst, bytes(self.backlog[:n]))
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            if exc.errno == errno.EIO:
                return
            raise
        del self.backlog[:written]
        self.counters.relayed += written
        if self.rate is not None:
            self.credit -= written


class NullModem:
    """Two pseudo-terminals joined back to back; use as a context manager.

    Parameters
    ----------
    baud : int, optional
        Pace each direction to ``baud / 10`` bytes/s (8N1); None relays as fast as it can.

    Attributes
    ----------
    ends : tuple of str
        The two device paths; what is written to one is read from the other.
    """

    def __init__(self, baud: int | None = None) -> None:
        self._masters: list[int] = []
        self._slaves: list[int] = []
        names = []
        for _ in range(2):
            master, slave = os.openpty()
            # Raw before anyone opens it: no echo, no line editing, no CR/LF translation. The relay
            # keeps the slave open too, so the pair lives (no EIO) while programs open and close it.
            tty.setraw(slave)
            os.set_blocking(master, False)
            self._masters.append(master)
            self._slaves.append(slave)
            names.append(os.ttyname(slave))
        self.ends: tuple[str, str] = (names[0], names[1])
        a, b = self._masters
        self._directions = (_Direction(a, b, baud), _Direction(b, a, baud))
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._thread = threading.Thread(target=self._relay, name="null-modem", daemon=True)
        self._thread.start()

    @property
    def counters(self) -> tuple[DirectionCounters, DirectionCounters]:
        """(first end → second end, second end → first end)."""
        return (self._directions[0].counters, self._directions[1].counters)

    def _relay(self) -> None:
        by_src = {d.src: d for d in self._directions}
        while not self._stop.is_set():
            now = time.monotonic()
            for d in self._directions:
                d.refill(now)
            writers = [d.dst for d in self._directions if d.ready()]
            waits = [w for d in self._directions if (w := d.wait_time()) is not None]
            try:
                readable, writable, _ = select.select([*by_src, self._wake_r], writers, [],
                                                      min(waits) if waits else None)
            except (OSError, ValueError):
                return
            if self._wake_r in readable:
                return
            for fd in readable:
                try:
                    data = os.read(fd, 65536)
                except (BlockingIOError, InterruptedError):
                    continue
                except OSError as exc:
                    if exc.errno == errno.EIO:   # no program has this end open right now
                        continue
                    return
                by_src[fd].take(data)
            for d in self._directions:
                if d.dst in writable and d.ready():
                    d.flush()

    def close(self) -> None:
        """Stop the relay and close every descriptor (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join(timeout=5.0)
        for fd in (*self._masters, *self._slaves, self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> NullModem:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    """Print the two ends and relay until interrupted."""
    parser = argparse.ArgumentParser(description="Two pseudo-terminals joined as a null-modem cable.")
    parser.add_argument("--baud", type=int, help="pace each direction as an 8N1 line at this baud rate")
    args = parser.parse_args(argv)
    done = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: done.set())
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    with NullModem(args.baud) as cable:
        print(f"null modem: {cable.ends[0]} <-> {cable.ends[1]}"
              + (f", paced at {args.baud} baud (8N1)" if args.baud else ", unpaced"), flush=True)
        done.wait()
        ab, ba = cable.counters
        print(f"null modem: relayed {ab.relayed} / {ba.relayed} bytes, dropped {ab.dropped} / {ba.dropped}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
