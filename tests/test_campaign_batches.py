"""The campaign's batches, Ctrl-C and figures (issue 17 items 13 and 15): one task per flight, part
files per batch of finished flights, every finished flight kept on Ctrl-C, histograms and the
Spearman ranking's caveat."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("dask.distributed", reason="the campaign extra (the test extra carries it)")

from companion.evaluation.campaign_report import chance_rho, sensitivity_caveat
from companion.evaluation.campaign_spec import default_spec_path
from companion.evaluation.campaign_store import default_batch_size, finished_batches, read_rows

SHORT_YAML = """duration: 6.0
segments:
  - {at: 0.0, channel: altitude, kind: step, to: 2.0}
  - {at: 2.0, channel: roll, kind: step, to: 10.0}
  - {at: 4.0, channel: roll, kind: step, to: 0.0}
"""
ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
GUARD = 900.0   # s: a busy machine flies slowly


def spec_file(tmp_path, batch: str = "auto"):
    (tmp_path / "short.yaml").write_text(SHORT_YAML, encoding="utf-8")
    spec = default_spec_path().read_text(encoding="utf-8")
    assert "batch_size: auto" in spec and "scenario: null" in spec
    spec = spec.replace("batch_size: auto", f"batch_size: {batch}").replace("scenario: null", "scenario: short.yaml")
    (tmp_path / "spec.yaml").write_text(spec, encoding="utf-8")
    return tmp_path / "spec.yaml"


def test_the_default_batch_gives_every_worker_part_files_of_its_own():
    for flights, workers in ((1, 2), (8, 2), (20, 2), (1000, 2), (1000, 16), (3, 64)):
        b = default_batch_size(flights, workers)
        assert 1 <= b <= 25
        parts = -(-flights // b)
        assert parts >= min(flights, 2 * workers) or b == 25   # a killed campaign loses little
    assert default_batch_size(8, 2) == 1   # issue 17: 8 flights were one task of 10 on one of 2 workers


def test_the_ranking_says_when_too_few_flights_make_it_meaningless():
    assert "too few" in sensitivity_caveat(8)
    assert chance_rho(100) == pytest.approx(0.197, abs=0.001)
    assert "too few" not in sensitivity_caveat(100) and "0.20" in sensitivity_caveat(100)


def test_histograms_count_flights_on_integer_ticks(tmp_path):
    pytest.importorskip("matplotlib")
    import matplotlib.image

    from companion.evaluation.plots import histogram_bins, histograms

    assert histogram_bins(8) == 3 and histogram_bins(1000) == 32 and histogram_bins(10**6) == 40
    import matplotlib.pyplot as plt

    captured = {}
    real_savefig = plt.Figure.savefig

    def keep(fig, *args, **kwargs):
        captured["fig"] = fig
        return real_savefig(fig, *args, **kwargs)

    plt.Figure.savefig = keep
    try:
        histograms({"a": np.linspace(0.0, 1.0, 8), "b": np.arange(8.0)}, {"a": "metric a"}, tmp_path / "h.png")
    finally:
        plt.Figure.savefig = real_savefig
    assert matplotlib.image.imread(tmp_path / "h.png").shape[0] > 100
    ax = captured["fig"].axes[0]
    assert ax.get_ylabel() == "flights" and ax.get_title() == "metric a"
    assert len(ax.patches) == 3
    ticks = [t for t in ax.get_yticks() if ax.get_ylim()[0] <= t <= ax.get_ylim()[1]]
    assert ticks and all(float(t).is_integer() for t in ticks)


def test_flights_are_tasks_and_the_summary_names_the_workers_that_flew(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "companion.cli", "campaign", "--flights", "4", "--spec",
                           str(spec_file(tmp_path)), "--out-dir", str(out), "--jobs", "2", "--no-plots"],
                          capture_output=True, text=True, timeout=GUARD, env=ENV)
    assert proc.returncode == 0, proc.stderr
    assert "one task per flight, a part file per 1 finished flights" in proc.stdout
    assert "flights/min on 2 workers" in proc.stdout   # both flew (4 flights, 2 workers)
    assert finished_batches(out) == {0, 1, 2, 3}
    assert [r["flight_id"] for r in read_rows(out)] == [0, 1, 2, 3]
    assert "caveat: 4 flights are too few" in proc.stdout


def test_ctrl_c_keeps_every_flight_that_finished_and_resume_flies_the_rest(tmp_path):
    out = tmp_path / "out"
    spec = spec_file(tmp_path, batch="10")   # one part file would hold them all: Ctrl-C must write a short one
    cmd = [sys.executable, "-m", "companion.cli", "campaign", "--flights", "6", "--spec", str(spec), "--out-dir",
           str(out), "--jobs", "1", "--no-plots"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV,
                            start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    reader.start()
    deadline = time.monotonic() + GUARD
    while not any(" 1/6 flights" in line or " 2/6 flights" in line for line in lines):
        assert proc.poll() is None, "".join(lines)
        assert time.monotonic() < deadline, "no flight finished"
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)   # Ctrl-C at a terminal: the whole process group
    stdout = proc.stdout.read()   # stderr is the reader's alone: communicate() would race it for the lines
    proc.wait(timeout=GUARD)
    reader.join(timeout=10)
    err = "".join(lines)
    assert proc.returncode == 130, stdout + err
    kept = read_rows(out)
    assert 1 <= len(kept) < 6
    assert f"interrupted; {len(kept)} of 6 flights kept" in err, err
    resumed = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=GUARD, env=ENV)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{len(kept)} already flown" in resumed.stdout
    assert [r["flight_id"] for r in read_rows(out)] == list(range(6))
