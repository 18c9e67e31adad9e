"""The in-process batch simulator: every robot planned by one `plan` call per control step, physics in between.

Time is simulated (no clocks inside the loop); a run is deterministic given the scenario (and its seed).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.neighbours import observe
from planner.shapes import prepare
from planner.types import Scene
from sim_backend.dynamics import DoubleIntegrator, VelocityTracking
from sim_backend.methods import Method
from sim_backend.scenarios import Scenario

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Trace:
    """What a run produced, sampled at every control step (T steps, N robots).

    t (T,), p and v (T, N, 2) after the step's physics, u (T, N, 2) the commanded acceleration,
    v_cmd (T, N, 2), choice / sweeps (T, N), phase (T,) index of the active shape phase (−1 for none),
    plan_s (T,) wall time spent in `plan`, wall_s the loop's wall time (planning + physics).
    """

    t: Array
    p: Array
    v: Array
    u: Array
    v_cmd: Array
    choice: npt.NDArray[np.int64]
    sweeps: npt.NDArray[np.int64]
    phase: npt.NDArray[np.int64]
    plan_s: Array
    wall_s: float


def v_max_of(method: Method) -> float:
    return float(method.params.v_max)


def run(scenario: Scenario, method: Method, progress: Callable[[int], None] | None = None) -> Trace:
    """Fly `scenario` with `method`; `progress(steps_done)` is called every control step when given."""
    n, dt = scenario.n, scenario.dt
    steps = int(round(scenario.duration / dt))
    v_max = v_max_of(method)
    u_max = float(method.params.u_max)
    model = DoubleIntegrator(v_max, u_max) if scenario.model == "double_integrator" else VelocityTracking(v_max)
    p = scenario.p0.astype(float).copy()
    v = np.zeros_like(p) if scenario.v0 is None else scenario.v0.astype(float).copy()
    u_last = np.zeros_like(p)
    shape = (steps, n, 2)
    out_p, out_v, out_u, out_vc = (np.empty(shape) for _ in range(4))
    choice = np.empty((steps, n), dtype=np.int64)
    sweeps = np.empty((steps, n), dtype=np.int64)
    phase_idx = np.empty(steps, dtype=np.int64)
    plan_s = np.empty(steps)
    _warm(scenario, method, model, p, v)
    start = time.perf_counter()
    for step in range(steps):
        t = step * dt
        region = scenario.region(t)
        goal, v_d = scenario.navigation(t, p, region, v_max)
        obs = observe(p, v, u_last, v_d, goal, method.k)
        t0 = time.perf_counter()
        res = method.plan(obs, Scene(scenario.obstacles, region, scenario.mean_shift))
        plan_s[step] = time.perf_counter() - t0
        p, v = model.advance(p, v, res.u, res.v_cmd, dt, scenario.substeps)
        u_last = res.u
        out_p[step], out_v[step], out_u[step], out_vc[step] = p, v, res.u, res.v_cmd
        choice[step], sweeps[step] = res.choice, res.sweeps
        phase_idx[step] = scenario.phase_index(t)
        if progress is not None:
            progress(step + 1)
    wall = time.perf_counter() - start
    t_axis = np.arange(1, steps + 1, dtype=np.float64) * dt
    return Trace(t_axis, out_p, out_v, out_u, out_vc, choice, sweeps, phase_idx, plan_s, wall)


def _warm(scenario: Scenario, method: Method, model: DoubleIntegrator | VelocityTracking, p: Array, v: Array) -> None:
    """What a run needs before its clock starts: the shapes' lookup tables (built once per shape, as a planner
    process does) and the compiled code loaded (numba loads a cached function on its first call): one plan of
    the first step and one physics step, both pure, their results dropped."""
    if method.name == "grf":
        for phase in scenario.phases:
            prepare(phase.shape, method.params.r_sen, method.params.r_a)
    region = scenario.region(0.0)
    goal, v_d = scenario.navigation(0.0, p, region, v_max_of(method))
    res = method.plan(
        observe(p, v, np.zeros_like(p), v_d, goal, method.k), Scene(scenario.obstacles, region, scenario.mean_shift)
    )
    model.advance(p, v, res.u, res.v_cmd, scenario.dt, scenario.substeps)
