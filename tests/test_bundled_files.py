"""Bundled files by name wherever a file is taken, and `companion config` (issue 17 item 18).

The README's ``sim-bridge --config sih_vehicle`` is run as written (a separate process); `companion
config list | path | copy` print where a bundled file is and write a copy to edit.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import companion
from companion.cli import main
from companion.config import ConfigError, bundled_files, load_config, resolve_input_file, to_dict
from companion.evaluation.campaign_spec import default_spec_path, load_spec
from companion.scenario import default_scenario_path, load_scenario

ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
ROOT = Path(__file__).resolve().parents[1]
DATA = Path(companion.__file__).resolve().parent / "data"   # the package's own: a checkout or an installed one


def test_every_bundled_file_has_a_kind_and_a_name():
    files = bundled_files()
    listed = {path.resolve() for names in files.values() for path in names.values()}
    assert listed == {p.resolve() for p in DATA.rglob("*.yaml")}
    assert set(files["configuration"]) == {"paper_vehicle", "sih_vehicle"}
    assert files["scenario"] == {"default_scenario": default_scenario_path()}
    assert files["campaign spec"] == {"campaign_default": default_spec_path()}
    assert {"px4", "px4_ideal", "ardupilot"} <= set(files["autopilot profile"])


def test_a_name_reads_the_bundled_file(tmp_path, monkeypatch):
    sih = DATA / "sih_vehicle.yaml"
    assert to_dict(load_config("sih_vehicle")) == to_dict(load_config(sih))
    assert load_config("sih_vehicle").source == str(sih)
    assert load_scenario("default_scenario") == load_scenario(None)
    assert load_spec("campaign_default").digest == load_spec(None).digest
    # a file of that name in the current folder is the user's and wins
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sih_vehicle").write_text("controller: {}\n", encoding="utf-8")
    with pytest.raises(ConfigError) as exc:
        load_config("sih_vehicle")
    assert exc.value.source == "sih_vehicle" and exc.value.key.startswith("controller")


@pytest.mark.parametrize(("value", "kind", "hint"), [
    ("sih_vehicle.yaml", "configuration", "no such file; the bundled sih_vehicle.yaml is named sih_vehicle, "
                                          "without .yaml"),
    ("nope", "configuration", "no such file; bundled configuration files by name: paper_vehicle, sih_vehicle "
                              "(companion config list)"),
    ("./sih_vehicle", "configuration", "no such file; bundled configuration files by name"),   # a path stays one
    ("sih_vehicle", "scenario", "no such file; bundled scenario files by name: default_scenario"),
])
def test_a_missing_file_names_the_bundled_ones(value, kind, hint, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ConfigError) as exc:
        resolve_input_file(value, kind)
    assert exc.value.source == value and exc.value.problem.startswith(hint)


def test_the_readme_sim_bridge_line_runs_as_written():
    line = re.search(r"`(sim-bridge --config [^`]+)`", (ROOT / "README.md").read_text(encoding="utf-8")).group(1)
    assert line == "sim-bridge --config sih_vehicle"
    proc = subprocess.run([sys.executable, "-m", "sim_bridge.cli", *line.split()[1:], "--duration", "0.2",
                           "--mavlink", "udpout:127.0.0.1:9"], env=ENV, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    bad = subprocess.run([sys.executable, "-m", "sim_bridge.cli", "--config", "sih_vehicle.yaml"], env=ENV,
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.strip() == ("sim-bridge: error: sih_vehicle.yaml: file: no such file; the bundled "
                                  "sih_vehicle.yaml is named sih_vehicle, without .yaml")


def test_config_list_and_path(capsys):
    assert main(["config", "list"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.strip().splitlines()]
    assert rows[0] == ["name", "kind", "flag", "path"]
    by_name = {r[0]: (" ".join(r[1:-2]), r[-2], Path(r[-1])) for r in rows[1:]}
    assert by_name["sih_vehicle"] == ("configuration", "--config", DATA / "sih_vehicle.yaml")
    assert by_name["px4_ideal"] == ("autopilot profile", "--autopilot", DATA / "autopilots" / "px4_ideal.yaml")
    assert by_name["default_scenario"][1] == "--scenario" and by_name["campaign_default"][1] == "--spec"
    assert main(["config", "path", "sih_vehicle"]) == 0
    assert capsys.readouterr().out == f"{DATA / 'sih_vehicle.yaml'}\n"
    assert main(["config", "path", "sih"]) == 2
    assert capsys.readouterr().err.startswith("companion config: error: sih: NAME: no bundled file of that name "
                                              "(expected one of paper_vehicle, sih_vehicle")


def test_config_copy_writes_a_file_to_edit(tmp_path, capsys):
    assert main(["config", "copy", "sih_vehicle", str(tmp_path)]) == 0
    copy = tmp_path / "sih_vehicle.yaml"
    assert copy.read_bytes() == (DATA / "sih_vehicle.yaml").read_bytes()
    assert f"--config {copy}" in capsys.readouterr().out
    assert main(["config", "copy", "sih_vehicle", str(copy)]) == 2
    assert "exists (--force replaces it)" in capsys.readouterr().err
    copy.write_text("x", encoding="utf-8")
    assert main(["config", "copy", "sih_vehicle", str(copy), "--force"]) == 0
    assert copy.read_bytes() == (DATA / "sih_vehicle.yaml").read_bytes()
    # an autopilot profile's copy is a configuration file: its section replaces the bundled one
    assert main(["config", "copy", "px4_ideal", str(tmp_path / "ap.yaml")]) == 0
    assert to_dict(load_config(tmp_path / "ap.yaml").autopilot) == to_dict(
        load_config(autopilot_profile="px4_ideal").autopilot)
