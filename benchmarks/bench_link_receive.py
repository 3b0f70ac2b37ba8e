"""What taking in one tick costs the companion's link, per transport, with and without its fast path.

A tick as sim-bridge sends it (ATTITUDE, LOCAL_POSITION_NED, EXTENDED_SYS_STATE, SYSTEM_TIME in one
write; and the same with ODOMETRY, as one PX4 tick in five to eight carries it) goes into a real
pseudo-terminal (the companion's end opened as a serial device through pyserial, as /dev/ttyAMA0
would be) or a real UDP socket, and ``MavLink.receive()`` takes it in: read, parse, filter, count.
Timed per tick (µs, median and p99) over ``--ticks`` ticks, with the link's fast path (frames.py: the
hot messages decoded with one struct unpack each) and with pymavlink's parser only.
Prints a table; never a test.

Run: ``python benchmarks/bench_link_receive.py [--ticks N]``.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import time
import tty

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from _machine import print_machine
from companion.runtime.link import LinkIds, MavLink


def tick_bytes(packer: mavlink.MAVLink, k: int, odometry: bool = False) -> bytes:
    """One tick's frames, packed as the vehicle (1/1) sends them; with ``odometry`` also ODOMETRY, as a
    PX4 tick carries it 30 to 50 times a second."""
    ms = 4 * k
    msgs = [mavlink.MAVLink_attitude_message(ms, 0.01, -0.02, 0.3, 0.001, 0.002, 0.003),
            mavlink.MAVLink_local_position_ned_message(ms, 0.1, 0.2, -2.0, 0.0, 0.0, 0.01)]
    if odometry:
        msgs.append(mavlink.MAVLink_odometry_message(
            ms * 1000, 1, 12, 0.1, 0.2, -2.0, [1.0, 0.005, -0.01, 0.15], 0.0, 0.0, 0.01, 0.001, 0.002, 0.003,
            [0.01] * 21, [0.02] * 21, 13, 2, 100))
    msgs += [mavlink.MAVLink_extended_sys_state_message(0, 2),
             mavlink.MAVLink_system_time_message(1_700_000_000_000_000 + ms * 1000, ms)]
    return b"".join(m.pack(packer) for m in msgs)


def measure(transport: str, fast: bool, ticks: int, odometry: bool = False) -> list[float]:
    """Per-tick receive times (µs) over ``transport`` (serial or udp), the tick with ODOMETRY or not."""
    packer = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if transport == "serial":
        master, slave = os.openpty()
        tty.setraw(slave)
        link = MavLink(f"{os.ttyname(slave)},921600", LinkIds())
        link.open()

        def send(data: bytes) -> None:
            os.write(master, data)
    else:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
            probe.bind(("127.0.0.1", 0))
            port = probe.getsockname()[1]
        link = MavLink(f"udpin:127.0.0.1:{port}", LinkIds())
        link.open()
        sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

        def send(data: bytes) -> None:
            sender.sendto(data, ("127.0.0.1", port))
    link.fast_path = fast
    times = []
    try:
        for k in range(ticks):
            send(tick_bytes(packer, k, odometry))
            link.wait_readable(0.1)
            time.sleep(0.0002)  # the whole tick is there (a pty may hand over a write in pieces)
            t0 = time.perf_counter_ns()
            got = link.receive()
            times.append((time.perf_counter_ns() - t0) / 1000.0)
            if len(got) != 4 + odometry:
                raise RuntimeError(f"{transport}: tick {k} gave {len(got)} messages")
    finally:
        link.close()
        if transport == "serial":
            os.close(master)
            os.close(slave)
        else:
            sender.close()
    return times


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000, help="ticks per row (default 5000)")
    args = ap.parse_args(argv)
    print_machine()
    print(f"{'transport':<10} {'tick':<16} {'decoding':<22} {'ticks':>6} {'median µs':>10} {'p99 µs':>8}")
    for odometry in (False, True):
        for transport in ("serial", "udp"):
            for fast in (False, True):
                s = sorted(measure(transport, fast, args.ticks, odometry))
                p99 = s[min(len(s) - 1, round(0.99 * len(s)) - 1)]
                label = "fast path + pymavlink" if fast else "pymavlink only"
                tick = "+ ODOMETRY" if odometry else "4 messages"
                print(f"{transport:<10} {tick:<16} {label:<22} {len(s):>6} {statistics.median(s):>10.1f} {p99:>8.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
