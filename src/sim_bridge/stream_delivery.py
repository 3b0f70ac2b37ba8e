"""When an autopilot's MAVLink streams really go out: PX4 SITL's stream timing (DESIGN §5b).

PX4 publishes its estimates on a grid (in SITL with SIH, every 4 ms lockstep step: ``vehicle_attitude``
at each IMU sample, ``vehicle_local_position`` at each EKF update), and its MAVLink thread sends a
stream from its main loop when (src/modules/mavlink/mavlink_stream.cpp)

* the stream's interval, less 0.3·main-loop delay, has passed since its last send, and
* its topic has a publication the stream has not sent (ATTITUDE sends only on a new
  ``vehicle_attitude``);

after a send the stream's clock advances by one interval (or to now, when it fell behind by more than
half an interval). In SITL the loop runs once per step, sometimes not at all (``skip_probability``) and
sometimes before that step's publications (``late_probability``, it then sees the previous ones). So a
250 Hz ATTITUDE request is accepted but delivers about 207 Hz with gaps of 4, 8 or 12 ms, a 200 Hz one
about 119 Hz (every second step), 100 Hz about 97 Hz, and LOCAL_POSITION_NED at most 125 Hz.

:class:`StreamScheduler` replays that rule in simulation time; it is pure (no clock, its own seeded
generator) and knows nothing of the messages' contents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.config import StreamDelivery

__all__ = ["StreamScheduler"]

#: grid instants whose two uniforms are drawn at once
UNIFORM_BLOCK = 256


@dataclass
class _StreamState:
    topic: str
    interval_steps: float | None    # physics steps; None: off
    last_sent: int | None = None    # physics step of the last send
    sent_pub: int = -1              # publication (physics step) last sent


class StreamScheduler:
    """PX4's MAVLink stream timing on a grid, in physics steps.

    Parameters
    ----------
    delivery : StreamDelivery
        The grid, publication intervals, probabilities and main-loop delay (s).
    physics_dt : float
        Physics step, s; all the intervals must be whole numbers of it.
    streams : dict of int to (str, float or None)
        Message id → (topic ``"attitude"`` or ``"position"``, interval in s or None when off).
    rng : numpy.random.Generator
        The scheduler's own generator (two uniforms per grid step, run or not).

    Raises
    ------
    ValueError
        An interval that is not a whole number of physics steps.
    """

    def __init__(self, delivery: StreamDelivery, physics_dt: float, streams: dict[int, tuple[str, float | None]],
                 rng: np.random.Generator) -> None:
        self.dt = physics_dt
        self.step = self._steps(delivery.step, "stream_delivery.step")
        self.publish = {"attitude": self._steps(delivery.attitude_publish, "stream_delivery.attitude_publish"),
                        "position": self._steps(delivery.position_publish, "stream_delivery.position_publish")}
        self.p_skip = delivery.skip_probability
        self.p_late = delivery.late_probability
        # a stream is due 0.3·main-loop delay before its interval (PX4: (delay/10)·3, in µs)
        self.slack = 0.3 * delivery.main_loop_delay / physics_dt
        self._rng = rng
        self._uniforms: list[float] = []   # drawn ahead in blocks (the generator is the scheduler's own)
        self._next_uniform = 0
        self.streams = {mid: _StreamState(topic, self._interval(iv)) for mid, (topic, iv) in streams.items()}
        self._next_grid = 0          # physics step of the next grid instant to evaluate
        self.loop_runs = 0
        self.loop_skips = 0

    def _steps(self, seconds: float, what: str) -> int:
        n = round(seconds / self.dt)
        if n < 1 or abs(n * self.dt - seconds) > 1e-9:
            raise ValueError(f"{what} {seconds:g} s must be a whole number of physics steps ({self.dt * 1e3:g} ms)")
        return n

    def _interval(self, seconds: float | None) -> float | None:
        return None if seconds is None else max(seconds / self.dt, 1e-9)

    def set_interval(self, msg_id: int, seconds: float | None, now_step: int) -> None:
        """A new interval (s; None switches the stream off) for ``msg_id``, from physics step ``now_step``."""
        st = self.streams[msg_id]
        st.interval_steps = self._interval(seconds)
        st.last_sent = None if st.last_sent is None else min(st.last_sent, now_step)

    def advance(self, now_step: int) -> dict[int, list[int]]:
        """Run the MAVLink loop at every grid instant up to ``now_step`` (physics steps, inclusive).

        Returns
        -------
        dict of int to list of int
            For each message sent since the previous call: the physics steps of the publications sent
            (their sample times), oldest first.
        """
        sent: dict[int, list[int]] = {}
        g = self._next_grid
        if g > now_step:
            return sent
        step, publish, slack, streams = self.step, self.publish, self.slack, self.streams.items()
        while g <= now_step:
            j = self._next_uniform
            if j == len(self._uniforms):
                # a block of the same draws, in the same order, as one random(2) per grid instant
                self._uniforms = self._rng.random(2 * UNIFORM_BLOCK).tolist()
                j = 0
            self._next_uniform = j + 2
            u_skip, u_late = self._uniforms[j], self._uniforms[j + 1]
            if u_skip < self.p_skip:
                self.loop_skips += 1
            else:
                self.loop_runs += 1
                seen = g - step if u_late < self.p_late else g
                for mid, st in streams:
                    if st.interval_steps is None:
                        continue
                    period = publish[st.topic]
                    pub = (seen // period) * period if seen >= 0 else -1
                    if pub <= st.sent_pub:
                        continue                      # nothing new published
                    iv = st.interval_steps
                    if st.last_sent is not None:
                        elapsed = g - st.last_sent
                        if not elapsed > iv - slack:
                            continue
                        st.last_sent = st.last_sent + iv if 1.5 * iv > elapsed else g
                    else:
                        st.last_sent = g
                    st.sent_pub = pub
                    sent.setdefault(mid, []).append(pub)
            g += step
        self._next_grid = g
        return sent

    def intervals(self) -> dict[int, float | None]:
        """The streams' intervals in s (None when off)."""
        return {mid: (None if st.interval_steps is None else st.interval_steps * self.dt)
                for mid, st in self.streams.items()}

