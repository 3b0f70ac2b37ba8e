"""`companion campaign` on a LocalCluster (a few flights of a short scenario), resume and replay, the
replay flown over MAVLink as separate processes, and `companion plot` on that logged flight."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("dask.distributed", reason="the campaign extra (the test extra carries it)")

from companion.evaluation.campaign_spec import default_spec_path, draw, load_spec
from companion.evaluation.campaign_store import finished_batches, read_rows
from companion.testing import free_udp_port

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from flight_pair import fly_pair  # the simulator, the companion to its exit, the simulator stopped

SHORT_YAML = """duration: 6.0
segments:
  - {at: 0.0, channel: altitude, kind: step, to: 2.0}
  - {at: 2.0, channel: roll, kind: step, to: 10.0}
  - {at: 4.0, channel: roll, kind: step, to: 0.0}
"""
ENV = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
GUARD = 300.0


def companion(*args: str, timeout: float = GUARD) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "companion.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """A 4-flight campaign of the default spec's draws (batches of 2) on a 2-worker LocalCluster."""
    d = tmp_path_factory.mktemp("campaign")
    (d / "short.yaml").write_text(SHORT_YAML, encoding="utf-8")
    spec = default_spec_path().read_text(encoding="utf-8")
    spec = spec.replace("batch_size: auto", "batch_size: 2").replace("scenario: null", "scenario: short.yaml")
    (d / "spec.yaml").write_text(spec, encoding="utf-8")
    out = d / "out"
    proc = companion("campaign", "--flights", "4", "--spec", str(d / "spec.yaml"), "--out-dir", str(out),
                     "--jobs", "2")
    return d, out, proc


def test_small_campaign_on_a_local_cluster(campaign):
    d, out, proc = campaign
    assert proc.returncode == 0, proc.stderr
    assert "2 Dask workers on a LocalCluster" in proc.stdout
    assert finished_batches(out) == {0, 1}
    rows = read_rows(out)
    assert [r["flight_id"] for r in rows] == [0, 1, 2, 3]
    spec = load_spec(d / "spec.yaml")
    for r in rows:  # every row holds its seed and every drawn value
        drawn = draw(spec, r["flight_id"])
        assert r["sim_seed"] == int(drawn["sim_seed"])
        assert all(r[k] == v for k, v in drawn.items() if k != "sim_seed")
        assert r["outcome"] == "landed"
    report = (out / "report.md").read_text()
    assert "Success rate" in report and "Spearman" in report and "--replay" in report
    assert (out / "campaign_histograms.png").exists() and (out / "campaign_sensitivity.png").exists()
    worst = out / "replay" / f"flight_{rows[0]['flight_id']}"
    assert any((out / "replay").iterdir()) and (next((out / "replay").iterdir()) / "sim.yaml").exists()
    assert worst.parent.exists()


def test_resume_flies_exactly_the_missing_batches_with_the_same_rows(campaign, tmp_path):
    _, out, proc = campaign
    assert proc.returncode == 0, proc.stderr
    clean = read_rows(out)
    cut = tmp_path / "cut"
    shutil.copytree(out, cut)
    (cut / "flights" / "part-00001.parquet").unlink()
    (cut / "flights" / "part-00001.parquet.tmp").write_bytes(b"half a file")  # as a killed run leaves it
    again = companion("campaign", "--out-dir", str(cut))
    assert again.returncode == 2 and "--resume" in again.stderr
    resumed = companion("campaign", "--out-dir", str(cut), "--resume", "--jobs", "1")
    assert resumed.returncode == 0, resumed.stderr
    assert "2 already flown" in resumed.stdout
    assert read_rows(cut) == clean  # the re-flown batch has the same rows, bit for bit
    assert not list((cut / "flights").glob("*.tmp"))


def test_replay_in_process_and_over_mavlink_then_plot(campaign, tmp_path):
    _, out, proc = campaign
    assert proc.returncode == 0, proc.stderr
    replay = companion("campaign", "--out-dir", str(out), "--replay", "2")
    assert replay.returncode == 0, replay.stderr
    assert "the same numbers as the campaign's row" in replay.stdout
    folder = out / "replay" / "flight_2"
    cmds = (folder / "commands.sh").read_text().splitlines()
    sim_cmd = next(c for c in cmds if c.startswith("sim-bridge")).removesuffix(" &").split()
    run_cmd = next(c for c in cmds if c.startswith("companion run")).split()
    port = str(free_udp_port())
    sim_cmd = [sys.executable, "-m", "sim_bridge.cli", *(a.replace("14540", port) for a in sim_cmd[1:])]
    run_cmd = [sys.executable, "-m", "companion.cli", *(a.replace("14540", port) for a in run_cmd[1:]), "--quiet"]
    flown, _sim_err, _wall = fly_pair(sim_cmd, run_cmd, GUARD)
    assert flown.returncode == 0, flown.stderr
    check = companion("campaign", "--out-dir", str(out), "--replay", "2", "--mavlink-logs", str(folder / "flight.csv"),
                      str(folder / "truth.csv"))
    assert check.returncode == 0, check.stdout + check.stderr
    assert "over MAVLink the same within the tolerance" in check.stdout
    # companion plot on that logged flight: truth-based, and from the log alone
    figs = tmp_path / "figs"
    plotted = companion("plot", str(folder / "flight.csv"), "--truth", str(folder / "truth.csv"),
                        "--out-dir", str(figs))
    assert plotted.returncode == 0, plotted.stderr
    names = sorted(p.name for p in figs.iterdir())
    assert names == ["fig3_roll_flight.png", "fig4_pitch_flight.png", "fig5_yaw_flight.png",
                     "fig6_altitude_flight.png"]
    assert all((figs / n).stat().st_size > 10_000 for n in names)
    alone = companion("plot", str(folder / "flight.csv"), "--out-dir", str(tmp_path / "alone"), "--label", "log")
    assert alone.returncode == 0, alone.stderr
    assert len(list((tmp_path / "alone").glob("fig*_log.png"))) == 4


def test_plot_errors_are_one_line(tmp_path):
    missing = companion("plot", str(tmp_path / "nope.csv"))
    assert missing.returncode == 2
    assert missing.stderr.strip().splitlines() == [f"companion plot: error: {tmp_path / 'nope.csv'}: LOG: no such file"]
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n", encoding="utf-8")
    wrong = companion("plot", str(bad))
    assert wrong.returncode == 2 and "not a flight log (no column 't')" in wrong.stderr


def test_campaign_spec_errors_name_the_key(tmp_path):
    spec = default_spec_path().read_text(encoding="utf-8").replace("mass_scale:", "colour_scale:")
    (tmp_path / "spec.yaml").write_text(spec, encoding="utf-8")
    proc = companion("campaign", "--spec", str(tmp_path / "spec.yaml"), "--out-dir", str(tmp_path / "o"))
    assert proc.returncode == 2
    assert proc.stderr.startswith(f"companion campaign: error: {tmp_path / 'spec.yaml'}: parameters.colour_scale: "
                                  "unknown parameter")
