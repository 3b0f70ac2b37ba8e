"""The observer's ε for the measured angle noise (companion.core.observer_noise): the estimate, the rule."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.core.observer_noise import angle_noise, epsilon_for_noise, fitted_to_noise


@pytest.mark.parametrize("sigma", [0.0005, 0.001, 0.005])
def test_the_noise_of_still_samples_is_measured(sigma):
    rng = np.random.default_rng(1)
    n = 120                                      # 0.5 s of a PX4's ~210 Hz ATTITUDE and some
    roll = 0.01 + sigma * rng.standard_normal(n)
    pitch = -0.02 + sigma * rng.standard_normal(n)
    assert angle_noise(roll, pitch) == pytest.approx(sigma, rel=0.15)


def test_a_drift_and_one_jump_do_not_count_as_noise():
    rng = np.random.default_rng(2)
    n = 120
    drift = np.linspace(0.0, 0.002, n)           # an estimate settling by 0.1° over the preflight
    roll = drift + 0.001 * rng.standard_normal(n)
    roll[60:] += 0.02                            # an estimator reset: 1.1° in one sample
    pitch = drift + 0.001 * rng.standard_normal(n)
    assert angle_noise(roll, pitch) == pytest.approx(0.001, rel=0.2)


def test_too_few_samples_measure_nothing():
    assert math.isnan(angle_noise([0.0] * 10, [0.0] * 10))
    assert math.isnan(angle_noise([0.0, math.nan] * 30, [0.0] * 60))


def test_epsilon_grows_with_the_square_root_of_the_noise_above_the_design():
    assert epsilon_for_noise(0.05, 0.001, 0.005) == pytest.approx(0.05 * math.sqrt(5.0))
    assert epsilon_for_noise(0.05, 0.001, 0.004) == pytest.approx(0.1)
    # as quiet as designed or quieter (a real autopilot's filtered estimate), unknown, or the rule off
    for measured in (0.001, 0.0002, 0.0, math.nan):
        assert epsilon_for_noise(0.05, 0.001, measured) == 0.05
    assert epsilon_for_noise(0.05, 0.0, 0.01) == 0.05


def test_the_controller_is_fitted_to_the_noise_only_where_it_is_noisier_than_designed(paper_config):
    rng = np.random.default_rng(3)
    c = dataclasses.replace(paper_config.controller,
                            observer=dataclasses.replace(paper_config.controller.observer, design_noise=0.001))
    quiet = [0.0005 * rng.standard_normal(120) for _ in range(2)]   # quieter than designed for
    same, sigma = fitted_to_noise(c, *quiet)
    assert same is c and sigma == pytest.approx(0.0005, rel=0.15)
    noisy = [0.005 * rng.standard_normal(120) for _ in range(2)]
    fitted, sigma = fitted_to_noise(c, *noisy)
    assert fitted.observer.epsilon == pytest.approx(0.05 * math.sqrt(sigma / 0.001))
    assert dataclasses.replace(fitted, observer=c.observer) == c   # nothing else changed
