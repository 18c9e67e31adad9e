"""`tello-fleet sweep` on real Dask: a LocalCluster by default, an existing `dask scheduler` / `dask worker` cluster
with --scheduler; one row per run in runs.parquet and runs.csv, a sweep run again skips its finished runs, Ctrl-C
keeps every finished row, and the report is redrawn from the rows alone."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import sweeping

from fleet import cli
from fleet.offline.sweep import study
from fleet.offline.sweep.store import CSV, PARQUET, Store, read_rows

pytestmark = pytest.mark.slow  # each test starts Dask clusters and sweeps in processes of their own (≈ 40 s in all)


def test_a_local_sweep_writes_one_row_per_run(local_sweep):
    assert f"20 runs, 0 already in {local_sweep.out}, 20 to run on {os.cpu_count()} local worker processes" in (
        local_sweep.stdout
    )
    rows = read_rows(local_sweep.out)
    assert len(rows) == len(local_sweep.rows) == 20
    grid = {(r["k_a"], r["t_eval"], r["seed"]) for r in rows}
    assert grid == {(k, t, s) for k in (20.0, 30.0) for t in (0.3, 0.5) for s in range(5)}
    for r in rows:
        assert r["scenario"] == "butterfly" and r["method"] == "grf" and r["robots"] == 50 and r["duration_s"] == 3.0
        assert 0 <= r["entering_rate_final"] <= 1 and 0 <= r["coverage_rate_final"] <= 1
        assert r["d_min"] > 0 and r["rms_jerk"] > 0 and r["collisions"] >= 0
        assert len(r["entering_rate_series"]) == 3 and r["series_dt_s"] == 1.0
        assert r["k_acc"] == 1.0 and r["k_ro"] == 8.0  # the rest of sim2-cal
    assert len({r["worker"] for r in rows}) <= os.cpu_count()
    table = pq.read_table(local_sweep.out / PARQUET)
    assert table.num_rows == 20 and (local_sweep.out / CSV).read_text().count("\n") == 21


def test_the_csv_holds_every_bit_and_a_cut_line_is_skipped(local_sweep, tmp_path):
    """The parquet unreadable (a client killed while it was moved into place cannot do this, but a disk can) and
    the CSV's last line cut short: the CSV's whole lines are the rows, to the last bit of every float."""
    want = read_rows(local_sweep.out)
    with Store(tmp_path) as store:
        for row in want:
            store.add(row)
    (tmp_path / PARQUET).write_bytes(b"PAR1 not a parquet file")
    with open(tmp_path / CSV, "a") as fh:
        fh.write(want[0]["run_id"][:-1] + "f,butterfly,grf")  # a line cut short
    got = read_rows(tmp_path)
    assert [json.dumps(r, sort_keys=True) for r in got] == [json.dumps(r, sort_keys=True) for r in want]
    with Store(tmp_path) as store:  # reopened: the parquet is written whole again from those rows
        assert len(store.rows) == 20
    assert pq.read_table(tmp_path / PARQUET).num_rows == 20


def test_a_sweep_run_again_skips_its_finished_runs(local_sweep, tmp_path):
    out = tmp_path / "resumed"
    shutil.copytree(local_sweep.out, out)
    before = {r["run_id"]: json.dumps(r, sort_keys=True) for r in read_rows(out)}
    more = [a if a != "5" else "6" for a in sweeping.SWEEP]  # one more seed a setting
    done = sweeping.cli([*more, "--out", str(out), "--workers", "1"])
    assert done.returncode == 0, done.stderr
    assert f"24 runs, 20 already in {out}, 4 to run" in done.stdout
    after = {r["run_id"]: json.dumps(r, sort_keys=True) for r in read_rows(out)}
    assert {k: after[k] for k in before} == before  # timings included: not run again
    assert sorted(json.loads(after[k])["seed"] for k in set(after) - set(before)) == [5, 5, 5, 5]
    again = sweeping.cli([*more, "--out", str(out)])
    assert again.returncode == 0 and f"24 runs, 24 already in {out}, 0 to run" in again.stdout


def test_a_cluster_of_dask_workers_gives_the_local_rows(local_sweep, tmp_path):
    with sweeping.loopback_cluster(tmp_path) as address:
        done = sweeping.cli([*sweeping.SWEEP, "--out", str(tmp_path / "cluster"), "--scheduler", address])
    assert done.returncode == 0, done.stderr
    assert f"20 to run on {address}" in done.stdout
    assert sweeping.rows(tmp_path / "cluster") == local_sweep.rows
    local_workers = {r["worker"] for r in read_rows(local_sweep.out)}
    assert not local_workers & {r["worker"] for r in read_rows(tmp_path / "cluster")}


def test_the_report_is_redrawn_from_the_rows_alone(local_sweep, tmp_path, capsys):
    out = tmp_path / "copy"
    shutil.copytree(local_sweep.out, out)
    report = (out / "report" / "report.md").read_text()
    shutil.rmtree(out / "report")
    assert cli.main(["sweep", "--report", str(out)]) == 0
    assert (out / "report" / "report.md").read_text() == report
    assert "20 runs, 4 settings (5 seeds each); axes: k_a, t_eval" in capsys.readouterr().out
    for name in (
        "param_k_a.png",
        "param_t_eval.png",
        "heatmap_k_a_t_eval.png",
        "pareto.png",
        "series_entering_rate.png",
    ):
        assert (out / "report" / name).stat().st_size > 10_000 and f"![{name}]({name})" in report
    rows = [r for r in read_rows(out) if r["k_a"] == 20.0 and r["t_eval"] == 0.3]  # t_eval's reference: 0.3
    entering, coverage = ([r[m] for r in rows] for m in ("entering_rate_final", "coverage_rate_final"))
    assert len(rows) == 5 and f"| 20 | {_cell(entering)} | {_cell(coverage)} |" in report
    (out / PARQUET).unlink()
    shutil.rmtree(out / "report")
    assert cli.main(["sweep", "--report", str(out)]) == 0
    assert (out / "report" / "report.md").read_text() == report  # from runs.csv alone
    rows = read_rows(out)
    top = max(
        {(r["k_a"], r["t_eval"]) for r in rows},
        key=lambda kt: np.mean([r["d_min"] for r in rows if (r["k_a"], r["t_eval"]) == kt]),
    )
    chosen = study.best(study.study(rows), "separation")
    assert chosen is not None and (chosen.rows[0]["k_a"], chosen.rows[0]["t_eval"]) == top


def _cell(values: list[float]) -> str:
    return f"{np.mean(values):.3g} ± {np.std(values):.2g}"


def test_ctrl_c_keeps_every_finished_row(tmp_path):
    out = tmp_path / "interrupted"
    args = [*sweeping.SWEEP[:5], "8", *sweeping.SWEEP[6:], "--out", str(out)]  # 32 runs
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", *args],
        cwd=sweeping.ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert sweeping.wait_rows(out / CSV, 4, proc) >= 4
        os.killpg(proc.pid, signal.SIGINT)  # as a terminal's Ctrl-C: the whole process group
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    kept = pq.read_table(out / PARQUET).to_pylist()  # the parquet alone, written whole on the way out
    assert 4 <= len(kept) < 32 and f"interrupted: {len(kept)} rows kept in {out}" in err
    assert {r["run_id"] for r in kept} == {r["run_id"] for r in read_rows(out)}
    again = sweeping.cli(args)
    assert again.returncode == 0 and f"32 runs, {len(kept)} already in {out}, {32 - len(kept)} to run" in again.stdout
    assert len(read_rows(out)) == 32 and not math.isnan(read_rows(out)[-1]["d_min"])
