"""Identification of the rate loop from doublets (issue 7): the schedule, the fit, its refusals, the snippet.

The fit is judged on data from an independent fine-step simulation of the first-order-plus-delay loop
with the default angle noise; the in-process flights against the simulator are in
tests/test_rate_output_flights.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import yaml

from companion.config import ConfigError, load_config
from companion.core.identification import (
    doublet_rates,
    doublet_schedule,
    fit_axis,
    fit_rate_loop,
    rate_loop_model_yaml,
    schedule_end,
    window_from_log,
)

PERIOD = 0.004
NOISE = 0.001  # rad, DESIGN §3a's default angle noise


def _respond(setpoints: np.ndarray, k: float, tau: float, zeta: float | None = None, wn: float = 0.0,
             sub: int = 40) -> np.ndarray:
    """Angle at each period start: first order + delay (``zeta`` None) or second order + delay, fine steps."""
    h = PERIOD / sub
    lag = round(tau / h)
    line = [0.0] * lag
    theta = omega = domega = 0.0
    out = np.empty(len(setpoints))
    for j, u in enumerate(setpoints):
        out[j] = theta
        for _ in range(sub):
            line.append(float(u))
            v = line.pop(0)
            if zeta is None:
                acc = k * (v - omega)
            else:  # ω̈ = wn²·(v − ω) − 2ζ·wn·ω̇
                ddomega = wn * wn * (v - omega) - 2.0 * zeta * wn * domega
                domega += ddomega * h
                acc = domega
            theta += omega * h + 0.5 * acc * h * h
            omega += acc * h
    return out


def _doublet_data(config, k: float, tau: float, axis: int = 0, seed: int = 0, **second_order):
    ident = config.controller.identification
    schedule = doublet_schedule(ident, 1.0)
    end = schedule_end(schedule, ident)
    t = np.arange(round(end / PERIOD)) * PERIOD
    sent = np.zeros((len(t), 3))
    for j, tj in enumerate(t):
        r = doublet_rates(schedule, tj)
        sent[j] = [0.0 if v is None else v for v in r]
    angles = np.zeros((len(t), 3))
    for a in range(3):
        angles[:, a] = _respond(sent[:, a], k, tau, **second_order)
    angles += np.random.default_rng(seed).normal(0.0, NOISE, angles.shape)
    return t, angles, sent, schedule


@pytest.mark.parametrize(("k", "tau"), [(150.0, 0.018), (21.0, 0.04), (30.3, 0.0195), (60.0, 0.05)])
def test_fit_recovers_a_first_order_loop_with_delay(paper_config, k, tau):
    t, angles, sent, schedule = _doublet_data(paper_config, k, tau)
    fit = fit_rate_loop(t, angles, sent, schedule, paper_config.controller)
    roll = fit.axes[0]
    print(f"k {k} τ {tau * 1e3:.1f} ms: fitted {roll.gain:.1f} 1/s, {roll.delay * 1e3:.2f} ms, residual "
          f"{roll.residual:.2e} rad, noise {roll.noise:.2e} rad, unexplained {roll.relative_residual:.1%}")
    assert roll.accepted, roll.reason
    assert roll.gain == pytest.approx(k, rel=0.15)
    assert roll.delay == pytest.approx(tau, abs=0.003)
    assert roll.residual == pytest.approx(NOISE, rel=0.1)  # what is left is the sensor noise
    assert fit.gain[0] == roll.gain and fit.delay[0] == roll.delay


def test_yaw_train_fits_a_slow_loop_with_a_long_delay(paper_config):
    t, angles, sent, schedule = _doublet_data(paper_config, 3.2, 0.12)
    yaw = fit_rate_loop(t, angles, sent, schedule, paper_config.controller).axes[2]
    assert yaw.accepted, yaw.reason
    assert yaw.gain == pytest.approx(3.2, rel=0.15)
    assert yaw.delay == pytest.approx(0.12, abs=0.003)


def test_an_underdamped_loop_is_refused_and_the_configured_model_kept(paper_config):
    t, angles, sent, schedule = _doublet_data(paper_config, 0.0, 0.01, zeta=0.2, wn=40.0)
    fit = fit_rate_loop(t, angles, sent, schedule, paper_config.controller)
    roll = fit.axes[0]
    assert not roll.accepted
    assert "poor fit" in roll.reason or "edge" in roll.reason
    assert fit.gain[0] == paper_config.controller.rate_loop_model.gain.roll
    assert fit.delay[0] == paper_config.controller.rate_loop_model.delay.roll


def test_no_response_is_refused(paper_config):
    t, angles, sent, schedule = _doublet_data(paper_config, 30.0, 0.02)
    angles = np.random.default_rng(1).normal(0.0, NOISE, angles.shape)  # the vehicle did not move
    roll = fit_rate_loop(t, angles, sent, schedule, paper_config.controller).axes[0]
    assert not roll.accepted


def test_a_fit_on_the_edge_of_the_sane_bounds_is_refused(paper_config):
    c = paper_config.controller
    narrow = dataclasses.replace(c, identification=dataclasses.replace(c.identification, max_gain=50.0))
    t, angles, sent, schedule = _doublet_data(paper_config, 150.0, 0.018)
    roll = fit_rate_loop(t, angles, sent, schedule, narrow).axes[0]
    assert not roll.accepted
    assert "edge" in roll.reason


def test_samples_missing_are_skipped(paper_config):
    t, angles, sent, schedule = _doublet_data(paper_config, 30.0, 0.02)
    angles[np.random.default_rng(2).random(len(t)) < 0.2] = np.nan  # 20 % of steps without ATTITUDE
    roll = fit_rate_loop(t, angles, sent, schedule, paper_config.controller).axes[0]
    assert roll.accepted
    assert roll.gain == pytest.approx(30.0, rel=0.15)
    assert roll.delay == pytest.approx(0.02, abs=0.003)


def test_schedule_stays_inside_the_envelope(paper_config):
    ident = paper_config.controller.identification
    schedule = doublet_schedule(ident, 5.0)
    assert [d.axis for d in schedule] == [0] * 16 + [1] * 16 + [2] * 4
    env = paper_config.controller.envelope
    for d in schedule:
        assert d.amplitude <= env.max_cmd_rate
        if d.axis < 2:
            assert d.amplitude * d.length <= env.max_cmd_tilt
    # one axis at a time, the others flown by the controller
    for t in np.arange(5.0, schedule_end(schedule, ident), 0.01):
        assert sum(v is not None for v in doublet_rates(schedule, float(t))) <= 1
    # a doublet nets zero: +A for L, then −A for L
    d = schedule[0]
    assert doublet_rates(schedule, d.start + 0.5 * d.length)[0] == d.amplitude
    assert doublet_rates(schedule, d.start + 1.5 * d.length)[0] == -d.amplitude


def test_doublets_beyond_the_envelope_are_refused(write_config):
    path = write_config(lambda tree: tree["controller"]["identification"].update(
        amplitude={"roll": 5.0, "pitch": 0.3, "yaw": 0.2}))
    with pytest.raises(ConfigError, match=r"identification\.amplitude\.roll: .*max_cmd_rate"):
        load_config(path)
    path = write_config(lambda tree: tree["controller"]["identification"].update(
        length={"roll": 0.06, "pitch": 3.0, "yaw": 0.4}))
    with pytest.raises(ConfigError, match=r"identification\.length\.pitch: .*max_cmd_tilt"):
        load_config(path)
    path = write_config(lambda tree: tree["controller"]["identification"].update(
        cycles={"roll": 2.5, "pitch": 8, "yaw": 4}))
    with pytest.raises(ConfigError, match=r"identification\.cycles\.roll: must be a whole number"):
        load_config(path)


def test_the_snippet_pastes_into_controller_rate_loop_model(paper_config, tmp_path):
    t, angles, sent, schedule = _doublet_data(paper_config, 40.0, 0.03)
    fit = fit_rate_loop(t, angles, sent, schedule, paper_config.controller)
    snippet = rate_loop_model_yaml(fit, paper_config.controller)
    model = yaml.safe_load(snippet)["rate_loop_model"]
    cfg = load_config(None, overrides={"controller.rate_loop_model": model})
    got = cfg.controller.rate_loop_model
    assert got.gain.roll == pytest.approx(fit.gain[0], rel=1e-3)
    assert got.delay.roll == pytest.approx(fit.delay[0], abs=1e-4)
    assert got.compensation == paper_config.controller.rate_loop_model.compensation
    assert "# identified in flight" in snippet


def test_window_pads_the_setpoint_history_before_the_first_step():
    t = np.arange(100) * PERIOD
    w = window_from_log(t, np.zeros(100), np.arange(100.0), 0.0, 0.2, PERIOD, 0.1)
    assert w.history == math.ceil(0.1 / PERIOD) + 2
    assert len(w.setpoints) == w.history + len(w.angles)
    assert np.all(w.setpoints[: w.history] == 0.0)


def test_fit_axis_reports_the_noise_it_sees(paper_config):
    t, angles, sent, schedule = _doublet_data(paper_config, 30.0, 0.02, seed=5)
    start, end = schedule[0].start - 0.2, schedule[15].end + 1.5
    w = window_from_log(t, angles[:, 0], sent[:, 0], start, end, PERIOD, 0.3)
    fit = fit_axis("roll", [w], PERIOD, paper_config.controller.identification)
    assert fit.noise == pytest.approx(NOISE, rel=0.15)
