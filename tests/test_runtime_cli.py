"""`companion run` / `companion demo` command lines: bad input is one line on stderr and status 2."""

from __future__ import annotations

import pytest

from companion.cli import main


@pytest.mark.parametrize(("argv", "words"), [
    (["run", "--rate", "-5"], "--rate"),
    (["run", "--rate", "300"], "microseconds"),       # 3333.3 µs: not a whole number
    (["run", "--duration", "0"], "--duration"),
    (["run", "--config", "/nonexistent/c.yaml"], "no such file"),
    (["run", "--scenario", "/nonexistent/s.yaml"], "no such file"),
    (["run", "--set", "controller.observer.epsilon=-1"], "controller.observer.epsilon"),
    (["run", "--set", "controller.nonsense=1"], "controller.nonsense"),
    (["run", "--set", "no-equals-sign"], "KEY=VALUE"),
    (["run", "--connect", "bogus"], "--connect: 'bogus': expected udpin:HOST:PORT"),
    (["run", "--connect", "serial:/dev/ttyUSB0"], "serial needs DEVICE:BAUD"),
])
def test_bad_input_exits_2_with_one_line(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and words in err and "Traceback" not in err


def test_bad_signing_key_and_scenario_files(tmp_path, capsys):
    key = tmp_path / "k.hex"
    key.write_text("not hex")
    key.chmod(0o600)
    assert main(["run", "--signing-key", str(key)]) == 2
    assert "--signing-key" in capsys.readouterr().err
    sc = tmp_path / "s.yaml"
    sc.write_text("duration: 5\nsegments:\n  - {at: 1, channel: roll, kind: step}\n")
    assert main(["run", "--scenario", str(sc)]) == 2
    assert "segments[0].to: missing key" in capsys.readouterr().err


def test_unwritable_log_is_a_usage_error(tmp_path, capsys):
    assert main(["run", "--log", str(tmp_path / "missing-dir" / "f.csv")]) == 2
    assert "--log" in capsys.readouterr().err


def test_demo_bad_config_exits_2(tmp_path, capsys):
    assert main(["demo", "--config", str(tmp_path / "none.yaml"), "--out-dir", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err
