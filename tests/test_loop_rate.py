"""Loop rates: the bound of `companion design`, its cost at any rate, and the rates that can be flown."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.cli import main
from companion.core import design as design_module
from companion.core.design import (
    MAX_STEP_EVALUATIONS,
    build_design,
    flight_rate_problem,
    power_and_sum,
    sampled_loop,
    sampled_step_deviations,
    zoh,
)


def brute_force_deviation(d, amplitude: float, period: float, duration: float = 8.0) -> tuple[float, np.ndarray]:
    """Roll step, every sample, the plain recurrence: (max |x − x_ref|, the deviation at every sample)."""
    M, N = sampled_loop(d, period, True)
    ref = zoh(d.A_r, d.B_r, period)
    r = np.array([amplitude, 0.0, 0.0, 0.0])
    z, xr = np.zeros(16), np.zeros(8)
    devs = []
    for _ in range(round(duration / period)):
        z = M @ z + N @ r
        xr = ref.Phi @ xr + ref.Gamma @ r
        devs.append(z[0] - xr[0])
    devs = np.abs(np.array(devs))
    return float(devs.max()), devs


def test_power_and_sum_is_the_repeated_recurrence():
    rng = np.random.default_rng(0)
    M = 0.3 * rng.normal(size=(6, 6))
    for count in (1, 2, 5, 10, 33):
        power, total = power_and_sum(M, count)
        assert np.allclose(power, np.linalg.matrix_power(M, count), atol=1e-14)
        assert np.allclose(total, sum(np.linalg.matrix_power(M, j) for j in range(count)), atol=1e-13)


def test_up_to_1_khz_every_sample_is_evaluated(paper_config):
    c = dataclasses.replace(paper_config.controller, loop_rate_hz=1000.0)
    d = build_design(paper_config.vehicle, c)
    step = math.radians(10.0)
    worst, _ = brute_force_deviation(d, step, 0.001)
    assert sampled_step_deviations(d, np.array([step, 0, 0, 0]), 0.001, True)[0] == pytest.approx(worst, rel=1e-12)


def test_above_1_khz_the_evaluated_grid_is_exact_and_finds_the_peak(paper_config):
    rate = 10_000.0
    c = dataclasses.replace(paper_config.controller, loop_rate_hz=rate)
    d = build_design(paper_config.vehicle, c)
    step = math.radians(10.0)
    worst, devs = brute_force_deviation(d, step, 1.0 / rate)
    stride = math.ceil(len(devs) / MAX_STEP_EVALUATIONS)
    assert stride == 10
    got = sampled_step_deviations(d, np.array([step, 0, 0, 0]), 1.0 / rate, True)[0]
    assert got == pytest.approx(devs[stride - 1::stride].max(), rel=1e-9)   # exact at the grid points
    assert got == pytest.approx(worst, rel=1e-3)                             # and the grid finds the peak


def test_the_checks_cost_the_same_at_any_rate(paper_config, monkeypatch):
    """Counted, not timed: the sampled loop is stepped at most MAX_STEP_EVALUATIONS times per check."""
    steps = []
    real = design_module.zoh

    def counting_zoh(F, G, period):
        steps.append(period)
        return real(F, G, period)

    monkeypatch.setattr(design_module, "zoh", counting_zoh)
    for rate in (250.0, 1000.0, 4000.0, 10_000.0):
        c = dataclasses.replace(paper_config.controller, loop_rate_hz=rate)
        d = build_design(paper_config.vehicle, c)
        steps.clear()
        sampled_step_deviations(d, np.array([0.1, 0.1, 0.1, 1.0]), 1.0 / rate, True)
        ref_period = steps[-1]   # the reference model is discretized at the evaluation interval
        assert 8.0 / ref_period <= MAX_STEP_EVALUATIONS + 1e-9


def test_design_refuses_a_rate_beyond_the_bound_at_once(capsys):
    assert main(["design", "--rate", "1e9"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and err.startswith("companion design: error: --rate: controller.loop_rate_hz: "
                                              "must be at most 10000 Hz")


def test_design_reports_a_rate_that_cannot_be_flown_with_a_warning(capsys):
    assert main(["design", "--rate", "400", "--json"]) == 0
    err = capsys.readouterr().err
    assert "cannot be flown" in err and "400 Hz" in err


def test_ctrl_c_in_design_is_one_line_and_130(monkeypatch, capsys):
    import companion.design_report as report

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "sampled_step_deviations", interrupted)
    assert main(["design"]) == 130
    err = capsys.readouterr().err.strip()
    assert err == "companion design: interrupted"


@pytest.mark.parametrize("rate", [1000.0, 500.0, 250.0, 200.0, 125.0, 100.0, 1000.0 / 3, 1.0])
def test_whole_millisecond_periods_can_be_flown(rate):
    assert flight_rate_problem(rate, 1000) is None


@pytest.mark.parametrize(("rate", "physics", "nearest"), [
    (400.0, 1000, "nearest 250 and 500 Hz"),
    (300.0, 1000, "nearest 250 and 500 Hz"),
    (2000.0, 1000, "nearest 1000 Hz"),
    (0.5, 1000, "nearest 1 Hz"),
    (1000.0, 500, "nearest 500 Hz"),      # 1 ms is not a whole number of 2 ms physics steps
])
def test_other_rates_are_refused_with_the_possible_ones(rate, physics, nearest):
    problem = flight_rate_problem(rate, physics)
    assert problem is not None and nearest in problem
    assert f"possible: {1000 / (1000 // math.gcd(1000, physics)):g}/n Hz" in problem


def test_run_refuses_400_hz_up_front_with_exit_2(capsys):
    assert main(["run", "--rate", "400", "--heartbeat-timeout", "0.1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err
    assert err.startswith("companion run: error: --rate: controller.loop_rate_hz: 400 Hz is a period of 2500")
    assert "1000, 500, 250, 200, 125, 100" in err
