"""`companion design`: the report and its JSON object."""

from __future__ import annotations

import json

import numpy as np

from companion.cli import main


def test_json_has_the_documented_keys_and_shapes(capsys):
    assert main(["design", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert np.array(data["Kx"]).shape == (4, 8)
    assert np.array(data["Kr"]).shape == (4, 4)
    assert np.array(data["H"]).shape == (8, 4)
    assert np.array(data["closed_loop_poles"]).shape == (8, 2)
    assert np.array(data["observer_poles"]).shape == (8, 2)
    assert data["loop_rate_hz"] == 250.0
    assert 0 < data["observer_spectral_radius"] < 1
    assert 0 < data["sampled_loop_spectral_radius"] < 1
    assert round(data["hover_rotor_speed"], 2) == 4270.15
    assert round(data["Kx"][1][0], 6) == 0.348685
    assert sorted({round(re, 4) for re, _ in data["closed_loop_poles"]}) == [-5.7115, -1.0085]


def test_rate_flag_changes_the_sampled_figures(capsys):
    assert main(["design", "--json", "--rate", "100"]) == 0
    captured = capsys.readouterr()
    slow = json.loads(captured.out)
    assert "warning" in captured.err
    assert main(["design", "--json"]) == 0
    fast = json.loads(capsys.readouterr().out)
    assert slow["loop_rate_hz"] == 100.0
    assert slow["observer_spectral_radius"] < fast["observer_spectral_radius"]
    roll_dev = [d["sampled_step_deviation"]["current_sample"]["roll"] for d in (slow, fast)]
    assert roll_dev[0] > roll_dev[1]


def test_report_for_people(capsys):
    assert main(["design"]) == 0
    out = capsys.readouterr().out
    for words in ("K_x", "closed-loop poles", "observer poles", "spectral radius", "hover rotor speed 4270.15",
                  "authority", "max tilt"):
        assert words in out
