"""Benchmark of planner.plan, compiled kernel and numpy reference side by side: one drone (M = 1, 3 neighbours,
25 candidates, inside a region with mean shift) and batches of N = 50 and 1000 (with and without a shape).

Prints one JSON object: per kernel, median and minimum wall time and the median CPU time of a call [ms] (CPU
time is steadier on a shared machine). Targets (issue 13): single median ≤ 0.1 ms (numba); per-robot cost at
N = 1000 within 2× of N = 50.
Usage: python3 bench/bench_plan.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np

from planner.neighbours import observe
from planner.params import preset
from planner.plan import KERNELS, plan
from planner.shapes import RegionView, Shape
from planner.types import Observation, Scene

SPACING = 0.35  # m between robots: a packed flock, where every pair needs repulsion


def timed(obs: Observation, scene: Scene, params, repeats: int, kernel: str) -> dict[str, float]:
    """Median and minimum wall time and median CPU time of plan() in ms over `repeats` calls (after warm-up)."""
    for _ in range(2):
        result = plan(obs, scene, params, kernel)
    times, cpu = [], []
    for _ in range(repeats):
        start, c0 = time.perf_counter(), time.process_time()
        plan(obs, scene, params, kernel)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - c0)
    return {
        "median_ms": 1e3 * statistics.median(times),
        "min_ms": 1e3 * min(times),
        "cpu_median_ms": 1e3 * statistics.median(cpu),
        "sweeps_mean": float(result.sweeps.mean()),
    }


def swarm(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n robots on a jittered grid at SPACING, random velocities ≤ 0.3 m/s and inputs ≤ 0.5 m/s²."""
    rng = np.random.default_rng(seed)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.stack(np.meshgrid(np.arange(side), np.arange(side)), -1).reshape(-1, 2)[:n] * SPACING
    p = grid - grid.mean(axis=0) + rng.uniform(-0.08, 0.08, (n, 2))
    v = rng.uniform(-0.2, 0.2, (n, 2))
    u = rng.uniform(-0.35, 0.35, (n, 2))
    return p, v, u


def single(params, repeats: int, kernel: str) -> dict[str, float]:
    """One drone among 3 neighbours, inside a butterfly sized for 10 (the lab's mission), with mean shift."""
    p, v, u = swarm(4, seed=1)
    obs = observe(p, v, u, np.array([0.1, 0.0]), np.zeros(2), 3, rows=[0])
    scene = Scene(region=RegionView(Shape.butterfly().sized_for(10, 0.5), p[0], 0.0, np.array([0.05, 0.0])))
    assert scene.region.inside(p[:1]).all()
    return timed(obs, scene, params, repeats, kernel)


def batch(n: int, params, repeats: int, shaped: bool, kernel: str) -> dict[str, float]:
    p, v, u = swarm(n)
    scene = Scene()
    if shaped:  # a butterfly sized for the swarm, moving at 0.12 m/s, half the robots inside it
        shape = Shape.butterfly().sized_for(n, SPACING)
        scene = Scene(region=RegionView(shape, np.zeros(2), 0.0, np.array([0.12, 0.0])))
    obs = observe(p, v, u, np.array([0.12, 0.0]), np.zeros(2), params.k_neighbours)
    out = timed(obs, scene, params, repeats, kernel)
    out["per_robot_us"] = 1e3 * out["median_ms"] / n
    out["cpu_per_robot_us"] = 1e3 * out["cpu_median_ms"] / n
    out["realtime_20hz"] = 50.0 / out["median_ms"]
    if shaped:
        out["inside"] = float(np.mean(scene.region.inside(p)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args()
    reps_single, reps_batch = (200, 5) if args.quick else (3000, 30)
    report: dict[str, object] = {"load_average": list(os.getloadavg())}
    for kernel in KERNELS:
        for name in ("real-cal", "sim2-cal"):
            params = preset(name)
            entry: dict[str, object] = {"single_m1_k3_c25_mean_shift": single(params, reps_single, kernel)}
            for shaped in (False, True):
                label = "shape" if shaped else "no_shape"
                runs = {
                    n: batch(n, params, reps_batch // (4 if kernel == "numpy" and n > 50 else 1), shaped, kernel)
                    for n in (50, 1000)
                }
                runs_out: dict[str, object] = {f"n{n}": r for n, r in runs.items()}
                runs_out["per_robot_ratio_1000_vs_50"] = runs[1000]["cpu_per_robot_us"] / runs[50]["cpu_per_robot_us"]
                entry[label] = runs_out
            report[f"{kernel}/{name}"] = entry
    print(json.dumps(_rounded(report), indent=2))


def _rounded(obj: object) -> object:
    """Floats to 4 significant decimals, recursively through dicts."""
    if isinstance(obj, dict):
        return {key: _rounded(value) for key, value in obj.items()}
    return round(obj, 4) if isinstance(obj, float) else obj


if __name__ == "__main__":
    main()
