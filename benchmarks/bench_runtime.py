"""Benchmarks of `companion run` (issue 4). Prints tables; never a test.

1. Full step cost: MAVLink parse of one tick (ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE,
   SYSTEM_TIME), telemetry bookkeeping, flight sequence, control core, reference model, setpoint encode
   (and the flight-log row when enabled), in-process without sockets. Median and p99 in µs. The tick
   arrives either as one datagram per frame or as the one datagram sim-bridge sends (``bundle``).
2. Real time, wall clock, at 250 Hz and 1 kHz: `companion run` as a separate process against a scripted
   vehicle in this process that streams ticks on absolute deadlines; the companion's achieved rate,
   wake-up jitter (median, p99, max) and overruns from its summary, and the loop latency from the
   vehicle sending ATTITUDE to it receiving the setpoint computed from it (matched by time_boot_ms).
3. Lockstep: `sim-bridge --lockstep` and `companion run` over the bundled scenario, real-time factor.

Usage: python benchmarks/bench_runtime.py [--quick | --smoke] [--wall-seconds S]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from _machine import print_machine
from companion.config import load_config
from companion.runtime.autopilots.px4 import Px4
from companion.runtime.flight import Flight, RunSettings
from companion.runtime.flight_log import FlightLog, log_paths
from companion.runtime.link import LinkIds, MavLink
from companion.runtime.sequence import AIRBORNE
from companion.scenario import load_scenario
from companion.testing import free_udp_port

ENV = dict(os.environ, MAVLINK20="1")


def q(values: list[float], p: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, max(0, round(p * len(s)) - 1))]


# --------------------------------------------------------------------------- 1. step cost


class _Null:
    def write(self, _b: bytes) -> None:
        pass


class FakeSocket:
    """Stands in for a non-blocking UDP socket: ``recvfrom`` hands out the queued datagrams, then blocks.

    The link's UDP path reads ``conn.port.recvfrom`` itself (so that it sees each sender's address) until
    the socket would block; this does what a drained socket does, from the vehicle's one address.
    """

    VEHICLE_ADDRESS = ("127.0.0.1", 14580)

    def __init__(self) -> None:
        self.queue: list[bytes] = []

    def recvfrom(self, _n: int) -> tuple[bytes, tuple[str, int]]:
        if not self.queue:
            raise BlockingIOError
        return self.queue.pop(0), self.VEHICLE_ADDRESS


class FakeConn:
    """Stands in for a pymavlink UDP connection: datagrams queued on its ``port``, writes dropped."""

    def __init__(self) -> None:
        self.mav = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=191)
        self.mav.robust_parsing = True
        self.port = FakeSocket()
        self.clients: set[tuple[str, int]] = set()
        self.fd = None

    def write(self, _buf: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def step_cost(output: str, steps: int, with_log: bool, bundled: bool = False) -> tuple[float, float]:
    cfg = load_config(None, overrides={"controller.output": output})
    link = MavLink("udpin:127.0.0.1:0", LinkIds())
    link.conn = FakeConn()
    link._is_udp = True
    names = ("sat1", "sat2", "sat3", "sat4") if output == "motors" else ("sat_p", "sat_q", "sat_r", "sat_thrust")
    with tempfile.TemporaryDirectory() as tmp:
        log = FlightLog(Path(tmp) / "f.csv" if with_log else None, output, names)
        # the altitude from LOCAL_POSITION_NED, as start-up resolves "auto" against a PX4
        fl = Flight(RunSettings(output=output, quiet=True, altitude_source="local_position_ned"), cfg,
                    load_scenario(None), link, log)
        fl.prepare(Px4(), vehicle_clock=True)
        vehicle = mavlink.MAVLink(_Null(), srcSystem=1, srcComponent=1)
        # airborne in the scenario from the first step (past the spool-up and the wait for liftoff,
        # which fly no law): the step that flies, not the neutral one
        fl.begin_step(0.0, time.monotonic())
        fl.seq.state = AIRBORNE
        fl.seq.index = fl.phases.index(fl.scenario_phase)
        fl.scenario_phase.start(0.0, 0.0, 0.0)
        times = []
        for k in range(steps):
            t_ms = 4 * (k + 1)
            z = -2.0
            frames = [vehicle.attitude_encode(t_ms, 0.001 * (k % 7), -0.001, 0.002, 0.0, 0.0, 0.0),
                      vehicle.local_position_ned_encode(t_ms, 0.0, 0.0, z, 0.0, 0.0, 0.0),
                      vehicle.extended_sys_state_encode(0, 2),
                      vehicle.system_time_encode(0, t_ms)]
            datagrams = [f.pack(vehicle) for f in frames]
            if bundled:  # as sim-bridge sends a tick: one datagram
                datagrams = [b"".join(datagrams)]
            link.conn.port.queue = datagrams
            start = time.perf_counter()
            fl.session.inbox.fill()
            tick = fl.session.inbox.process_until_tick()
            now = time.monotonic()
            fl.begin_step(t_ms / 1000.0, now)
            fl.finish_step(t_ms / 1000.0, 0.004, now, tick)
            times.append(time.perf_counter() - start)
        log.close()
        if fl.seq.phase is not fl.scenario_phase or not fl.ref_started:
            raise RuntimeError("bench_runtime: the timed steps did not fly the scenario")
    warm = times[steps // 10:]
    return statistics.median(warm) * 1e6, q(warm, 0.99) * 1e6


# --------------------------------------------------------------------------- 2. real time


def scripted_vehicle(rate_hz: float, seconds: float, output: str,
                     companion: Sequence[str] = (sys.executable, "-m", "companion.cli")) -> dict[str, float]:
    """Fly `companion run --clock wall` against a scripted PX4-like vehicle; timing figures.

    ``companion`` is the command that runs the companion's command line (another benchmark runs it
    through a wrapper of its own).
    """
    port = free_udp_port()
    tmp = Path(tempfile.mkdtemp())
    log = tmp / "f.csv"
    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    mav = conn.mav
    comp = subprocess.Popen([*companion, "run", "--connect", f"udpin:127.0.0.1:{port}",
                             "--clock", "wall", "--rate", str(rate_hz), "--arm", "--output", output,
                             "--duration", str(seconds), "--log", str(log), "--quiet", "--hover-thrust",
                             "config"], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    period = 0.01  # until the companion asks (ATTITUDE default 100 Hz)
    custom = (4 << 16) | (3 << 24)
    armed = False
    landed_at = None
    sent: dict[int, float] = {}
    latency: list[float] = []
    t0 = time.monotonic()
    next_tick = t0
    next_hb = t0
    sock = conn.port
    try:
        while comp.poll() is None and time.monotonic() - t0 < seconds + 60:
            now = time.monotonic()
            if now >= next_hb:
                base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
                mav.heartbeat_send(2, 12, base, custom, 4)
                next_hb += 1.0
            if now >= next_tick:
                ms = round((next_tick - t0) * 1000)
                send_time = time.monotonic()
                mav.attitude_send(ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                mav.local_position_ned_send(ms, 0.0, 0.0, -2.0, 0.0, 0.0, 0.0)
                mav.extended_sys_state_send(0, 1 if landed_at is not None else 2)
                mav.system_time_send(0, ms)
                sent[ms] = send_time
                next_tick += period
                if time.monotonic() > next_tick:  # the vehicle itself fell behind: skip, do not bunch
                    next_tick = time.monotonic() + period
            if landed_at is not None and armed and time.monotonic() - landed_at > 0.2:
                armed = False
                next_hb = time.monotonic()
            timeout = max(0.0, min(next_tick, next_hb) - time.monotonic())
            r, _, _ = select.select([sock], [], [], timeout)
            if not r:
                continue
            while True:
                m = conn.recv_msg()
                if m is None:
                    break
                kind = m.get_type()
                if kind in ("SET_ATTITUDE_TARGET", "HIL_ACTUATOR_CONTROLS"):
                    ms = m.time_boot_ms if kind == "SET_ATTITUDE_TARGET" else m.time_usec // 1000
                    if ms in sent:
                        latency.append(time.monotonic() - sent.pop(ms))
                elif kind == "COMMAND_LONG":
                    if m.command == 511 and int(m.param1) == 30 and m.param2 > 0:
                        period = m.param2 * 1e-6
                    elif m.command == 400:
                        armed = m.param1 > 0.5
                        next_hb = time.monotonic()
                    elif m.command == 176:
                        custom = (int(m.param2) << 16) | (int(m.param3) << 24)
                        if int(m.param2) == 4 and int(m.param3) == 6:
                            landed_at = time.monotonic()
                        next_hb = time.monotonic()
                    mav.command_ack_send(m.command, 0, 0, 0, m.get_srcSystem(), m.get_srcComponent())
    finally:
        if comp.poll() is None:
            comp.kill()
        comp.communicate()
        conn.close()
    summary = json.loads(log_paths(log)[2].read_text())
    loop = summary["loop"]
    return {"achieved_hz": loop["achieved_rate_hz"], "jitter_median_us": loop["period_jitter"]["median_us"],
            "jitter_p99_us": loop["period_jitter"]["p99_us"], "jitter_max_us": loop["period_jitter"]["max_us"],
            "overruns": loop["overruns"], "steps": loop["steps"],
            "latency_median_us": statistics.median(latency) * 1e6 if latency else float("nan"),
            "latency_p99_us": q(latency, 0.99) * 1e6 if latency else float("nan"),
            "exit": summary["exit_code"]}


# --------------------------------------------------------------------------- 3. lockstep


def lockstep_factor(output: str, duration: float | None) -> tuple[float, float, int]:
    port = free_udp_port()
    tmp = Path(tempfile.mkdtemp())
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge.cli", "--lockstep", "--mavlink",
                            f"udpout:127.0.0.1:{port}", "--truth-log", str(tmp / "truth.csv")], env=ENV,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    args = [sys.executable, "-m", "companion.cli", "run", "--connect", f"udpin:127.0.0.1:{port}", "--arm",
            "--output", output, "--log", str(tmp / "f.csv"), "--quiet"]
    if duration is not None:
        args += ["--duration", str(duration)]
    start = time.monotonic()
    comp = subprocess.run(args, env=ENV, capture_output=True, text=True)
    wall = time.monotonic() - start
    sim.send_signal(2)
    sim.wait(timeout=30)
    with open(tmp / "truth.csv") as f:
        rows = f.read().splitlines()
    t_end = float(rows[-1].split(",")[0])  # simulated time until the companion exited (disarmed)
    return t_end, wall, comp.returncode


def bare_sleep_loop(rate_hz: float, seconds: float) -> tuple[float, float, float, int]:
    """Lateness of a bare absolute-deadline sleep loop: the machine's own floor for the jitter.

    Returns median, p99 and max lateness (µs) and the wake-ups a whole period or more late: what the
    companion's loop would count as overruns with no work to do (a host that stalls the VM).
    """
    p = 1.0 / rate_hz
    t0 = time.monotonic()
    late = []
    for k in range(1, int(seconds * rate_hz)):
        d = t0 + k * p
        while (r := d - time.monotonic()) > 0:
            if r > 0.0003:
                time.sleep(r - 0.0002)
        late.append(time.monotonic() - d)
    return statistics.median(late) * 1e6, q(late, 0.99) * 1e6, max(late) * 1e6, sum(x >= p for x in late)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="fewer steps, shorter flights")
    size.add_argument("--smoke", action="store_true",
                      help="the least that runs every part (300 steps, 250 Hz only, 1 s scenarios): that it runs, "
                           "not figures")
    ap.add_argument("--wall-seconds", type=float, metavar="S",
                    help="scenario length of the wall-clock flights of part 2 (default 8, --quick 3, --smoke 1): "
                         "30 measures issue 20's 1 kHz flight")
    a = ap.parse_args()
    print_machine()
    n = 300 if a.smoke else 3000 if a.quick else 10000
    print("1. full step cost (parse 4 messages + sequence + core + reference + encode), in-process")
    print(f"{'output':8s} {'wire':>7s} {'log':>5s} {'median us':>10s} {'p99 us':>8s}")
    step_cost("motors", min(n, 1000), False)   # warm-up: a process's first timed steps run up to 1.5x slower
    for output in ("motors", "rates"):
        for bundled in (False, True):
            for with_log in (False, True):
                med, p99 = step_cost(output, n, with_log, bundled)
                print(f"{output:8s} {'bundle' if bundled else 'frames':>7s} {'on' if with_log else 'off':>5s} "
                      f"{med:10.1f} {p99:8.1f}")
    seconds = a.wall_seconds or (1.0 if a.smoke else 3.0 if a.quick else 8.0)
    rates = (250.0,) if a.smoke else (250.0, 1000.0)
    print(f"\n2. real time, wall clock, scripted vehicle, {seconds:g} s of scenario (plus start and land)")
    print(f"{'rate':>6s} {'achieved':>9s} {'jit med':>8s} {'jit p99':>8s} {'jit max':>8s} {'overruns':>8s} "
          f"{'lat med':>8s} {'lat p99':>8s}   (us)")
    bare_seconds = 0.5 if a.smoke else a.wall_seconds or 2.0
    for rate in rates:
        med, p99, mx, late = bare_sleep_loop(rate, bare_seconds)
        print(f"{rate:6.0f} (bare sleep loop on this machine, {bare_seconds:g} s) jitter "
              f"{med:.0f}/{p99:.0f}/{mx:.0f}, {late} wake-ups a period or more late")
    for rate in rates:
        r = scripted_vehicle(rate, seconds, "rates")
        print(f"{rate:6.0f} {r['achieved_hz']:9.1f} {r['jitter_median_us']:8.0f} {r['jitter_p99_us']:8.0f} "
              f"{r['jitter_max_us']:8.0f} {r['overruns']:8d} {r['latency_median_us']:8.0f} "
              f"{r['latency_p99_us']:8.0f}   exit {r['exit']}")
    print("\n3. lockstep flight, sim-bridge + companion as separate processes, bundled scenario + landing")
    print(f"{'output':8s} {'sim s':>7s} {'wall s':>7s} {'x real time':>11s}")
    for output in ("motors", "rates"):
        t_end, wall, code = lockstep_factor(output, 1.0 if a.smoke else 10.0 if a.quick else None)
        print(f"{output:8s} {t_end:7.1f} {wall:7.1f} {t_end / wall:11.1f}   exit {code}")
    print_machine()


if __name__ == "__main__":
    main()
