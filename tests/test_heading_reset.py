"""Heading resets followed (companion.core.heading_reset, AttitudeController.shift_heading) on the
recorded PX4 ODOMETRY and ATTITUDE (tests/data/real_sitl/px4_v1.16_sih_heading_reset_{a,b}.csv.gz).

Each recording holds a whole real PX4 v1.16 SIH flight with one EKF2 heading reset in the air: its
``reset_counter`` goes up by one (13→14, 11→12) in the ODOMETRY whose quaternion shows the step, and
ATTITUDE's yaw steps by the same amount between two consecutive samples (DESIGN §5b). The messages are
replayed in their recorded order into the detector and, at 250 Hz, into the bundled controller (rates
output) hovering at the recorded yaw, once following the resets and once not.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import math
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_config
from companion.core.controller import AttitudeController, Measurement
from companion.core.heading_reset import HeadingResets

DATA = Path(__file__).resolve().parent / "data" / "real_sitl"
NAMES = ["px4_v1.16_sih_heading_reset_a", "px4_v1.16_sih_heading_reset_b"]
DT = 0.004   # s, the companion's default 250 Hz


def _messages(name: str) -> list[tuple[str, float, float, int | None]]:
    """(message, PX4 boot time s, yaw rad, reset_counter or None), in the recorded order."""
    with gzip.open(DATA / f"{name}.csv.gz", "rt", newline="") as f:
        return [(r["message"], float(r["time_s"]), float(r["yaw_rad"]),
                 int(r["reset_counter"]) if r["reset_counter"] else None) for r in csv.DictReader(f)]


def _recorded_reset(msgs: list[tuple[str, float, float, int | None]]) -> tuple[float, float]:
    """(time s of the ODOMETRY whose counter changed, ATTITUDE's yaw step across it rad), from the file."""
    counters = [(t, c) for m, t, _, c in msgs if m == "ODOMETRY"]
    changes = [counters[k][0] for k in range(1, len(counters)) if counters[k][1] != counters[k - 1][1]]
    assert len(changes) == 1
    t_reset = changes[0]
    att = [(t, y) for m, t, y, _ in msgs if m == "ATTITUDE"]
    before = [y for t, y in att if t < t_reset][-1]
    after = next(y for t, y in att if t >= t_reset)
    return t_reset, after - before


@pytest.mark.parametrize("name", NAMES)
def test_the_reset_is_found_once_with_attitudes_step(name):
    msgs = _messages(name)
    t_reset, step = _recorded_reset(msgs)
    assert math.radians(0.25) < abs(step) < math.radians(1.2)     # §5b: +0.26° to +1.10°
    det = HeadingResets()
    for m, t, yaw, counter in msgs:
        if m == "ATTITUDE":
            det.attitude(t, yaw)
        else:
            assert counter is not None
            det.odometry(t, counter)
    # one reset over the whole flight (the ground, the climb, the hover, the landing), its step ATTITUDE's
    assert len(det.resets) == 1
    t_seen, taken = det.resets[0]
    assert taken == pytest.approx(step, abs=1e-9)
    assert t_reset <= t_seen <= t_reset + 0.05
    assert det.take() == pytest.approx(step, abs=1e-9)
    assert det.take() == 0.0


@pytest.mark.parametrize("name", NAMES)
def test_the_step_is_found_whichever_message_arrives_first(name):
    """ATTITUDE of the reset's update put before its ODOMETRY: the samples kept give the step."""
    msgs = _messages(name)
    t_reset, step = _recorded_reset(msgs)
    k_odo = next(k for k, (m, t, _, _) in enumerate(msgs) if m == "ODOMETRY" and t == t_reset)
    k_att = next(k for k, (m, t, _, _) in enumerate(msgs) if m == "ATTITUDE" and t >= t_reset)
    swapped = [*msgs[:k_odo], msgs[k_att], *msgs[k_odo:k_att], *msgs[k_att + 1:]]
    det = HeadingResets()
    for m, t, yaw, counter in swapped:
        if m == "ATTITUDE":
            det.attitude(t, yaw)
        else:
            det.odometry(t, counter)  # type: ignore[arg-type]
    assert [s for _, s in det.resets] == [pytest.approx(step, abs=1e-9)]


def test_a_counter_without_a_heading_step_shifts_by_no_more_than_the_noise():
    """A velocity or position reset changes the counter too: the shift is then a sample-to-sample change."""
    rng = np.random.default_rng(0)
    det = HeadingResets()
    t = 0.0
    for k in range(200):
        t = k * 0.004
        det.attitude(t, 0.3 + rng.normal(0.0, 0.001))
        if k % 5 == 0:
            det.odometry(t + 0.001, 7 if k < 150 else 8)
    assert len(det.resets) == 1
    assert abs(det.take()) < 0.006


def _hover_on_recorded_yaw(msgs, follow: bool, span: tuple[float, float]):
    """The bundled controller (rates output) hovering on the recorded yaw over ``span`` (PX4 boot s).

    Returns (t, yaw-rate setpoint rad/s, yaw command rad, yaw estimate rad) per 250 Hz step. The command
    is the yaw at the start, moved by each reset followed (as the runtime moves the scenario's and the
    reference model's yaw, runtime.flight._follow_heading_reset)."""
    cfg = load_config(None)
    ctrl = AttitudeController(cfg.vehicle, dataclasses.replace(cfg.controller, output="rates"))
    det = HeadingResets()
    z = -2.0
    k = 0
    yaw_cmd: float | None = None
    rows = []
    for t in np.arange(span[0], span[1], DT):
        fresh = None
        while k < len(msgs) and msgs[k][1] <= t:
            m, tm, yaw, counter = msgs[k]
            k += 1
            if m == "ATTITUDE":
                det.attitude(tm, yaw)
                fresh = yaw
            else:
                det.odometry(tm, counter)
        step = det.take()
        if yaw_cmd is None:
            if fresh is None:
                continue
            yaw_cmd = fresh
        if follow and step != 0.0:
            ctrl.shift_heading(step)
            yaw_cmd += step
        meas = Measurement((0.0, 0.0, fresh) if fresh is not None else None, z)
        out = ctrl.step(meas, [0.0, 0.0, yaw_cmd, z], DT, active=True)
        rows.append((t, float(out.rates[2]), yaw_cmd, ctrl.observer.x[4]))
    return np.array(rows)


@pytest.mark.parametrize("name", NAMES)
def test_following_the_reset_moves_the_yaw_reference_by_the_step_and_the_setpoint_does_not_spike(name):
    msgs = _messages(name)
    t_reset, step = _recorded_reset(msgs)
    span = (t_reset - 2.0, t_reset + 1.0)
    followed = _hover_on_recorded_yaw(msgs, True, span)
    flown_out = _hover_on_recorded_yaw(msgs, False, span)
    t = followed[:, 0]
    before = (t > t_reset - 1.0) & (t < t_reset - 0.05)   # the hover before, the observer settled
    # the step and the 60 ms after it; later the recording shows the turn the companion of that
    # flight made by flying the reset out (0.8–2.7°, §5b), which a replay does not drive
    across = (t >= t_reset - 0.05) & (t < t_reset + 0.06)
    # the yaw reference moved by the step, at the reset and only there
    cmd = followed[:, 2]
    assert cmd[-1] - cmd[0] == pytest.approx(step, abs=1e-9)
    assert np.all(cmd[t < t_reset] == cmd[0])
    # the estimate followed the measurement across it: within the angle's own noise of the new yaw
    last_yaw = [y for m, tm, y, _ in msgs if m == "ATTITUDE" and tm <= t[-1]][-1]
    assert abs(followed[-1, 3] - last_yaw) < 0.2 * abs(step)
    # not followed, the step is read as a yaw rate and a yaw error: the setpoint spikes opposite to it
    base = np.max(np.abs(followed[before, 1]))
    spike = np.max(np.abs(flown_out[across, 1]))
    assert spike > 4.0 * base and spike > math.radians(10.0)
    assert np.sign(flown_out[across, 1][np.argmax(np.abs(flown_out[across, 1]))]) == -np.sign(step)
    # followed, the yaw-rate setpoint across the reset stays what it was in the hover before
    assert np.max(np.abs(followed[across, 1])) <= base


@pytest.mark.parametrize("late", [1, 3, 5])
def test_a_reset_known_late_leaves_the_estimate_as_if_it_had_been_followed_at_once(late):
    """ODOMETRY comes every 20 ms: the stepped ATTITUDE may have been taken ``late`` steps before the
    reset is known. The same setpoints sent (overridden) in both, the late shift gives the on-time
    estimate (the observer's yaw channel is linear), where a plain shift would leave what it absorbed."""
    cfg = load_config(None)
    c = dataclasses.replace(cfg.controller, output="rates")
    on_time, known_late, plain = (AttitudeController(cfg.vehicle, c) for _ in range(3))
    step = math.radians(0.9)
    rng = np.random.default_rng(5)
    yaw = 0.2
    for k in range(300):
        fresh = k % 5 != 3                      # a PX4-like 17 % of steps without a sample
        if k == 200:
            yaw += step                         # the reset, in this step's sample
            on_time.shift_heading(step)
        if k == 200 + late:
            known_late.shift_heading(step, late)
            plain.shift_heading(step)
        y = yaw + rng.normal(0.0, 0.001)
        for ctrl in (on_time, known_late, plain):
            ctrl.step(Measurement((0.0, 0.0, y) if fresh else None, -2.0), [0.0, 0.0, 0.2, -2.0], DT, active=True,
                      rate_override=(0.0, 0.0, 0.0))
        if k >= 200 + late:
            assert known_late.observer.x[4:6] == pytest.approx(on_time.observer.x[4:6], abs=1e-12)
            assert known_late.observer.sigma[2] == pytest.approx(on_time.observer.sigma[2], abs=1e-12)
    assert abs(plain.observer.x[4] - on_time.observer.x[4]) < 1e-6   # converged by now, but ...
    plain2, late2 = (AttitudeController(cfg.vehicle, c) for _ in range(2))
    for ctrl in (plain2, late2):
        for k in range(200 + late):
            y = 0.2 + (step if k >= 200 else 0.0)
            ctrl.step(Measurement((0.0, 0.0, y), -2.0), [0.0, 0.0, 0.2, -2.0], DT, active=True,
                      rate_override=(0.0, 0.0, 0.0))
    plain2.shift_heading(step)
    late2.shift_heading(step, late)
    # ... at the moment it is known, the plain shift overshoots the new yaw by what was absorbed
    assert abs(late2.observer.x[4] - (0.2 + step)) < 0.05 * step
    assert plain2.observer.x[4] - (0.2 + step) > 0.2 * step
