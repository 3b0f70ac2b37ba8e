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

On the vehicle clock the result is taken exactly ``FIT_HOVER`` s of vehicle time after the doublets,
waiting there for the fit if it is not done yet, so that a lockstep run stays deterministic; on the
wall clock the phase hovers on until the fit is done (never blocking the loop). Either way the phase
then hovers ``SWAP_SETTLE`` s more with the controller flown on before it ends.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import multiprocessing
import signal
from collections.abc import Callable
from typing import Any

import numpy as np

from companion.config import Config, ControllerConfig

TAKEOFF_HOVER = 4.0   # s from the phase's start (the takeoff step) to the first doublet
FIT_HOVER = 2.0       # s of hover after the last fit window while the fit runs
# s of hover with the controller flown on (the identified model, the configured disturbance
# rejection) before the phase ends: its disturbance estimate starts at zero and settles here, not in
# the scenario's first steps (measured, 21 1/s and 40 ms loop: without it the scenario's first second
# deviated 0.35-0.40 deg in roll, against 0.26 deg with it)
SWAP_SETTLE = 2.0


def _quiet_worker() -> None:
    """The fit's worker ignores the terminal's signals: the flight handles them (lands, holds)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def uniform_steps(t: np.ndarray, angles: np.ndarray, sent: np.ndarray, period: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The per-step record on a uniform grid of ``period`` s, as the fit assumes (one step per period).

    On the vehicle clock the steps already are that grid (returned unchanged). On the wall clock a
    late step may cover several periods: the grid points it skipped hold the setpoint sent before
    (the autopilot holds it) and have no angle (NaN).

    Parameters
    ----------
    t : ndarray, shape (N,)
        Step times, s, increasing.
    angles : ndarray, shape (N, 3)
        Measured roll, pitch, continuous yaw at each step (rad; NaN without a fresh sample).
    sent : ndarray, shape (N, 3)
        Body-rate setpoints sent at each step (rad/s).
    period : float
        The grid's period T, s.

    Returns
    -------
    grid : ndarray, shape (M,)
    angles, sent : ndarray, shape (M, 3)
    """
    if len(t) < 2:
        return t, angles, sent
    n = math.floor((t[-1] - t[0]) / period + 0.5) + 1
    if n == len(t) and np.all(np.abs(np.diff(t) - period) < 1e-6 * period):
        return t, angles, sent          # the vehicle clock: already the grid
    grid = t[0] + period * np.arange(n)
    idx = np.searchsorted(t, grid + 0.5 * period, side="right") - 1   # the step nearest, or the last before
    on_grid = np.abs(t[idx] - grid) < 0.5 * period
    out_angles = np.where(on_grid[:, None], angles[idx], np.nan)
    return grid, out_angles, sent[idx]


def _fit_and_build(t: np.ndarray, angles: np.ndarray, sent: np.ndarray, schedule: Any, config: Config,
                   periods: tuple[float, ...]) -> tuple[Any, Any]:
    """In the worker: the fit, and the controller to fly on with (built and discretized here, not in the loop).

    The controller has the configuration's disturbance rejection and the model of the fit: the
    identified (k, τ) on the axes whose fit was accepted, the configured ones elsewhere.
    """
    from companion.core.controller import AttitudeController
    from companion.core.identification import fit_rate_loop

    t, angles, sent = uniform_steps(t, angles, sent, 1.0 / config.controller.loop_rate_hz)
    fit = fit_rate_loop(t, angles, sent, schedule, config.controller)
    controller = identified_controller(config.controller, fit)
    ctrl = AttitudeController(config.vehicle, controller)
    for dt in periods:
        ctrl.observer.prepare(dt)
    return fit, ctrl


def doublet_config(config: Config) -> Config:
    """The configuration the doublets are flown with: the paper's law alone, no disturbance rejection.

    A disturbance estimate needs a model of the rate loop that is not badly wrong, which is what is
    being identified; the configured rejection comes back with the identified model.
    """
    c = config.controller
    return dataclasses.replace(config, controller=dataclasses.replace(
        c, disturbance=dataclasses.replace(c.disturbance, rates="none")))


def identified_controller(controller: ControllerConfig, fit: Any) -> ControllerConfig:
    """``controller`` with the rate-loop model of ``fit`` (its per-axis gain and delay, already merged
    with the configured values where an axis was refused)."""
    model = controller.rate_loop_model
    gain = dataclasses.replace(model.gain, roll=fit.gain[0], pitch=fit.gain[1], yaw=fit.gain[2])
    delay = dataclasses.replace(model.delay, roll=fit.delay[0], pitch=fit.delay[1], yaw=fit.delay[2])
    return dataclasses.replace(controller, rate_loop_model=dataclasses.replace(model, gain=gain, delay=delay))


class IdentifyPhase:
    """Takeoff, hover, rate doublets per axis, and the fit of the rate-loop model (see the module docstring).

    Parameters
    ----------
    config : Config
        ``controller.identification`` (doublets, bounds), ``loop_rate_hz``, the configured
        ``rate_loop_model`` and disturbance rejection (for the controller flown afterwards), ``vehicle``.
    altitude : float
        m up from the takeoff point to hover at.
    settle : float
        s of hover with the controller flown on before the phase ends (0 when nothing follows).
    on_result : callable
        Called once when the phase ends, with ``(fit, controller)``: the
        :class:`companion.core.identification.RateLoopFit` and the controller to fly on with; or with
        the exception the fit raised.

    Attributes
    ----------
    periods : tuple of float
        The step lengths (s) the controller flown afterwards is discretized for (set by the flight).
    """

    name = "identify"

    def __init__(self, config: Config, altitude: float,
                 on_result: Callable[[Any], None] = lambda _result: None, settle: float = SWAP_SETTLE) -> None:
        from companion.core.identification import doublet_schedule, schedule_end

        self.config = config
        self.controller = config.controller
        self.altitude = float(altitude)
        self.settle = float(settle)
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
        self.periods: tuple[float, ...] = (1.0 / config.controller.loop_rate_hz,)
        self._t: list[float] = []
        self._angles: list[tuple[float, float, float]] = []
        self._sent: list[tuple[float, float, float]] = []
        self._future: concurrent.futures.Future[Any] | None = None
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        self._done = False
        self._applied_at: float | None = None   # loop time the result was handed over (s)
        self.result: Any = None

    @property
    def length(self) -> float:
        """s from the start to the end of the last fit window, plus the fit's hover."""
        schedule = self._doublet_schedule(self.controller.identification, TAKEOFF_HOVER)
        return self._schedule_end(schedule, self.controller.identification) + FIT_HOVER + self.settle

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
        self._future = self._pool.submit(_fit_and_build, np.asarray(self._t), np.asarray(self._angles),
                                         np.asarray(self._sent), self.schedule, self.config, self.periods)

    def finished(self, t: float) -> bool:
        if self._done:
            return self._applied_at is not None and t >= self._applied_at + self.settle - 1e-9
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
        self._applied_at = t
        self.on_result(self.result)
        return self.settle <= 0.0

    def close(self) -> None:
        """Shut the worker down (idempotent; a flight that ends early calls it too)."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
