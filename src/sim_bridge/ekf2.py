"""PX4 EKF2 (v1.16, default parameters) as the calibrated PX4's attitude estimate: what ATTITUDE carries.

A real PX4 sends its estimate, not the truth. With PX4 SIH's noisy IMU (sih.cpp: gyro σ 0.14, 0.07,
0.03 rad/s and accelerometer σ 0.5, 1.7, 1.4 m/s² per 4 ms sample while the rotors give thrust,
several times what EKF2_GYR_NOISE and EKF2_ACC_NOISE assume), EKF2's heading is not held by the
magnetometer alone: in flight PX4 fuses the 3-axis field with the earth field and the body bias as
states (EKF2_MAG_TYPE 0, "automatic": 3-D fusion once aligned in flight), so the heading is also
learned from GNSS velocity whenever the vehicle tilts and accelerates, and that learning moves the
heading estimate by degrees within seconds during roll and pitch manoeuvres. The companion's rates
output corrects a yaw error only weakly, so this shows as its yaw wandering from its command.

This is an error-state Kalman filter with EKF2's states, measurement models, noise parameters and
mode logic (src/modules/ekf2/EKF):

* states: attitude (its error a rotation vector in the earth frame, so that its third component is the
  heading, as resetQuatStateYaw treats it), NED velocity and position, gyro and accelerometer biases,
  earth field ``mag_I`` and body field bias ``mag_B`` (gauss): 21 error states (EKF2 also has wind and
  terrain, which nothing here observes);
* prediction on the IMU down-sampled as ImuDownSampler does (``round(EKF2_PREDICT_US / IMU interval)``
  samples: 3 of 4 ms), process noise ``(dt·EKF2_GYR_NOISE)²``, ``(dt·EKF2_ACC_NOISE)²``,
  ``(dt·EKF2_GYR_B_NOISE)²``, ``(dt·EKF2_ACC_B_NOISE)²``, ``(dt·EKF2_MAG_E_NOISE)²``,
  ``(dt·EKF2_MAG_B_NOISE)²`` per step (covariance.cpp);
* magnetometer (mag_control.cpp, mag_fusion.cpp), as PX4's sensors module publishes it
  (SENS_MAG_RATE, :class:`sim_bridge.nav_sensors.VehicleMagnetometer`): ``m = R(q)ᵀ·mag_I + mag_B``,
  the three axes tested against EKF2_MAG_GATE together, then fused in turn with variance
  EKF2_MAG_NOISE²; on the ground (heading
  fusion, ``mag_hdg``) without updating the tilt, in flight after the in-flight alignment (``mag_3D``)
  updating everything; the WMM declination fused with σ 0.5 rad while at rest;
* in-flight alignment (checkHaglYawResetReq, resetMagStates with reset_heading): once in the air and
  1.5 m above the ground the body bias ``mag_B`` is zeroed (its covariance reset to EKF2_MAG_NOISE²),
  the heading reset to the low-passed magnetometer's (``_mag_lpf``, α 0.1) with variance
  EKF2_HEAD_NOISE², and 3-axis fusion starts;
* every scalar update (measurementUpdate) in the Joseph form, the error's covariance also for a gain
  with parts zeroed (the tilt's in heading fusion);
* GNSS (gps_control.cpp): velocity with variance ``max(sacc, EKF2_GPS_V_NOISE)²``, horizontal
  position with ``max(eph, EKF2_GPS_P_NOISE)²``, height (EKF2_HGT_REF 1, GNSS) with
  ``max(epv, 1.5·EKF2_GPS_P_NOISE)²``, gates EKF2_GPS_V_GATE / EKF2_GPS_P_GATE (5 SD);
* at rest (zero_gyro_update.cpp, zero_velocity_update.cpp): the gyro averaged over 0.2 s is an
  observation of its bias (variance EKF2_GYR_NOISE²), the velocity is zero (variance 0.2²) at 5 Hz;
* the output (output_predictor.cpp): the bias-corrected gyro integrated at the IMU rate, pulled after
  each filter update toward the filter's attitude by ``0.5·dt/time_delay`` of their difference, both
  taken at the fusion horizon: EKF2 runs :data:`DELAY_MAX` (EKF2_DELAY_MAX, 200 ms by default, whatever
  the sensors' own delays) behind the newest IMU sample, on a buffer of that many filter updates, and
  compares its state with the output of the same time. A filter correction so shows in ATTITUDE
  spread over about half a second, and starts one horizon after the measurement that made it; a
  heading reset turns the output and its buffer at once (resetQuatStateYaw), one sample's step that
  stays. Here the filter runs at the newest sample and keeps its attitude of each update with the
  output's: its attitude one horizon ago is what PX4's filter holds at its horizon now (a measurement
  at t is fused by PX4 when its horizon reaches t, one horizon later).

Left out, as nothing here excites them or PX4 SIH's quadrotor does not use them: wind, terrain, drag
and baro fusion (height comes from GNSS, EKF2_HGT_REF 1), the EKF-GSF yaw estimator (it resets the heading
only when GNSS fusion fails).

Units: rad, m, m/s, gauss; frames: NED earth, FRD body. numpy, 21×21 covariance.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from companion.config import Ekf2Params

from .physics import quaternion_from_matrix

__all__ = ["RESET_COUNTER_START", "Ekf2", "earth_field"]

# Error-state layout (slices into the 21-vector).
_TH, _V, _P, _BG, _BA, _MI, _MB = (slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15),
                                   slice(15, 18), slice(18, 21))
_N = 21
_I3 = np.eye(3)
_I21 = np.eye(_N)
_DIAG = np.diag_indices(_N)
#: mag_control.cpp: the heading is reset once the vehicle is this far above the ground (m).
MAG_ANOMALIES_MAX_HAGL = 1.5
#: mag_control.cpp resetMagStates: kMagEarthMinGauss, the change of the earth field worth a reset.
MAG_EARTH_MIN_GAUSS = 0.01
#: ekf.h: _mag_lpf{0.1f}, the filtered magnetometer the heading reset uses.
MAG_LPF_ALPHA = 0.1
#: mag_control.cpp: fuseDeclination(..., 0.5f): σ of the WMM declination observation, rad.
DECLINATION_SIGMA = 0.5
#: zero_gyro_update.cpp: zgup_dt, s.
ZERO_GYRO_INTERVAL = 0.2
#: zero_velocity_update.cpp: observation variance (m/s)² once tilt-aligned, fused at 5 Hz.
ZERO_VELOCITY_VARIANCE = 0.2 ** 2
ZERO_VELOCITY_INTERVAL = 0.2
#: vehicle_odometry's reset_counter at the start of a flight. PX4 sums EKF2's reset counts (quaternion,
#: horizontal and vertical velocity and position) into it, and the alignments at boot leave it at 11 or
#: 13 by the time a flight starts (DESIGN §5b's recordings); 13 here. A uint8: it wraps at 256.
RESET_COUNTER_START = 13
#: EKF2_DELAY_MAX (PX4 v1.16 default), ms: how far the fusion horizon runs behind the newest IMU sample.
#: estimator_interface.cpp: the IMU buffer holds max(2, ceil(EKF2_DELAY_MAX / EKF2_PREDICT_US)) filter
#: updates and the horizon is its oldest, whatever the sensors' own delays (SIH's are 0).
DELAY_MAX_MS = 200.0


def earth_field(declination: float, inclination: float, strength: float) -> np.ndarray:
    """The earth's field in NED (gauss) as PX4 builds it from the WMM (SensorMagSim, EKF2).

    ``Dcm(Euler(0, −inclination, declination))·[strength, 0, 0]``.
    """
    ch, sh = math.cos(inclination), math.sin(inclination)
    return strength * np.array([ch * math.cos(declination), ch * math.sin(declination), sh])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _rotation(w: np.ndarray) -> np.ndarray:
    """exp([w]×): the rotation matrix of rotation vector ``w`` (rad)."""
    x, y, z = float(w[0]), float(w[1]), float(w[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-12:
        a, b = 1.0, 0.5
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # I + a·[w]× + b·[w]×²
    return np.array([[1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
                     [a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z],
                     [-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)]])


def _orthonormal(r: np.ndarray) -> np.ndarray:
    """Back onto the rotations: one Newton step of the polar decomposition (the drift per step is tiny)."""
    return r @ (1.5 * _I3 - 0.5 * (r.T @ r))


def _quat_mul(a: tuple[float, float, float, float], b: tuple[float, float, float, float]
              ) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _quat_of_rotation_vector(x: float, y: float, z: float) -> tuple[float, float, float, float]:
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-9:
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    s = math.sin(0.5 * th) / th
    return (math.cos(0.5 * th), s * x, s * y, s * z)


def _normalized(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    n = 1.0 / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] * n, q[1] * n, q[2] * n, q[3] * n)


def _yaw_of(r: np.ndarray) -> float:
    return math.atan2(r[1, 0], r[0, 0])


def _tilt_of(r: np.ndarray) -> tuple[float, float]:
    """ZYX roll and pitch (rad) of a body-to-NED rotation matrix."""
    return math.atan2(r[2, 1], r[2, 2]), -math.asin(max(-1.0, min(1.0, float(r[2, 0]))))


def _euler_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


class Ekf2:
    """EKF2's attitude/heading estimate from SIH's IMU, magnetometer and GNSS (module docstring).

    Parameters
    ----------
    params : Ekf2Params
        EKF2_* parameter values.
    imu_dt : float
        IMU sample interval, s.
    attitude : numpy.ndarray, shape (3, 3)
        Initial body-to-NED rotation (EKF2 aligns tilt from the accelerometer and heading from the
        magnetometer at boot; the filter starts there).
    field : numpy.ndarray, shape (3,)
        The WMM earth field at the home position, NED, gauss (EKF2's ``_wmm_earth_field_gauss``).
    declination : float
        The WMM declination, rad.
    gravity : float
        m/s² (PX4 uses CONSTANTS_ONE_G; the simulated world's, so that its accelerometer has no bias).

    Attributes
    ----------
    output : tuple of 4 float
        The published attitude (output predictor), unit quaternion (qw, qx, qy, qz), body to NED.
    gyro_bias : numpy.ndarray, shape (3,)
        The estimated gyro bias, rad/s (PX4 subtracts it from the gyro the rate controller flies on).
    in_air, aligned_in_flight, mag_3d : bool
        Mode flags as EKF2's ``in_air``, ``mag_aligned_in_flight``, ``mag_3D``.
    resets : list of float
        Heading changes (rad) of the in-flight alignments so far.
    reset_counter : int
        vehicle_odometry's ``reset_counter`` (uint8): :data:`RESET_COUNTER_START`, plus one for each
        reset of the estimate (here the in-flight heading alignments, the only ones it makes).
    """

    def __init__(self, params: Ekf2Params, imu_dt: float, attitude: np.ndarray, field: np.ndarray,
                 declination: float, gravity: float = 9.80665) -> None:
        self.p = params
        self.gravity = np.array([0.0, 0.0, gravity])
        self.imu_dt = imu_dt
        # ImuDownSampler: roundf(target / imu_dt) samples (roundf rounds halves away from zero: 2.5 → 3)
        self.samples_per_update = max(math.floor(params.predict_us * 1e-6 / imu_dt + 0.5), 1)
        self.field_wmm = np.asarray(field, dtype=float)
        self.declination = declination
        self.R = np.array(attitude, dtype=float)
        self.v = np.zeros(3)
        self.pos = np.zeros(3)
        self.gyro_bias = np.zeros(3)
        self.accel_bias = np.zeros(3)
        self.mag_I = self.field_wmm.copy()
        self.mag_B = np.zeros(3)
        P = np.zeros((_N, _N))
        P[0, 0] = P[1, 1] = params.angerr_init ** 2
        P[2, 2] = params.head_noise ** 2
        P[3:6, 3:6] = np.eye(3) * params.gps_v_noise ** 2
        P[6:9, 6:9] = np.eye(3) * params.gps_p_noise ** 2
        P[9:12, 9:12] = np.eye(3) * params.gbias_init ** 2
        P[12:15, 12:15] = np.eye(3) * params.abias_init ** 2
        P[15:18, 15:18] = np.eye(3) * params.mag_noise ** 2     # resetMagEarthCov
        P[18:21, 18:21] = np.eye(3) * params.mag_noise ** 2     # resetMagBiasCov
        self.P = P
        self.output = quaternion_from_matrix(self.R)
        self.in_air = False
        self.aligned_in_flight = False
        self.mag_3d = False
        self.resets: list[float] = []
        self.reset_counter = RESET_COUNTER_START
        self._mag_lpf: np.ndarray | None = None
        self._dang = [0.0, 0.0, 0.0]
        self._dvel = [0.0, 0.0, 0.0]
        self._n = 0
        self._rest_dang = np.zeros(3)
        self._rest_t = 0.0
        self._zvu_t = 0.0
        # the fusion horizon: per filter update (time s, the filter's attitude, the output), the oldest
        # being the horizon (output_predictor.cpp's output buffer beside the IMU buffer)
        updates = max(2, math.ceil(DELAY_MAX_MS * 1e3 / params.predict_us))
        self._horizon: deque[tuple[float, np.ndarray, tuple[float, float, float, float]]] = deque(maxlen=updates)
        self._t = 0.0
        self._q_cache: tuple[float, np.ndarray] | None = None

    # ------------------------------------------------------------------ inputs

    def imu(self, gyro: Sequence[float], accel: Sequence[float], *, in_air: bool, at_rest: bool) -> None:
        """One IMU sample: gyro (rad/s) and accelerometer (specific force, m/s²), body FRD.

        ``in_air``: the land detector says airborne; ``at_rest``: landed and still (disarmed).
        """
        dt = self.imu_dt
        b = self.gyro_bias
        # output predictor: the bias-corrected gyro at the IMU rate
        self.output = _normalized(_quat_mul(self.output, _quat_of_rotation_vector(
            (gyro[0] - b[0]) * dt, (gyro[1] - b[1]) * dt, (gyro[2] - b[2]) * dt)))
        if in_air and not self.in_air:
            self.aligned_in_flight = False          # re-aligned on each takeoff (controlMagFusion)
        self.in_air = in_air
        da, dv = self._dang, self._dvel
        for i in range(3):
            da[i] += gyro[i] * dt
            dv[i] += accel[i] * dt
        self._n += 1
        if self._n < self.samples_per_update:
            return
        dt_ekf = self._n * dt
        self._t += dt_ekf
        dang, dvel = np.array(da), np.array(dv)
        self._predict(dang, dvel, dt_ekf)
        if at_rest:
            self._rest_dang += dang
            self._rest_t += dt_ekf
            if self._rest_t >= ZERO_GYRO_INTERVAL:
                self._fuse_zero_gyro(self._rest_dang / self._rest_t)
                self._rest_dang = np.zeros(3)
                self._rest_t = 0.0
            self._zvu_t += dt_ekf
            if self._zvu_t >= ZERO_VELOCITY_INTERVAL:
                for i in range(3):
                    self._fuse_state(3 + i, 0.0, ZERO_VELOCITY_VARIANCE)
                self._zvu_t = 0.0
        else:
            self._rest_dang = np.zeros(3)
            self._rest_t = 0.0
        self._dang = [0.0, 0.0, 0.0]
        self._dvel = [0.0, 0.0, 0.0]
        self._n = 0
        self._correct_output(dt_ekf)

    def magnetometer(self, m: Sequence[float], *, at_rest: bool) -> None:
        """One magnetometer sample, body axes, gauss."""
        m = np.asarray(m, dtype=float)
        self._mag_lpf = m.copy() if self._mag_lpf is None else self._mag_lpf + MAG_LPF_ALPHA * (m - self._mag_lpf)
        if self.in_air and not self.aligned_in_flight and -self.pos[2] > MAG_ANOMALIES_MAX_HAGL:
            # resetMagStates(_mag_lpf, reset_heading=true): the earth field back to the WMM where it
            # has wandered from it by more than 0.01 gauss (its variance reset); the body bias zeroed,
            # its variance reset (with the heading reset, whatever it had learnt)
            if np.linalg.norm(self.mag_I - self.field_wmm) > MAG_EARTH_MIN_GAUSS:
                self.mag_I = self.field_wmm.copy()
                self._reset_block(_MI, self.p.mag_noise ** 2)
            self.mag_B = np.zeros(3)
            self._reset_block(_MB, self.p.mag_noise ** 2)
            self.resets.append(self._reset_heading(self._mag_lpf))
            self.reset_counter = (self.reset_counter + 1) % 256
            self.aligned_in_flight = True
            self.mag_3d = True
            return
        self._fuse_mag(m, update_tilt=self.mag_3d)
        if at_rest:
            self._fuse_declination()

    def gnss(self, position: Sequence[float], velocity: Sequence[float], *, eph: float, epv: float,
             sacc: float) -> None:
        """One GNSS fix: NED position (m, from the home) and velocity (m/s), with its reported accuracies."""
        p = self.p
        vel_var = max(sacc, p.gps_v_noise) ** 2
        for i in range(3):
            self._fuse_state(3 + i, float(velocity[i]) - self.v[i], vel_var, gate=p.gps_v_gate)
        pos_var = max(eph, p.gps_p_noise) ** 2
        for i in range(2):
            self._fuse_state(6 + i, float(position[i]) - self.pos[i], pos_var, gate=p.gps_p_gate)
        hgt_var = max(epv, 1.5 * p.gps_p_noise) ** 2
        self._fuse_state(8, float(position[2]) - self.pos[2], hgt_var, gate=p.gps_p_gate)

    def variances(self) -> tuple[tuple[float, float, float], tuple[float, float, float],
                                 tuple[float, float, float]]:
        """The position (m²), velocity ((m/s)²) and orientation (rad²) variances, NED, as EKF2 publishes
        them in vehicle_odometry (``position_variance``, ``velocity_variance``, ``orientation_variance``
        = the diagonal of the earth-frame rotation error's covariance, getRotVarNed: the third is the
        heading's)."""
        d = np.diag(self.P)
        return ((float(d[6]), float(d[7]), float(d[8])), (float(d[3]), float(d[4]), float(d[5])),
                (float(d[0]), float(d[1]), float(d[2])))

    # ------------------------------------------------------------------ the filter

    def _predict(self, dang: np.ndarray, dvel: np.ndarray, dt: float) -> None:
        w = dang - self.gyro_bias * dt
        a = dvel / dt - self.accel_bias
        r0 = self.R
        f = _I21.copy()
        f[_TH, _BG] = -r0 * dt
        f[_V, _TH] = -_skew(r0 @ a) * dt
        f[_V, _BA] = -r0 * dt
        f[_P, _V] = _I3 * dt
        self.R = _orthonormal(r0 @ _rotation(w))
        v_new = self.v + (r0 @ a + self.gravity) * dt
        self.pos = self.pos + 0.5 * (self.v + v_new) * dt
        self.v = v_new
        P = f @ self.P @ f.T
        P[_DIAG] += self._process_noise(dt)
        self.P = 0.5 * (P + P.T)

    def _process_noise(self, dt: float) -> np.ndarray:
        """The process noise variances of a prediction over ``dt`` s (the diagonal added to P), shape (21,);
        kept for the latest ``dt`` (every update but the odd one has the same)."""
        cached = self._q_cache
        if cached is not None and cached[0] == dt:
            return cached[1]
        p = self.p
        q = np.empty(_N)
        q[0:3] = (dt * p.gyr_noise) ** 2
        q[3:6] = (dt * p.acc_noise) ** 2
        q[6:9] = 0.0
        q[9:12] = (dt * p.gyr_b_noise) ** 2
        q[12:15] = (dt * p.acc_b_noise) ** 2
        q[15:18] = (dt * p.mag_e_noise) ** 2
        q[18:21] = (dt * p.mag_b_noise) ** 2
        self._q_cache = (dt, q)
        return q

    def _update(self, h: np.ndarray, innovation: float, variance: float, *, gate: float | None = None,
                freeze_tilt: bool = False) -> bool:
        """Scalar measurement update; False if the innovation test fails (EKF2's test ratio > 1)."""
        ph = self.P @ h
        s = float(h @ ph) + variance
        if s <= 0.0:
            return False
        if gate is not None and innovation * innovation > gate * gate * s:
            return False
        k = ph / s
        if freeze_tilt:
            k[0] = 0.0
            k[1] = 0.0
        # measurementUpdate: the Joseph form (I − k·hᵀ)·P·(I − k·hᵀ)ᵀ + k·R·kᵀ, which stays the
        # covariance of the error also for a gain that is not the optimal one (some of it zeroed)
        # np.outer(a, b) is a[:, None] * b[None, :] (numpy's own definition): the same numbers
        kc = k[:, None]
        p1 = self.P - kc * ph[None, :]
        p = p1 - (p1 @ h)[:, None] * k[None, :] + variance * (kc * k[None, :])
        self.P = 0.5 * (p + p.T)
        self._inject(k * innovation)
        return True

    def _fuse_state(self, index: int, innovation: float, variance: float, gate: float | None = None) -> bool:
        h = np.zeros(_N)
        h[index] = 1.0
        return self._update(h, innovation, variance, gate=gate)

    def _inject(self, dx: np.ndarray) -> None:
        self.R = _orthonormal(_rotation(dx[_TH]) @ self.R)
        self.v = self.v + dx[_V]
        self.pos = self.pos + dx[_P]
        self.gyro_bias = self.gyro_bias + dx[_BG]
        self.accel_bias = self.accel_bias + dx[_BA]
        self.mag_I = self.mag_I + dx[_MI]
        self.mag_B = self.mag_B + dx[_MB]

    def _fuse_mag(self, m: np.ndarray, *, update_tilt: bool) -> None:
        # The field in body axes is Rᵀ·mag_I + mag_B; an earth-frame attitude error δθ changes it by
        # Rᵀ·[mag_I]×·δθ. As fuseMag: the three axes are tested together (one rejected, none fused),
        # then fused in turn with the Jacobian of the first state and the innovation of the updated one.
        rt = self.R.T
        jac = np.zeros((3, _N))
        jac[:, _TH] = rt @ _skew(self.mag_I)
        jac[:, _MI] = rt
        jac[:, _MB] = _I3
        r = self.p.mag_noise ** 2
        innovation = m - (rt @ self.mag_I + self.mag_B)
        s = np.einsum("ij,jk,ik->i", jac, self.P, jac) + r
        if np.any(innovation * innovation > self.p.mag_gate ** 2 * s):
            return
        for i in range(3):
            if i:
                innovation = m - (self.R.T @ self.mag_I + self.mag_B)
            self._update(jac[i], float(innovation[i]), r, freeze_tilt=not update_tilt)

    def _reset_block(self, block: slice, variance: float) -> None:
        """uncorrelateCovarianceSetVariance: the block decorrelated, its variances set."""
        self.P[block, :] = 0.0
        self.P[:, block] = 0.0
        idx = np.arange(block.start, block.stop)
        self.P[idx, idx] = variance

    def _fuse_declination(self) -> None:
        n, e = float(self.mag_I[0]), float(self.mag_I[1])
        d = n * n + e * e
        if d < 1e-6:
            return
        innovation = math.remainder(self.declination - math.atan2(e, n), 2.0 * math.pi)
        h = np.zeros(_N)
        h[15] = -e / d
        h[16] = n / d
        self._update(h, innovation, DECLINATION_SIGMA ** 2, freeze_tilt=True)

    def _fuse_zero_gyro(self, mean_rate: np.ndarray) -> None:
        for i in range(3):
            self._fuse_state(9 + i, float(mean_rate[i]) - self.gyro_bias[i], self.p.gyr_noise ** 2)

    def _reset_heading(self, m: np.ndarray) -> float:
        """resetMagHeading: the heading of the (bias-corrected) field, variance EKF2_HEAD_NOISE²."""
        bias_var = np.diag(self.P)[_MB]
        bias = self.mag_B if (bias_var.min() > 0.0 and bias_var.max() <= self.p.mag_noise ** 2) else np.zeros(3)
        roll, pitch = _tilt_of(self.R)
        me = _euler_matrix(roll, pitch, 0.0) @ (m - bias)
        # getMagDeclination(): the WMM's until the alignment in flight is done, the field state's after
        declination = math.atan2(self.mag_I[1], self.mag_I[0]) if self.aligned_in_flight else self.declination
        new_yaw = -math.atan2(me[1], me[0]) + declination
        change = math.remainder(new_yaw - _yaw_of(self.R), 2.0 * math.pi)
        c, s = math.cos(change), math.sin(change)
        rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.R = rz @ self.R
        qz = (math.cos(0.5 * change), 0.0, 0.0, math.sin(0.5 * change))
        self.output = _normalized(_quat_mul(qz, self.output))
        # resetQuatStateYaw turns the filter at its horizon and the output's whole buffer
        self._horizon = deque(((t, rz @ r, _normalized(_quat_mul(qz, q))) for t, r, q in self._horizon),
                              maxlen=self._horizon.maxlen)
        self.P[2, :] = 0.0
        self.P[:, 2] = 0.0
        self.P[2, 2] = self.p.head_noise ** 2
        return change

    def _correct_output(self, dt_ekf: float) -> None:
        """correctOutputStates: the filter's attitude at the horizon against the output's of that time,
        ``0.5·dt/time_delay`` of the difference (an earth-frame rotation) applied to the output now."""
        self._horizon.append((self._t, self.R.copy(), self.output))
        t_h, r_h, q_o = self._horizon[0]
        time_delay = max(self._t - t_h, dt_ekf)
        q_f = quaternion_from_matrix(r_h)
        ow, ox, oy, oz = q_o
        e = _quat_mul(q_f, (ow, -ox, -oy, -oz))
        sign = 1.0 if e[0] >= 0.0 else -1.0
        k = 0.5 * dt_ekf / time_delay * sign      # e ≈ (1, θ/2): the quaternion of k·θ is (1, k·e_xyz)
        self.output = _normalized(_quat_mul((1.0, k * e[1], k * e[2], k * e[3]), self.output))
