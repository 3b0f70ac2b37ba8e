"""One flight of the benchmarks: ``sim-bridge`` and ``companion run`` as two processes, the simulator
stopped (SIGINT, killed if it does not stop) once the companion has exited.

Built on the loopback test kit's process handling (:class:`companion.testing.ManagedProcess`: output in
files, own session, stopped by signal then kill); benchmarks that need no command line of their own fly
with :func:`companion.testing.fly` directly.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time

from companion.testing import ManagedProcess

#: The environment both processes run in (MAVLink 2, unbuffered output).
ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")


def fly_pair(sim_cmd: list[str], comp_cmd: list[str], guard: float) -> tuple[subprocess.CompletedProcess, str, float]:
    """Run the simulator, then the companion to its exit (at most ``guard`` s); stop the simulator.

    Returns the companion's completed process, the simulator's stderr and the wall time (s) from the
    companion's start to the simulator's stop. Raises :class:`subprocess.TimeoutExpired` (both processes
    stopped) when the companion has not exited within ``guard``.
    """
    with ManagedProcess(sim_cmd, separate=True) as sim:
        start = time.monotonic()
        with ManagedProcess(comp_cmd, separate=True) as comp:
            try:
                code = comp.wait(timeout=guard)
            finally:
                comp.stop(signal.SIGINT, 30.0)
                sim.stop(signal.SIGINT, 60.0)
            flown = subprocess.CompletedProcess(comp.cmd, code, comp.stdout(), comp.stderr())
        return flown, sim.stderr(), time.monotonic() - start
