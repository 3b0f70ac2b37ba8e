"""Scenario YAML loader and the pure command function."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.config import ConfigError
from companion.scenario import load_scenario, parse_scenario


def test_bundled_scenario_is_the_papers_doublets():
    sc = load_scenario(None)
    assert sc.duration == 44.0
    d = math.radians(10.0)
    # (t, roll, pitch, yaw relative, altitude up)
    expected = [(0.0, 0, 0, 0, 2.0), (7.99, 0, 0, 0, 2.0), (8.0, d, 0, 0, 2.0), (12.0, -d, 0, 0, 2.0),
                (16.0, 0, 0, 0, 2.0), (20.0, 0, d, 0, 2.0), (24.0, 0, -d, 0, 2.0), (28.0, 0, 0, 0, 2.0),
                (32.0, 0, 0, d, 2.0), (38.0, 0, 0, 0, 2.0), (43.9, 0, 0, 0, 2.0)]
    for t, *values in expected:
        assert sc.relative_command(t) == pytest.approx(tuple(values), abs=1e-12), t
    assert sc.change_times() == (0.0, 8.0, 12.0, 16.0, 20.0, 24.0, 28.0, 32.0, 38.0)


def test_command_at_is_in_controller_convention():
    sc = load_scenario(None)
    # yaw relative to the takeoff heading (continuous), altitude up becomes z down from the takeoff z
    roll, pitch, yaw, z = sc.command_at(33.0, yaw0=3.0, z0=0.25)
    assert (roll, pitch) == (0.0, 0.0)
    assert yaw == pytest.approx(3.0 + math.radians(10.0))  # past π: not wrapped
    assert z == pytest.approx(0.25 - 2.0)
    assert sc.command_at(-1.0) == (0.0, 0.0, 0.0, 0.0)


def test_ramp_interpolates_from_the_value_at_its_start():
    sc = parse_scenario({"duration": 10, "segments": [
        {"at": 1, "channel": "roll", "kind": "step", "to": 5},
        {"at": 2, "channel": "roll", "kind": "ramp", "to": 15, "over": 2}]})
    assert sc.channel_value("roll", 1.5) == pytest.approx(math.radians(5))
    assert sc.channel_value("roll", 3.0) == pytest.approx(math.radians(10))
    assert sc.channel_value("roll", 4.0) == pytest.approx(math.radians(15))
    assert sc.channel_value("roll", 9.0) == pytest.approx(math.radians(15))


@pytest.mark.parametrize(("data", "key"), [
    ([], "file"),
    ({"segments": []}, "duration"),
    ({"duration": -1, "segments": []}, "duration"),
    ({"duration": 5, "extra": 1}, "extra"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "throttle", "kind": "step", "to": 1}]},
     "segments[0].channel"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "roll", "kind": "jump", "to": 1}]}, "segments[0].kind"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "roll", "kind": "ramp", "to": 1}]}, "segments[0].over"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "roll", "kind": "step", "to": "x"}]}, "segments[0].to"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "roll", "kind": "step"}]}, "segments[0].to"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "altitude", "kind": "step", "to": -1}]},
     "segments[0].to"),
    ({"duration": 5, "segments": [{"at": 0, "channel": "roll", "kind": "ramp", "to": 1, "over": 3},
                                  {"at": 1, "channel": "roll", "kind": "step", "to": 2}]}, "segments[1].at"),
    ({"duration": 5, "segments": [{"at": float("nan"), "channel": "roll", "kind": "step", "to": 1}]},
     "segments[0].at"),
    # a segment at or after the end would never be flown (issue 8: it was silently ignored)
    ({"duration": 5, "segments": [{"at": 0, "channel": "altitude", "kind": "step", "to": 1},
                                  {"at": 5, "channel": "roll", "kind": "step", "to": 2}]}, "segments[1].at"),
    ({"duration": 5, "segments": [{"at": 7.5, "channel": "yaw", "kind": "ramp", "to": 2, "over": 1}]},
     "segments[0].at"),
])
def test_bad_scenarios_name_the_key(data, key):
    with pytest.raises(ConfigError) as info:
        parse_scenario(data, "sc.yaml")
    assert info.value.key == key
    assert str(info.value).startswith("sc.yaml: ")


def test_a_segment_after_the_end_is_refused_in_words_and_a_ramp_past_it_is_allowed(tmp_path, capsys):
    from companion.cli import main

    late = tmp_path / "late.yaml"
    late.write_text("duration: 10\nsegments:\n  - {at: 12, channel: roll, kind: step, to: 5}\n")
    assert main(["run", "--scenario", str(late)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (f"companion run: error: {late}: segments[0].at: 12 s is not before the end of the scenario "
                   "(duration 10 s): it would never be flown")
    sc = parse_scenario({"duration": 10, "segments": [{"at": 9, "channel": "yaw", "kind": "ramp", "to": 20,
                                                       "over": 4}]})
    assert sc.channel_value("yaw", 10.0) == pytest.approx(math.radians(5.0))


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="no such file"):
        load_scenario(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("duration: [1,\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(bad)


segments = st.lists(st.tuples(st.floats(0, 30), st.sampled_from(["roll", "pitch", "yaw", "altitude"]),
                              st.floats(0, 20)), max_size=8)


@given(segments, st.floats(-5, 40))
def test_steps_hold_the_latest_value(segs, t):
    data = {"duration": 40, "segments": [{"at": a, "channel": c, "kind": "step", "to": v} for a, c, v in segs]}
    sc = parse_scenario(data)
    for ch in ("roll", "pitch", "yaw", "altitude"):
        past = [(a, i, v) for i, (a, c, v) in enumerate(segs) if c == ch and a <= t]
        want = max(past)[2] if past else 0.0
        if ch != "altitude":
            want = math.radians(want)
        assert sc.channel_value(ch, t) == pytest.approx(want)


@given(segments, st.lists(st.floats(-5, 40), min_size=1, max_size=20))
def test_the_command_looked_up_is_each_channels_value_in_any_order_of_times(segs, times):
    """relative_command (a table of a steps-only scenario's intervals) gives channel_value's floats, at
    times asked in any order, at the segment starts and just before them."""
    data = {"duration": 40, "segments": [{"at": a, "channel": c, "kind": "step", "to": v} for a, c, v in segs]}
    sc = parse_scenario(data)
    for t in [*times, *(a for a, _, _ in segs), *(math.nextafter(a, -math.inf) for a, _, _ in segs)]:
        assert sc.relative_command(t) == tuple(sc.channel_value(ch, t) for ch in ("roll", "pitch", "yaw", "altitude"))


def test_a_scenario_with_a_ramp_is_computed_at_each_time():
    sc = parse_scenario({"duration": 10, "segments": [{"at": 1.0, "channel": "roll", "kind": "ramp", "to": 5.0,
                                                       "over": 2.0}, {"at": 4.0, "channel": "altitude",
                                                                      "kind": "step", "to": 2.0}]})
    assert [sc.relative_command(t)[0] for t in (0.5, 2.0, 1.5, 3.5)] == [0.0, math.radians(2.5), math.radians(1.25),
                                                                       math.radians(5.0)]
    assert sc.relative_command(4.0)[3] == 2.0 and sc.relative_command(3.9)[3] == 0.0
