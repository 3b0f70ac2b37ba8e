"""One flight of the benchmarks: ``sim-bridge`` and ``companion run`` as two processes, the simulator
stopped (SIGINT, killed if it does not stop) once the companion has exited."""

from __future__ import annotations

import os
import signal
import subprocess
import time

#: The environment both processes run in (MAVLink 2, unbuffered output).
ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")


def fly_pair(sim_cmd: list[str], comp_cmd: list[str], guard: float) -> tuple[subprocess.CompletedProcess, str, float]:
    """Run the simulator, then the companion to its exit (at most ``guard`` s); stop the simulator.

    Returns the companion's completed process, the simulator's stderr and the wall time (s) from the
    companion's start to the simulator's stop.
    """
    sim = subprocess.Popen(sim_cmd, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    try:
        comp = subprocess.run(comp_cmd, env=ENV, capture_output=True, text=True, timeout=guard)
    finally:
        if sim.poll() is None:
            sim.send_signal(signal.SIGINT)
        try:
            _, sim_err = sim.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            sim.kill()
            _, sim_err = sim.communicate()
    return comp, sim_err, time.monotonic() - start
