"""Model, gains and observer design: DESIGN §1's check values and properties over random parameters."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.config import Channels, ObserverConfig
from companion.core.design import (
    build_design,
    observer_discretization,
    sampled_loop_matrix,
    sampled_step_deviation,
    spectral_radius,
    state_feedback_gains,
    zoh,
)
from companion.core.model import hover_model, reference_model
from companion.core.reference import ReferenceModel
from companion.design_report import design_summary


@pytest.fixture(scope="module")
def design(paper_config):
    return build_design(paper_config.vehicle, paper_config.controller)


def test_closed_loop_equals_reference_model(design):
    A, B = design.model.A, design.model.B
    np.testing.assert_allclose(A - B @ design.K_x, design.A_r, atol=1e-12)


def test_gain_check_values(design):
    K = design.K_x
    assert np.round(K[1, 0:2], 6).tolist() == [0.348685, 0.406799]
    assert np.round(K[2, 2:4], 6).tolist() == [0.348755, 0.406880]
    assert np.round(K[3, 4:6], 6).tolist() == [0.632134, 0.737490]
    assert np.round(K[0, 6:8], 2).tolist() == [-23.04, -26.88]
    # every other entry is zero: each input sees only its own channel
    mask = np.zeros_like(K, dtype=bool)
    mask[1, 0:2] = mask[2, 2:4] = mask[3, 4:6] = mask[0, 6:8] = True
    assert np.all(K[~mask] == 0.0)


def test_pole_check_values(design):
    cl = np.round(design.closed_loop_poles.real, 4)
    assert sorted(set(cl.tolist())) == [-5.7115, -1.0085]
    assert np.allclose(design.closed_loop_poles.imag, 0.0)
    assert sorted(set(np.round(design.observer_poles.real, 6).tolist())) == [-100.0, -60.0]


def test_hover_rotor_speed_check_value(paper_config, design):
    s = design_summary(paper_config.vehicle, paper_config.controller, design)
    assert round(s["hover_rotor_speed"], 2) == 4270.15
    assert round(s["hover_thrust_fraction"], 3) == 0.372


def test_reference_step_check_values(paper_config):
    ref = ReferenceModel(paper_config.controller)
    ref.reset(np.zeros(8))
    dt = 0.001
    step = math.radians(10.0)
    trace = [0.0]
    for _ in range(10000):
        trace.append(ref.step([step, 0, 0, 0], dt)[0])
    deg = np.degrees(trace)
    assert [round(deg[1000], 3), round(deg[2000], 3), round(deg[4000], 3)] == [5.577, 8.384, 9.785]
    outside = np.nonzero(np.abs(deg - 10.0) > 0.2)[0]
    assert round((outside[-1] + 1) * dt, 2) == 4.07


@pytest.mark.parametrize("dt", [0.004, 0.001, 0.0123])
def test_the_reference_steps_in_floats_as_its_matrix_products(paper_config, dt):
    """The reference's channel-by-channel float step gives the matrix products' floats (signed zeros
    included), and a state or command that is not finite goes through the products themselves."""
    ref = ReferenceModel(paper_config.controller)
    d = zoh(ref.A_r, ref.B_r, dt)
    rng = np.random.default_rng(5)
    special = [0.0, -0.0, math.nan, math.inf, 5e-324, 1e300]
    for k in range(3000):
        x = rng.uniform(-3, 3, 8) * 10.0 ** rng.integers(-200, 3, 8)
        c = rng.uniform(-3, 3, 4) * 10.0 ** rng.integers(-8, 2, 4)
        if k % 10 == 0:
            x[rng.integers(0, 8)] = special[k // 10 % len(special)]
        ref.reset(x)
        with np.errstate(invalid="ignore", over="ignore"):
            want = (d.Phi @ x + d.Gamma @ c).tolist()
            got = ref.step(c.tolist(), dt)
        assert [math.copysign(1.0, v) for v in got] == [math.copysign(1.0, v) for v in want]
        assert np.array_equal(got, want, equal_nan=True)


def test_sampled_loop_check_values(design):
    """0.053° (φ0 = u) and 0.196° (φ0 = 0) are computed with the textbook ZOH predictor convention.

    The controller corrects with the newest sample, one period less delay, which halves the lag the
    sampling adds; both are reported by `companion design`.
    """
    step = math.radians(10.0)
    dev = {(corr, nm): math.degrees(sampled_step_deviation(design, 0, step, 0.004, nm, corr))
           for corr in ("previous", "current") for nm in (True, False)}
    assert round(dev["previous", True], 3) == 0.053
    assert round(dev["previous", False], 3) == 0.196
    assert dev["current", True] < dev["previous", True]
    assert dev["current", False] < dev["previous", False]


def test_loop_is_stable_at_250_hz_and_not_at_5_hz(paper_config):
    for rate, stable in ((250.0, True), (100.0, True), (5.0, False)):
        c = dataclasses.replace(paper_config.controller, loop_rate_hz=rate)
        d = build_design(paper_config.vehicle, c)
        assert (spectral_radius(sampled_loop_matrix(d, d.sample_period, True)) < 1.0) is stable


def test_discrete_observer_poles_are_exp_of_continuous(design):
    corrected, predicted = observer_discretization(design, 0.004, True)
    z = np.sort(np.abs(np.linalg.eigvals(corrected.Phi)))
    assert np.allclose(sorted(set(np.round(z, 9))), sorted({round(math.exp(-100 * 0.004), 9),
                                                           round(math.exp(-60 * 0.004), 9)}))
    # without a sample the observer is the model alone: four double integrators
    np.testing.assert_allclose(predicted.Phi, np.eye(8) + design.model.A * 0.004, atol=1e-15)




@settings(max_examples=60, deadline=None)
@given(mass=st.floats(0.1, 50), ixx=st.floats(1e-3, 5), iyy=st.floats(1e-3, 5), izz=st.floats(1e-3, 5),
       xi=st.floats(0.1, 3), wn=st.floats(0.1, 20))
def test_property_closed_loop_equals_reference_model(paper_config, mass, ixx, iyy, izz, xi, wn):
    v = dataclasses.replace(paper_config.vehicle, mass=mass,
                            inertia=dataclasses.replace(paper_config.vehicle.inertia, xx=ixx, yy=iyy, zz=izz))
    model = hover_model(v)
    A_r, B_r = reference_model(Channels(xi, xi, xi, xi), Channels(wn, wn, wn, wn))
    K_x, K_r = state_feedback_gains(model, A_r, B_r)
    np.testing.assert_allclose(model.A - model.B @ K_x, A_r, atol=1e-9 * max(1.0, wn * wn))
    # unit DC gain from each command: (A_r)⁻¹·B_r maps r to the positions
    dc = -np.linalg.solve(model.A - model.B @ K_x, model.B @ K_r)
    np.testing.assert_allclose(dc[[0, 2, 4, 6], :], np.eye(4), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(eps=st.floats(0.005, 1.0), a1=st.floats(0.1, 50), a2=st.floats(0.1, 500))
def test_property_observer_poles_are_hurwitz_roots_over_epsilon(paper_config, eps, a1, a2):
    c = dataclasses.replace(paper_config.controller,
                            observer=ObserverConfig(epsilon=eps, alpha1=a1, alpha2=a2, nominal_model=True))
    d = build_design(paper_config.vehicle, c)
    expected = np.roots([1.0, a1, a2]) / eps
    got = d.observer_poles
    for root in expected:
        # each root appears once per channel (4 channels)
        assert np.sum(np.abs(got - root) < 1e-6 * max(1.0, abs(root))) >= 4


def test_validate_accepts_the_bundled_design_at_250_hz(paper_config):
    from companion.core.design import validate

    assert paper_config.controller.loop_rate_hz == 250.0
    assert validate(paper_config) == []
