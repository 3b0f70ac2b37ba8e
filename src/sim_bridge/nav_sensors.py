"""The sensors PX4 SIH simulates for its estimator: accelerometer, magnetometer, GNSS (``sim.estimator.sensors``).

As PX4 v1.16 SITL with SIH makes them:

* accelerometer (simulator_sih/sih.cpp, ``reconstruct_sensors_signals``): the specific force in body
  axes plus Gaussian noise, σ (0.5, 1.7, 1.4) m/s² per IMU sample while the rotors give thrust and 0.1
  m/s² otherwise (the gyro's noise, the same switch, is :class:`sim_bridge.sensors.AngularVelocityFilter`'s);
* magnetometer (sensor_mag_sim/SensorMagSim.cpp, 50 Hz): the WMM field at the home position rotated
  into body axes with the *true* attitude, plus noise σ (0.02, 0.02, 0.03) gauss;
* GNSS (sensor_gps_sim/SensorGpsSim.cpp, 8 Hz): the true NED position plus noise σ (0.2, 0.2, 0.5) m
  and velocity plus (0.06, 0.077, 0.158) m/s, reporting eph 0.9 m, epv 1.78 m, speed accuracy 0.4 m/s.

Each has its own seeded generator and draws the same numbers per sample whatever else is sampled.

What EKF2 receives of the magnetometer is PX4's ``vehicle_magnetometer`` (sensors/vehicle_magnetometer,
:class:`VehicleMagnetometer`): the samples averaged and published at most at SENS_MAG_RATE (15 Hz).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from companion.config import NavSensors

from .ekf2 import earth_field

__all__ = ["NavSensorSim", "VehicleMagnetometer"]


class NavSensorSim:
    """SIH's accelerometer, magnetometer and GNSS for the estimator.

    Parameters
    ----------
    config : NavSensors
        Noise, rates and the earth field.
    seeds : sequence of numpy.random.SeedSequence
        Three seeds: accelerometer, magnetometer, GNSS.
    start : float
        Simulation time (s) of the first magnetometer and GNSS samples.
    """

    def __init__(self, config: NavSensors, seeds: Sequence[np.random.SeedSequence], start: float = 0.0) -> None:
        self.cfg = config
        self._acc_rng, self._mag_rng, self._gnss_rng = (np.random.Generator(np.random.PCG64(s)) for s in seeds)
        self.field = earth_field(config.declination, config.inclination, config.field_strength)
        self.mag_interval = 1.0 / config.mag_rate_hz
        self.gnss_interval = 1.0 / config.gnss_rate_hz
        self._next_mag = start
        self._next_gnss = start

    def accel(self, specific_force: np.ndarray, flying: bool) -> np.ndarray:
        """One accelerometer sample (m/s², body FRD) of ``specific_force`` (m/s², body)."""
        n = self._acc_rng.standard_normal(3)
        sd = np.asarray(self.cfg.accel_flying_noise_std) if flying else self.cfg.accel_noise_std
        return specific_force + sd * n

    def mag_due(self, t: float) -> bool:
        """Whether a magnetometer sample is due at simulation time ``t`` (s); schedules the next one."""
        if t + 1e-9 < self._next_mag:
            return False
        self._next_mag = max(self._next_mag + self.mag_interval, t + 0.5 * self.mag_interval)
        return True

    def magnetometer(self, attitude: np.ndarray) -> np.ndarray:
        """One magnetometer sample (gauss, body) for the true body-to-NED rotation ``attitude``."""
        n = self._mag_rng.standard_normal(3)
        return attitude.T @ self.field + np.asarray(self.cfg.mag_noise_std) * n

    def gnss_due(self, t: float) -> bool:
        """Whether a GNSS fix is due at simulation time ``t`` (s); schedules the next one."""
        if t + 1e-9 < self._next_gnss:
            return False
        self._next_gnss = max(self._next_gnss + self.gnss_interval, t + 0.5 * self.gnss_interval)
        return True

    def gnss(self, position: Sequence[float], velocity: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """One GNSS fix: NED position (m) and velocity (m/s) with SensorGpsSim's noise."""
        n = self._gnss_rng.standard_normal(6)
        c = self.cfg
        pos = np.asarray(position, dtype=float) + np.asarray(c.gnss_position_noise) * n[:3]
        vel = np.asarray(velocity, dtype=float) + np.asarray(c.gnss_velocity_noise) * n[3:]
        return pos, vel


class VehicleMagnetometer:
    """PX4's magnetometer hub: the samples averaged, published at most at SENS_MAG_RATE.

    As VehicleMagnetometer::Run: the samples since the last publication are summed with their
    timestamps; once their mean timestamp is at least ``1/rate`` after the last publication's, their
    mean is published with that timestamp (with 50 Hz samples and 15 Hz: alternately the mean of six and
    a single sample, 14.3 Hz on average).

    Parameters
    ----------
    rate_hz : float
        SENS_MAG_RATE, Hz.
    """

    def __init__(self, rate_hz: float) -> None:
        self.interval = 1.0 / rate_hz
        self._last: float | None = None
        self._sum = np.zeros(3)
        self._t_sum = 0.0
        self._n = 0

    def sample(self, t: float, m: np.ndarray) -> np.ndarray | None:
        """A sample taken at ``t`` (s); the averaged field to publish now (gauss), or None."""
        self._sum = self._sum + m
        self._t_sum += t
        self._n += 1
        mean_t = self._t_sum / self._n
        if self._last is not None and mean_t + 1e-9 < self._last + self.interval:
            return None
        out = self._sum / self._n
        self._last = mean_t
        self._sum = np.zeros(3)
        self._t_sum = 0.0
        self._n = 0
        return out
