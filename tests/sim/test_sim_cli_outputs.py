"""`tello-fleet sim` and `compare` write what they promise: summary keys, one CSV row per step, plots, a valid .rrd."""

from __future__ import annotations

import csv
import json
import os
import subprocess

import pytest
import rerun_cli

from fleet.cli import main

SUMMARY_KEYS = {
    "scenario",
    "method",
    "seed",
    "robots",
    "duration_s",
    "collisions",
    "d_min",
    "obstacle_d_min",
    "order_final",
    "entering_rate_final",
    "coverage_rate_final",
    "mean_abs_du",
    "wall_s",
    "realtime_factor",
}
RERUN = os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")


def test_sim_writes_summary_csv_plots_and_verified_recording(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["sim", "butterfly", "--robots", "12", "--duration", "4", "--seed", "2", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= summary.keys()
    assert (summary["scenario"], summary["method"], summary["seed"], summary["robots"]) == ("butterfly", "grf", 2, 12)
    assert summary["obstacle_d_min"] is None and 0.0 <= summary["coverage_rate_final"] <= 1.0
    rows = list(csv.DictReader(open(out / "metrics.csv")))
    assert len(rows) == 80  # 4 s at 20 Hz
    assert float(rows[-1]["t"]) == 4.0
    for png in ("trajectories.png", "order.png", "distance.png", "region_energy.png"):
        assert (out / png).stat().st_size > 10_000, png
    verify = subprocess.run([RERUN, "rrd", "verify", str(out / "run.rrd")], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    assert "collisions" in capsys.readouterr().out


def test_passage_summary_has_obstacle_distance(tmp_path):
    out = tmp_path / "p"
    assert main(["sim", "passage", "--duration", "3", "--method", "vasarhelyi", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["method"] == "vasarhelyi" and summary["obstacle_d_min"] > 0
    assert summary["coverage_rate_final"] is None
    assert (out / "obstacle_distance.png").exists()


@pytest.mark.slow
def test_compare_writes_side_by_side_table(tmp_path):
    out = tmp_path / "cmp"
    assert main(["compare", "passage", "--seeds", "2", "--duration", "3", "--out", str(out)]) == 0
    table = (out / "table.md").read_text()
    assert "| metric | grf | olfati-saber | vasarhelyi |" in table
    assert "±" in table
    rows = {r["metric"]: r for r in csv.DictReader(open(out / "table.csv"))}
    assert {"collisions", "d_min", "order_final", "mean_abs_du"} <= rows.keys()
    assert len(list((out / "runs").iterdir())) == 6
    assert (out / "compare_order.png").exists()
