"""The fitter on the recorded identification phases of real autopilots (issue 16; tests/data/real_sitl).

PX4 v1.16 SITL (SIH quadrotor) and ArduCopter 4.7-dev SITL (GUIDED_NOGPS), each flown by the
companion with the bundled doublets, wall clock, the bundled rate-loop model. An independent fit of the
same recordings (DESIGN §5, §5b) found: PX4 roll second order ωn 20.8 rad/s, ζ 0.65, τ 7 ms; pitch
ωn 21.3, ζ 0.71, τ 2 ms; yaw first order k 2.94 1/s, τ 130 ms (a second order fails on held-out
steps); ArduPilot roll and pitch first order k ≈ 49 1/s, τ 13–14 ms; yaw second order ωn ≈ 6.0,
ζ ≈ 0.5, τ 23–33 ms. Every axis must be accepted with that form and parameters near those; the
fitter of 2026-12-24 (first order, no drift, residual against the preflight noise) refused all six.

These logs carry no ATTITUDE time_boot_ms: a sample's time is the step (``t``) that took it
(``att_fresh`` 1), a setpoint's the step that sent it.
"""

from __future__ import annotations

import csv
import gzip
from pathlib import Path

import numpy as np
import pytest

from companion.config import FirstOrderAxis, SecondOrderAxis, load_config
from companion.core.identification import RateLoopFit, doublet_schedule, fit_rate_loop, record_from_steps
from companion.runtime.identify import TAKEOFF_HOVER

DATA = Path(__file__).parent / "data" / "real_sitl"
FILES = {"px4": "px4_v1.16_sih_identify.csv.gz", "ardupilot": "arducopter_4.7dev_identify.csv.gz"}

# form and parameters per axis: (form, (k or ωn, relative tolerance), (ζ, absolute tolerance) or None,
# (τ s, absolute tolerance)), from DESIGN §5 and §5b
EXPECTED = {
    "px4": {"roll": ("second_order", (20.8, 0.1), (0.65, 0.1), (0.007, 0.004)),
            "pitch": ("second_order", (21.3, 0.1), (0.71, 0.1), (0.002, 0.004)),
            "yaw": ("first_order", (2.94, 0.1), None, (0.130, 0.012))},
    "ardupilot": {"roll": ("first_order", (49.0, 0.1), None, (0.0135, 0.002)),
                  "pitch": ("first_order", (49.0, 0.1), None, (0.0135, 0.002)),
                  "yaw": ("second_order", (6.0, 0.05), (0.5, 0.05), (0.028, 0.006))},
}


def _fit(autopilot: str) -> RateLoopFit:
    with gzip.open(DATA / FILES[autopilot], "rt", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "identify"]

    def col(name: str) -> np.ndarray:
        return np.array([float(r[name]) for r in rows])

    t = col("t")
    angles = np.column_stack((col("meas_roll"), col("meas_pitch"), np.unwrap(col("meas_yaw"))))
    angles[col("att_fresh") == 0] = np.nan
    sent = np.column_stack((col("rate_p"), col("rate_q"), col("rate_r")))
    controller = load_config(None).controller
    # the phase starts with the takeoff step; its doublets TAKEOFF_HOVER s later (runtime/identify.py)
    schedule = doublet_schedule(controller.identification, t[0] + TAKEOFF_HOVER)
    first_doublet = np.flatnonzero(np.abs(sent[:, 0]) == controller.identification.amplitude.roll)[0]
    assert abs(t[first_doublet] - schedule[0].start) < 0.01      # the schedule is the one flown
    return fit_rate_loop(record_from_steps(t, angles, sent), schedule, controller)


@pytest.fixture(scope="module", params=sorted(FILES))
def real_fit(request: pytest.FixtureRequest) -> tuple[str, RateLoopFit]:
    return request.param, _fit(request.param)


def test_every_axis_of_the_real_autopilots_is_accepted_with_the_form_found_independently(real_fit):
    autopilot, fit = real_fit
    for axis in fit.axes:
        form, (lag, rel), damping, (delay, tol) = EXPECTED[autopilot][axis.axis]
        m = axis.model
        print(f"{autopilot} {axis.axis}: {m}; held-out {axis.heldout:.2e} rad "
              f"({ {f: f'{c.heldout:.2e}' for f, c in axis.candidates.items()} }), noise {axis.noise:.2e} rad, "
              f"configured {axis.configured_heldout:.2e} rad, response {axis.response:.2e} rad")
        assert axis.accepted, (autopilot, axis.axis, axis.reason)
        assert m is not None and m.form == form, (autopilot, axis.axis, m)
        if isinstance(m, FirstOrderAxis):
            assert m.gain == pytest.approx(lag, rel=rel), (autopilot, axis.axis)
        else:
            assert isinstance(m, SecondOrderAxis)
            assert m.natural_frequency == pytest.approx(lag, rel=rel), (autopilot, axis.axis)
            assert damping is not None
            assert m.damping == pytest.approx(damping[0], abs=damping[1]), (autopilot, axis.axis)
        assert m.delay == pytest.approx(delay, abs=tol), (autopilot, axis.axis)
        assert fit.models[("roll", "pitch", "yaw").index(axis.axis)] == m


def test_the_identified_model_predicts_the_held_out_doublets_better_than_the_bundled_one(real_fit):
    _, fit = real_fit
    for axis in fit.axes:
        assert axis.heldout < axis.configured_heldout, axis.axis


def test_the_form_is_chosen_by_held_out_error(real_fit):
    """PX4 yaw: the second order fits its doublets but predicts held-out cycles worse (§5b); ArduPilot
    yaw: the first order leaves over 2.5 times the second order's error (§5: 11× against 2.3× the noise)."""
    autopilot, fit = real_fit
    for axis in fit.axes:
        first, second = axis.candidates["first_order"].heldout, axis.candidates["second_order"].heldout
        if axis.model.form == "second_order":
            assert second < first
        else:
            assert first <= second * 1.02
    yaw = fit.axes[2].candidates
    if autopilot == "px4":
        assert yaw["second_order"].heldout > 1.2 * yaw["first_order"].heldout
    else:
        assert yaw["first_order"].heldout > 2.5 * yaw["second_order"].heldout
