"""Configuration loading and each class of configuration error (message, key, exit status 2)."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from companion.cli import main
from companion.config import ConfigError, load_config


def test_bundled_file_is_the_paper_vehicle(paper_config):
    v, c = paper_config.vehicle, paper_config.controller
    assert (v.mass, v.inertia.xx, v.inertia.yy, v.inertia.zz) == (4.0, 0.060535602, 0.060547676, 0.109745533)
    assert (v.rotor_inertia, v.arm_length) == (3.1e-5, 0.4)
    assert (v.thrust_coefficient, v.torque_coefficient) == (5.38e-7, 1.05e-8)
    assert c.reference.damping.as_tuple() == (1.4,) * 4
    assert c.reference.natural_frequency.as_tuple() == (2.4,) * 4
    assert (c.observer.epsilon, c.observer.alpha1, c.observer.alpha2) == (0.05, 8.0, 15.0)
    # DESIGN §1 defaults for what the paper leaves open
    assert c.loop_rate_hz == 250.0
    assert v.omega_max == 7000.0 and v.omega_min == 0.0 and v.motor_time_constant == 0.02
    assert math.isclose(c.estimate_bounds.tilt, math.radians(60))
    assert (c.estimate_bounds.angle_rate, c.estimate_bounds.climb_rate) == (6.0, 10.0)
    assert (c.estimate_bounds.yaw_window, c.estimate_bounds.altitude_window) == (1.0, 10.0)
    layout = [(r.x, r.y, r.spin) for r in v.rotors]
    assert layout == [(-0.4, 0, "cw"), (0, 0.4, "ccw"), (0.4, 0, "cw"), (0, -0.4, "ccw")]
    assert math.isclose(c.hover_thrust, v.mass * v.gravity / (4 * v.thrust_coefficient * v.omega_max**2), rel_tol=1e-3)


def test_per_channel_values_accept_a_mapping(write_config):
    path = write_config(lambda t: t["controller"]["reference"].update(
        natural_frequency={"roll": 2.4, "pitch": 2.4, "yaw": 2.0, "altitude": 1.5}))
    cfg = load_config(path)
    assert cfg.controller.reference.natural_frequency.as_tuple() == (2.4, 2.4, 2.0, 1.5)


def test_missing_section_comes_from_the_bundled_file(write_config, paper_config):
    path = write_config(lambda t: (t.pop("controller"), t["vehicle"].update(mass=5.0)))
    cfg = load_config(path)
    assert cfg.vehicle.mass == 5.0
    assert cfg.controller == paper_config.controller


def test_sections_not_read_are_not_validated(write_config, paper_config):
    path = write_config(lambda t: t["sim"].update(physics_rate_hz=-1))
    cfg = load_config(path, sections=("vehicle", "controller"))
    assert cfg.sim == paper_config.sim
    with pytest.raises(ConfigError, match=r"sim\.physics_rate_hz"):
        load_config(path, sections=("vehicle", "sim"))


def test_override_is_validated_and_named_by_its_flag():
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"controller.loop_rate_hz": -1.0}, override_labels={"controller.loop_rate_hz": "--rate"})
    assert str(err.value).startswith("--rate: controller.loop_rate_hz: must be positive")


def test_override_of_an_unknown_or_unread_section_is_refused():
    with pytest.raises(ConfigError, match="unknown section"):
        load_config(overrides={"foo.bar": 1}, override_labels={"foo.bar": "--set"})
    with pytest.raises(ConfigError, match="does not read the sim section"):
        load_config(sections=("vehicle", "controller"), overrides={"sim.seed": 3})


def _del(path: str):
    def edit(tree):
        *parents, leaf = path.split(".")
        node = tree
        for p in parents:
            node = node[p]
        del node[leaf]
    return edit


def _set(path: str, value):
    def edit(tree):
        *parents, leaf = path.split(".")
        node = tree
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[leaf] = value
    return edit


def _unstable_rate(tree):
    tree["controller"]["loop_rate_hz"] = 5.0


def _singular_layout(tree):
    # all four rotors on the x axis: no roll authority at all
    tree["vehicle"]["rotors"] = [{"x": -0.4, "y": 0.0, "spin": "cw"}, {"x": -0.2, "y": 0.0, "spin": "ccw"},
                                 {"x": 0.4, "y": 0.0, "spin": "cw"}, {"x": 0.2, "y": 0.0, "spin": "ccw"}]


ERRORS = [
    ("unknown key", _set("controller.observer.epsilonn", 0.05), "controller.observer.epsilonn", "unknown key"),
    ("unknown section", _set("controler", {}), "controler", "unknown section"),
    ("missing key", _del("vehicle.mass"), "vehicle.mass", "missing key"),
    ("wrong type", _set("vehicle.mass", "four"), "vehicle.mass", "must be a number"),
    ("wrong type bool", _set("controller.observer.nominal_model", "yes"), "controller.observer.nominal_model",
     "true or false"),
    ("wrong choice", _set("controller.output", "torques"), "controller.output", "one of"),
    ("non-finite", _set("vehicle.thrust_coefficient", float("nan")), "vehicle.thrust_coefficient", "finite"),
    ("infinite", _set("vehicle.inertia.xx", float("inf")), "vehicle.inertia.xx", "finite"),
    ("non-positive mass", _set("vehicle.mass", 0.0), "vehicle.mass", "positive"),
    ("non-positive inertia", _set("vehicle.inertia.zz", -0.1), "vehicle.inertia.zz", "positive"),
    ("non-positive length", _set("vehicle.arm_length", 0), "vehicle.arm_length", "positive"),
    ("non-positive b", _set("vehicle.thrust_coefficient", 0.0), "vehicle.thrust_coefficient", "positive"),
    ("non-positive d", _set("vehicle.torque_coefficient", -1e-8), "vehicle.torque_coefficient", "positive"),
    ("non-positive g", _set("vehicle.gravity", 0.0), "vehicle.gravity", "positive"),
    ("non-positive epsilon", _set("controller.observer.epsilon", 0.0), "controller.observer.epsilon", "positive"),
    ("alpha1 not Hurwitz", _set("controller.observer.alpha1", -8.0), "controller.observer.alpha1", "positive"),
    ("alpha2 not Hurwitz", _set("controller.observer.alpha2", 0.0), "controller.observer.alpha2", "positive"),
    ("non-positive wn", _set("controller.reference.natural_frequency", -2.4),
     "controller.reference.natural_frequency.roll", "positive"),
    ("non-positive xi", _set("controller.reference.damping", 0), "controller.reference.damping.roll", "positive"),
    ("non-positive rate", _set("controller.loop_rate_hz", 0.0), "controller.loop_rate_hz", "positive"),
    ("rotor count", _set("vehicle.rotors", [{"x": 1.0, "y": 0.0, "spin": "cw"}]), "vehicle.rotors", "4 entries"),
    ("singular rotor layout", _singular_layout, "vehicle.rotors", "singular mixer"),
    ("unstable loop rate", _unstable_rate, "controller.loop_rate_hz", "unstable"),
]


@pytest.mark.parametrize(("case", "edit", "key", "words"), ERRORS, ids=[e[0] for e in ERRORS])
def test_configuration_error_names_file_and_key_and_exits_2(case, edit, key, words, write_config, capsys):
    path = write_config(edit)
    status = main(["design", "--config", str(path)])
    err = capsys.readouterr().err
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and key in lines[0] and words in lines[0], lines[0]
    assert "Traceback" not in err


def test_not_yaml_and_missing_file(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("vehicle: [1, 2\n", encoding="utf-8")
    assert main(["design", "--config", str(bad)]) == 2
    assert "not valid YAML" in capsys.readouterr().err
    assert main(["design", "--config", str(tmp_path / "none.yaml")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_slow_rate_is_allowed_with_a_warning_that_says_what_it_costs(write_config, capsys):
    path = write_config(_set("controller.loop_rate_hz", 100.0))
    assert main(["design", "--config", str(path)]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "controller.loop_rate_hz" in err and "less accurately" in err


def test_console_script_exits_2_without_traceback(write_config):
    path = write_config(_set("vehicle.mass", -4.0))
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "design", "--config", str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "vehicle.mass" in proc.stderr and "Traceback" not in proc.stderr


def test_autopilot_section_may_name_a_bundled_profile(tmp_path):
    from companion.config import autopilot_profile_path, autopilot_profiles
    assert {"px4", "px4_ideal"} <= set(autopilot_profiles())
    path = tmp_path / "named.yaml"
    path.write_text("autopilot: px4_ideal\n", encoding="utf-8")
    cfg = load_config(path, sections=("vehicle", "autopilot", "sim"),
                      overrides={"autopilot.land_speed": 0.7})
    assert cfg.autopilot.personality == "px4"
    assert cfg.autopilot.land_speed == 0.7  # overrides reach into the expanded profile
    # a named profile replaces the file's section, and its errors name the profile file
    by_flag = load_config(None, sections=("vehicle", "autopilot", "sim"), autopilot_profile="px4_ideal")
    assert by_flag.autopilot == load_config(path, sections=("autopilot",)).autopilot
    assert str(autopilot_profile_path("px4_ideal")).endswith("autopilots/px4_ideal.yaml")


def test_unknown_autopilot_profile_is_refused_naming_the_choices(tmp_path):
    path = tmp_path / "typo.yaml"
    path.write_text("autopilot: px5\n", encoding="utf-8")
    with pytest.raises(ConfigError) as err:
        load_config(path, sections=("vehicle", "autopilot", "sim"))
    text = str(err.value)
    assert str(path) in text and "autopilot" in text and "px5" in text and "px4_ideal" in text
    with pytest.raises(ConfigError) as err:
        load_config(None, sections=("autopilot",), autopilot_profile="nope")
    assert str(err.value).startswith("--autopilot")


def test_sim_bridge_autopilot_flag_with_an_unknown_profile_exits_2():
    proc = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--autopilot", "px5", "--duration", "0.1"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "--autopilot" in proc.stderr and "px5" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize(("value", "key"), [
    ("controller.observr.epsilon=0.1", "controller.observr"),              # a typo on the way to the key
    ("controller.observer.epsilon.x=1", "controller.observer.epsilon.x"),  # through a number
    ("controller.observer={epsilon: 0}", "controller.observer.epsilon"),   # inside a mapping it set
    ("controller.observer=5", "controller.observer"),
])
def test_a_bad_set_is_blamed_on_set_not_on_the_bundled_file(value, key, capsys):
    assert main(["run", "--set", value]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"companion run: error: --set: {key}: "), err
    assert "paper_vehicle.yaml" not in err and "\n" not in err


def test_a_bad_file_value_beside_a_good_set_is_still_the_files(write_config, capsys):
    path = write_config(_set("controller.observer.epsilon", -1.0))
    assert main(["run", "--config", str(path), "--set", "controller.observer.alpha1=9"]) == 2
    assert f"{path}: controller.observer.epsilon: must be positive" in capsys.readouterr().err


def test_sim_bridge_set_overrides_are_validated_and_named_by_the_flag():
    for item, words in (("autopilot.land_speed=-1", "autopilot.land_speed"), ("bogus", "expected KEY=VALUE"),
                        ("sim.seedd=1", "unknown key")):
        proc = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--set", item, "--duration", "0.1"],
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 2, proc.stderr
        line = proc.stderr.strip()
        assert line.startswith("sim-bridge: error: --set:") and words in line and "Traceback" not in line
