"""The second-order rate-loop model, ωn²/(s² + 2ζωn·s + ωn²)·e^(−τs), in the Smith predictor, the
setpoint, the observer's input and the closed loop.

The reference is scipy.signal (``lsim`` of the same transfer function, the input held between
samples and shifted by the delay on a fine grid), independent of the model's own matrix exponentials.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from companion.config import FirstOrderAxis, SecondOrderAxis, load_config
from companion.core.controller import AttitudeController, Measurement, rates_output_design
from companion.core.rate_loop import RateLoopAxis, SecondOrderRateLoopAxis, make_rate_loop_axis
from companion.core.rate_output import RateOutput
from companion.core.reference import ReferenceModel

PERIOD = 0.004
SUB = 40  # fine steps per control period in the reference simulation


def _reference(wn: float, zeta: float, tau: float, u: np.ndarray, sigma: float = 0.0, sigma_from: int = 0
               ) -> tuple[np.ndarray, np.ndarray]:
    """scipy.signal.lsim of the loop with setpoints ``u`` (one per period, held) delayed by τ.

    State [θ ω m] with ω̇ = m + σ, ṁ = ωn²·(v − ω) − 2ζωn·m: without σ, ω/v is the second-order
    transfer function and m = ω̇; σ (rad/s²) is a disturbance acceleration on the body from period
    ``sigma_from`` on. Returns the fine time grid and the states on it, shape (len, 3).
    """
    h = PERIOD / SUB
    shift = round(tau / h)
    assert abs(shift * h - tau) < 1e-12, "tau must be a whole number of fine steps"
    fine_u = np.repeat(u, SUB)
    v = np.concatenate((np.zeros(shift), fine_u))[:len(fine_u)]
    s = np.zeros(len(fine_u))
    s[sigma_from * SUB:] = sigma
    A = [[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -wn * wn, -2.0 * zeta * wn]]
    B = [[0.0, 0.0], [0.0, 1.0], [wn * wn, 0.0]]
    system = scipy.signal.StateSpace(A, B, np.eye(3), np.zeros((3, 2)))
    t = np.arange(len(fine_u)) * h
    _, _, x = scipy.signal.lsim(system, np.column_stack((v, s)), t, interp=False)
    return t, x


def _fine_delay(tau: float) -> float:
    return round(tau / (PERIOD / SUB)) * PERIOD / SUB


CASES = [(20.8, 0.65, 0.007), (21.3, 0.71, 0.002), (6.0, 0.5, 0.0281), (35.0, 1.4, 0.0195), (12.0, 0.3, 0.0)]


@pytest.mark.parametrize(("wn", "zeta", "tau"), CASES)
def test_step_response_is_scipys_at_the_samples(wn, zeta, tau):
    """The model's own rate, stepped period by period with implied_acceleration, is the delayed step
    response of ωn²/(s² + 2ζωn·s + ωn²) that scipy.signal.step gives."""
    tau = _fine_delay(tau)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    steps = round(4.0 / PERIOD)
    omega = [0.0]
    for _ in range(steps):
        axis.push(1.0)
        omega.append(omega[-1] + PERIOD * axis.implied_acceleration(omega[-1]))
    h = PERIOD / SUB
    shift = round(tau / h)
    _, fine = scipy.signal.step(([wn * wn], [1.0, 2.0 * zeta * wn, wn * wn]), T=np.arange(steps * SUB + 1) * h)
    # at t_j the response to the step sent at 0 is the undelayed one at t_j − τ (zero before)
    expected = np.array([fine[j * SUB - shift] if j * SUB >= shift else 0.0 for j in range(steps + 1)])
    assert np.max(np.abs(np.array(omega) - expected)) < 1e-9
    assert omega[-1] == pytest.approx(1.0, abs=1e-3)  # unit DC gain


@pytest.mark.parametrize(("wn", "zeta", "tau"), CASES)
@pytest.mark.parametrize("seed", [0, 1])
def test_smith_prediction_is_the_loop_tau_ahead(wn, zeta, tau, seed):
    """For random setpoints, the prediction from the true [θ ω] now is the true [θ ω ω̇] τ later, and the
    implied acceleration is the true mean acceleration over the next period."""
    tau = _fine_delay(tau)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    u = np.random.default_rng(seed).normal(0.0, 1.0, 250)
    _, x = _reference(wn, zeta, tau, u)
    ahead = round(tau / (PERIOD / SUB))
    worst_pred = worst_acc = 0.0
    for j in range(len(u) - 10):
        theta, omega, _ = x[j * SUB]
        predicted = axis.predict_state(theta, omega)
        assert axis.predict(theta, omega) == predicted[:2]
        worst_pred = max(worst_pred, *np.abs(np.array(predicted) - x[j * SUB + ahead]))
        axis.push(float(u[j]))
        mean_acc = (x[(j + 1) * SUB][1] - omega) / PERIOD
        worst_acc = max(worst_acc, abs(axis.implied_acceleration(omega) - mean_acc))
    assert worst_pred < 1e-8
    assert worst_acc < 1e-7


def test_prediction_carries_an_estimate_that_differs_from_the_model():
    """A rate the model did not cause (a gust) is carried τ ahead through the loop's own dynamics."""
    wn, zeta, tau = 20.8, 0.65, _fine_delay(0.0195)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    # the loop at rest, setpoint 0, but the body turning at 0.5 rad/s now (its ω̇ per the model: 0)
    u = np.zeros(20)
    h = PERIOD / SUB
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -wn * wn, -2.0 * zeta * wn]])
    expected = scipy.linalg.expm(A * round(tau / h) * h) @ np.array([0.02, 0.5, 0.0])
    for v in u:
        axis.push(float(v))
    assert axis.predict_state(0.02, 0.5) == pytest.approx(tuple(expected), abs=1e-12)


def test_a_disturbance_held_over_the_delay_is_its_forced_response():
    """σ acts on the body from now (ω̇ += σ) and through the loop's damping: the prediction with σ is the
    loop τ ahead with that disturbance on."""
    wn, zeta, tau = 20.8, 0.65, _fine_delay(0.0281)
    u = np.random.default_rng(5).normal(0.0, 0.5, 60)
    j0, sigma = 40, 1.7
    _, x = _reference(wn, zeta, tau, u, sigma=sigma, sigma_from=j0)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    for v in u[:j0]:
        axis.push(float(v))
    theta, omega, _ = x[j0 * SUB]
    got = axis.predict_state(theta, omega, sigma)
    true = x[j0 * SUB + round(tau / (PERIOD / SUB))].copy()
    true[2] += sigma  # ω̇ = m + σ
    assert got == pytest.approx(tuple(true), abs=1e-9)


@pytest.mark.parametrize(("wn", "zeta", "tau"), [c for c in CASES if c[2] < 2 * PERIOD])
def test_setpoint_for_ends_its_period_with_the_acceleration_asked(wn, zeta, tau):
    """With less than two periods of delay (horizon one period) each period's setpoint from the
    prediction (as the Smith form asks it) ends the period in which it acts with ω̇ = the acceleration
    asked, for random accelerations."""
    tau = _fine_delay(tau)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    assert axis.horizon == PERIOD
    n = 40
    asked = np.random.default_rng(11).normal(0.0, 3.0, n)
    u = np.zeros(n)
    for j in range(n):
        # the loop's true state now: scipy's, from the setpoints so far (the prediction needs [θ ω] only)
        _, x = _reference(wn, zeta, tau, np.append(u[:j], 0.0))
        theta, omega, _ = x[j * SUB]
        _, omega_ahead = axis.predict(theta, omega)
        u[j] = axis.setpoint_for(omega_ahead, float(asked[j]))
        axis.push(float(u[j]))
    _, x = _reference(wn, zeta, tau, np.append(u, np.zeros(10)))
    ahead = round(tau / (PERIOD / SUB))
    got = np.array([x[(j + 1) * SUB + ahead][2] for j in range(n)])
    assert np.max(np.abs(got - asked)) < 1e-8


@pytest.mark.parametrize(("wn", "zeta", "tau"), CASES)
def test_setpoint_held_over_the_horizon_reaches_the_acceleration_asked(wn, zeta, tau):
    """From a loop in motion, the setpoint held over the horizon (the delay's whole periods, at least
    one) reaches ω̇ = the acceleration asked at the horizon's end, in scipy's loop."""
    tau = _fine_delay(tau)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    periods = round(axis.horizon / PERIOD)
    assert periods == max(1, math.floor(tau / PERIOD + 1e-9))
    past = np.random.default_rng(3).normal(0.0, 0.5, 30)
    for v in past:
        axis.push(float(v))
    _, x = _reference(wn, zeta, tau, np.append(past, 0.0))
    theta, omega, _ = x[len(past) * SUB]
    _, omega_ahead = axis.predict(theta, omega)
    for asked in (-2.5, 0.0, 4.0):
        u = axis.setpoint_for(omega_ahead, asked)
        _, x = _reference(wn, zeta, tau, np.concatenate((past, np.full(periods, u), np.zeros(axis.n + 2))))
        end = (len(past) + periods) * SUB + round(tau / (PERIOD / SUB))
        assert x[end][2] == pytest.approx(asked, abs=1e-8)


def test_a_slow_axis_follows_a_demand_without_chatter():
    """ArduCopter's yaw as identified (ωn 6 rad/s, ζ 0.52, τ 35 ms, DESIGN §5), flown as the Smith form
    does (each period's setpoint from the prediction of scipy's loop): the setpoint per rad/s² is the
    horizon's, under 1 s, not the one period's 1/Γ_ω̇(T) ≈ 6.9 s; a step demand is reached within
    three horizons past the delay and held, the setpoint's change turning once at most (no chatter);
    and a noisy demand moves the setpoint period to period by under twice the horizon's gain times the
    noise, under a quarter of what the one-period gain would (the chatter of issue 16)."""
    wn, zeta, tau = 6.0, 0.52, _fine_delay(0.035)
    axis = SecondOrderRateLoopAxis(wn, zeta, tau, PERIOD)
    one_period = SecondOrderRateLoopAxis(wn, zeta, 0.0, PERIOD)
    assert one_period.setpoint_per_acceleration > 6.5
    assert axis.horizon == 8 * PERIOD and axis.setpoint_per_acceleration < 1.0
    n, asked = 60, 1.0
    u = np.zeros(n)
    for j in range(n):
        _, x = _reference(wn, zeta, tau, np.append(u[:j], 0.0))
        theta, omega, _ = x[j * SUB]
        _, omega_ahead = axis.predict(theta, omega)
        u[j] = axis.setpoint_for(omega_ahead, asked)
        axis.push(float(u[j]))
    # no chatter: a lead that decays, then the ramp of the rising rate; its change turns once at most
    turns = np.count_nonzero(np.diff(np.sign(np.diff(u))) != 0)
    assert turns <= 1
    assert u[0] == pytest.approx(asked * axis.setpoint_per_acceleration, rel=1e-9)
    _, x = _reference(wn, zeta, tau, np.append(u, np.zeros(axis.n + 2)))
    ahead = round(tau / (PERIOD / SUB))
    reached = 3 * round(axis.horizon / PERIOD)
    acc = np.array([x[j * SUB + ahead][2] for j in range(reached, n)])
    assert np.max(np.abs(acc - asked)) < 0.05 * asked
    # a demand with noise: the setpoint's period-to-period change is bounded by the horizon's gain
    axis.reset()
    noisy = np.random.default_rng(2).normal(0.0, 0.3, n)
    w = np.zeros(n)
    for j in range(n):
        _, x = _reference(wn, zeta, tau, np.append(w[:j], 0.0))
        theta, omega, _ = x[j * SUB]
        _, omega_ahead = axis.predict(theta, omega)
        w[j] = axis.setpoint_for(omega_ahead, float(noisy[j]))
        axis.push(float(w[j]))
    assert np.std(np.diff(w)) < 2.0 * axis.setpoint_per_acceleration * np.std(noisy)
    assert np.std(np.diff(w)) < 0.25 * one_period.setpoint_per_acceleration * np.std(noisy)


def test_late_step_holds_the_last_setpoint_in_the_delay_model():
    a, b = SecondOrderRateLoopAxis(20.0, 0.7, 0.021, PERIOD), SecondOrderRateLoopAxis(20.0, 0.7, 0.021, PERIOD)
    for u in (0.1, 0.4, -0.2):
        a.push(u)
        b.push(u)
    a.hold(2)
    b.push(-0.2)
    b.push(-0.2)
    assert a.predict_state(0.01, 0.3) == b.predict_state(0.01, 0.3)
    assert a.delayed_inputs() == b.delayed_inputs()
    a.reset()
    assert a.predict_state(0.0, 0.0) == (0.0, 0.0, 0.0)


def test_the_factory_builds_each_form():
    first = make_rate_loop_axis(FirstOrderAxis(40.0, 0.02), PERIOD)
    second = make_rate_loop_axis(SecondOrderAxis(20.8, 0.65, 0.007), PERIOD)
    assert isinstance(first, RateLoopAxis) and (first.gain, first.delay) == (40.0, 0.02)
    assert isinstance(second, SecondOrderRateLoopAxis)
    assert (second.natural_frequency, second.damping, second.delay) == (20.8, 0.65, 0.007)
    with pytest.raises(ValueError, match="damping > 0"):
        SecondOrderRateLoopAxis(20.0, 0.0, 0.0, PERIOD)


# --------------------------------------------------------------------------- the rates output and observer

def _mixed(write_config, compensation="smith"):
    path = write_config(lambda t: t["controller"]["rate_loop_model"].update(
        form={"roll": "second_order"}, natural_frequency={"roll": 20.8}, damping={"roll": 0.65},
        compensation=compensation))
    return load_config(path)


def test_rates_output_uses_each_axis_form_and_its_observer_channel(write_config):
    cfg = _mixed(write_config)
    out = RateOutput(cfg.vehicle, cfg.controller)
    assert isinstance(out.axes[0], SecondOrderRateLoopAxis) and isinstance(out.axes[1], RateLoopAxis)
    assert out.rate_channels == (False, True, True)
    out.reset()
    v = cfg.vehicle
    U = (v.mass * v.gravity, 0.02, -0.01, 0.005)
    rates = (0.1, -0.05, 0.02)
    out.predict([0.0, rates[0], 0.0, rates[1], 0.0, rates[2], -2.0, 0.0])
    sp = out.setpoint(U, 0.0, 0.0, rates, cfg.controller.hover_thrust)
    # a second-order axis gives its observer the implied torque, a first-order one its delayed setpoints
    assert sp.delayed[0] is None and sp.delayed[1] is not None
    assert sp.implied[1] == pytest.approx(v.inertia.xx * out.axes[0].implied_acceleration(rates[0]), rel=1e-12)
    design = rates_output_design(cfg.vehicle, cfg.controller)
    assert design["axes"]["roll"]["form"] == "second_order"
    assert design["axes"]["roll"]["setpoint_per_acceleration"] == out.axes[0].setpoint_per_acceleration
    assert design["axes"]["roll"]["inversion_horizon"] == out.axes[0].horizon
    assert design["observer"]["roll"]["model"] == "double_integrator"
    assert design["observer"]["pitch"]["model"] == "rate_loop"


def test_effective_gain_of_a_second_order_axis_is_its_mean_lag(write_config):
    cfg = _mixed(write_config, compensation="effective_gain")
    out = RateOutput(cfg.vehicle, cfg.controller)
    lag = 2.0 * 0.65 / 20.8 + cfg.controller.rate_loop_model.delay.roll
    assert out.effective_gain[0] == pytest.approx(1.0 / lag, rel=1e-12)
    v = cfg.vehicle
    U = (v.mass * v.gravity, 0.02, 0.0, 0.0)
    sp = out.setpoint(U, 0.0, 0.0, (0.1, 0.0, 0.0), cfg.controller.hover_thrust)
    assert sp.rates[0] == pytest.approx(0.1 + U[1] / v.inertia.xx * lag, rel=1e-12)


class FineSecondOrderLoop:
    """The loop as a plant, exact per fine step (its own matrix exponential), a fine-step delay line."""

    def __init__(self, wn: float, zeta: float, tau: float) -> None:
        h = PERIOD / SUB
        self.lag = round(tau / h)
        A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, -wn * wn, -2.0 * zeta * wn]])
        aug = np.zeros((4, 4))
        aug[:3, :3] = A * h
        aug[2, 3] = wn * wn * h
        e = scipy.linalg.expm(aug)
        self.Phi, self.Gamma = e[:3, :3], e[:3, 3]
        self.line = [0.0] * self.lag
        self.x = np.zeros(3)

    @property
    def theta(self) -> float:
        return float(self.x[0])

    def period(self, u: float) -> None:
        for _ in range(SUB):
            self.line.append(u)
            self.x = self.Phi @ self.x + self.Gamma * self.line.pop(0)


def _second_order_flight(config, plant: tuple[float, float, float], model: dict, duration: float = 6.0
                         ) -> tuple[float, float]:
    """Max deviation (deg) of a 10° roll step from the reference, and the largest setpoint change
    between periods (rad/s), the core flying a linear second-order-plus-delay roll with ``model``."""
    c = config.controller
    rl = dataclasses.replace(c.rate_loop_model, **model)
    c = dataclasses.replace(c, rate_loop_model=rl, tilt_compensation=False,
                            disturbance=dataclasses.replace(c.disturbance, rates="none"))
    ctrl = AttitudeController(config.vehicle, c)
    loop = FineSecondOrderLoop(*plant)
    ref = ReferenceModel(c)
    ref.reset(np.zeros(8))
    z, step_at = -2.0, 1.0
    horizons = ctrl.preview_horizons

    def command(t: float) -> list[float]:
        return [math.radians(10.0) if t >= step_at - 1e-9 else 0.0, 0.0, 0.0, z]

    worst = jump = 0.0
    last = 0.0
    for j in range(round((step_at + duration) / PERIOD)):
        t = j * PERIOD
        cmd = command(t)
        ahead = [command(t + h)[i] for i, h in enumerate(horizons)]
        out = ctrl.step(Measurement(attitude=(loop.theta, 0.0, 0.0), z=z), cmd, PERIOD, True, command_ahead=ahead)
        worst = max(worst, abs(loop.theta - ref.x[0]))
        u = float(out.rates[0])
        if t > step_at:
            jump = max(jump, abs(u - last))
        last = u
        loop.period(u)
        ref.step(cmd, PERIOD)
    return math.degrees(worst), jump


def test_the_exact_second_order_model_flies_a_second_order_loop_best(paper_config):
    """PX4's roll as DESIGN §5b fits it (ωn 20.8 rad/s, ζ 0.65, τ 7 ms) flown with that model, and with
    the first-order models a first-order fit gives for it (k = ωn/2ζ with τ, the same mean lag; and the
    fit on the real logs, k 18.3 1/s, τ 25.5 ms). The exact model is closest to the reference, and its
    setpoint does not ring (a one-period deadbeat in the rate of a relative-degree-2 loop would)."""
    wn, zeta, tau = 20.8, 0.65, 0.007
    second, jump = _second_order_flight(paper_config, (wn, zeta, tau), {
        "form": dataclasses.replace(paper_config.controller.rate_loop_model.form, roll="second_order"),
        "natural_frequency": dataclasses.replace(paper_config.controller.rate_loop_model.natural_frequency,
                                                 roll=wn),
        "damping": dataclasses.replace(paper_config.controller.rate_loop_model.damping, roll=zeta),
        "delay": dataclasses.replace(paper_config.controller.rate_loop_model.delay, roll=tau)})
    firsts = []
    for k, d in ((wn / (2 * zeta), tau), (18.3, 0.0255)):
        firsts.append(_second_order_flight(paper_config, (wn, zeta, tau), {
            "gain": dataclasses.replace(paper_config.controller.rate_loop_model.gain, roll=k),
            "delay": dataclasses.replace(paper_config.controller.rate_loop_model.delay, roll=d)})[0])
    print(f"second-order roll (ωn {wn}, ζ {zeta}, τ {tau * 1e3:g} ms), 10° step, smith + preview: "
          f"second-order model {second:.4f}° (largest setpoint step {jump:.3f} rad/s); first-order "
          f"k = ωn/2ζ {firsts[0]:.4f}°, k 18.3 τ 25.5 ms {firsts[1]:.4f}°")
    assert second < 0.03
    assert second < min(firsts) / 3
    assert jump < 0.01
