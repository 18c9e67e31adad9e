"""Benchmark of the batch simulator: the 50-robot butterfly (issue target ≥ 100× real time) and a sweep over
N = 50, 200, 1000 (targets: ≥ 1× real time at N = 1000, cost per robot-step within 2× of N = 50).

Real-time factor = simulated seconds / wall seconds of the simulation loop (planning + 200 Hz physics at a
20 Hz control rate); the metrics computed afterwards for the report are timed separately.
Each configuration runs --repeats times (the machine is shared): wall time and real-time factor are medians,
realtime_factor_runs lists every run. Prints one JSON object.
Usage: python3 bench/bench_batch.py [--duration S] [--sweep-duration S] [--repeats N]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from sim_backend import batch, methods, report, scenarios


def run_one(name: str, robots: int, duration: float, repeats: int, seed: int = 0) -> dict[str, object]:
    """`repeats` runs of one scenario (the machine is shared): medians, and every run's real-time factor."""
    walls, plans = [], []
    for _ in range(repeats):
        scenario = scenarios.build(name, robots=robots, seed=seed, duration=duration)
        method = methods.make_method("grf", f"{scenario.grf_preset}-cal")
        trace = batch.run(scenario, method)
        walls.append(trace.wall_s)
        plans.append(float(np.median(trace.plan_s)))
    t0 = time.perf_counter()
    report.step_table(scenario, trace, method.k)
    metrics_s = time.perf_counter() - t0
    steps = len(trace.t)
    wall = float(np.median(walls))
    return {
        "robots": robots,
        "sim_s": duration,
        "wall_s": round(wall, 3),
        "realtime_factor": round(duration / wall, 2),
        "realtime_factor_runs": [round(duration / w, 2) for w in walls],
        "plan_ms_median": round(float(np.median(plans)) * 1e3, 3),
        "us_per_robot_step": round(wall / (steps * robots) * 1e6, 2),
        "metrics_s": round(metrics_s, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0, help="butterfly run length [s]")
    ap.add_argument("--sweep-duration", type=float, default=10.0, help="sweep run length [s]")
    ap.add_argument("--repeats", type=int, default=3, help="runs per configuration (medians are reported)")
    args = ap.parse_args()
    butterfly = run_one("butterfly", 50, args.duration, args.repeats)
    sweep = [run_one("butterfly", n, args.sweep_duration, args.repeats) for n in (50, 200, 1000)]
    base = sweep[0]["us_per_robot_step"]
    print(json.dumps({
        "butterfly_50": butterfly,
        "butterfly_50_target_realtime_factor": 100,
        "sweep": sweep,
        "sweep_cost_ratio_1000_vs_50": round(sweep[-1]["us_per_robot_step"] / base, 2),
        "sweep_target": {"realtime_factor_1000": 1, "cost_ratio_max": 2},
    }, indent=2))


if __name__ == "__main__":
    main()
