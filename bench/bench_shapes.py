"""Benchmark the region lookups on the Sim 2 butterfly (4.4 m, 9752 cells): prints one JSON object.

mean_shift_target for P = 4000 robots, each with its K = 3 nearest others as occupiers, r_sen = 0.5 m and
r_occ = r_a = 0.3 m (Table I, Sim 2); times are medians over repeats, in milliseconds.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree

from planner import metrics
from planner.shapes import RegionView, Shape


def median_ms(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.median(times))


def main(robots: int = 4000, k: int = 3, repeats: int = 20, seed: int = 0) -> dict[str, object]:
    start = time.perf_counter()
    shape = Shape.butterfly()
    build_ms = 1e3 * (time.perf_counter() - start)
    region = RegionView(shape, centre=[1.0, -0.5], heading=0.3, velocity=[0.12, 0.0])
    rng = np.random.default_rng(seed)
    p = region.to_world(rng.uniform(-0.6 * shape.size, 0.6 * shape.size, (robots, 2)))
    _, idx = cKDTree(p).query(p, k=k + 1)
    others, valid = p[idx[:, 1:]], np.ones((robots, k), dtype=bool)
    start = time.perf_counter()
    region.mean_shift_target(p, others, valid, 0.5, 0.3)  # builds the stencil tables, cached per shape and radii
    first_call_ms = 1e3 * (time.perf_counter() - start)
    return {
        "bench": "shapes",
        "shape_cells": shape.n,
        "cell_size_m": shape.cell_size,
        "robots": robots,
        "k": k,
        "butterfly_build_ms": build_ms,
        "mean_shift_first_call_ms": first_call_ms,
        "mean_shift_ms": median_ms(lambda: region.mean_shift_target(p, others, valid, 0.5, 0.3), repeats),
        "inside_ms": median_ms(lambda: region.inside(p), repeats),
        "nearest_cell_ms": median_ms(lambda: region.nearest_cell(p), repeats),
        "coverage_rate_ms": median_ms(lambda: metrics.coverage_rate(p, region, 0.3), repeats),
    }


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--robots", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    print(json.dumps(main(robots=args.robots, repeats=args.repeats), indent=2))
