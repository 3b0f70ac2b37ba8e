"""Numbers as a person writes them, in every YAML file the project reads (issue 17 item 12).

PyYAML reads YAML 1.1, where ``1e9`` (no dot, no exponent sign) is the string ``'1e9'``: a scenario's
``duration: 1e9`` was refused as "must be a finite number, got '1e9'". One loader
(:func:`companion.config.parse_yaml`) reads the configuration, scenarios, campaign specs and ``--set``
values, with YAML 1.2's floats.
"""

from __future__ import annotations

import copy
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from companion.config import ConfigError, load_config, parse_override_items, parse_yaml
from companion.evaluation.campaign_spec import default_spec_path, load_spec
from companion.scenario import load_scenario


@pytest.mark.parametrize(("text", "value"), [
    ("1e9", 1e9), ("1E-3", 1e-3), ("+5e3", 5e3), ("-2.5e+3", -2.5e3), ("2.5e-2", 0.025), (".5", 0.5),
    ("-.5e1", -5.0), ("10", 10), ("1_000", 1000), ("0x10", 16), (".inf", math.inf)])
def test_numbers_as_written(text: str, value: float) -> None:
    got = parse_yaml(text)
    assert got == value and type(got) is type(value)


@pytest.mark.parametrize("text", ["1e", "e9", "1.2.3", "1e9s", "0.5 m"])
def test_what_is_no_number_stays_a_string(text: str) -> None:
    assert isinstance(parse_yaml(text), str)


def test_pyyaml_itself_is_left_alone() -> None:
    """The loader is a subclass with its own resolver lists: yaml.safe_load elsewhere is unchanged."""
    parse_yaml("1e9")
    assert yaml.safe_load("1e9") == "1e9"


def test_scenario_duration_1e9(tmp_path: Path) -> None:
    path = tmp_path / "long.yaml"
    path.write_text("duration: 1e9\nsegments:\n  - {at: 0, channel: altitude, kind: step, to: 2}\n"
                    "  - {at: 5e0, channel: roll, kind: step, to: 1e1}\n", encoding="utf-8")
    scenario = load_scenario(path)
    assert scenario.duration == 1e9
    assert scenario.segments[1].at == 5.0 and scenario.segments[1].to == pytest.approx(math.radians(10.0))


def test_config_file_numbers(tmp_path: Path, bundled_tree: dict[str, Any]) -> None:
    """A float key written 5e-2, an integer key written 1e3 (an integral float means the integer)."""
    tree = copy.deepcopy(bundled_tree)
    tree["controller"]["observer"]["epsilon"] = "EPSILON"
    tree["sim"]["seed"] = "SEED"
    text = yaml.safe_dump(tree, sort_keys=False).replace("EPSILON", "4e-2").replace("SEED", "1e3")
    path = tmp_path / "vehicle.yaml"
    path.write_text(text, encoding="utf-8")
    cfg = load_config(path)
    assert cfg.controller.observer.epsilon == 0.04
    assert cfg.sim.seed == 1000 and type(cfg.sim.seed) is int


def test_a_fractional_integer_is_still_refused(tmp_path: Path, bundled_tree: dict[str, Any]) -> None:
    tree = copy.deepcopy(bundled_tree)
    tree["sim"]["seed"] = 1.5
    path = tmp_path / "vehicle.yaml"
    path.write_text(yaml.safe_dump(tree, sort_keys=False), encoding="utf-8")
    with pytest.raises(ConfigError, match=r"sim\.seed: must be an integer, got 1\.5"):
        load_config(path)


def test_set_override_numbers() -> None:
    assert parse_override_items(["controller.observer.epsilon=5e-2"]) == {"controller.observer.epsilon": 0.05}
    cfg = load_config(overrides=parse_override_items(["controller.observer.epsilon=5e-2"]))
    assert cfg.controller.observer.epsilon == 0.05


def test_campaign_spec_numbers(tmp_path: Path) -> None:
    text = default_spec_path().read_text(encoding="utf-8")
    assert "\nflights: 1000" in text and "\nseed: 0\n" in text
    path = tmp_path / "spec.yaml"
    path.write_text(text.replace("\nflights: 1000", "\nflights: 1e3").replace("\nseed: 0\n", "\nseed: 7e0\n"),
                    encoding="utf-8")
    spec = load_spec(path)
    assert spec.flights == 1000 and type(spec.flights) is int and spec.seed == 7


def test_run_accepts_duration_1e9_on_the_command_line_path(tmp_path: Path) -> None:
    """`companion run --scenario` with duration 1e9 gets past validation (then finds no vehicle: exit 1)."""
    path = tmp_path / "long.yaml"
    path.write_text("duration: 1e9\nsegments:\n  - {at: 0, channel: altitude, kind: step, to: 2}\n",
                    encoding="utf-8")
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "run", "--scenario", str(path),
                           "--connect", "udpin:127.0.0.1:0", "--heartbeat-timeout", "0.3"],
                          capture_output=True, text=True, timeout=120)
    assert "finite number" not in proc.stderr
    assert proc.returncode == 1, proc.stderr
    assert "no vehicle heartbeat" in proc.stderr
