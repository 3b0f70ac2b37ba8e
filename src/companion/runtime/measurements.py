"""From telemetry to the controller's :class:`~companion.core.controller.Measurement`, one step at a time.

A sample is used once, when it is new and not older than its maximum age (attitude: three loop
periods; altitude: three of its granted intervals), ages measured on the loop's clock (vehicle time on
the vehicle clock, wall time on the wall clock). Yaw is made continuous here (ATTITUDE wraps at ±π).
ATTITUDE's body rates go to ``Measurement.body_rates`` (the HGO ignores them, DESIGN §3; comparison
laws may fly on them).
"""

from __future__ import annotations

from companion.core.angles import wrap_pi
from companion.core.controller import Measurement
from companion.runtime.loop import LoopStats
from companion.runtime.telemetry import Telemetry


class MeasurementTracker:
    """Freshness, staleness and the last values used.

    Parameters
    ----------
    period : float
        Loop period, s.
    altitude_interval : float
        Granted interval of the altitude message, s.
    vehicle_clock : bool
        Ages on the vehicle clock (True) or the wall clock.
    """

    def __init__(self, period: float, altitude_interval: float, vehicle_clock: bool) -> None:
        self.period = period
        self.altitude_interval = altitude_interval
        self.vehicle_clock = vehicle_clock
        self.yaw_cont: float | None = None
        self.last_att: tuple[float, float, float] | None = None   # roll, pitch, continuous yaw, rad
        self.last_z: float | None = None                          # m NED (down)
        self.last_body_rates: tuple[float, float, float] | None = None  # p, q, r rad/s (FRD)
        #: this step's new samples, oldest first: (vehicle time s, roll, pitch, continuous yaw rad)
        self.new_samples: list[tuple[float, float, float, float]] = []
        self.fresh_t: float | None = None     # loop time of the last fresh attitude
        self.fresh_wall: float | None = None  # wall time of the same
        self.first_t: float | None = None     # the loop's first step (staleness before any sample)
        self.first_wall: float | None = None

    def start(self, t: float, now: float) -> None:
        """The loop's first step, at loop time ``t`` and wall time ``now``."""
        self.first_t = t
        self.first_wall = now

    def take(self, tel: Telemetry, t: float, now: float, stats: LoopStats) -> tuple[Measurement, bool, bool]:
        """This step's measurement, and whether its attitude and altitude were fresh; consumes the samples."""
        att = None
        rates = None
        z = None
        max_att_age = 3.0 * self.period
        max_alt_age = 3.0 * self.altitude_interval
        self.new_samples = []
        if tel.attitude_new and tel.attitude is not None:
            sample = tel.attitude
            age = (t - sample.t) if self.vehicle_clock else (now - sample.received)
            for each in tel.attitude_batch or [sample]:
                roll, pitch, yaw = each.values[:3]
                if self.yaw_cont is None:
                    self.yaw_cont = yaw
                else:
                    self.yaw_cont += wrap_pi(yaw - wrap_pi(self.yaw_cont))
                self.new_samples.append((each.t, roll, pitch, self.yaw_cont))
            roll, pitch, yaw, p, q, r = sample.values
            self.last_att = (roll, pitch, self.yaw_cont)
            self.last_body_rates = (p, q, r)
            if age <= max_att_age + 1e-9:
                att = self.last_att
                rates = self.last_body_rates
                self.fresh_t = t
                self.fresh_wall = now
            else:
                stats.late_attitude += 1
        else:
            stats.missing_attitude += 1
        if tel.altitude_new and tel.altitude is not None:
            sample = tel.altitude
            age = (t - sample.t) if self.vehicle_clock else (now - sample.received)
            self.last_z = sample.values[0]
            if age <= max_alt_age + 1e-9:
                z = self.last_z
            else:
                stats.late_altitude += 1
        else:
            stats.missing_altitude += 1
        tel.mark_consumed()
        return Measurement.of(att, z, rates), att is not None, z is not None

    def attitude_stale_for(self, t: float, now: float) -> float:
        """Time since the last fresh attitude (since the first step before any), on the loop's clock, s."""
        if self.vehicle_clock:
            ref = self.fresh_t if self.fresh_t is not None else self.first_t
            return 0.0 if ref is None else t - ref
        ref = self.fresh_wall if self.fresh_wall is not None else self.first_wall
        return 0.0 if ref is None else now - ref
