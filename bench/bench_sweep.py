"""Benchmark of `tello-fleet sweep`'s throughput: --runs short 50-robot butterfly runs (one seed each) in one process
(a plain loop over the task, no Dask), on a LocalCluster of 1 worker process and of 2 (targets: 2 workers ≥ 1.8×
one process; Dask and the store cost ≤ 50 ms a run, i.e. (1 worker − the plain loop) / runs).

Every configuration is warmed first (numba's cache loaded in each worker: one run of another seed), and the
timed part is the sweep's own loop (`cluster.execute` into a fresh store), the cluster's start timed apart. With
--rounds R the three alternate R times (the machine's speed drifts) and medians are reported. Prints one JSON
object. Usage: python3 bench/bench_sweep.py [--runs N] [--duration S] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

from fleet.offline.sweep import cluster, grid, task
from fleet.offline.sweep.store import Store


def specs(runs: int, duration: float, first_seed: int = 0) -> list[grid.RunSpec]:
    plan = grid.Plan("butterfly", ("grf",), (None,), tuple(range(first_seed, first_seed + runs)), duration=duration)
    return grid.expand(plan, task.code_version())


def plain(todo: list[grid.RunSpec], warm: grid.RunSpec) -> dict[str, float]:
    """The runs one after another in this process: the floor a sweep's loop is measured against."""
    task.run(warm)
    start = time.perf_counter()
    inside = sum(task.run(spec)["task_s"] for spec in todo)
    return {"wall_s": time.perf_counter() - start, "task_s": inside}


def on_dask(todo: list[grid.RunSpec], warm: grid.RunSpec, workers: int) -> dict[str, float]:
    """The runs as a sweep runs them, on a LocalCluster of `workers` processes."""
    start = time.perf_counter()
    with cluster.connect(None, workers) as client, tempfile.TemporaryDirectory() as tmp:
        client.wait_for_workers(workers)  # type: ignore[attr-defined]
        client.run(task.run, warm)  # type: ignore[attr-defined]  # on every worker
        ready = time.perf_counter()
        with Store(Path(tmp)) as store:
            outcome = cluster.execute(client, todo, store, lambda: None)
            assert outcome.kept == len(todo) and not outcome.failed, outcome.failed
            inside = sum(r["task_s"] for r in store.rows)
        done = time.perf_counter()
    return {"wall_s": done - ready, "task_s": inside, "start_s": ready - start}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds a run")
    ap.add_argument("--rounds", type=int, default=1, help="alternations of the three configurations")
    args = ap.parse_args()
    todo = specs(args.runs, args.duration)
    warm = specs(1, args.duration, first_seed=10_000)[0]
    rounds: dict[str, list[dict[str, float]]] = {"plain": [], "dask_1": [], "dask_2": []}
    for _ in range(args.rounds):
        rounds["plain"].append(plain(todo, warm))
        rounds["dask_1"].append(on_dask(todo, warm, 1))
        rounds["dask_2"].append(on_dask(todo, warm, 2))
    med = {name: {k: statistics.median(r[k] for r in runs) for k in runs[0]} for name, runs in rounds.items()}
    n = args.runs
    out = {
        "load_average": list(os.getloadavg()),
        "runs": n,
        "duration_s": args.duration,
        "rounds": {name: [{k: round(v, 3) for k, v in r.items()} for r in runs] for name, runs in rounds.items()},
        "run_ms_plain": round(med["plain"]["wall_s"] / n * 1e3, 1),
        "speedup_2_workers_vs_one_process": round(med["plain"]["wall_s"] / med["dask_2"]["wall_s"], 2),
        "speedup_2_workers_vs_1_worker": round(med["dask_1"]["wall_s"] / med["dask_2"]["wall_s"], 2),
        "overhead_ms_per_run": round((med["dask_1"]["wall_s"] - med["plain"]["wall_s"]) / n * 1e3, 1),
        "overhead_ms_per_run_beyond_the_task": round((med["dask_1"]["wall_s"] - med["dask_1"]["task_s"]) / n * 1e3, 1),
        "cluster_start_s": {k: round(med[k]["start_s"], 2) for k in ("dask_1", "dask_2")},
        "targets": {"speedup_2_workers_vs_one_process": 1.8, "overhead_ms_per_run": 50},
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
