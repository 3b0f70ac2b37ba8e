"""Helpers for the sim_bridge protocol tests: the simulator as a subprocess and a pymavlink client.

The client binds ``udpin:127.0.0.1:0`` (a free port chosen by the OS, so tests cannot collide) and the
simulator is started with ``--mavlink udpout:127.0.0.1:PORT``. Timeouts here are generous guards for
a slow, busy machine; the tests judge behaviour, never wall-clock timing.
"""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from companion.testing import ManagedProcess

TICK_TYPES = frozenset({"ATTITUDE", "LOCAL_POSITION_NED", "ALTITUDE", "GLOBAL_POSITION_INT",
                        "EXTENDED_SYS_STATE"})
GUARD = 30.0   # s of wall time before a wait gives up (a guard, not a measurement)


class SimBridge:
    """``python -m sim_bridge.cli`` as a separate OS process, sending to ``port`` (the loopback kit's
    :class:`companion.testing.ManagedProcess`: output in files, stopped by signal then kill)."""

    def __init__(self, port: int | None, *args: str, ports: Sequence[int] = (),
                 links: Sequence[str] = ()) -> None:
        cmd = [sys.executable, "-m", "sim_bridge.cli"]
        for p in ([port] if port is not None else []) + list(ports):
            cmd += ["--mavlink", f"udpout:127.0.0.1:{p}"]
        for url in links:   # any other link (tcpin:..., a serial device)
            cmd += ["--mavlink", url]
        self.proc = ManagedProcess([*cmd, *args], separate=True)

    @property
    def stdout(self) -> str:
        return self.proc.stdout()

    @property
    def stderr(self) -> str:
        return self.proc.stderr()

    def stop(self, sig: int = signal.SIGTERM) -> int:
        """Signal the process (if still running), wait for it (killed after GUARD s); its exit status."""
        return self.proc.stop(sig, GUARD)

    def wait(self, timeout: float = GUARD) -> int:
        """Wait for the exit (killed after ``timeout`` s); its exit status."""
        try:
            return self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            return self.proc.kill()

    def __enter__(self) -> SimBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.proc.kill()


@dataclass
class Tick:
    """One tick as the client received it: its time and its messages by type."""

    time_boot_ms: int
    msgs: dict[str, Any] = field(default_factory=dict)
    order: list[str] = field(default_factory=list)


class Client:
    """A pymavlink client in the test process (default ids 1/191, the companion's)."""

    def __init__(self, sysid: int = 1, compid: int = 191, signing_key: bytes | None = None,
                 url: str = "udpin:127.0.0.1:0") -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=sysid, source_component=compid,
                                               dialect="common")
        if signing_key is not None:
            self.conn.setup_signing(signing_key, sign_outgoing=True)
        self.port: int = self.conn.port.getsockname()[1]
        self.sysid, self.compid = sysid, compid
        self.statustexts: list[str] = []
        self.acks: list[Any] = []
        self.heartbeat: Any = None
        self.other: list[Any] = []
        self._group: list[Any] = []
        self.last_tick_ms = -1

    @property
    def mav(self) -> Any:
        return self.conn.mav

    def close(self) -> None:
        self.conn.close()

    # ------------------------------------------------------------ receiving

    def _recv(self, timeout: float) -> Any:
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return None
        t = m.get_type()
        if t == "STATUSTEXT":
            self.statustexts.append(m.text)
        elif t == "COMMAND_ACK":
            self.acks.append(m)
        elif t == "HEARTBEAT" and m.get_srcSystem() == 1 and m.get_srcComponent() == 1:
            self.heartbeat = m
        return m

    def wait(self, mtype: str, cond: Callable[[Any], bool] | None = None, timeout: float = GUARD) -> Any:
        """The next message of ``mtype`` satisfying ``cond``; AssertionError after ``timeout`` s."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self._recv(0.2)
            if m is not None and m.get_type() == mtype and (cond is None or cond(m)):
                return m
        raise AssertionError(f"no {mtype} within {timeout} s")

    def wait_statustext(self, needle: str, timeout: float = GUARD) -> str:
        for text in self.statustexts:
            if needle in text:
                return text
        m = self.wait("STATUSTEXT", lambda m: needle in m.text, timeout)
        return m.text

    def drain(self, seconds: float) -> list[Any]:
        """Everything received during ``seconds`` of wall time."""
        out = []
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            m = self._recv(0.05)
            if m is not None:
                out.append(m)
        return out

    def next_tick(self, timeout: float = GUARD, allow_repeat: bool = False) -> Tick:
        """The next tick newer than the last one returned (or a repeat of it if ``allow_repeat``)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self._recv(0.2)
            if m is None:
                continue
            t = m.get_type()
            if t in TICK_TYPES:
                self._group.append(m)
            elif t == "SYSTEM_TIME":
                group, self._group = self._group, []
                ms = m.time_boot_ms
                if ms > self.last_tick_ms or (allow_repeat and ms == self.last_tick_ms):
                    self.last_tick_ms = ms
                    tick = Tick(ms)
                    for g in group:
                        tick.msgs[g.get_type()] = g
                        tick.order.append(g.get_type())
                    tick.order.append("SYSTEM_TIME")
                    tick.msgs["SYSTEM_TIME"] = m
                    return tick
        raise AssertionError(f"no tick within {timeout} s")

    # ------------------------------------------------------------ sending

    def command(self, command: int, *params: float, target: tuple[int, int] = (1, 1),
                timeout: float = 10.0) -> Any:
        """Send a COMMAND_LONG and return its COMMAND_ACK (AssertionError if none)."""
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        self.mav.command_long_send(target[0], target[1], command, 0, *p)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for i, a in enumerate(self.acks):
                if a.command == command:
                    return self.acks.pop(i)
            self._recv(0.1)
        raise AssertionError(f"no COMMAND_ACK for {command}")

    def rates(self, rates: Sequence[float], thrust: float, time_boot_ms: int = 0,
              target: tuple[int, int] = (1, 1)) -> None:
        self.mav.set_attitude_target_send(time_boot_ms, target[0], target[1], 128, [1.0, 0.0, 0.0, 0.0],
                                          rates[0], rates[1], rates[2], thrust)

    def motors(self, u: Sequence[float], time_boot_ms: int = 0, lockstep: bool = True) -> None:
        controls = list(u) + [0.0] * 12
        self.mav.hil_actuator_controls_send(time_boot_ms * 1000, controls, 128, 1 if lockstep else 0)


def altitude_of(tick: Tick, last: float) -> tuple[float, float]:
    """(altitude up, climb rate up) from LOCAL_POSITION_NED, or ``(last, 0)`` when absent."""
    lp = tick.msgs.get("LOCAL_POSITION_NED")
    if lp is None:
        return last, 0.0
    return -lp.z, -lp.vz


def hover_thrust_law(target: float, hover: float) -> Callable[[float, float], float]:
    """Trivial altitude PD on collective thrust (0..1), for a hover client."""
    def law(h: float, climb: float) -> float:
        return min(0.9, max(0.1, hover + 0.15 * (target - h) - 0.2 * climb))
    return law


def read_truth(path: str | Path) -> list[dict[str, Any]]:
    """Rows of a truth log, numbers as float (armed int, mode str)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        d: dict[str, Any] = {k: float(v) for k, v in r.items() if k not in ("armed", "mode")}
        d["armed"] = int(r["armed"])
        d["mode"] = r["mode"]
        out.append(d)
    return out


def get_param(client: Client, name: str) -> Any:
    """The PARAM_VALUE answering a PARAM_REQUEST_READ of ``name``."""
    client.mav.param_request_read_send(1, 1, name.encode("ascii"), -1)
    return client.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout=10)


def get_hover_thrust(client: Client) -> float:
    """MPC_THR_HOVER read from the vehicle."""
    return float(get_param(client, "MPC_THR_HOVER").param_value)


def free_tcp_port() -> int:
    """A TCP port free now on 127.0.0.1 (the OS's choice)."""
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


__all__ = ["GUARD", "Client", "SimBridge", "Tick", "altitude_of", "free_tcp_port", "get_hover_thrust",
           "get_param", "hover_thrust_law", "mavlink", "read_truth"]
