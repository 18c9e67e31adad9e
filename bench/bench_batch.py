"""Benchmark of the batch simulator: the 50-robot butterfly (issue target ≥ 100× real time) and a sweep over
N = 50, 200, 1000 (targets: ≥ 1× real time at N = 1000, cost per robot-step within 2× of N = 50).

Real-time factor = simulated seconds / wall seconds of the simulation loop (planning + 200 Hz physics at a
20 Hz control rate); the metrics computed afterwards for the report are timed separately.
Prints one JSON object. Usage: python3 bench/bench_batch.py [--duration S] [--sweep-duration S]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from sim_backend import batch, methods, report, scenarios


def run_one(name: str, robots: int, duration: float, seed: int = 0) -> dict[str, float]:
    scenario = scenarios.build(name, robots=robots, seed=seed, duration=duration)
    method = methods.make_method("grf", f"{scenario.grf_preset}-cal")
    trace = batch.run(scenario, method)
    t0 = time.perf_counter()
    report.step_table(scenario, trace, method.k)
    metrics_s = time.perf_counter() - t0
    steps = len(trace.t)
    return {
        "robots": robots,
        "sim_s": duration,
        "wall_s": round(trace.wall_s, 3),
        "realtime_factor": round(duration / trace.wall_s, 2),
        "plan_ms_median": round(float(np.median(trace.plan_s)) * 1e3, 3),
        "us_per_robot_step": round(trace.wall_s / (steps * robots) * 1e6, 2),
        "metrics_s": round(metrics_s, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0, help="butterfly run length [s]")
    ap.add_argument("--sweep-duration", type=float, default=10.0, help="sweep run length [s]")
    args = ap.parse_args()
    butterfly = run_one("butterfly", 50, args.duration)
    sweep = [run_one("butterfly", n, args.sweep_duration) for n in (50, 200, 1000)]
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
