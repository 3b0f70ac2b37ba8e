"""Byte transports of the simulator's MAVLink links: UDP, a TCP server, a TCP client, a serial device.

The MAVLink encoding lives in :mod:`sim_bridge.mavlink_server`; a transport only moves bytes, never
blocks, and never raises for something a peer did (a peer that went away, a full buffer, a device
unplugged): it drops, retries or reconnects and says so through :attr:`Transport.events`.

Connection strings (pymavlink's, plus the serial form MAVSDK and the issue use):

================================  =====================================================================
``udpout:HOST:PORT``              send to HOST:PORT, take datagrams from anyone (the default link)
``udpin:HOST:PORT``, ``udp:``     bind HOST:PORT, answer every address heard (at most 16, newest kept)
``tcpin:HOST:PORT``               a TCP server like ArduPilot SITL's 5760: one client at a time, the next
                                  one accepted when it goes (a client that reconnects is served again)
``tcp:HOST:PORT``                 a TCP client; reconnects once a second when the server goes away
``DEVICE,BAUD`` ``serial:DEVICE:BAUD``  a serial device (``/dev/ttyAMA0,921600``, ``/dev/pts/3``,
                                  ``serial:/dev/ttyUSB0:57600``; baud 115200 when not given)
================================  =====================================================================

Stream transports (TCP, serial) keep whole frames whole: what a write cannot send at once waits in a
buffer, and a bundle that does not fit in :data:`STREAM_BUFFER_LIMIT` is dropped as a whole (counted),
so that a slow reader loses frames but never receives half of one.
"""

from __future__ import annotations

import errno
import fcntl
import os
import socket
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Literal

#: Bytes a stream transport buffers for a slow reader before it drops whole bundles.
STREAM_BUFFER_LIMIT = 256 * 1024
#: Datagrams or reads taken per poll, so that a flood cannot starve the clock.
MAX_READS = 256
#: Addresses a ``udpin`` link answers (pymavlink answers all it has heard; a bound keeps a flood of
#: spoofed source ports from growing it without end).
MAX_UDP_CLIENTS = 16
#: Seconds between reconnection attempts of a TCP client or a serial device that went away.
RECONNECT_INTERVAL = 1.0
DEFAULT_BAUD = 115200

_EXPECTED = ("expected udpout:HOST:PORT, udpin:HOST:PORT, tcpin:HOST:PORT, tcp:HOST:PORT, "
             "DEVICE,BAUD or serial:DEVICE:BAUD")

Kind = Literal["udpout", "udpin", "tcpin", "tcp", "serial"]


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string.

    Attributes
    ----------
    kind : str
        ``udpout``, ``udpin``, ``tcpin``, ``tcp`` or ``serial``.
    host, port : str, int
        Address (network kinds).
    device, baud : str, int
        Device path and baud rate (serial).
    text : str
        The string as given.
    """

    kind: Kind
    text: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def is_serial(self) -> bool:
        return self.kind == "serial"


def parse_endpoint(text: str) -> Endpoint:
    """Parse a connection string (see the module docstring).

    Raises
    ------
    ValueError
        With a message that says what was expected.
    """
    s = text.strip()
    for prefix, kind in (("udpout:", "udpout"), ("udpin:", "udpin"), ("udp:", "udpin"),
                         ("tcpin:", "tcpin"), ("tcp:", "tcp")):
        if s.startswith(prefix):
            host, sep, port = s[len(prefix):].rpartition(":")
            if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
                raise ValueError(f"{text!r}: {kind} needs HOST:PORT with a port 0..65535 ({_EXPECTED})")
            return Endpoint(kind=kind, text=text, host=host, port=int(port))   # type: ignore[arg-type]
    if s.startswith("serial:"):
        rest = s[len("serial:"):]
        rest = rest[2:] if rest.startswith("//") else rest
        device, baud = _split_baud(rest, (":", ","), text)
    elif s.startswith("/"):
        device, baud = _split_baud(s, (",", ":"), text)
    else:
        raise ValueError(f"{text!r}: not a connection string ({_EXPECTED})")
    if not device.startswith("/"):
        raise ValueError(f"{text!r}: a serial device is a path such as /dev/ttyUSB0 ({_EXPECTED})")
    return Endpoint(kind="serial", text=text, device=device, baud=baud)


def _split_baud(rest: str, seps: tuple[str, ...], text: str) -> tuple[str, int]:
    for sep in seps:
        device, found, baud = rest.rpartition(sep)
        if found and "/" not in baud:
            if not baud.isdigit() or int(baud) <= 0:
                raise ValueError(f"{text!r}: the baud rate must be a positive whole number, got {baud!r}")
            return device, int(baud)
    return rest, DEFAULT_BAUD


@dataclass
class TransportCounters:
    """What a transport dropped or redid."""

    write_errors: int = 0       # datagrams or writes refused by the OS (peer gone, buffer full)
    dropped_bundles: int = 0    # stream bundles dropped whole for a slow reader
    connections: int = 0        # TCP clients accepted, or connections made (client, device opens)
    disconnections: int = 0


@dataclass
class Transport:
    """Base of the transports: the non-blocking byte interface the MAVLink link uses.

    Attributes
    ----------
    endpoint : Endpoint
        What this transport serves.
    datagrams : bool
        True when one read is one datagram holding whole frames (UDP).
    generation : int
        Increases whenever the byte stream starts afresh (a new TCP client, a reopened device): the
        link then drops any half-parsed frame.
    events : list of str
        Lines worth telling the user (client connected or gone, device reopened); the owner drains it.
    """

    endpoint: Endpoint
    datagrams: bool = False
    generation: int = 0
    events: list[str] = field(default_factory=list)
    counters: TransportCounters = field(default_factory=TransportCounters)

    def read_fds(self) -> list[int]:
        """File descriptors to wait on for input."""
        raise NotImplementedError

    def write_fds(self) -> list[int]:
        """File descriptors with output waiting for the OS to take it."""
        return []

    def read(self) -> list[bytes]:
        """Whatever arrived, without blocking (at most :data:`MAX_READS` chunks)."""
        raise NotImplementedError

    def write(self, data: bytes) -> None:
        """Send ``data`` (one bundle of whole frames) or drop it; never blocks or raises."""
        raise NotImplementedError

    def flush(self) -> None:
        """Push buffered output (stream transports); called when the fd is writable."""

    def maintain(self, now: float) -> None:
        """Reconnect what went away (TCP client, serial device); ``now`` is a monotonic time, s."""

    def close(self) -> None:
        raise NotImplementedError

    @property
    def connected(self) -> bool:
        """Whether there is a peer to talk to now (always True for UDP)."""
        return True


# --------------------------------------------------------------------------- UDP


class UdpTransport(Transport):
    """``udpout`` (send to one address, take datagrams from anyone) or ``udpin`` (bind, answer all)."""

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint=endpoint, datagrams=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            if endpoint.kind == "udpin":
                self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                self.sock.bind((endpoint.host, endpoint.port))
                self.destination: tuple[str, int] | None = None
            else:
                self.destination = (socket.gethostbyname(endpoint.host), endpoint.port)
                self.sock.bind(("", 0))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.clients: OrderedDict[tuple[str, int], None] = OrderedDict()

    def read_fds(self) -> list[int]:
        return [self.sock.fileno()]

    def read(self) -> list[bytes]:
        out = []
        for _ in range(MAX_READS):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:   # ECONNREFUSED from an ICMP port-unreachable: the peer is not up yet
                continue
            if self.destination is None:
                self.clients[addr] = None
                self.clients.move_to_end(addr)
                while len(self.clients) > MAX_UDP_CLIENTS:
                    self.clients.popitem(last=False)
            out.append(data)
        return out

    def write(self, data: bytes) -> None:
        targets = [self.destination] if self.destination is not None else list(self.clients)
        for addr in targets:
            try:
                self.sock.sendto(data, addr)
            except OSError:
                self.counters.write_errors += 1

    def close(self) -> None:
        self.sock.close()


# --------------------------------------------------------------------------- streams


class _StreamTransport(Transport):
    """Shared buffering of TCP and serial: whole bundles in, bytes out as the OS takes them."""

    #: What is at the other end, for the notices ("client gone: ...").
    peer = "peer"

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint=endpoint, datagrams=False)
        self._pending = bytearray()
        self._fd: int | None = None

    @property
    def connected(self) -> bool:
        return self._fd is not None

    def read_fds(self) -> list[int]:
        return [] if self._fd is None else [self._fd]

    def write_fds(self) -> list[int]:
        return [self._fd] if self._fd is not None and self._pending else []

    def write(self, data: bytes) -> None:
        if self._fd is None:
            return
        if self._pending and len(self._pending) + len(data) > STREAM_BUFFER_LIMIT:
            self.counters.dropped_bundles += 1
            return
        self._pending += data
        self.flush()

    def flush(self) -> None:
        while self._fd is not None and self._pending:
            try:
                n = self._send(self._pending)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.counters.write_errors += 1
                self._lost(f"write failed ({exc.strerror or exc})")
                return
            del self._pending[:n]

    def read(self) -> list[bytes]:
        out: list[bytes] = []
        while self._fd is not None and len(out) < MAX_READS:
            try:
                data = self._recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                self._lost(f"read failed ({exc.strerror or exc})")
                break
            if not data:
                self._lost("closed by the peer")
                break
            out.append(data)
        return out

    def _send(self, data: bytearray) -> int:
        raise NotImplementedError

    def _recv(self, n: int) -> bytes:
        raise NotImplementedError

    def _drop_connection(self) -> None:
        raise NotImplementedError

    def _lost(self, why: str) -> None:
        self._drop_connection()
        self._fd = None
        self._pending.clear()
        self.counters.disconnections += 1
        self.events.append(f"{self.endpoint.text}: {self.peer} gone: {why}")

    def _connected(self, fd: int, who: str) -> None:
        self._fd = fd
        self._pending.clear()
        self.generation += 1
        self.counters.connections += 1
        self.events.append(f"{self.endpoint.text}: {who}")


class TcpServerTransport(_StreamTransport):
    """``tcpin:HOST:PORT``: serves one client at a time; accepts the next when it has gone."""

    peer = "client"

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((endpoint.host, endpoint.port))
            self.listener.listen(4)
        except OSError:
            self.listener.close()
            raise
        self.listener.setblocking(False)
        self.client: socket.socket | None = None

    @property
    def port(self) -> int:
        """The port listened on (the OS's choice when 0 was asked)."""
        return int(self.listener.getsockname()[1])

    def read_fds(self) -> list[int]:
        return [self.client.fileno()] if self.client is not None else [self.listener.fileno()]

    def read(self) -> list[bytes]:
        if self.client is None:
            self._accept()
        return super().read() if self.client is not None else []

    def _accept(self) -> None:
        try:
            conn, addr = self.listener.accept()
        except OSError:
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.client = conn
        self._connected(conn.fileno(), f"client {addr[0]}:{addr[1]} connected")

    def _send(self, data: bytearray) -> int:
        assert self.client is not None
        return self.client.send(data)

    def _recv(self, n: int) -> bytes:
        assert self.client is not None
        return self.client.recv(n)

    def _drop_connection(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None

    def close(self) -> None:
        self._drop_connection()
        self.listener.close()


class TcpClientTransport(_StreamTransport):
    """``tcp:HOST:PORT``: connects at start (an error if it cannot), reconnects when the server goes."""

    CONNECT_TIMEOUT = 2.0
    peer = "server"

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        self.sock: socket.socket | None = None
        self._next_attempt = 0.0
        self._connect(self.CONNECT_TIMEOUT, raise_errors=True)

    def _connect(self, timeout: float, raise_errors: bool = False) -> None:
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.settimeout(timeout)
        try:
            sock.connect((self.endpoint.host, self.endpoint.port))
        except OSError:
            sock.close()
            if raise_errors:
                raise
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.sock = sock
        self._connected(sock.fileno(), "connected")

    def maintain(self, now: float) -> None:
        if self.sock is None and now >= self._next_attempt:
            self._next_attempt = now + RECONNECT_INTERVAL
            self._connect(0.2)

    def _send(self, data: bytearray) -> int:
        assert self.sock is not None
        return self.sock.send(data)

    def _recv(self, n: int) -> bytes:
        assert self.sock is not None
        return self.sock.recv(n)

    def _drop_connection(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        self._next_attempt = time.monotonic() + RECONNECT_INTERVAL

    def close(self) -> None:
        self._drop_connection()


class SerialTransport(_StreamTransport):
    """A serial device at a baud rate, raw 8N1 without flow control, opened with pyserial.

    A pseudo-terminal ignores the baud rate (it does not pace bytes); :func:`serial_capacity` says what
    a real line of that rate carries. A device that fails (unplugged, the other end of a pty closed) is
    reopened once a second.
    """

    peer = "device"

    def __init__(self, endpoint: Endpoint) -> None:
        super().__init__(endpoint)
        self.port = None
        self._next_attempt = 0.0
        self._open(raise_errors=True)

    def _open(self, raise_errors: bool = False) -> None:
        import serial  # pyserial; imported here so that network-only runs need not load it

        try:
            port = serial.Serial(self.endpoint.device, self.endpoint.baud, timeout=0, write_timeout=0,
                                 rtscts=False, dsrdtr=False, xonxoff=False)
        except (serial.SerialException, OSError, ValueError):
            if raise_errors:
                raise
            return
        fd = port.fileno()
        fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) | os.O_NONBLOCK)
        self.port = port
        self._connected(fd, f"opened at {self.endpoint.baud} baud")

    def maintain(self, now: float) -> None:
        if self.port is None and now >= self._next_attempt:
            self._next_attempt = now + RECONNECT_INTERVAL
            self._open()

    def _send(self, data: bytearray) -> int:
        assert self._fd is not None
        return os.write(self._fd, data)

    def _recv(self, n: int) -> bytes:
        assert self._fd is not None
        try:
            data = os.read(self._fd, n)
        except OSError as exc:
            if exc.errno == errno.EAGAIN:
                raise BlockingIOError from None
            raise
        if not data:
            # A raw tty (VMIN 0) reads nothing when nothing is there; a device that went away raises
            # (EIO from a pty whose other side closed), so an empty read is not an end of file here.
            raise BlockingIOError
        return data

    def _drop_connection(self) -> None:
        if self.port is not None:
            try:
                self.port.close()
            except OSError:
                pass
            self.port = None
        self._next_attempt = time.monotonic() + RECONNECT_INTERVAL

    def close(self) -> None:
        self._drop_connection()


def open_transport(endpoint: Endpoint) -> Transport:
    """Open the transport an endpoint names.

    Raises
    ------
    OSError
        Address in use or not ours, connection refused, no such device (the caller exits 1).
    """
    if endpoint.kind in ("udpout", "udpin"):
        return UdpTransport(endpoint)
    if endpoint.kind == "tcpin":
        return TcpServerTransport(endpoint)
    if endpoint.kind == "tcp":
        return TcpClientTransport(endpoint)
    try:
        return SerialTransport(endpoint)
    except ImportError:
        raise OSError(f"{endpoint.text}: serial links need pyserial (pip install pyserial)") from None
    except Exception as exc:   # pyserial's SerialException and ValueError: the device cannot be used
        raise OSError(f"{endpoint.device}: {exc}") from None


def serial_capacity(baud: int) -> float:
    """Bytes per second a serial line carries at ``baud`` (8N1: 10 bit times per byte)."""
    return baud / 10.0
