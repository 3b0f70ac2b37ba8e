"""The safety checks of a flight (issue 4, DESIGN §3 and §7), each ending the run with its exit status.

Leaving the control mode or disarming in flight: 4 at once (a disarm: once the next timed message
has shown whether the vehicle restarted). Commanded or measured tilt beyond the
envelope: hold, 5. No fresh attitude, or no telemetry, for the link-loss timeout: hold, 3.
"""

from __future__ import annotations

import math
import struct
from collections import Counter, deque

from companion.config import Envelope
from companion.runtime import EXIT_ENVELOPE, EXIT_LINK, EXIT_MODE
from companion.runtime.outcome import FlightAbort
from companion.runtime.telemetry import Telemetry


def check_in_control(tel: Telemetry, control_mode: str, since: float, now: float | None = None,
                     restart_wait: float = 0.0) -> None:
    """Exit 4 when a heartbeat received after wall time ``since`` shows the vehicle out of our control.

    A disarmed heartbeat may be a restarted vehicle's first (PX4 and the simulator send their boot
    mode, disarmed, before or with the first sample of the restarted clock). So that the exit says
    "vehicle restarted" rather than "left OFFBOARD", the verdict on a disarmed heartbeat waits for the
    next message with a vehicle time (:func:`check_not_restarted` then sees whether the clock went
    back), at most ``restart_wait`` s of wall time after the heartbeat (``now``: wall time, s). An
    armed vehicle out of our control ends the run at once.
    """
    if not tel.heartbeat_received > since:
        return
    if (not tel.armed and tel.timed_since_heartbeat == 0 and now is not None
            and now - tel.heartbeat_received < restart_wait):
        return   # a restart, or a disarm: the next timed message tells
    if not tel.in_control:
        raise FlightAbort(EXIT_MODE, f"vehicle left {control_mode} (now {tel.mode_name}): "
                                     "pilot takeover or its own failsafe; stopped commanding")
    if not tel.armed:
        raise FlightAbort(EXIT_MODE, "vehicle disarmed in flight; stopped commanding")


def sample_rate_floor(min_rate: float, asked_hz: float) -> float:
    """ATTITUDE Hz under which a flight ends: ``controller.link.min_sample_rate``, at most half the loop rate.

    A loop asked at or near the minimum itself (``--rate 50`` against the default 50 Hz) would end on
    a window that counted one sample short of it; half the rate it asked is what a stream that still
    serves that loop can fall to (every other sample lost).
    """
    return min(min_rate, 0.5 * asked_hz)


class SampleRateWatch:
    """ATTITUDE samples received per window of loop time while flying (DESIGN §7, stream rate mid-flight).

    Under 80 % of the asked rate over a window: :meth:`update` returns the rate measured, once per
    episode, so the caller warns and asks for the stream again. Under ``min_rate`` over a whole
    window: exit 3 (hold). Samples are counted as they arrive (a vehicle-clock step that catches up
    over several ticks takes several), so the figure is the stream's, not the loop's.

    Parameters
    ----------
    asked_hz : float
        The rate asked for (the loop rate), Hz.
    min_rate : float
        ``controller.link.min_sample_rate``, Hz (:func:`sample_rate_floor` caps it at half ``asked_hz``).
    window : float
        s of loop time.
    """

    def __init__(self, asked_hz: float, min_rate: float, window: float = 1.0) -> None:
        self.asked_hz = asked_hz
        self.min_rate = sample_rate_floor(min_rate, asked_hz)
        self.window = window
        self.start: float | None = None
        self.count0 = 0
        self.low = False     # in a low-rate episode (warned already)

    def update(self, t: float, samples: int) -> float | None:
        """At loop time ``t`` (s) with ``samples`` received so far in all; the rate (Hz) when a warning is due."""
        if self.start is None:
            self.start, self.count0 = t, samples
            return None
        span = t - self.start
        if span < self.window - 1e-9:
            return None
        rate = (samples - self.count0) / span
        self.start, self.count0 = t, samples
        if rate < self.min_rate:
            raise FlightAbort(EXIT_LINK, f"ATTITUDE arrived at {rate:.1f} Hz for {span:.1f} s, under "
                                         f"controller.link.min_sample_rate ({self.min_rate:g} Hz)", hold=True)
        if rate < 0.8 * self.asked_hz:
            warn = not self.low
            self.low = True
            return rate if warn else None
        self.low = False
        return None


_FLOAT32_RATES = struct.Struct("<3f")


class SetpointOwnerWatch:
    """Another source sending setpoints to the vehicle the companion flies (issue 17 item 1).

    A vehicle that echoes the rate setpoint it flies (PX4's ATTITUDE_TARGET: a copy of the newest
    SET_ATTITUDE_TARGET taken, whoever sent it) shows a second sender: an echo whose body rates are
    none of the companion's newest ``keep`` setpoints, compared as float32 (what the wire carries),
    comes from elsewhere. ``misses`` such echoes among the newest ``window`` end the flight (two
    senders' setpoints alternate in what the vehicle flies). Counted in setpoints and echoes, not
    seconds: on the vehicle clock a tick may wait for a command's answer for seconds of wall time.

    Parameters
    ----------
    keep : int
        Setpoints remembered (256: a quarter of a second at 1 kHz; an echo is a few periods old).
    misses : int
        Foreign echoes that make a verdict.
    window : int
        Among this many newest echoes (PX4 echoes at 10 Hz: a second).
    """

    def __init__(self, keep: int = 256, misses: int = 2, window: int = 10) -> None:
        self.keep = keep
        self.misses = misses
        self._order: deque[tuple[float, float, float]] = deque()
        self._count: Counter[tuple[float, float, float]] = Counter()
        self.recent: deque[bool] = deque(maxlen=window)   # foreign or not, newest echoes
        self.echoes = 0
        self.foreign = 0

    @staticmethod
    def wire(rates: tuple[float, float, float]) -> tuple[float, float, float]:
        """Body rates as SET_ATTITUDE_TARGET carries them (float32), rad/s."""
        return _FLOAT32_RATES.unpack(_FLOAT32_RATES.pack(*rates))  # type: ignore[return-value]

    def sent(self, rates: tuple[float, float, float]) -> None:
        """A rate setpoint sent (rad/s, FRD)."""
        key = _FLOAT32_RATES.unpack(_FLOAT32_RATES.pack(*rates))   # wire(rates)
        order, count = self._order, self._count
        order.append(key)
        count[key] = count.get(key, 0) + 1   # (Counter's += goes through __missing__ for a new key)
        if len(order) > self.keep:
            old = order.popleft()
            count[old] -= 1
            if not count[old]:
                del count[old]

    def echoed(self, rates: tuple[float, float, float]) -> bool:
        """An echo of the setpoint flown (rad/s); True once ``misses`` of the newest ``window`` were none of ours."""
        self.echoes += 1
        foreign = self.wire(rates) not in self._count
        self.recent.append(foreign)
        self.foreign += foreign
        return sum(self.recent) >= self.misses


def check_not_restarted(tel: Telemetry) -> None:
    """Exit 4 once the vehicle's clock has restarted (it rebooted: disarmed, in its boot mode)."""
    if tel.restarts:
        raise FlightAbort(EXIT_MODE, "vehicle restarted (its time_boot_ms went back); stopped commanding")


def check_envelope(cmd: tuple[float, float, float, float], attitude: tuple[float, float, float] | None,
                   envelope: Envelope) -> None:
    """Exit 5 (hold) when the commanded tilt or the measured tilt (rad) leaves the envelope."""
    tilt_cmd = max(abs(cmd[0]), abs(cmd[1]))
    if tilt_cmd > envelope.max_cmd_tilt + 1e-9:
        raise FlightAbort(EXIT_ENVELOPE, f"commanded tilt {math.degrees(tilt_cmd):.1f} deg beyond "
                                         f"the envelope ({math.degrees(envelope.max_cmd_tilt):.1f} deg)",
                          hold=True)
    if attitude is not None:
        tilt = max(abs(attitude[0]), abs(attitude[1]))
        if tilt > envelope.max_meas_tilt:
            raise FlightAbort(EXIT_ENVELOPE, f"measured tilt {math.degrees(tilt):.1f} deg beyond the "
                                             f"envelope ({math.degrees(envelope.max_meas_tilt):.1f} deg)",
                              hold=True)


def check_attitude_fresh(stale_for: float, timeout: float) -> None:
    """Exit 3 (hold) when no fresh attitude came for ``timeout`` s of the loop's clock."""
    if stale_for > timeout:
        raise FlightAbort(EXIT_LINK, f"stale data: no fresh attitude for {timeout:g} s", hold=True)


def check_link_alive(last_rx: float | None, now: float, timeout: float) -> None:
    """Exit 3 (hold) when nothing came from the vehicle for ``timeout`` s of wall time."""
    if last_rx is not None and now - last_rx > timeout:
        raise FlightAbort(EXIT_LINK, f"link lost: no telemetry from the vehicle for {timeout:g} s", hold=True)


def no_tick(timeout: float) -> FlightAbort:
    """The vehicle clock's link loss: no tick for ``timeout`` s of wall time (exit 3, hold)."""
    return FlightAbort(EXIT_LINK, f"link lost: no tick from the vehicle for {timeout:g} s (wall)", hold=True)
