"""Benchmark of the batch simulator: the 50-robot butterfly (issue 13 target ≥ 100× real time, aim 200×) and a
sweep over N = 50, 200, 1000 (targets: ≥ 10× real time at N = 1000, cost per robot-step within 2× of N = 50),
with the compiled kernel and (--numpy) the numpy reference beside it; and the whole `tello-fleet sim butterfly`
command, start to summary, plots and recording (target ≤ 4 s).

Real-time factor = simulated seconds / wall seconds of the simulation loop (planning + 200 Hz physics at a
20 Hz control rate); the metrics computed afterwards for the report are timed separately.
Each configuration runs --repeats times (the machine is shared): wall time and real-time factor are medians,
realtime_factor_runs lists every run. Prints one JSON object.
CPU seconds (this process) are reported beside wall seconds: the machine is shared.
Usage: python3 bench/bench_batch.py [--duration S] [--sweep-duration S] [--repeats N] [--numpy] [--no-command]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from sim_backend import batch, methods, report, scenarios


def run_one(name: str, robots: int, duration: float, repeats: int, kernel: str, seed: int = 0) -> dict[str, object]:
    """`repeats` runs of one scenario (the machine is shared): medians, and every run's real-time factor."""
    walls, plans, cpus = [], [], []
    for _ in range(repeats):
        scenario = scenarios.build(name, robots=robots, seed=seed, duration=duration)
        method = methods.make_method("grf", f"{scenario.grf_preset}-cal", kernel=kernel)
        c0 = time.process_time()
        trace = batch.run(scenario, method)
        cpus.append(time.process_time() - c0)
        walls.append(trace.wall_s)
        plans.append(float(np.median(trace.plan_s)))
    t0 = time.perf_counter()
    report.step_table(scenario, trace, method.k)
    metrics_s = time.perf_counter() - t0
    steps = len(trace.t)
    wall, cpu = float(np.median(walls)), float(np.median(cpus))
    return {
        "kernel": kernel,
        "robots": robots,
        "sim_s": duration,
        "wall_s": round(wall, 3),
        "cpu_s": round(cpu, 3),
        "realtime_factor": round(duration / wall, 2),
        "realtime_factor_cpu": round(duration / cpu, 2),
        "realtime_factor_runs": [round(duration / w, 2) for w in walls],
        "plan_ms_median": round(float(np.median(plans)) * 1e3, 3),
        "us_per_robot_step": round(wall / (steps * robots) * 1e6, 2),
        "cpu_us_per_robot_step": round(cpu / (steps * robots) * 1e6, 2),
        "metrics_s": round(metrics_s, 3),
    }


def command(out: str, kernel: str) -> dict[str, float]:
    """Wall and CPU seconds of `tello-fleet sim butterfly` as a user runs it (a fresh interpreter)."""
    cmd = [sys.executable, "-m", "fleet.cli", "sim", "butterfly", "--kernel", kernel, "--out", out]
    start = time.perf_counter()
    before = os.times()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = os.times()
    return {
        "wall_s": round(time.perf_counter() - start, 3),
        "cpu_s": round(after.children_user + after.children_system - before.children_user - before.children_system, 3),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=60.0, help="butterfly run length [s]")
    ap.add_argument("--sweep-duration", type=float, default=10.0, help="sweep run length [s]")
    ap.add_argument("--repeats", type=int, default=3, help="runs per configuration (medians are reported)")
    ap.add_argument("--numpy", action="store_true", help="also run the numpy reference kernel")
    ap.add_argument("--no-command", action="store_true", help="skip timing the whole `tello-fleet sim butterfly`")
    args = ap.parse_args()
    from planner.warm import warm

    out: dict[str, object] = {"load_average": list(os.getloadavg()), "kernel_load_s": round(warm(parallel=True), 3)}
    for kernel in ("numba", "numpy") if args.numpy else ("numba",):
        butterfly = run_one("butterfly", 50, args.duration, args.repeats if kernel == "numba" else 1, kernel)
        sweep = [
            run_one("butterfly", n, args.sweep_duration, args.repeats if kernel == "numba" else 1, kernel)
            for n in (50, 200, 1000)
        ]
        out[kernel] = {
            "butterfly_50": butterfly,
            "sweep": sweep,
            "sweep_cost_ratio_1000_vs_50": round(sweep[-1]["us_per_robot_step"] / sweep[0]["us_per_robot_step"], 2),
            "sweep_cost_ratio_1000_vs_50_cpu": round(
                sweep[-1]["cpu_us_per_robot_step"] / sweep[0]["cpu_us_per_robot_step"], 2
            ),
        }
        if not args.no_command:
            with tempfile.TemporaryDirectory() as tmp:
                out[kernel]["command_sim_butterfly"] = command(tmp, kernel)
    out["targets"] = {
        "butterfly_50_realtime_factor": 100,
        "realtime_factor_1000": 10,
        "cost_ratio_max": 2,
        "command_s": 4,
    }
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
