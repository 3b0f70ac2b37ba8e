"""Loopback flights for tests: ``sim-bridge`` and ``companion run`` as two OS processes, judged.

A user's CI (and this project's own tests) flies one flight with :func:`fly`, or with the context
manager :class:`LoopbackFlight` when the test must act on the running processes, and checks the figures
with :func:`assert_within`::

    from companion.testing import assert_within, fly

    result = fly("out/rates_px4", config="my_vehicle.yaml", output="rates", personality="px4")
    assert_within(result, {"roll": 0.8, "pitch": 0.8, "yaw": 1.5, "z": 0.1})

Each flight is two real processes over real UDP sockets on loopback: the simulator (``python -m
sim_bridge.cli``, the autopilot's role) sends to the companion's ``udpin`` port, optionally through
``mavlink-fault-proxy`` (:mod:`sim_bridge.fault_proxy`) for loss and delay. Lockstep by default (the
same flight on a busy machine as on an idle one), the wall clock as an option. The pytest plugin
(:mod:`companion.testing.pytest_plugin`, the ``pytest11`` entry point ``loopback``) puts a ``loopback``
fixture around :func:`fly` that flies into pytest's ``tmp_path``.

Free ports. The companion binds the port the kit found free a moment before; another process (a
second pytest-xdist worker, say) may bind the same port in between. The companion then exits 1 saying
the port is busy before anything flew, and the kit starts both processes again on a new port (up to
:data:`PORT_ATTEMPTS` times; ``FlightResult.attempts`` counts them). The fault proxy binds port 0
itself and reports the port it got. Nothing is shared between flights: no fixed port, every file in
the flight's own folder, no module state.

Processes are always stopped: when the companion exits, when the simulator exits first (a crash: the
companion is stopped, the simulator's last lines of stderr go into the result), at the time limit, or on
any exception in the test (``finally``): SIGINT (the programs' normal stop: logs complete, the
companion lands), a wait, then SIGKILL. Both run in their own session, and on Linux die with the test
process should it be killed.

The figures are those of the project's own tools, in the units people read (deg, deg/s; m, m/s):

* ``truth.*``: :func:`companion.metrics.compute_metrics`, the truth-based figures of ``companion demo``
  (the simulator's true state against the reference model driven by the logged commands):
  ``max_ref_deviation``, ``rms_ref_deviation``, ``rms_rate_estimate_error`` per channel;
* ``log.*``: :func:`companion.log_metrics.judge_flight`, the figures a flight log alone gives (what a
  real autopilot allows): ``max_deviation`` (each channel over its own steps), ``max_deviation_whole``,
  and ``log.yaw_wander`` (yaw held while roll and pitch fly);
* ``summary.*``: the companion's own ``FLIGHT.summary.json``, as ``companion run`` prints it at exit:
  ``max_meas_deviation``, ``rms_meas_deviation`` per channel.

Channels are ``roll``, ``pitch``, ``yaw`` and ``z`` (altitude). A figure's full name is
``JUDGE.FIGURE.CHANNEL`` (``truth.max_ref_deviation.roll``); :func:`assert_within` also takes the
channel alone, meaning the judge's maximum deviation.

This module imports only the standard library when it is imported (pytest loads its plugin at start-up);
numpy and the project's metrics are imported when a flight is judged.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import hashlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from companion.config import Config, ControllerConfig
    from companion.log_metrics import LogFigures
    from companion.metrics import FlightMetrics

__all__ = [
    "CONDITIONS",
    "PERSONALITIES",
    "PORT_ATTEMPTS",
    "FlightFailedError",
    "FlightResult",
    "LoopbackError",
    "LoopbackFlight",
    "ManagedProcess",
    "OutOfBoundsError",
    "ProcessOutcome",
    "SimBridgeProcess",
    "assert_within",
    "condition_overrides",
    "figure_names",
    "fly",
    "free_tcp_port",
    "free_udp_port",
]

#: Bundled autopilot personalities (``sim-bridge --autopilot NAME``); a path to a YAML file holding an
#: ``autopilot:`` section (the profiles' own format) is a personality too.
PERSONALITIES = ("px4", "px4_ideal", "ardupilot")
#: DESIGN §6's conditions by name (:mod:`companion.evaluation.conditions`): what the simulated vehicle
#: does differently from what the companion was told.
CONDITIONS = ("nominal", "noise_x5", "mass_inertia", "latency_20ms", "rate_gain")
#: Flights started again on a new port when the companion found its port taken (see the module docstring).
PORT_ATTEMPTS = 4
#: Wall-clock guards of a lockstep flight on a busy machine: a process starved for a while must not end
#: the flight through the simulator's real-time fallback or the companion's link-loss timeout.
PATIENT_SIM = {"autopilot.lockstep_fallback_timeout": 10.0}
PATIENT_COMPANION = {"controller.link.link_loss_timeout": 10.0}

_ENV = {"MAVLINK20": "1", "PYTHONUNBUFFERED": "1"}
_PR_SET_PDEATHSIG = 1   # Linux prctl: a signal for the child when its parent dies
_CHANNELS = ("roll", "pitch", "yaw", "z")
_BUSY = re.compile(r"UDP port \d+ on \S+ is busy")
_PROXY_PORT = re.compile(r"vehicle -> [\d.]+:(\d+) ->")
_SIM_EXIT = {0: "stopped normally", 1: "could not start", 2: "usage or configuration error",
             5: "physics termination"}


class LoopbackError(ValueError):
    """A flight asked for with a mistake (a key, a name, a file): one line naming it; nothing was started."""


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that nobody uses right now (the OS's choice; it may be taken a moment later).

    Parameters
    ----------
    host : str
        Address to probe (loopback by default).

    Returns
    -------
    int
        The port number.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` free right now (the OS's choice), e.g. for ``sim-bridge --mavlink tcpin:...``."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM it should the test process die (Linux; elsewhere nothing)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


def _tail(text: str, lines: int = 8) -> str:
    kept = [ln.rstrip() for ln in text.splitlines() if ln.strip()]
    return "\n".join(kept[-lines:])


class ManagedProcess:
    """One of our programs as a separate OS process, its output in files (no pipe can fill up and block it).

    Like :class:`subprocess.Popen` where tests need it (``pid``, ``poll``, ``wait``, ``send_signal``,
    ``kill``, ``communicate``, ``returncode``), plus :meth:`stop` (signal, wait, kill) and the output
    so far at any time. It runs in its own session (a terminal's Ctrl-C reaches only the test, which
    stops it) and, on Linux, gets SIGTERM should the test process die.

    Parameters
    ----------
    cmd : sequence of str
        The command line (``sys.executable -m ...``).
    log : Path, optional
        File for the process's output; None keeps it in an anonymous temporary file.
    env : mapping, optional
        Extra environment variables (MAVLink 2 and unbuffered output are always set).
    separate : bool
        Keep stderr apart from stdout (in ``LOG.stderr``, or a second temporary file); by default both
        go to one file, in the order written.
    cwd : Path, optional
        Its working directory (default: the test's).
    """

    def __init__(self, cmd: Sequence[str], log: Path | None = None, env: Mapping[str, str] | None = None, *,
                 separate: bool = False, cwd: str | os.PathLike[str] | None = None) -> None:
        self.cmd = [str(c) for c in cmd]
        self.log = log
        self._out = open(log, "w+b") if log is not None else tempfile.TemporaryFile()
        self._err = None
        self.err_log = log.with_name(log.name + ".stderr") if separate and log is not None else None
        if separate:
            self._err = open(self.err_log, "w+b") if self.err_log is not None else tempfile.TemporaryFile()
        self.killed = False
        self.proc = subprocess.Popen(self.cmd, env={**os.environ, **_ENV, **(env or {})}, stdin=subprocess.DEVNULL,
                                     stdout=self._out, stderr=self._err or subprocess.STDOUT,
                                     start_new_session=True, preexec_fn=_die_with_parent, cwd=cwd)

    @property
    def pid(self) -> int:
        """The process id."""
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        """The exit status once it has been waited for (negative: the signal that ended it)."""
        return self.proc.returncode

    def poll(self) -> int | None:
        """The exit status, or None while running."""
        return self.proc.poll()

    def wait(self, timeout: float | None = None) -> int:
        """Wait for the exit (:class:`subprocess.TimeoutExpired` after ``timeout`` s); the exit status."""
        return self.proc.wait(timeout=timeout)

    def send_signal(self, sig: int) -> None:
        """Send ``sig`` if it still runs."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)

    @staticmethod
    def _read(f: Any, path: Path | None = None) -> str:
        if f is None or f.closed:   # closed: still readable from its log file, if it had one
            return path.read_text(encoding="utf-8", errors="replace") if path is not None and path.exists() else ""
        f.flush()
        f.seek(0)
        text = f.read().decode("utf-8", errors="replace")
        f.seek(0, os.SEEK_END)
        return text

    def stdout(self) -> str:
        """What it wrote on stdout so far (and stderr, unless ``separate``)."""
        return self._read(self._out, self.log)

    def stderr(self) -> str:
        """What it wrote on stderr so far (with ``separate``; else it is in :meth:`stdout`)."""
        return self._read(self._err, self.err_log)

    def output(self) -> str:
        """Everything it wrote so far, stdout then stderr."""
        return self._read(self._out, self.log) + self._read(self._err, self.err_log)

    def tail(self, lines: int = 8) -> str:
        """The last ``lines`` non-empty lines of its output."""
        return _tail(self.output(), lines)

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        """Wait for the exit, as :meth:`subprocess.Popen.communicate`; (stdout, stderr) as text."""
        self.proc.wait(timeout=timeout)
        return self.stdout(), self.stderr()

    def stop(self, sig: int = signal.SIGINT, grace: float = 30.0) -> int:
        """Signal the process (if running), wait up to ``grace`` s, then kill it; returns the exit status."""
        if self.proc.poll() is None:
            self.send_signal(sig)
            try:
                self.proc.wait(timeout=grace)
            except subprocess.TimeoutExpired:
                self.kill()
        return int(self.proc.returncode)

    def kill(self) -> int:
        """SIGKILL (works on a stopped process too) and reap; returns the exit status."""
        if self.proc.poll() is None:
            self.killed = True
            with contextlib.suppress(ProcessLookupError):
                self.proc.kill()
            self.proc.wait()
        return int(self.proc.returncode)

    def close(self) -> None:
        """Kill it if it still runs, and close its files."""
        self.kill()
        for f in (self._out, self._err):
            if f is not None:
                f.close()

    def __enter__(self) -> ManagedProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.kill()


def _module_cmd(module: str, args: Iterable[str]) -> list[str]:
    return [sys.executable, "-m", module, *args]


def _set_items(values: Mapping[str, Any] | Sequence[str] | None) -> list[str]:
    """``KEY=VALUE`` strings from a mapping (values as JSON, which is YAML) or from strings as given."""
    if not values:
        return []
    if isinstance(values, Mapping):
        return [f"{k}={json.dumps(v)}" for k, v in values.items()]
    if isinstance(values, str):
        raise LoopbackError(f"overrides: expected KEY=VALUE strings or a mapping, got the string {values!r}")
    return [str(v) for v in values]


def _set_flags(items: Iterable[str]) -> list[str]:
    return [a for item in items for a in ("--set", item)]


class SimBridgeProcess(ManagedProcess):
    """``sim-bridge`` running, sending to UDP ports on loopback, for a user's own MAVLink code.

    Race-free use: bind your client first on port 0 (``udpin:127.0.0.1:0``), then start the simulator
    with that port. Without ``port`` a free one is picked and :attr:`url` is what to connect with.

    Parameters
    ----------
    port : int, optional
        Where the simulator sends (``--mavlink udpout:127.0.0.1:PORT``); None picks a free port.
    args : sequence of str
        Further ``sim-bridge`` flags (``--lockstep``, ``--autopilot ardupilot``, ``--truth-log F``, ...).
    ports : sequence of int
        More UDP ports to send to (a ground station's).
    links : sequence of str
        Any other link URL (``tcpin:127.0.0.1:5760``, a serial device).
    log : Path, optional
        File for its stderr (it writes nothing on stdout).
    separate : bool
        Keep stdout and stderr apart (:class:`ManagedProcess`).
    """

    def __init__(self, port: int | None = None, args: Sequence[str] = (), *, ports: Sequence[int] = (),
                 links: Sequence[str] = (), log: Path | None = None, separate: bool = False) -> None:
        self.port = free_udp_port() if port is None and not links and not ports else port
        cmd: list[str] = []
        for p in ([self.port] if self.port is not None else []) + list(ports):
            cmd += ["--mavlink", f"udpout:127.0.0.1:{p}"]
        for url in links:
            cmd += ["--mavlink", url]
        super().__init__(_module_cmd("sim_bridge.cli", [*cmd, *args]), log, separate=separate)

    @property
    def url(self) -> str:
        """The connection string that receives the simulator (``udpin:127.0.0.1:PORT``)."""
        return f"udpin:127.0.0.1:{self.port}"

    def __enter__(self) -> SimBridgeProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop(grace=30.0)
        self.close()


@dataclass
class ProcessOutcome:
    """How one process of a flight ended.

    Attributes
    ----------
    name : str
        ``companion``, ``sim-bridge`` or ``fault-proxy``.
    command : list of str
        Its command line.
    pid : int
    exit_code : int or None
        Its exit status (negative: the signal that ended it), None if it never started.
    reason : str
        Why it ended, in words (the companion's ``exit_reason``; the simulator's last line).
    killed : bool
        It had to be killed (it did not stop on its signal).
    log : Path or None
        Its output (stdout and stderr).
    tail : str
        The last lines of that output.
    """

    name: str
    command: list[str]
    pid: int
    exit_code: int | None
    reason: str
    killed: bool
    log: Path | None
    tail: str


@dataclass
class FlightResult:
    """One loopback flight: how both processes ended, the files, the figures.

    Attributes
    ----------
    name : str
        The flight's name (its folder's last part by default).
    folder : Path
        Where every file of the flight is (kept, whatever the outcome).
    ok : bool
        Flown to the end: the companion exited 0 (scenario flown, landed, disarmed), the simulator 0, no
        time limit reached.
    reason : str
        One line: ``flown`` or what went wrong.
    companion, simulator : ProcessOutcome
    proxy : ProcessOutcome or None
        The fault proxy, when faults were asked for.
    timed_out : bool
        The time limit was reached and the processes were stopped.
    attempts : int
        Starts needed (more than 1: the companion's port was taken by someone else, see the module).
    files : dict of str to Path
        Every file written: ``flight``, ``timing``, ``summary``, ``truth``, ``companion_log``,
        ``sim_log``, ``proxy_log``, ``sim_config``, ``result``, plus ``plot:NAME`` for figures.
    summary : dict or None
        The companion's FLIGHT.summary.json.
    truth : FlightMetrics or None
        Truth-judged figures (:func:`companion.metrics.compute_metrics`), SI units.
    log : LogFigures or None
        Log-judged figures (:func:`companion.log_metrics.judge_flight`), SI units.
    figures : dict of str to float
        Every figure by full name (``truth.max_ref_deviation.roll``) in deg, deg/s, m, m/s
        (:func:`figure_names`); NaN where not measured.
    wall_s : float
        Wall time from the companion's start to the end, s.
    sim_s : float
        Simulated time in the truth log, s (NaN without one).
    lockstep_fallbacks : int or None
        The simulator's count of real-time fallbacks (0 in a deterministic lockstep run).
    notes : list of str
        Anything the kit noticed on the way (a figure that could not be computed, a port retry).
    """

    name: str
    folder: Path
    ok: bool
    reason: str
    companion: ProcessOutcome
    simulator: ProcessOutcome
    proxy: ProcessOutcome | None = None
    timed_out: bool = False
    attempts: int = 1
    files: dict[str, Path] = field(default_factory=dict)
    summary: dict[str, Any] | None = None
    truth: FlightMetrics | None = None
    log: LogFigures | None = None
    figures: dict[str, float] = field(default_factory=dict)
    wall_s: float = math.nan
    sim_s: float = math.nan
    lockstep_fallbacks: int | None = None
    notes: list[str] = field(default_factory=list)
    controller: ControllerConfig | None = dataclasses.field(default=None, repr=False)

    @property
    def pids(self) -> list[int]:
        """Process ids of every process the flight started (all ended by now)."""
        return [p.pid for p in (self.companion, self.simulator, self.proxy) if p is not None and p.pid > 0]

    def log_digests(self) -> dict[str, str]:
        """SHA-256 (hex) of the flight log and of the truth log's rows up to the flight log's last t.

        A lockstep flight is deterministic on one machine and one set of library versions, so these
        say whether a change moved a single logged number (a speed change must not). The truth log is
        cut at the companion's last row: after the companion has gone the simulator runs on in real
        time, so the rows beyond it depend on the wall clock.

        Returns
        -------
        dict of str to str
            ``flight`` and ``truth``: 64 hex digits each.

        Raises
        ------
        LoopbackError
            The flight wrote no flight log or no truth log, or the flight log has no rows.
        """
        texts = {}
        for role in ("flight", "truth"):
            path = self.files.get(role)
            if path is None or not path.is_file():
                raise LoopbackError(f"flight {self.name!r} wrote no {role} log")
            texts[role] = path.read_bytes()
        flight_rows = texts["flight"].splitlines()
        if len(flight_rows) < 2:
            raise LoopbackError(f"{self.files['flight']}: no rows")
        t_column = flight_rows[0].split(b",").index(b"t")
        last_t = float(flight_rows[-1].split(b",")[t_column])
        truth_lines = texts["truth"].splitlines(keepends=True)
        truth_t = truth_lines[0].rstrip(b"\r\n").split(b",").index(b"t")
        kept = [truth_lines[0]] + [line for line in truth_lines[1:] if float(line.split(b",")[truth_t]) <= last_t]
        return {"flight": hashlib.sha256(texts["flight"]).hexdigest(),
                "truth": hashlib.sha256(b"".join(kept)).hexdigest()}

    def describe(self) -> str:
        """A few lines for people: outcome, wall and simulated time, the main figures, the folder."""
        lines = [f"loopback flight {self.name!r}: {self.reason}",
                 f"  companion exit {self.companion.exit_code}: {self.companion.reason}",
                 f"  sim-bridge exit {self.simulator.exit_code}: {self.simulator.reason}"]
        if math.isfinite(self.wall_s):
            rtf = self.sim_s / self.wall_s if math.isfinite(self.sim_s) and self.wall_s > 0 else math.nan
            lines.append(f"  {self.sim_s:.1f} s simulated in {self.wall_s:.1f} s wall ({rtf:.1f}x real time), "
                         f"lockstep fallbacks {self.lockstep_fallbacks}")
        for judge, fig in (("truth", "max_ref_deviation"), ("log", "max_deviation")):
            vals = [f"{ch} {self.figures.get(f'{judge}.{fig}.{ch}', math.nan):.3f}" for ch in _CHANNELS]
            lines.append(f"  {judge}.{fig} (deg; z m): " + ", ".join(vals))
        lines.append(f"  files in {self.folder}")
        return "\n".join(lines)


#: Each judge's maximum deviation: the figure a bound on a bare channel name means.
_MAX_FIGURE = {"truth": "max_ref_deviation", "log": "max_deviation", "summary": "max_meas_deviation"}


def figure_names() -> list[str]:
    """Every figure :attr:`FlightResult.figures` holds, by full name.

    Returns
    -------
    list of str
        ``truth.{max_ref_deviation,rms_ref_deviation,rms_rate_estimate_error}.CH``,
        ``log.{max_deviation,max_deviation_whole}.CH``, ``log.yaw_wander``,
        ``summary.{max_meas_deviation,rms_meas_deviation}.CH`` for CH in roll, pitch, yaw, z.
    """
    names = [f"truth.{f}.{ch}" for f in ("max_ref_deviation", "rms_ref_deviation", "rms_rate_estimate_error")
             for ch in _CHANNELS]
    names += [f"log.{f}.{ch}" for f in ("max_deviation", "max_deviation_whole") for ch in _CHANNELS]
    names.append("log.yaw_wander")
    names += [f"summary.{f}.{ch}" for f in ("max_meas_deviation", "rms_meas_deviation") for ch in _CHANNELS]
    return names


def _unit(name: str) -> str:
    ch = name.rsplit(".", 1)[-1]
    rate = ".rms_rate_estimate_error." in name
    if ch == "z":
        return "m/s" if rate else "m"
    return "deg/s" if rate else "deg"


def _people(value: float | None, name: str) -> float:
    """SI (rad, m) to the figure's unit (deg, m); None and non-numbers to NaN."""
    if value is None or not isinstance(value, (int, float)):
        return math.nan
    return float(value) if name.endswith(".z") else math.degrees(float(value))


def _collect_figures(truth: FlightMetrics | None, log: LogFigures | None,
                     summary: Mapping[str, Any] | None) -> dict[str, float]:
    out = dict.fromkeys(figure_names(), math.nan)
    if truth is not None:
        for ch, vals in truth.channels.items():
            for f in ("max_ref_deviation", "rms_ref_deviation", "rms_rate_estimate_error"):
                out[f"truth.{f}.{ch}"] = _people(vals.get(f), f"truth.{f}.{ch}")
    if log is not None:
        for f in ("max_deviation", "max_deviation_whole"):
            for ch, v in getattr(log, f).items():
                out[f"log.{f}.{ch}"] = _people(v, f"log.{f}.{ch}")
        out["log.yaw_wander"] = _people(log.yaw_wander, "log.yaw_wander")
    if summary is not None:
        for ch, vals in (summary.get("channels") or {}).items():
            for f in ("max_meas_deviation", "rms_meas_deviation"):
                out[f"summary.{f}.{ch}"] = _people(vals.get(f), f"summary.{f}.{ch}")
    return out


class FlightFailedError(AssertionError):
    """The flight did not end as flown (a non-zero exit, a crash, the time limit)."""


class OutOfBoundsError(AssertionError):
    """A figure of the flight is beyond its bound (the message names channel, figure, excess, bound, folder)."""


def _files_line(result: FlightResult) -> str:
    names = sorted(p.name for p in result.files.values())
    return f"files kept in {result.folder}: " + ", ".join(names)


def _save_plots(result: FlightResult) -> None:
    """The demo's figures into the flight's folder, when matplotlib is there (the ``plot`` extra)."""
    if result.controller is None or "flight" not in result.files:
        return
    try:
        import matplotlib
    except ImportError:
        result.notes.append("no plots: matplotlib is not installed (pip install 'hgo-companion[plot]')")
        return
    matplotlib.use("Agg")
    from companion import plots
    from companion.runtime.flight_log import read_csv

    truth = read_csv(result.files["truth"]) if "truth" in result.files else None
    try:
        names = plots.save_flight_figures(plots.flight_series(read_csv(result.files["flight"]), truth,
                                                              result.controller), result.folder, result.name)
    except Exception as exc:   # a figure must never hide the failure it was drawn for
        result.notes.append(f"no plots: {type(exc).__name__}: {exc}")
        return
    for n in names:
        result.files[f"plot:{Path(n).name}"] = result.folder / Path(n).name


def assert_within(result: FlightResult, bounds: Mapping[str, float], *, judge: str = "truth",
                  factor: float = 1.0, plots: bool = True) -> None:
    """Assert that the flight was flown and that each figure is within its bound.

    Parameters
    ----------
    result : FlightResult
        From :func:`fly` or :meth:`LoopbackFlight.wait`.
    bounds : mapping of str to float
        Figure → largest value allowed, in the figure's unit (deg, deg/s; m, m/s). A key is a full
        figure name (:func:`figure_names`, e.g. ``log.yaw_wander``, ``truth.rms_rate_estimate_error.roll``)
        or a channel alone (``roll``, ``pitch``, ``yaw``, ``z``), meaning ``judge``'s maximum deviation
        from the reference model.
    judge : {"truth", "log", "summary"}
        Whose maximum deviation a bare channel means: the simulator's truth (default), the flight log
        alone, or the companion's own summary.
    factor : float
        Every bound multiplied by this (e.g. 2 under a mismatch condition).
    plots : bool
        On a failure, save the demo's figures into the flight's folder first (with matplotlib).

    Raises
    ------
    FlightFailedError
        The flight did not end with both processes' exit status 0 (the message has both reasons, the
        simulator's last lines and the folder).
    OutOfBoundsError
        One line per figure beyond its bound: channel, judge and figure, value, by how much, the bound;
        then the folder and its files.
    LoopbackError
        An unknown figure, channel or judge.
    """
    __tracebackhide__ = True   # pytest shows the user's line and this message, not this function's body
    if judge not in _MAX_FIGURE:
        raise LoopbackError(f"judge: unknown judge {judge!r} (expected one of {', '.join(_MAX_FIGURE)})")
    known = set(figure_names())
    resolved: list[tuple[str, float]] = []
    for key, bound in bounds.items():
        name = f"{judge}.{_MAX_FIGURE[judge]}.{key}" if key in _CHANNELS else key
        if name not in known:
            raise LoopbackError(f"bounds: unknown figure {key!r} (expected a channel {', '.join(_CHANNELS)} "
                                f"or a figure name such as truth.max_ref_deviation.roll, log.yaw_wander)")
        resolved.append((name, float(bound) * factor))
    if not result.ok:
        if plots:
            _save_plots(result)
        lines = [f"loopback flight {result.name!r} not flown to the end: {result.reason}",
                 f"  companion exit {result.companion.exit_code}: {result.companion.reason}",
                 f"  sim-bridge exit {result.simulator.exit_code}: {result.simulator.reason}"]
        if result.simulator.tail:
            lines.append("  sim-bridge's last lines:\n    " + result.simulator.tail.replace("\n", "\n    "))
        if result.companion.tail:
            lines.append("  companion's last lines:\n    " + result.companion.tail.replace("\n", "\n    "))
        lines.append("  " + _files_line(result))
        raise FlightFailedError("\n".join(lines))
    over = []
    for name, bound in resolved:
        value = result.figures.get(name, math.nan)
        _, _figure, *rest = name.split(".")
        channel = rest[0] if rest else "yaw"
        unit = _unit(name)
        if not math.isfinite(value):
            over.append(f"{channel}: {name} was not measured (NaN), bound {bound:.4g} {unit}")
        elif value > bound:
            pct = f", {100.0 * (value - bound) / bound:.0f} %" if bound > 0 else ""
            over.append(f"{channel}: {name} = {value:.4g} {unit} exceeds the bound {bound:.4g} {unit} "
                        f"by {value - bound:.4g} {unit}{pct}")
    if over:
        if plots:
            _save_plots(result)
        raise OutOfBoundsError(f"loopback flight {result.name!r} out of bounds:\n  " + "\n  ".join(over)
                                + "\n  " + _files_line(result))


# --------------------------------------------------------------------------- the flight


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(tree, dict):
        out: dict[str, Any] = {}
        for k, v in tree.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: tree}


def condition_overrides(condition: str, sim: Config, model: Config, output: str) -> dict[str, Any]:
    """DESIGN §6's ``condition`` as the simulator's ``--set`` values on top of its configuration ``sim``.

    Parameters
    ----------
    condition : str
        One of :data:`CONDITIONS`.
    sim : Config
        The simulator's configuration as it would fly (file, personality, overrides).
    model : Config
        The companion's (its rate-loop model, for ``rate_gain``).
    output : str
        ``motors`` or ``rates`` (``rate_gain`` exists for the rates output only).

    Returns
    -------
    dict of str to value
        Dotted keys and the values the condition changes.
    """
    from companion.evaluation.conditions import CONDITIONS as TABLE
    from companion.evaluation.config_edit import config_tree

    c = TABLE.get(condition)
    if c is None:
        raise LoopbackError(f"condition: unknown condition {condition!r} (expected one of {', '.join(TABLE)})")
    if output not in c.outputs:
        raise LoopbackError(f"condition: {condition} applies to the {' and '.join(c.outputs)} output only, "
                            f"not {output}")
    sections = ("vehicle", "autopilot", "sim")
    before, after = _flatten(config_tree(sim, sections)), _flatten(config_tree(c.edit(sim, model), sections))
    return {k: v for k, v in after.items() if before.get(k) != v}


@dataclass
class _Plan:
    """Everything a flight needs, checked before anything starts."""

    folder: Path
    name: str
    sim_args: list[str]
    companion_args: list[str]
    proxy_args: list[str] | None
    transport: str
    controller: ControllerConfig
    time_limit: float
    stop_grace: float
    files: dict[str, Path]


def _personality_args(personality: str | os.PathLike[str] | None, sim_config: str | os.PathLike[str] | None,
                      folder: Path) -> tuple[list[str], str | None, Path | None]:
    """sim-bridge's ``--config``/``--autopilot`` flags; the profile name; a derived file (a personality file)."""
    from companion.config import ConfigError, read_config_tree, read_yaml_document

    args = ["--config", str(sim_config)] if sim_config is not None else []
    if personality is None:   # the file's own autopilot section (the bundled file's: px4)
        return args, None, None
    text = str(personality)
    if text in PERSONALITIES:
        return [*args, "--autopilot", text], text, None
    path = Path(personality)
    if not path.is_file():
        raise LoopbackError(f"personality: {text!r} is neither a bundled personality "
                            f"({', '.join(PERSONALITIES)}) nor a file")
    try:
        data = read_yaml_document(path, str(path))
        tree = read_config_tree(sim_config)
    except ConfigError as exc:
        raise LoopbackError(str(exc)) from None
    if not isinstance(data, dict) or set(data) != {"autopilot"}:
        raise LoopbackError(f"personality: {path}: an autopilot profile holds one section, autopilot")
    import yaml

    tree["autopilot"] = data["autopilot"]
    derived = folder / "sim_config.yaml"
    derived.write_text(f"# {sim_config or 'the bundled file'} with the autopilot section of {path}\n"
                       + yaml.safe_dump(tree, sort_keys=False), encoding="utf-8")
    return ["--config", str(derived)], None, derived


def _plan(folder: str | os.PathLike[str] | None, *, config: str | os.PathLike[str] | None,
          sim_config: str | os.PathLike[str] | None, companion_set: Mapping[str, Any] | Sequence[str] | None,
          sim_set: Mapping[str, Any] | Sequence[str] | None, scenario: str | os.PathLike[str] | None,
          output: str, personality: str | os.PathLike[str] | None, seed: int | None, condition: str, clock: str,
          transport: str, faults: Mapping[str, float] | None, duration: float | None, rate: float | None,
          time_limit: float, stop_grace: float, patient: bool, arm: bool, quiet: bool, companion_args: Sequence[str],
          sim_args: Sequence[str], name: str | None) -> _Plan:
    from companion.config import ConfigError, load_config, parse_override_items

    if output not in ("motors", "rates"):
        raise LoopbackError(f"output: expected motors or rates, got {output!r}")
    if clock not in ("lockstep", "wall"):
        raise LoopbackError(f"clock: expected lockstep or wall, got {clock!r}")
    if transport not in ("udp", "tcp"):
        raise LoopbackError(f"transport: expected udp or tcp, got {transport!r}")
    if transport == "tcp" and faults:
        raise LoopbackError("faults: the fault proxy forwards UDP; use transport='udp' with faults")
    for label, v in (("time_limit", time_limit), ("stop_grace", stop_grace)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            raise LoopbackError(f"{label}: must be a positive number of seconds, got {v!r}")
    path = Path(folder) if folder is not None else Path(tempfile.mkdtemp(prefix="loopback_"))
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise LoopbackError(f"folder: {path}: cannot create: {exc.strerror or exc}") from None
    sim_file = sim_config if sim_config is not None else config
    comp_items, sim_items = _set_items(companion_set), _set_items(sim_set)
    try:
        comp_over = parse_override_items(comp_items, "companion_set")
        sim_over = parse_override_items(sim_items, "sim_set")
    except ConfigError as exc:
        raise LoopbackError(str(exc)) from None
    p_args, profile, derived = _personality_args(personality, sim_file, path)
    sim_path = derived if derived is not None else sim_file
    labels = {k: "sim_set" for k in sim_over}
    try:
        model = load_config(config, overrides=comp_over, override_labels={k: "companion_set" for k in comp_over})
        sim_cfg = load_config(sim_path, sections=("vehicle", "autopilot", "sim"), overrides=sim_over,
                              override_labels=labels, autopilot_profile=profile)
        if scenario is not None:
            from companion.scenario import load_scenario

            load_scenario(str(scenario))
    except ConfigError as exc:
        raise LoopbackError(str(exc)) from None
    cond = condition_overrides(condition, sim_cfg, model, output)
    files = {"flight": path / "flight.csv", "timing": path / "flight.timing.csv",
             "summary": path / "flight.summary.json", "truth": path / "truth.csv",
             "companion_log": path / "companion.log", "sim_log": path / "sim.log", "result": path / "result.json"}
    if derived is not None:
        files["sim_config"] = derived
    sim = [*p_args, "--truth-log", str(files["truth"])]
    if clock == "lockstep":
        sim.append("--lockstep")
    if seed is not None:
        sim += ["--seed", str(int(seed))]
    sim += _set_flags(_set_items(PATIENT_SIM if patient and clock == "lockstep" else {}) + sim_items
                      + _set_items(cond))
    sim += list(sim_args)
    comp = ["run", *(["--arm"] if arm else []), "--output", output, "--log", str(files["flight"]),
            *(["--quiet"] if quiet else [])]
    if config is not None:
        comp += ["--config", str(config)]
    if scenario is not None:
        comp += ["--scenario", str(scenario)]
    if duration is not None:
        comp += ["--duration", f"{float(duration)!r}"]
    if rate is not None:
        comp += ["--rate", f"{float(rate)!r}"]
    if profile == "ardupilot" or sim_cfg.autopilot.personality == "ardupilot":
        comp.append("--set-params")   # ArduPilot's flow: the parameters the flight needs (GUID_TIMEOUT...)
    comp += _set_flags(_set_items(PATIENT_COMPANION if patient and clock == "lockstep" else {}) + comp_items)
    comp += list(companion_args)
    proxy = None
    if faults:
        from sim_bridge.fault_proxy import Faults

        known = {f.name for f in dataclasses.fields(Faults)}
        proxy = []
        for key, value in faults.items():
            base = key.split("_", 1)[1] if key.startswith(("up_", "down_")) else key
            if base not in known:
                raise LoopbackError(f"faults: unknown fault {key!r} (expected one of {', '.join(sorted(known))}, "
                                    "optionally up_ or down_ for one direction)")
            proxy += [f"--{key.replace('_', '-')}", f"{float(value)!r}"]
        proxy += ["--seed", str(int(seed) if seed is not None else 0)]
        files["proxy_log"] = path / "proxy.log"
    return _Plan(path, name or path.name, sim, comp, proxy, transport, model.controller, float(time_limit),
                 float(stop_grace), files)


class LoopbackFlight:
    """One flight as a context manager: both processes run inside the ``with``, always stopped at its end.

    ``with LoopbackFlight(...) as flight:`` starts the processes (the simulator first, then the
    companion); inside, :attr:`simulator` and :attr:`companion` are the running processes (their
    ``pid``, e.g. to stop one on purpose); :meth:`wait` waits for the companion to exit (or the
    simulator to die, or the time limit), stops everything and returns the :class:`FlightResult`.
    Leaving the block without :meth:`wait` (an exception) stops everything too.

    Parameters
    ----------
    folder : str or Path, optional
        Where the flight's files go (created; kept whatever the outcome). None: a new temporary folder
        (``loopback_*``), also kept.
    config : str or Path, optional
        The user's configuration file, for both programs (default: the bundled paper vehicle).
    sim_config : str or Path, optional
        The simulator's file when it differs from ``config`` (a model-mismatch flight).
    companion_set, sim_set : mapping or sequence of str, optional
        ``--set`` overrides of either side: ``{"controller.loop_rate_hz": 200}`` or
        ``["controller.loop_rate_hz=200"]`` (VALUE is YAML).
    scenario : str or Path, optional
        Scenario YAML (default: the bundled one, 44 s of doublets).
    output : {"motors", "rates"}
    personality : str or Path, optional
        ``px4`` (PX4 v1.16 as measured), ``px4_ideal``, ``ardupilot`` (the companion then runs
        ArduPilot's flow with ``--set-params``), or a YAML file holding an ``autopilot:`` section; None
        (default) flies the simulator's file's own section (the bundled file's is ``px4``).
    seed : int, optional
        The simulator's noise seed (and the fault proxy's).
    condition : str
        One of :data:`CONDITIONS` (DESIGN §6), applied to the simulator only.
    clock : {"lockstep", "wall"}
        Lockstep (deterministic, as fast as the machine allows) or real time.
    transport : {"udp", "tcp"}
        UDP (default: the simulator sends to the companion's ``udpin`` port) or TCP (the simulator
        serves ``tcpin``, the companion connects, as to an ArduPilot SITL's SERIAL0).
    faults : mapping of str to float, optional
        ``mavlink-fault-proxy`` between the two: ``{"loss": 0.05, "delay": 0.01}``, per direction
        ``up_loss``, ``down_delay``; keys as the proxy's flags (loss, duplicate, reorder, corrupt,
        poison: probabilities; delay, jitter: s).
    duration : float, optional
        ``companion run --duration``: fly only the scenario's first S seconds, then land.
    rate : float, optional
        ``companion run --rate``: the loop rate, Hz.
    time_limit : float
        s of wall time for the whole flight; then both processes are stopped and the result says so.
    stop_grace : float
        s a process gets to stop after its signal before it is killed.
    patient : bool
        In lockstep, wall-clock guards of 10 s (the simulator's real-time fallback, the companion's
        link-loss timeout), so that a busy machine cannot end a lockstep flight; your ``*_set`` wins.
    arm : bool
        ``companion run --arm`` (default); False: the companion waits for someone else to arm.
    quiet : bool
        ``companion run --quiet`` (default): no progress lines, only the summary.
    companion_args, sim_args : sequence of str
        Further flags of ``companion run`` and ``sim-bridge``.
    name : str, optional
        The flight's name in messages and plot files (default: the folder's name).

    Raises
    ------
    LoopbackError
        A mistake in the arguments, the files or the overrides (one line naming it), before anything starts.
    """

    def __init__(self, folder: str | os.PathLike[str] | None = None, *, config: str | os.PathLike[str] | None = None,
                 sim_config: str | os.PathLike[str] | None = None,
                 companion_set: Mapping[str, Any] | Sequence[str] | None = None,
                 sim_set: Mapping[str, Any] | Sequence[str] | None = None,
                 scenario: str | os.PathLike[str] | None = None, output: str = "motors",
                 personality: str | os.PathLike[str] | None = None, seed: int | None = None,
                 condition: str = "nominal",
                 clock: str = "lockstep", transport: str = "udp", faults: Mapping[str, float] | None = None,
                 duration: float | None = None,
                 rate: float | None = None, time_limit: float = 600.0, stop_grace: float = 30.0,
                 patient: bool = True, arm: bool = True, quiet: bool = True, companion_args: Sequence[str] = (),
                 sim_args: Sequence[str] = (), name: str | None = None) -> None:
        self._plan = _plan(folder, config=config, sim_config=sim_config, companion_set=companion_set,
                           sim_set=sim_set, scenario=scenario, output=output, personality=personality, seed=seed,
                           condition=condition, clock=clock, transport=transport, faults=faults,
                           duration=duration, rate=rate,
                           time_limit=time_limit, stop_grace=stop_grace, patient=patient, arm=arm, quiet=quiet,
                           companion_args=companion_args, sim_args=sim_args, name=name)
        self.folder = self._plan.folder
        self.simulator: ManagedProcess | None = None
        self.companion: ManagedProcess | None = None
        self.proxy: ManagedProcess | None = None
        self.port: int | None = None
        self.attempts = 0
        self._start = math.nan
        self._deadline = math.inf
        self._result: FlightResult | None = None
        self._notes: list[str] = []

    @property
    def files(self) -> dict[str, Path]:
        """Where each file of the flight goes (``flight``, ``truth``, ...; see :attr:`FlightResult.files`)."""
        return dict(self._plan.files)

    # ------------------------------------------------------------------ start

    def _start_proxy(self, port: int) -> int:
        """The fault proxy on a port of its own choosing, forwarding to ``port``; the port it listens on."""
        plan = self._plan
        assert plan.proxy_args is not None
        self.proxy = ManagedProcess(_module_cmd("sim_bridge.fault_proxy",
                                                ["--listen", "127.0.0.1:0", "--forward", f"127.0.0.1:{port}",
                                                 *plan.proxy_args]), plan.files["proxy_log"])
        while time.monotonic() < self._deadline:
            m = _PROXY_PORT.search(self.proxy.output())
            if m:
                return int(m.group(1))
            if self.proxy.poll() is not None:
                raise _StartError(f"mavlink-fault-proxy exited (status {self.proxy.poll()}): {self.proxy.tail(1)}")
            time.sleep(0.02)
        raise _StartError("mavlink-fault-proxy did not report its port before the time limit")

    def _launch(self) -> None:
        plan = self._plan
        if plan.transport == "tcp":
            self.port = free_tcp_port()
            served, connect = f"tcpin:127.0.0.1:{self.port}", f"tcp:127.0.0.1:{self.port}"
        else:
            self.port = free_udp_port()
            target = self._start_proxy(self.port) if plan.proxy_args is not None else self.port
            served, connect = f"udpout:127.0.0.1:{target}", f"udpin:127.0.0.1:{self.port}"
        self.simulator = ManagedProcess(_module_cmd("sim_bridge.cli", ["--mavlink", served, *plan.sim_args]),
                                        plan.files["sim_log"])
        if plan.transport == "tcp":
            self._wait_for_tcp_server(self.port)
        self.companion = ManagedProcess(_module_cmd("companion.cli", [*plan.companion_args[:1], "--connect",
                                                                      connect,
                                                                      *plan.companion_args[1:]]),
                                        plan.files["companion_log"])
        self.attempts += 1

    def _wait_for_tcp_server(self, port: int) -> None:
        """Until the simulator's TCP server accepts (then closes) a probe connection."""
        sim = self.simulator
        assert sim is not None
        while time.monotonic() < self._deadline:
            if sim.poll() is not None:
                raise _StartError(f"sim-bridge exited (status {sim.poll()}) before serving TCP: {sim.tail(1)}")
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return
            except OSError:
                time.sleep(0.1)
        raise _StartError(f"sim-bridge did not serve TCP on port {port} before the time limit")

    def _port_taken(self) -> bool:
        """The companion exited 1 because its port was taken between the probe and its bind."""
        c = self.companion
        return c is not None and c.poll() == 1 and bool(_BUSY.search(c.output()))

    def __enter__(self) -> LoopbackFlight:
        self._start = time.monotonic()
        self._deadline = self._start + self._plan.time_limit
        try:
            self._launch()
        except _StartError as exc:
            self._notes.append(str(exc))
        except BaseException:
            self._stop_all(grace=self._plan.stop_grace)
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        if self._result is None:
            self._stop_all(grace=self._plan.stop_grace)
            self._close()

    # ------------------------------------------------------------------ run and stop

    def _stop_all(self, grace: float) -> None:
        """Stop the companion, then the simulator, then the proxy: signal, wait, kill.

        The companion's first SIGINT lands the vehicle; when it has not exited a second later (no
        vehicle left to land it: the simulator dead or hung), a second SIGINT makes it hold and exit.
        """
        comp = self.companion
        if comp is not None and comp.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                comp.proc.send_signal(signal.SIGINT)
            try:
                comp.proc.wait(timeout=min(1.0, grace))
            except subprocess.TimeoutExpired:
                comp.stop(signal.SIGINT, grace)
        for p in (self.simulator, self.proxy):
            if p is not None:
                p.stop(signal.SIGINT, grace)

    def _close(self) -> None:
        for p in (self.companion, self.simulator, self.proxy):
            if p is not None:
                p.close()

    def wait(self) -> FlightResult:
        """Wait for the flight to end, stop every process, judge the flight.

        Returns
        -------
        FlightResult
        """
        if self._result is not None:
            return self._result
        plan = self._plan
        timed_out = False
        sim_died = False
        try:
            while self.companion is not None:
                comp, sim = self.companion, self.simulator
                assert sim is not None
                if comp.poll() is not None:
                    if self._port_taken() and self.attempts < PORT_ATTEMPTS:
                        self._notes.append(f"port {self.port} taken before the companion bound it: started again")
                        self._stop_all(grace=plan.stop_grace)
                        self._close()
                        self._launch()
                        continue
                    break
                if sim.poll() is not None:
                    sim_died = True
                    break
                if time.monotonic() >= self._deadline:
                    timed_out = True
                    break
                time.sleep(0.05)
        finally:
            wall = time.monotonic() - self._start
            self._stop_all(grace=min(plan.stop_grace, 5.0) if timed_out else plan.stop_grace)
        self._result = self._judge(wall, timed_out, sim_died)
        self._close()
        return self._result

    # ------------------------------------------------------------------ judge

    def _outcome(self, name: str, p: ManagedProcess | None, reason: str) -> ProcessOutcome:
        if p is None:
            return ProcessOutcome(name, [], -1, None, "not started", False, None, "")
        return ProcessOutcome(name, p.cmd, p.pid, p.poll(), reason, p.killed, p.log, p.tail())

    def _judge(self, wall: float, timed_out: bool, sim_died: bool) -> FlightResult:
        plan = self._plan
        files = {k: v for k, v in plan.files.items() if v.exists()}
        summary = None
        if "summary" in files:
            try:
                summary = json.loads(files["summary"].read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                self._notes.append(f"summary not readable: {exc}")
        comp, sim = self.companion, self.simulator
        if comp is not None and comp.killed:
            comp_reason = f"killed after {plan.stop_grace:g} s without exiting on SIGINT"
        elif summary is not None and summary.get("exit_reason"):
            comp_reason = str(summary["exit_reason"])
        else:
            comp_reason = comp.tail(1) if comp is not None else "not started"
        sim_code = sim.poll() if sim is not None else None
        if sim is not None and sim.killed:
            sim_reason = "killed: it did not stop on SIGINT (hung or stopped)"
        else:
            sim_reason = _SIM_EXIT.get(sim_code, f"status {sim_code}") if sim_code is not None else "not started"
            if sim_code not in (None, 0) and sim is not None:
                sim_reason += f": {sim.tail(1)}"
        proxy = self._outcome("fault-proxy", self.proxy, "stopped") if self.proxy is not None else None
        comp_code = comp.poll() if comp is not None else None
        if timed_out:
            reason = f"time limit of {plan.time_limit:g} s reached: both processes stopped"
        elif self._notes and comp is None:
            reason = self._notes[-1]
        elif sim_died:
            reason = f"sim-bridge exited during the flight (status {sim_code}): {sim.tail(1) if sim else ''}"
        elif comp_code != 0:
            reason = f"companion exited {comp_code}: {comp_reason}"
        elif sim_code != 0:
            reason = f"sim-bridge ended with status {sim_code}: {sim_reason}"
        else:
            reason = "flown"
        result = FlightResult(name=plan.name, folder=plan.folder, ok=reason == "flown", reason=reason,
                              companion=self._outcome("companion", comp, comp_reason),
                              simulator=self._outcome("sim-bridge", sim, sim_reason), proxy=proxy,
                              timed_out=timed_out, attempts=self.attempts, files=files, summary=summary,
                              wall_s=wall, notes=self._notes, controller=plan.controller)
        if sim is not None:
            m = re.search(r"lockstep fallbacks (\d+)", sim.output())
            result.lockstep_fallbacks = int(m.group(1)) if m else None
        self._figures(result)
        files["result"] = plan.files["result"]
        files["result"].write_text(json.dumps(_result_json(result), indent=2, default=str) + "\n", encoding="utf-8")
        return result

    def _figures(self, result: FlightResult) -> None:
        from companion.log_metrics import judge_flight
        from companion.metrics import compute_metrics
        from companion.runtime.flight_log import read_csv

        flight = truth = None
        try:
            if "flight" in result.files:
                flight = read_csv(result.files["flight"])
                result.log = judge_flight(flight, self._plan.controller)
            if "truth" in result.files:
                truth = read_csv(result.files["truth"])
                result.sim_s = float(truth["t"][-1]) if truth.get("t") else math.nan
            if flight is not None and truth is not None:
                result.truth = compute_metrics(flight, truth, self._plan.controller)
        except (KeyError, ValueError, IndexError, OSError) as exc:
            result.notes.append(f"figures incomplete: {type(exc).__name__}: {exc}")
        result.figures = _collect_figures(result.truth, result.log, result.summary)


class _StartError(Exception):
    """A helper process could not be started (its own reason)."""


def _result_json(r: FlightResult) -> dict[str, Any]:
    """The result as plain data for ``result.json`` (no series)."""
    def outcome(o: ProcessOutcome | None) -> dict[str, Any] | None:
        return None if o is None else {k: (str(v) if isinstance(v, Path) else v)
                                       for k, v in dataclasses.asdict(o).items()}

    return {"name": r.name, "ok": r.ok, "reason": r.reason, "timed_out": r.timed_out, "attempts": r.attempts,
            "wall_s": r.wall_s, "sim_s": r.sim_s, "lockstep_fallbacks": r.lockstep_fallbacks,
            "companion": outcome(r.companion), "simulator": outcome(r.simulator), "proxy": outcome(r.proxy),
            "files": {k: str(v) for k, v in r.files.items()},
            "figures": {k: (v if math.isfinite(v) else None) for k, v in r.figures.items()}, "notes": r.notes}


def fly(folder: str | os.PathLike[str] | None = None, **options: Any) -> FlightResult:
    """Fly one loopback flight to its end and judge it (the processes are stopped, whatever happens).

    Parameters
    ----------
    folder : str or Path, optional
        Where the files go (see :class:`LoopbackFlight`).
    **options
        Every keyword of :class:`LoopbackFlight`: ``config``, ``sim_config``, ``companion_set``,
        ``sim_set``, ``scenario``, ``output``, ``personality``, ``seed``, ``condition``, ``clock``,
        ``transport``, ``faults``, ``duration``, ``rate``, ``time_limit``, ``stop_grace``, ``patient``,
        ``arm``, ``quiet``, ``companion_args``, ``sim_args``, ``name``.

    Returns
    -------
    FlightResult
        ``ok`` is False when the flight did not end as flown; nothing is raised for that (use
        :func:`assert_within`).

    Raises
    ------
    LoopbackError
        A mistake in the options, before anything starts.
    """
    with LoopbackFlight(folder, **options) as flight:
        return flight.wait()
