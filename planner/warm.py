"""Compile (first run) or load (cached) the planner's compiled kernels before a run needs them:
`python3 -m planner.warm` (CI, the planner supervisor, benches) so that no planner compiles in flight."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from planner.kernel import cover_counts
from planner.params import preset
from planner.plan import PARALLEL_M, plan
from planner.shapes import RegionView, Shape
from planner.types import Observation, Scene


def warm(parallel: bool = False) -> float:
    """Compile (first run) or load (cached) the kernel by planning one small clique, and with `parallel` its prange
    twin as well (which starts numba's worker threads); returns the seconds it took."""
    t0 = time.perf_counter()
    z = np.zeros((1, 2))
    obs = Observation(
        p=z,
        v=z,
        u_last=z,
        v_d=z,
        goal=z,
        nbr_p=np.ones((1, 1, 2)),
        nbr_v=np.zeros((1, 1, 2)),
        nbr_u=np.zeros((1, 1, 2)),
        nbr_valid=np.ones((1, 1), dtype=bool),
    )
    scene = Scene(region=RegionView(Shape(np.ones((2, 2), dtype=bool), 0.1)))
    plan(obs, scene, preset("real-cal"), kernel="numba")
    if parallel:
        arrays = {f.name: getattr(obs, f.name) for f in dataclasses.fields(obs) if getattr(obs, f.name) is not None}
        many = Observation(**{name: np.repeat(a, PARALLEL_M, 0) for name, a in arrays.items()})
        plan(many, scene, preset("real-cal"), kernel="numba")
    cover_counts(
        np.zeros((1, 1)), np.zeros((1, 1)), np.zeros((1, 2), dtype=np.int64), np.zeros((1, 1), dtype=np.int64), 1.0
    )
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"planner kernel ready in {warm(parallel=True):.1f} s")
