"""``--connect`` strings: pymavlink's forms, checked before anything is opened (DESIGN §3, issue 8).

Accepted: ``udpin:HOST:PORT`` (bind; the vehicle is pinned to the first address heard),
``udpout:HOST:PORT`` (send first), ``udpbcast:HOST:PORT``, ``udp:HOST:PORT`` (= udpin), ``tcp:HOST:PORT``
(connect), ``tcpin:HOST:PORT`` (listen for one client), and a serial device: ``DEVICE,BAUD``
(``/dev/ttyAMA0,921600``), ``serial:DEVICE:BAUD`` (``serial:/dev/ttyUSB0:57600``) or a bare device
path (57600 baud, as the autopilots' TELEM ports default to). Anything else is a usage error (exit 2)
that says what was expected.
"""

from __future__ import annotations

from dataclasses import dataclass

from companion.config import ConfigError

NETWORK_KINDS = ("udpin", "udpout", "udpbcast", "udp", "tcp", "tcpin")
DEFAULT_BAUD = 57600
EXPECTED = ("expected udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT, "
            "or a serial device as DEVICE,BAUD (/dev/ttyAMA0,921600) or serial:DEVICE:BAUD")


@dataclass(frozen=True)
class Endpoint:
    """A parsed ``--connect``.

    Attributes
    ----------
    kind : str
        udpin, udpout, udpbcast, tcp, tcpin or serial.
    host, port : str, int
        Network address (network kinds).
    device, baud : str, int
        Serial device path and baud rate (serial).
    """

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    @property
    def is_udp(self) -> bool:
        return self.kind.startswith("udp")

    @property
    def pymavlink_device(self) -> str:
        """The device string pymavlink's ``mavlink_connection`` takes (serial: the path alone)."""
        if self.kind == "serial":
            return self.device
        return f"{self.kind}:{self.host}:{self.port}"

    def __str__(self) -> str:
        return f"{self.device} at {self.baud} baud" if self.kind == "serial" else self.pymavlink_device


def _bad(text: str, why: str = "") -> ConfigError:
    return ConfigError("--connect", repr(text), f"{why + '; ' if why else ''}{EXPECTED}")


def _port(text: str, value: str) -> int:
    try:
        port = int(value)
    except ValueError:
        raise _bad(text, f"port {value!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise _bad(text, f"port {port} is outside 0..65535")
    return port


def _baud(text: str, value: str) -> int:
    try:
        baud = int(value)
    except ValueError:
        raise _bad(text, f"baud rate {value!r} is not a number") from None
    if baud <= 0:
        raise _bad(text, f"baud rate {baud} must be positive")
    return baud


def parse_connect(text: str) -> Endpoint:
    """Parse a ``--connect`` string.

    Raises
    ------
    ConfigError
        A malformed string (exit status 2 at the command line), naming what was expected.
    """
    text = text.strip()
    kind, sep, rest = text.partition(":")
    if sep and kind in NETWORK_KINDS:
        host, sep2, port = rest.rpartition(":")
        if not sep2 or not host or not port:
            raise _bad(text, f"{kind} needs HOST:PORT")
        return Endpoint("udpin" if kind == "udp" else kind, host=host, port=_port(text, port))
    if sep and kind == "serial":
        device, sep2, baud = rest.rpartition(":")
        if not sep2 or not device:
            raise _bad(text, "serial needs DEVICE:BAUD")
        return Endpoint("serial", device=device, baud=_baud(text, baud))
    if text.startswith("/") or text.upper().startswith("COM"):
        device, sep2, baud = text.partition(",")
        if not device or (sep2 and not baud):
            raise _bad(text)
        return Endpoint("serial", device=device, baud=_baud(text, baud) if sep2 else DEFAULT_BAUD)
    raise _bad(text)
