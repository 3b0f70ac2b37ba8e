"""Sensor models: attitude and gyro (ATTITUDE), position and altitude (LOCAL_POSITION_NED, ALTITUDE).

Every sample is the true state some latency ago (a delay line of true states, one entry per physics
step) plus a constant bias plus Gaussian noise, or nothing (dropout), per ``sim.sensors``:

* attitude: roll, pitch, yaw with noise σ ``attitude.noise_std`` (rad), per-axis bias, latency,
  dropout probability; yaw wrapped to (−π, π] after noise and bias;
* body rates (in the same message, from the same delayed state) as a gyro gives them: noise σ
  ``rates.noise_std`` (rad/s) and per-axis bias;
* position: x, y, z (NED) with noise σ ``altitude.noise_std`` (m) on each axis and the bias
  ``altitude.bias`` (m, up; so z is offset by −bias), latency and dropout; ``altitude = −z`` of the
  sample (same draw). Velocities are the delayed true velocities (no noise is configured for them).

Samples carry the simulation time at which they are taken (``t``): the latency is hidden in their
content, as a slow estimator's would be.

Determinism: each channel draws from its own generator, spawned from the seed, in a fixed order per
sample (one uniform for the dropout, then all the normals, whether or not the sample is dropped), so
two runs with the same seed and the same sequence of calls are bit-identical, and the attitude draws do
not depend on how often position is sampled.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.config import Config

from .physics import QuadrotorPhysics, euler_from_quaternion

__all__ = ["AttitudeSample", "PositionSample", "SensorSuite"]


@dataclass(frozen=True, slots=True)
class AttitudeSample:
    """One ATTITUDE measurement.

    Attributes
    ----------
    t : float
        Simulation time of the sample, s.
    roll, pitch, yaw : float
        ZYX Euler angles, rad; yaw in (−π, π].
    p, q, r : float
        Body rates (FRD) as the gyro gives them, rad/s.
    """

    t: float
    roll: float
    pitch: float
    yaw: float
    p: float
    q: float
    r: float


@dataclass(frozen=True, slots=True)
class PositionSample:
    """One position measurement.

    Attributes
    ----------
    t : float
        Simulation time of the sample, s.
    x, y, z : float
        Position, NED, m (z down).
    vx, vy, vz : float
        Velocity, NED, m/s.
    altitude : float
        Height above the starting ground, m up (= −z).
    """

    t: float
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    altitude: float


def _wrap(a: float) -> float:
    """Angle wrapped to (−π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


# Entries of the delay line: (x, y, z, vx, vy, vz, qw, qx, qy, qz, p, q, r).
_State = tuple[float, float, float, float, float, float, float, float, float, float, float, float, float]


def _state_of(ph: QuadrotorPhysics) -> _State:
    return (ph.x, ph.y, ph.z, ph.vx, ph.vy, ph.vz, ph.qw, ph.qx, ph.qy, ph.qz, ph.p, ph.q, ph.r)


class SensorSuite:
    """Noisy, biased, delayed, dropping measurements of a :class:`QuadrotorPhysics`.

    Parameters
    ----------
    config : Config
        ``sim.sensors`` and ``sim.physics_rate_hz``.
    physics : QuadrotorPhysics
        The airframe being measured.
    seed : int
        Seed of the noise generators.

    Notes
    -----
    Call :meth:`record` after every physics step (it keeps the delay line; a no-op without latency).
    A latency of L seconds reads the state ``round(L/dt)`` physics steps back (the oldest available
    before that much history exists).
    """

    def __init__(self, config: Config, physics: QuadrotorPhysics, seed: int) -> None:
        s = config.sim.sensors
        self.cfg = s
        self.physics = physics
        dt = physics.dt
        self.att_delay = round(s.attitude.latency / dt)
        self.pos_delay = round(s.altitude.latency / dt)
        depth = max(self.att_delay, self.pos_delay)
        self._line: deque[_State] | None = deque(maxlen=depth + 1) if depth > 0 else None
        if self._line is not None:
            self._line.append(_state_of(physics))
        att_ss, pos_ss = np.random.SeedSequence(int(seed)).spawn(2)
        self._att_rng = np.random.Generator(np.random.PCG64(att_ss))
        self._pos_rng = np.random.Generator(np.random.PCG64(pos_ss))
        self.att_bias = s.attitude.bias.as_tuple()
        self.gyro_bias = s.rates.bias.as_tuple()

    def record(self) -> None:
        """Append the physics' current state to the delay line (once per physics step)."""
        if self._line is not None:
            self._line.append(_state_of(self.physics))

    def _delayed(self, n: int) -> _State:
        line = self._line
        if n == 0 or line is None:
            return _state_of(self.physics)
        idx = len(line) - 1 - n
        return line[max(idx, 0)]

    def attitude(self) -> AttitudeSample | None:
        """An ATTITUDE sample now, or None if it is dropped."""
        c = self.cfg
        rng = self._att_rng
        u = rng.random()
        n = rng.standard_normal(6).tolist()  # Python floats: the same values, cheaper arithmetic
        if u < c.attitude.dropout:
            return None
        st = self._delayed(self.att_delay)
        roll, pitch, yaw = euler_from_quaternion(st[6], st[7], st[8], st[9])
        sa, sg = c.attitude.noise_std, c.rates.noise_std
        ab, gb = self.att_bias, self.gyro_bias
        return AttitudeSample(
            self.physics.t,
            roll + ab[0] + sa * n[0],
            pitch + ab[1] + sa * n[1],
            _wrap(yaw + ab[2] + sa * n[2]),
            st[10] + gb[0] + sg * n[3],
            st[11] + gb[1] + sg * n[4],
            st[12] + gb[2] + sg * n[5],
        )

    def position(self) -> PositionSample | None:
        """A position/altitude sample now, or None if it is dropped."""
        c = self.cfg.altitude
        rng = self._pos_rng
        u = rng.random()
        n = rng.standard_normal(3).tolist()
        if u < c.dropout:
            return None
        st = self._delayed(self.pos_delay)
        s = c.noise_std
        z = st[2] - c.bias + s * n[2]
        return PositionSample(self.physics.t, st[0] + s * n[0], st[1] + s * n[1], z,
                              st[3], st[4], st[5], -z)
