"""``controller.rate_loop_model``: the form per axis, the parameters each form needs, and its errors."""

from __future__ import annotations

import pytest

from companion.cli import main
from companion.config import (
    FirstOrderAxis,
    RateLoopModel,
    SecondOrderAxis,
    load_config,
)


def _model(write_config, **keys) -> RateLoopModel:
    path = write_config(lambda t: t["controller"]["rate_loop_model"].update(keys))
    return load_config(path).controller.rate_loop_model


def test_todays_files_are_first_order_on_every_axis(paper_config, write_config):
    model = paper_config.controller.rate_loop_model
    assert model.form.as_tuple() == ("first_order",) * 3
    assert model.axes() == tuple(FirstOrderAxis(k, tau) for k, tau in
                                 zip(model.gain.as_tuple(), model.delay.as_tuple(), strict=True))
    assert _model(write_config, form="first_order") == model


def test_a_plain_name_sets_all_three_and_a_mapping_sets_axes_apart(write_config):
    second = _model(write_config, form="second_order", natural_frequency=21.0, damping={"roll": 0.65,
                    "pitch": 0.71, "yaw": 0.5})
    assert second.axes() == (SecondOrderAxis(21.0, 0.65, 0.0195), SecondOrderAxis(21.0, 0.71, 0.0195),
                             SecondOrderAxis(21.0, 0.5, 0.112))
    mixed = _model(write_config, form={"yaw": "second_order"}, natural_frequency={"yaw": 6.0},
                   damping={"yaw": 0.5}, gain={"roll": 49.0, "pitch": 48.0})
    assert mixed.form.as_tuple() == ("first_order", "first_order", "second_order")
    assert mixed.axes() == (FirstOrderAxis(49.0, 0.0195), FirstOrderAxis(48.0, 0.0195),
                            SecondOrderAxis(6.0, 0.5, 0.112))


def test_the_axis_models_rebuild_the_same_model(write_config):
    mixed = _model(write_config, form={"roll": "second_order"}, natural_frequency={"roll": 20.8},
                   damping={"roll": 0.65})
    rebuilt = RateLoopModel.from_axes(mixed.axes(), mixed.compensation, mixed.preview)
    assert rebuilt.axes() == mixed.axes()
    assert rebuilt.form == mixed.form and rebuilt.delay == mixed.delay


def test_lag_is_the_first_moment_of_each_form():
    assert FirstOrderAxis(40.0, 0.02).lag == pytest.approx(1 / 40 + 0.02)
    assert SecondOrderAxis(20.0, 0.7, 0.005).lag == pytest.approx(2 * 0.7 / 20 + 0.005)


ERRORS = [
    ({"form": "second_order"}, "controller.rate_loop_model.natural_frequency.roll",
     "needed where form.roll is second_order"),
    ({"form": {"pitch": "second_order"}, "natural_frequency": 20.0}, "controller.rate_loop_model.damping.pitch",
     "needed where form.pitch is second_order"),
    ({"gain": {"roll": 40.0, "pitch": 40.0}}, "controller.rate_loop_model.gain.yaw",
     "needed where form.yaw is first_order"),
    ({"form": "second_order", "natural_frequency": 20.0, "damping": 0.0}, "controller.rate_loop_model.damping.roll",
     "must be positive"),
    ({"form": "second_order", "natural_frequency": -1.0, "damping": 0.7},
     "controller.rate_loop_model.natural_frequency.roll", "must be positive"),
    ({"form": "third_order"}, "controller.rate_loop_model.form.roll", "must be one of 'first_order', 'second_order'"),
    ({"form": {"rol": "second_order"}}, "controller.rate_loop_model.form.rol", "unknown key"),
    ({"omega_n": 20.0}, "controller.rate_loop_model.omega_n", "unknown key"),
]


@pytest.mark.parametrize(("keys", "key", "words"), ERRORS, ids=[e[1].rsplit(".", 2)[-2] + "-" + e[2].split()[0]
                                                               for e in ERRORS])
def test_a_bad_rate_loop_model_is_one_line_naming_the_key_exit_2(keys, key, words, write_config, capsys):
    path = write_config(lambda t: t["controller"]["rate_loop_model"].update(keys))
    status = main(["design", "--config", str(path)])
    err = capsys.readouterr().err
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and key in lines[0] and words in lines[0], lines[0]
