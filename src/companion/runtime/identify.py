"""Identification of the autopilot's rate loop in flight (issue 7), the runtime side: a flight phase.

:class:`IdentifyPhase` is a :class:`~companion.runtime.phases.FlightPhase` for the sequence's
``before_scenario`` slot: it climbs to the identification altitude and hovers (``TAKEOFF_HOVER`` s),
then flies the configured rate doublets per axis (:func:`companion.core.identification.doublet_schedule`:
the controller flies the other axes and the altitude, the doublet axis gets the doublet's rate
setpoint), records per step the measured angles (NaN without a fresh sample) and the rate setpoints
sent, and hovers on while :func:`companion.core.identification.fit_rate_loop` fits k and τ per axis
in a worker process (the fit takes a few hundred ms of CPU: the control loop must not wait for it).
The result is handed to ``on_result`` when the phase ends; the flight then flies on with the
identified model where a fit was accepted, and with the configured one where it was refused.

On the vehicle clock the phase ends exactly ``FIT_HOVER`` s of vehicle time after the doublets and
waits there for the fit if it is not done yet, so that a lockstep run stays deterministic; on the
wall clock it hovers on until the fit is done (never blocking the loop).
"""

from __future__ import annotations

import concurrent.futures
import math
import multiprocessing
import signal
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.config import ControllerConfig

TAKEOFF_HOVER = 4.0   # s from the phase's start (the takeoff step) to the first doublet
FIT_HOVER = 2.0       # s of hover after the last fit window while the fit runs


def _quiet_worker() -> None:
    """The fit's worker ignores the terminal's signals: the flight handles them (lands, holds)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def _fit(t: np.ndarray, angles: np.ndarray, sent: np.ndarray, schedule: Any, controller: ControllerConfig) -> Any:
    from companion.core.identification import fit_rate_loop

    return fit_rate_loop(t, angles, sent, schedule, controller)


class IdentifyPhase:
    """Takeoff, hover, rate doublets per axis, and the fit of the rate-loop model (see the module docstring).

    Parameters
    ----------
    controller : ControllerConfig
        ``identification`` (doublets, bounds), ``loop_rate_hz`` and the configured ``rate_loop_model``.
    altitude : float
        m up from the takeoff point to hover at.
    on_result : callable
        Called once with the :class:`companion.core.identification.RateLoopFit` when the phase ends
        (or with the exception the fit raised).
    """

    name = "identify"

    def __init__(self, controller: ControllerConfig, altitude: float,
                 on_result: Callable[[Any], None] = lambda _fit: None) -> None:
        from companion.core.identification import doublet_schedule, schedule_end

        self.controller = controller
        self.altitude = float(altitude)
        self.on_result = on_result
        self._doublet_schedule = doublet_schedule
        self._schedule_end = schedule_end
        self.schedule: tuple[Any, ...] = ()
        self.t0: float | None = None
        self.fit_from: float | None = None   # the last fit window ends here (loop time)
        self.yaw0 = 0.0
        self.z0 = 0.0
        #: the vehicle clock: wait for the fit at the phase's end (set by the flight once the clock is known)
        self.wait_for: Callable[[Callable[[], bool]], None] | None = None
        self._t: list[float] = []
        self._angles: list[tuple[float, float, float]] = []
        self._sent: list[tuple[float, float, float]] = []
        self._future: concurrent.futures.Future[Any] | None = None
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._done = False
        self.result: Any = None

    @property
    def length(self) -> float:
        """s from the start to the end of the last fit window, plus the fit's hover."""
        schedule = self._doublet_schedule(self.controller.identification, TAKEOFF_HOVER)
        return self._schedule_end(schedule, self.controller.identification) + FIT_HOVER

    def title(self) -> str:
        return (f"identification ({self.length:.0f} s: {self.altitude:g} m up, rate doublets on roll, "
                "pitch and yaw)")

    def start(self, t: float, yaw0: float, z0: float) -> None:
        self.t0, self.yaw0, self.z0 = t, yaw0, z0
        ident = self.controller.identification
        self.schedule = self._doublet_schedule(ident, t + TAKEOFF_HOVER)
        self.fit_from = self._schedule_end(self.schedule, ident)

    def command(self, t: float) -> tuple[float, float, float, float]:
        return (0.0, 0.0, self.yaw0, self.z0 - self.altitude)

    def rate_override(self, t: float) -> tuple[float | None, float | None, float | None]:
        """The doublet's body-rate setpoint per axis at loop time ``t`` (rad/s; None: the law flies it)."""
        from companion.core.identification import doublet_rates

        return doublet_rates(self.schedule, t)

    def record(self, t: float, attitude: tuple[float, float, float] | None, sent: tuple[float, ...]) -> None:
        """One step: the fresh measured angles (roll, pitch, continuous yaw; None without) and the rates sent."""
        if self.fit_from is None or self._future is not None or t > self.fit_from + 1e-9:
            return
        self._t.append(t)
        self._angles.append(attitude if attitude is not None else (math.nan, math.nan, math.nan))
        self._sent.append((float(sent[0]), float(sent[1]), float(sent[2])))

    def _launch(self) -> None:
        ctx = multiprocessing.get_context("fork")
        self._pool = concurrent.futures.ProcessPoolExecutor(max_workers=1, mp_context=ctx, initializer=_quiet_worker)
        self._future = self._pool.submit(_fit, np.asarray(self._t), np.asarray(self._angles), np.asarray(self._sent),
                                         self.schedule, self.controller)

    def finished(self, t: float) -> bool:
        if self._done:
            return True
        if self.fit_from is None or t < self.fit_from - 1e-9:
            return False
        if self._future is None:
            self._launch()
        future = self._future
        assert future is not None
        if t < self.fit_from + FIT_HOVER - 1e-9:
            return False
        if not future.done():
            if self.wait_for is None:
                return False        # the wall clock hovers on until the fit is done
            self.wait_for(future.done)
        try:
            self.result = future.result(timeout=0)
        except Exception as exc:  # the fit failed (or its worker died): the configured model stays
            self.result = exc
        self.close()
        self._done = True
        self.on_result(self.result)
        return True

    def close(self) -> None:
        """Shut the worker down (idempotent; a flight that ends early calls it too)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
