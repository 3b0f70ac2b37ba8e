"""`companion plot` and the demo's figures, one module (companion.plots): a real wall-clock flight log
without truth (tests/data/real_sitl), a lockstep flight with its truth, and a truth log of another
flight refused (issue 17 items 4, 5, 6, 16)."""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.config import load_config
from companion.log_metrics import judge_flight
from companion.plots import flight_series, measured_rate, truth_mismatch
from companion.runtime.flight_log import read_csv

DATA = Path(__file__).resolve().parent / "data" / "real_sitl"
ARDUPILOT_TAKEOFF = DATA / "arducopter_4.7dev_takeoff_a.csv.gz"   # preflight, takeoff, scenario (wall clock)
PX4_IDENTIFY = DATA / "px4_v1.16_sih_identify.csv.gz"              # preflight, identify (no scenario)
ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
GUARD = 600.0   # s: generous, the machine may be busy
SHORT = "duration: 3.0\nsegments:\n  - {at: 0.0, channel: altitude, kind: step, to: 1.0}\n" \
        "  - {at: 1.0, channel: roll, kind: step, to: 5.0}\n"


def companion(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                          timeout=GUARD, env=ENV)


def write_csv(path: Path, cols: dict[str, list]) -> Path:
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(list(cols))
        w.writerows(zip(*cols.values(), strict=True))
    return path


def demo_flight(d: Path, scenario: str, figures: bool = False) -> tuple[Path, Path]:
    """A short demo flight (motors, lockstep, separate processes): its flight and truth logs."""
    (d / "scenario.yaml").write_text(scenario, encoding="utf-8")
    proc = companion("demo", "--output", "motors", "--scenario", str(d / "scenario.yaml"), "--out-dir",
                     str(d / "out"), "--quiet", *(() if figures else ("--no-plots",)))
    assert proc.returncode == 0, proc.stderr
    return d / "out" / "flight_motors.csv", d / "out" / "truth_motors.csv"


@pytest.fixture(scope="module")
def lockstep_flight(tmp_path_factory):
    return demo_flight(tmp_path_factory.mktemp("plotflight"), SHORT, figures=True)   # with the demo's figures


@pytest.fixture(scope="module")
def other_flight(tmp_path_factory):
    """Another flight: the same takeoff, the roll step the other way (−5° at 1 s)."""
    return demo_flight(tmp_path_factory.mktemp("otherflight"), SHORT.replace("to: 5.0", "to: -5.0"))


def test_measured_rate_is_the_slope_of_uneven_noisy_samples():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.0005, 0.009, 4000))   # wall-clock gaps, some nearly zero
    fresh = rng.random(t.size) > 0.2
    noise = rng.normal(0.0, 0.001, t.size)
    values = 0.3 * t + noise
    rate, window = measured_rate(t, values, fresh, t)
    assert window == pytest.approx(0.1)
    inner = (t > t[0] + 0.1) & (t < t[-1] - 0.1)
    assert np.nanmax(np.abs(rate[inner] - 0.3)) < 0.1            # 0.3 rad/s within a readable band
    assert np.nanmax(np.abs(np.gradient(values, t))) > 3.0        # what a finite difference makes of it
    # a value resent by fresh rows is one sample: a stepwise stream widens the window instead of
    # reading zero between its steps and spikes at them
    held = np.floor(t / 0.1) * 0.1 * 0.3
    rate, window = measured_rate(t, held, np.ones(t.size, dtype=bool), t)
    assert window >= 0.29
    assert np.nanmax(np.abs(rate[inner] - 0.3)) < 0.05


def test_a_real_wall_clock_log_without_truth_shows_what_the_log_knows():
    flight = read_csv(ARDUPILOT_TAKEOFF)
    controller = load_config().controller
    s = flight_series(flight, None, controller)
    first_armed = next(i for i, p in enumerate(flight["phase"]) if p != "preflight")
    assert s["t0"] == flight["t"][first_armed] and s["t"][0] == 0.0    # time from arming, not the preflight
    assert not s["has_truth"] and not s["has_estimate"]                # this log has no est_* columns
    # the measured rate is readable (a finite difference of these samples reaches 30 000 deg/s)
    assert np.degrees(np.nanmax(np.abs(s["meas_rate_roll"]))) < 60.0
    # the traces show the figures of the printed table (the flight-log judge's)
    judged = judge_flight(flight, controller)
    assert s["judged"] is not None and s["judged"].max_deviation == judged.max_deviation
    assert s["max_dev_z"] == pytest.approx(judged.max_deviation_whole["z"])
    assert judged.max_deviation["z"] > 1.5   # ArduCopter's late liftoff (DESIGN §5): the 1.82 m takeoff
    # a log without a scenario (the identification phase): its phase shaded and named, no reference
    ident = flight_series(read_csv(PX4_IDENTIFY), None, controller)
    assert [p[0] for p in ident["phases"]] == ["identify"] and ident["phases"][0][1] == 0.0
    assert np.isnan(ident["ref_roll"]).all() and ident["judged"] is None


def test_figures_without_truth_say_what_each_panel_shows():
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from companion.plots import flight_figures

    s = flight_series(read_csv(ARDUPILOT_TAKEOFF), None, load_config().controller)
    figures = dict(flight_figures(s, "real"))
    roll = figures["fig3_roll_real.png"]
    assert [ax.get_ylabel() for ax in roll.axes] == ["roll (deg)", "roll rate (deg/s)", "roll error (deg)"]
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in roll.axes]
    assert "true" not in legends[0] and "measured (as received, noisy)" in legends[0]
    assert any("not the truth" in text for text in legends[1])
    assert legends[2][0].startswith("measured − reference model (whole scenario, max")
    assert roll.axes[-1].get_xlabel() == "time since arming (s)"
    assert roll.axes[0].get_xlim()[0] == 0.0
    for fig in figures.values():
        plt.close(fig)


def test_plot_of_a_real_gzip_log_prints_the_log_judged_table(tmp_path):
    proc = companion("plot", str(ARDUPILOT_TAKEOFF), "--out-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "from the log alone" in proc.stdout
    takeoff = next(line for line in proc.stdout.splitlines() if line.startswith("takeoff step (m)"))
    # judged from liftoff (2.6 s after arming: ArduCopter's delay and spool-up), as companion.log_metrics
    # judges it; from arming it was the 1.818 m
    assert float(takeoff.split()[-1]) == pytest.approx(1.710, abs=0.001)
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    if names:   # with matplotlib (the plot extra)
        assert names == [f"fig{n}_{c}_arducopter_4.7dev_takeoff_a.png"
                         for n, c in ((3, "roll"), (4, "pitch"), (5, "yaw"), (6, "altitude"))]


def test_plot_with_truth_draws_the_demos_figures(lockstep_flight, tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.pyplot as plt

    from companion.plots import flight_figures

    flight_log, truth_log = lockstep_flight
    flight, truth = read_csv(flight_log), read_csv(truth_log)
    assert truth_mismatch(flight, truth) is None
    s = flight_series(flight, truth, load_config().controller)
    figures = dict(flight_figures(s, "motors"))
    roll = figures["fig3_roll_motors.png"]
    assert len(roll.axes) == 4
    legends = [[t.get_text() for t in ax.get_legend().get_texts()] for ax in roll.axes]
    assert {"true", "measured (as received, noisy)", "command", "reference model", "touchdown", "disarmed",
            "AUTO.LAND (the vehicle's own controller)"} <= set(legends[0])
    assert any(text.startswith("estimate − true, RMS") for text in legends[2])
    assert any(text.startswith("true − reference model, max") and "RMS" in text for text in legends[3])
    top = roll.axes[0]
    lines = {line.get_label(): line for line in top.get_lines()}
    # the measured samples are drawn over the truth, and the command does not look like the disarm mark
    assert lines["measured (as received, noisy)"].get_zorder() > lines["true"].get_zorder()
    assert lines["command"].get_linestyle() != lines["disarmed"].get_linestyle()
    # every legend swatch is visible, thin noise traces included
    for ax in roll.axes:
        for handle in ax.get_legend().legend_handles:
            if hasattr(handle, "get_linewidth") and handle.get_linestyle() not in ("None", ""):
                assert handle.get_linewidth() >= 1.5 and handle.get_alpha() in (None, 1.0)
    # the whole flight, to the disarm
    assert top.get_xlim()[1] >= s["t_disarm"] > s["t_touchdown"] > s["t_land"]
    for fig in figures.values():
        plt.close(fig)
    proc = companion("plot", str(flight_log), "--truth", str(truth_log), "--out-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "truth-based" in proc.stdout and "max |true-ref|" in proc.stdout
    assert len(list(tmp_path.glob("fig*_flight_motors.png"))) == 4
    # one module draws both: the demo's own figures and companion plot's of its logs are the same files
    proc = companion("plot", str(flight_log), "--truth", str(truth_log), "--label", "motors", "--out-dir",
                     str(tmp_path / "same"))
    assert proc.returncode == 0, proc.stderr
    demo_figures = sorted(flight_log.parent.glob("fig*_motors.png"))
    assert [p.name for p in demo_figures] == sorted(p.name for p in (tmp_path / "same").glob("*.png"))
    assert len(demo_figures) == 4
    for demo_png in demo_figures:
        assert demo_png.read_bytes() == (tmp_path / "same" / demo_png.name).read_bytes(), demo_png.name


def test_a_truth_log_of_another_flight_is_refused_in_one_line(lockstep_flight, other_flight, tmp_path):
    flight_log, truth_log = lockstep_flight
    truth = read_csv(truth_log)
    later = dict(truth, t=[t + 30.0 for t in truth["t"]])   # another flight's clock
    turned = dict(truth, yaw=[math.remainder(y + 0.6, 2 * math.pi) for y in truth["yaw"]])  # another heading
    for name, cols, words in (("later", later, "do not cover the flight's"),
                              ("turned", turned, "measured yaw differs from it"),
                              # a real flight's truth: the same clock, takeoff and first samples, for 2 s
                              # of its 3 s scenario a roll of −5° where this one flew +5°
                              ("other", None, "measured roll differs from it")):
        path = other_flight[1] if cols is None else write_csv(tmp_path / f"{name}.csv", cols)
        proc = companion("plot", str(flight_log), "--truth", str(path), "--out-dir", str(tmp_path / name))
        assert proc.returncode == 2, proc.stdout + proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"companion plot: error: {path}: --truth: not the truth log")
        assert words in lines[0]
        assert not (tmp_path / name).exists()   # refused before anything is written


def test_plot_without_truth_of_a_companion_log_prints_the_runs_own_figures(lockstep_flight, tmp_path):
    """The table `companion run` printed at exit, recomputed from the log: the same to the last digit,
    and the error panel's legend gives those figures too (the companion's own reference, as flown)."""
    import json

    from companion.runtime.summary import deviation_lines, deviations_from_log

    flight_log, _ = lockstep_flight
    summary = json.loads(flight_log.with_suffix(".summary.json").read_text(encoding="utf-8"))
    flight = read_csv(flight_log)
    assert deviations_from_log(flight) == summary["channels"]
    proc = companion("plot", str(flight_log), "--out-dir", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    start = lines.index(next(line for line in lines if line.startswith("as companion run's summary")))
    in_run_order = {ch: summary["channels"][ch] for ch in ("roll", "pitch", "yaw", "z")}   # (the JSON sorts keys)
    assert lines[start + 1:start + 6] == deviation_lines(in_run_order)
    assert any(line.startswith("from the log alone") for line in lines[start + 6:])   # and the judge's table
    s = flight_series(flight, None, load_config().controller)
    assert s["ref_source"] == "companion"
    assert s["max_dev_roll"] == summary["channels"]["roll"]["max_meas_deviation"]
    assert s["rms_dev_z"] == pytest.approx(summary["channels"]["z"]["rms_meas_deviation"], rel=1e-12)
