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
    # one reset over the whole flight (the ground, the climb, the hover, the landing), its step ATTITUDE's;
    # one sample held as a suspected reset, the reset's own (its ODOMETRY came first here)
    assert len(det.resets) == 1
    assert det.holds == 1 and not det.holding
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


def _hover_on_yaw(msgs, follow: bool, span: tuple[float, float], hold: bool = True):
    """The bundled controller (rates output) hovering on the recorded yaw over ``span`` (PX4 boot s).

    Returns (t, yaw-rate setpoint rad/s, yaw command rad, yaw estimate rad) per 250 Hz step. The command
    is the yaw at the start, moved by each reset followed (as the runtime moves the scenario's and the
    reference model's yaw, runtime.flight._follow_heading_reset); with ``hold`` a yaw sample the
    detector holds is not used (runtime.flight's ``_control``), a reset known late shifts the observer
    as it does (``steps_ago``)."""
    cfg = load_config(None)
    ctrl = AttitudeController(cfg.vehicle, dataclasses.replace(cfg.controller, output="rates"))
    det = HeadingResets()
    z = -2.0
    k = 0
    last_t = math.nan
    yaw_cmd: float | None = None
    rows = []
    taken: list[float | None] = []    # per step, the time of the yaw sample the observer took
    for t in np.arange(span[0], span[1], DT):
        fresh = None
        while k < len(msgs) and msgs[k][1] <= t:
            m, tm, yaw, counter = msgs[k]
            k += 1
            if m == "ATTITUDE":
                det.attitude(tm, yaw)
                fresh, last_t = yaw, tm
            else:
                det.odometry(tm, counter)
        step, since = det.take_timed()
        if yaw_cmd is None:
            if fresh is None:
                continue
            yaw_cmd = fresh
        if follow and step != 0.0:
            ago = [k for k, ts in enumerate(taken) if ts is not None and since is not None and ts >= since - 1e-3]
            ctrl.shift_heading(step, len(taken) - ago[0] if ago else 0)
            yaw_cmd += step
        use = fresh if not (hold and det.holding) else None
        taken.append(last_t if use is not None else None)
        meas = Measurement((0.0, 0.0, use) if fresh is not None else None, z)
        out = ctrl.step(meas, [0.0, 0.0, yaw_cmd, z], DT, active=True)
        rows.append((t, float(out.rates[2]), yaw_cmd, ctrl.observer.x[4]))
    return np.array(rows)


@pytest.mark.parametrize("name", NAMES)
def test_following_the_reset_moves_the_yaw_reference_by_the_step_and_the_setpoint_does_not_spike(name):
    msgs = _messages(name)
    t_reset, step = _recorded_reset(msgs)
    span = (t_reset - 2.0, t_reset + 1.0)
    followed = _hover_on_yaw(msgs, True, span)
    flown_out = _hover_on_yaw(msgs, False, span)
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


# --------------------------------------------------------------------------- a reset shown before its ODOMETRY


def _smooth_yaw(k: int, rng: np.random.Generator) -> float:
    """An estimator's yaw at 250 Hz: a slow turn with departures from a line of ~0.01° (DESIGN §5b's PX4)."""
    return 0.3 + 0.05 * math.sin(0.4 * k * DT) + rng.normal(0.0, 2e-5)


def test_a_jump_is_held_until_the_odometry_of_its_update_answers():
    rng = np.random.default_rng(1)
    step = math.radians(0.26)        # the smallest recorded reset
    det = HeadingResets()
    for k in range(400):
        t = k * DT
        det.attitude(t, _smooth_yaw(k, rng) + (step if k >= 301 else 0.0))
        # ODOMETRY at 50 Hz, 2 ms after the ATTITUDE of its update: the reset (in the update of k = 301)
        # is in the counter of the next one, k = 305
        if k % 5 == 0:
            det.odometry(t + 0.002, 13 if k < 305 else 14)
        if k < 301:
            assert not det.holding
        elif k < 305:
            assert det.holding   # the step is in ATTITUDE, not yet in ODOMETRY: its yaw is not used
    assert not det.holding
    assert det.holds == 1
    assert det.take() == pytest.approx(step, abs=1e-4)


def test_a_jump_that_odometry_does_not_confirm_is_let_go_at_the_next_odometry():
    """A sample off the line with no counter change (a fast manoeuvre, an outlier): used a few steps late."""
    rng = np.random.default_rng(2)
    det = HeadingResets()
    for k in range(400):
        t = k * DT
        det.attitude(t, _smooth_yaw(k, rng) + (math.radians(0.5) if k == 302 else 0.0))
        if k % 5 == 0:
            det.odometry(t + 0.002, 13)
        assert det.holding == (k in (302, 303, 304))
    assert det.holds == 1 and det.take() == 0.0 and det.resets == []


def test_without_an_answer_a_hold_ends_after_max_hold():
    rng = np.random.default_rng(3)
    det = HeadingResets()
    for k in range(200):
        det.attitude(k * DT, _smooth_yaw(k, rng) + (math.radians(1.0) if k >= 150 else 0.0))
        if k == 0:
            det.odometry(0.0, 13)    # one ODOMETRY, then none: a stream that stopped
    held = [k for k in range(150, 200) if k * DT - 150 * DT <= det.max_hold]
    assert not det.holding and det.holds == 1 and len(held) > 20


def test_white_noise_angles_and_a_vehicle_without_odometry_are_never_held():
    """The simulator's default ATTITUDE (σ 0.001 rad white noise, DESIGN) departs from a line by 0.14°
    RMS: the gate follows it. Before any ODOMETRY nothing is held at all."""
    rng = np.random.default_rng(4)
    noisy, silent = HeadingResets(), HeadingResets()
    for k in range(20000):
        t = k * DT
        y = 0.3 + rng.normal(0.0, 0.001)
        noisy.attitude(t, y)
        silent.attitude(t, _smooth_yaw(k, rng) + (math.radians(1.0) if k >= 10000 else 0.0))
        if k % 5 == 0:
            noisy.odometry(t + 0.002, 13)
    assert noisy.holds == 0
    assert silent.holds == 0 and not silent.holding


def test_a_reset_that_odometry_signals_late_is_held_and_the_setpoint_does_not_spike():
    """The companion's link: ATTITUDE at 250 Hz, ODOMETRY at 50 Hz, a 0.9° reset in the update after an
    ODOMETRY, so that ATTITUDE shows it four samples before the counter does. Holding the stepped yaw
    until then, the yaw-rate setpoint stays as in the hover; using it at once (the shift known late, the
    observer's estimate corrected as if on time), the setpoint answers the step meanwhile."""
    rng = np.random.default_rng(6)
    step = math.radians(0.9)
    msgs = []
    for k in range(1000):
        t = k * DT
        msgs.append(("ATTITUDE", t, 0.3 + rng.normal(0.0, 2e-5) + (step if k >= 751 else 0.0), None))
        if k % 5 == 0:
            msgs.append(("ODOMETRY", t + 0.002, None, 13 if k < 755 else 14))
    t_reset = 751 * DT
    span = (0.0, 4.0)
    held = _hover_on_yaw(msgs, True, span)
    unheld = _hover_on_yaw(msgs, True, span, hold=False)
    t = held[:, 0]
    before = (t > t_reset - 1.0) & (t < t_reset - 0.05)
    across = (t >= t_reset - 0.05) & (t < t_reset + 0.06)
    base = np.max(np.abs(held[before, 1]))
    assert np.max(np.abs(held[across, 1])) <= base
    assert np.max(np.abs(unheld[across, 1])) > 5.0 * base     # 0.29 rad/s against 0.0025
    assert held[-1, 2] - held[0, 2] == pytest.approx(step, abs=1e-4)   # ATTITUDE's change: the step and noise
    # both followed it: the estimate on the new yaw
    assert held[-1, 3] == pytest.approx(msgs[-2][2], abs=0.1 * step)


def test_over_real_sockets_the_calibrated_px4s_reset_is_held_followed_and_not_flown(tmp_path):
    """`sim-bridge --config sih_vehicle.yaml --lockstep` (EKF2's in-flight alignment, ODOMETRY at the
    50 Hz the companion asks) and `companion run` with the bundled defaults, separate processes: the
    reset is followed once, its stepped yaw held until ODOMETRY said so (not used first, then shifted
    late), and the yaw-rate setpoint across it stays at the hover's."""
    from companion.runtime.flight_log import read_csv
    from companion.runtime.summary import deviations_from_log
    from companion.testing import fly

    sih = Path(__file__).resolve().parents[1] / "src" / "companion" / "data" / "sih_vehicle.yaml"
    result = fly(tmp_path, output="rates", sim_config=sih, duration=3, seed=0)
    assert result.ok, result.reason
    summary = result.summary
    assert summary is not None
    assert len(summary["heading_resets"]) == 1 and summary["heading_reset_holds"] >= 1
    assert abs(summary["heading_resets"][0]["step"]) > math.radians(0.3)
    assert not any("steps late" in e for e in summary["events"])
    log = read_csv(result.files["flight"])
    shift = np.nan_to_num(np.asarray(log["heading_shift"], dtype=float))
    t = np.asarray(log["t"], dtype=float)
    rate_r = np.asarray(log["rate_r"], dtype=float)
    b = int(np.flatnonzero(np.diff(shift))[0]) + 1
    across = (t >= t[b] - 0.04) & (t <= t[b] + 0.04)
    before = (t >= t[b] - 0.5) & (t < t[b] - 0.04)
    # the stepped yaw read as a rate would ask ~0.3 rad/s here (docs/usage.md, "Heading resets")
    assert np.nanmax(np.abs(rate_r[across])) <= max(2.0 * np.nanmax(np.abs(rate_r[before])), 0.05)
    # the run's own yaw deviation (its exit table) leaves out the step of the samples held, as the
    # flight log recomputes it
    step = abs(summary["heading_resets"][0]["step"])
    assert summary["channels"]["yaw"]["max_meas_deviation"] < 0.7 * step
    assert deviations_from_log(log) == summary["channels"]
