"""`companion demo`: inputs checked before anything starts, Ctrl-C, the simulator failing at start, figures.

The demo and the simulator run as separate OS processes (the demo starts the simulator itself), over
UDP on loopback, in lockstep. Short scenarios keep the flights to a few seconds of wall time.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from companion.config import load_config, read_config_tree
from companion.metrics import compute_metrics, metrics_table
from companion.runtime.flight_log import read_csv

pytestmark = pytest.mark.e2e

ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
GUARD = 180.0   # s: a hung demo fails the test instead of the CI job
SHORT = "duration: 3.0\nsegments:\n  - {at: 0.0, channel: altitude, kind: step, to: 1.0}\n" \
        "  - {at: 1.0, channel: roll, kind: step, to: 5.0}\n"


def demo(*args: str, **kwargs) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", "demo", *args], env=ENV, capture_output=True,
                          text=True, timeout=GUARD, **kwargs)


def edited_config(tmp_path: Path, section: str, key: str, value) -> Path:
    tree = read_config_tree()
    tree[section][key] = value
    path = tmp_path / f"bad_{section}.yaml"
    path.write_text(yaml.safe_dump(tree), encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def short_demo(tmp_path_factory):
    """One short demo flight (motors) with plots: (completed process, output folder)."""
    directory = tmp_path_factory.mktemp("demo")
    scenario = directory / "short.yaml"
    scenario.write_text(SHORT, encoding="utf-8")
    out = directory / "out"
    return demo("--output", "motors", "--scenario", str(scenario), "--out-dir", str(out), "--quiet"), out


def test_a_bad_sim_section_is_one_line_and_exit_2_before_anything_starts(tmp_path):
    bad = edited_config(tmp_path, "sim", "physics_rate_hz", -3)
    out = tmp_path / "out"
    proc = demo("--config", str(bad), "--out-dir", str(out))
    assert proc.returncode == 2
    assert proc.stderr.strip() == f"companion demo: error: {bad}: sim.physics_rate_hz: must be positive, got -3.0"
    assert not out.exists()   # nothing was created, no simulator was started


def test_a_loop_rate_the_simulator_refuses_is_exit_2_up_front(tmp_path):
    bad = edited_config(tmp_path, "controller", "loop_rate_hz", 400.0)
    proc = demo("--config", str(bad), "--out-dir", str(tmp_path / "out"))
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert "\n" not in err and "controller.loop_rate_hz: 400 Hz is a period of 2500 microseconds" in err


def test_a_simulator_that_exits_at_start_is_shown_at_once(tmp_path):
    # a check only the simulator makes: its own ATTITUDE stream default at a period it cannot tick
    bad = edited_config(tmp_path, "autopilot", "stream_rates", {**read_config_tree()["autopilot"]["stream_rates"],
                                                                "attitude": 400.0})
    proc = demo("--config", str(bad), "--out-dir", str(tmp_path / "out"), "--no-plots")
    assert proc.returncode == 2, proc.stderr
    assert ("sim-bridge exited during start-up (status 2): sim-bridge: error: "
            f"{bad}: autopilot.stream_rates.attitude") in proc.stderr
    # abandoned at once: not after the heartbeat timeout (the old 2 x 10 s and "no vehicle heartbeat")
    assert "no vehicle heartbeat" not in proc.stderr and "interrupted" not in proc.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert list(summary["outputs"]) == ["motors"]   # the rates flight was not attempted


def test_ctrl_c_lands_the_flight_in_progress_and_flies_no_other(tmp_path):
    out = tmp_path / "out"
    # its own process group, as a shell gives a foreground job: Ctrl-C is SIGINT to the whole group
    proc = subprocess.Popen([sys.executable, "-m", "companion.cli", "demo", "--out-dir", str(out), "--no-plots"],
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    log = out / "flight_motors.csv"
    try:
        give_up = time.monotonic() + GUARD
        while time.monotonic() < give_up:
            assert proc.poll() is None, proc.communicate()
            if log.exists() and log.read_text().count(",scenario,") > 250 * 3:   # 3 s into the scenario
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=GUARD)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, stderr
    assert "interrupted; not flown: rates" in stderr
    assert not (out / "flight_rates.csv").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and list(summary["outputs"]) == ["motors"]
    assert summary["outputs"]["motors"]["exit_code"] == 130
    truth = read_csv(out / "truth_motors.csv")
    # landed as `companion run` lands: the vehicle's AUTO.LAND, down and disarmed, the simulator stopped cleanly
    assert truth["mode"][-1] == "AUTO.LAND" and truth["armed"][-1] == 0.0 and truth["z"][-1] > -0.1
    assert summary["outputs"]["motors"]["sim_exit_code"] == 0
    assert "Traceback" not in stderr and "plots" not in stdout


def test_the_short_demo_flies_and_prints_one_unit_per_quantity(short_demo):
    proc, out = short_demo
    assert proc.returncode == 0, proc.stderr
    assert "deg/s" in proc.stdout and "rad/s" not in proc.stdout
    assert f"demo: logs, summary.json and plots in {out}/" in proc.stdout
    names = json.loads((out / "summary.json").read_text())["outputs"]["motors"]["plots"]
    assert names == ["fig3_roll_motors.png", "fig4_pitch_motors.png", "fig5_yaw_motors.png",
                     "fig6_altitude_motors.png"]
    for name in names:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_no_plots_says_no_plots(tmp_path):
    scenario = tmp_path / "short.yaml"
    scenario.write_text(SHORT, encoding="utf-8")
    proc = demo("--output", "rates", "--scenario", str(scenario), "--out-dir", str(tmp_path / "o"), "--no-plots",
                "--quiet")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.rstrip().endswith(f"demo: logs, summary.json in {tmp_path / 'o'}/")
    assert not list((tmp_path / "o").glob("*.png"))


def test_figure_series_cover_the_landing_and_match_the_metrics(short_demo):
    from companion.plots import flight_series

    _proc, out = short_demo
    flight, truth = read_csv(out / "flight_motors.csv"), read_csv(out / "truth_motors.csv")
    cfg = load_config()
    s = flight_series(flight, truth, cfg.controller)
    m = compute_metrics(flight, truth, cfg.controller)
    # time from arming: the 3 s scenario starts at liftoff (after the spool-up), the landing right after it
    first_row = s["t"][np.flatnonzero(s["scenario"])[0]]
    assert s["t"][0] == 0.0 and first_row > 1.0 and s["t_land"] == pytest.approx(first_row + 3.0, abs=0.01)
    assert s["t_land"] < s["t_touchdown"] < s["t_disarm"] <= s["truth_t"][-1]   # the landing is in the figures
    assert not s["scenario"][-1] and np.isnan(s["ref_roll"][-1])   # no reference model while the vehicle lands
    for ch in ("roll", "z"):
        assert s[f"rms_rate_error_{ch}"] == m.channels[ch]["rms_rate_estimate_error"]
        n = m.rows
        assert np.array_equal(np.asarray(s[f"ref_{ch}"])[s["scenario"]][:n], m.series[f"ref_{ch}"])
    # the measured signal is the noisy one the observer was given, not the truth
    noise = np.asarray(s["meas_roll"]) - np.asarray(s["true_roll"])
    assert 0.0002 < float(np.std(noise)) < 0.005   # σ 0.001 rad by default


def test_figures_say_what_each_panel_shows_in_one_unit_per_quantity(short_demo):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from companion.plots import flight_figures, flight_series

    _proc, out = short_demo
    s = flight_series(read_csv(out / "flight_motors.csv"), read_csv(out / "truth_motors.csv"), load_config().controller)
    figures = dict(flight_figures(s, "motors"))
    roll = figures["fig3_roll_motors.png"]
    labels = [ax.get_ylabel() for ax in roll.axes]
    assert labels == ["roll (deg)", "roll rate (deg/s)", "roll rate estimate error (deg/s)", "roll error (deg)"]
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in roll.axes]
    assert "measured (as received, noisy)" in legends[0] and "AUTO.LAND (the vehicle's own controller)" in legends[0]
    assert "touchdown" in legends[0] and "disarmed" in legends[0]
    assert any(text.startswith("estimate − true, RMS") and text.endswith("deg/s") for text in legends[2])
    assert {"HGO estimate − true", "measured − true (sensor noise)"} <= set(legends[3])
    assert any(text.startswith("true − reference model, max") and "RMS" in text for text in legends[3])
    altitude = figures["fig6_altitude_motors.png"]
    assert [ax.get_ylabel() for ax in altitude.axes] == ["altitude up (m)", "climb rate (m/s)",
                                                         "climb rate estimate error (m/s)", "altitude up error (m)"]
    # without a truth log (a real vehicle's flight log): no truth, and errors against the measurement
    bare = dict(flight_figures(flight_series(read_csv(out / "flight_motors.csv"), None, load_config().controller),
                               "real"))
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in bare["fig3_roll_real.png"].axes]
    assert len(legends) == 3 and any(text.startswith("measured − reference model") for text in legends[2])
    for fig in (*figures.values(), *bare.values()):
        plt.close(fig)


def test_metrics_table_uses_degrees_per_second_for_angle_rates(short_demo):
    _proc, out = short_demo
    m = compute_metrics(read_csv(out / "flight_motors.csv"), read_csv(out / "truth_motors.csv"),
                        load_config().controller)
    lines = metrics_table(m).splitlines()
    assert lines[1].split()[0] == "roll" and lines[1].endswith("deg/s") and lines[4].endswith("m/s")


def test_demo_help_says_it_takes_a_scenario(capsys):
    from companion.cli import main

    with pytest.raises(SystemExit):
        main(["demo", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "fly a scenario (the bundled one by default)" in text and "--scenario FILE" in text


def test_the_demo_folder_is_not_committed_by_accident():
    root = Path(__file__).resolve().parent.parent
    if shutil.which("git") is None or not (root / ".git").exists():
        pytest.skip("not a git checkout")
    proc = subprocess.run(["git", "-C", str(root), "check-ignore", "-q", "demo_out/summary.json"], timeout=30)
    assert proc.returncode == 0   # .gitignore has demo_out/
