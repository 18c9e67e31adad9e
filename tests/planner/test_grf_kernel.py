"""The compiled kernel (planner.kernel) against its numpy reference (planner.plan.plan_numpy) on recorded cliques.

Cliques are recorded from batch-simulated flights of the three scenarios (obstacles, a moving region, a static
one), then planned by both implementations under every preset, with the shape term (with and without mean
shift) and without a region: the same candidate is chosen in ≥ 99.9 % of the cliques, ties are broken the same
way, and the energies of the chosen candidate agree to 1e-4 of the clique's total energy.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from planner.errors import InputError
from planner.neighbours import observe
from planner.params import PRESETS, preset
from planner.plan import KERNELS, TERMS, plan, plan_numpy, set_default_kernel
from planner.shapes import RegionView, Shape
from planner.types import Observation, Scene
from sim_backend import batch, methods, scenarios

STRIDE = 8  # record every 8th control step


@functools.lru_cache(maxsize=1)
def recorded() -> list[tuple[str, Observation, Scene]]:
    """(scenario name, observation of all robots, scene) at every STRIDE-th step of three short flights."""
    out = []
    for name, robots, duration in (("passage", 12, 14.0), ("butterfly", 50, 4.0), ("letters", 10, 4.0)):
        sc = scenarios.build(name, robots=robots, duration=duration, seed=3)
        grf = methods.make_method("grf", f"{sc.grf_preset}-cal")
        step = [0]

        def record(obs, scene, grf=grf, step=step, name=name):
            if step[0] % STRIDE == 0:
                out.append((name, obs, scene))
            step[0] += 1
            return grf.plan(obs, scene)

        batch.run(sc, dataclasses.replace(grf, plan=record))
    return out


def compare(obs: Observation, scene: Scene, params) -> tuple[int, int, float]:
    """(cliques, cliques whose choice differs, largest |Δ term| / (1 + |total|)) between the two kernels."""
    ref = plan_numpy(obs, scene, params)
    got = plan(obs, scene, params, kernel="numba")
    same = ref.choice == got.choice
    err = 0.0
    scale = 1.0 + np.abs(ref.terms["total"][same])
    for name in TERMS:
        err = max(err, float(np.max(np.abs(ref.terms[name][same] - got.terms[name][same]) / scale, initial=0.0)))
    assert np.array_equal(ref.u_star[same], got.u_star[same])
    np.testing.assert_allclose(got.u[same], ref.u[same], rtol=0, atol=1e-12)
    np.testing.assert_allclose(got.v_cmd[same], ref.v_cmd[same], rtol=0, atol=1e-12)
    return obs.m, int(np.count_nonzero(~same)), err


def _same_result(a, b) -> None:
    """Two PlanResults are the same bits."""
    for name in ("u", "v_cmd", "u_star", "choice", "sweeps", "q_peak"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    for name in TERMS:
        assert np.array_equal(a.terms[name], b.terms[name]), name


@pytest.mark.parametrize("preset_name", list(PRESETS))
def test_kernel_matches_numpy_on_recorded_cliques(preset_name):
    params = preset(preset_name)
    total = differ = 0
    worst = 0.0
    kinds = set()
    for _name, obs, scene in recorded():
        variants = [scene, Scene(scene.obstacles, None, True)]
        if scene.region is not None:
            variants.append(dataclasses.replace(scene, mean_shift=not scene.mean_shift))
        for sc in variants:
            kinds.add((sc.obstacles.count > 0, sc.region is not None, sc.region is not None and sc.mean_shift))
            n, d, err = compare(obs, sc, params)
            total, differ, worst = total + n, differ + d, max(worst, err)
    assert kinds >= {(True, False, False), (False, True, True), (False, True, False), (False, False, False)}
    assert total >= 1000
    assert differ <= 0.001 * total, f"{differ} of {total} cliques chose another candidate"
    assert worst <= 1e-4


def test_recorded_cliques_exercise_every_term():
    """The recordings cover perception of obstacles, robots outside and inside a region, and repulsion."""
    seen = {name: 0.0 for name in TERMS}
    for _, obs, scene in recorded():
        for name, value in plan_numpy(
            obs, scene, preset(f"{'sim1' if scene.obstacles.count else 'sim2'}-cal")
        ).terms.items():
            seen[name] = max(seen[name], float(np.max(np.abs(value))))
    assert all(seen[name] > 0 for name in TERMS), seen


def test_ties_are_broken_alike():
    # A lone robot at rest whose v_d bisects two candidate directions, with a symmetric region: mirror-image
    # candidates have equal energies, and both kernels pick the lower index.
    params = preset("sim2-cal").with_overrides({"k_acc": 1e-6})
    z = np.zeros((1, 2))
    obs = Observation(
        z,
        z,
        z,
        np.array([[0.3, 0.0]]),
        z,
        np.zeros((1, 3, 2)),
        np.zeros((1, 3, 2)),
        np.zeros((1, 3, 2)),
        np.zeros((1, 3), dtype=bool),
    )
    ref = plan_numpy(obs, Scene(), params)
    got = plan(obs, Scene(), params, kernel="numba")
    q_best = ref.terms["total"][0]
    assert got.choice.tolist() == ref.choice.tolist()
    assert got.terms["total"][0] == pytest.approx(q_best, rel=1e-6)
    # and for a clique of two mirror-image robots around a mirror-symmetric region
    view = RegionView(Shape(np.ones((9, 9), dtype=bool), 0.1), centre=[0.0, 0.0])
    obs = observe(np.array([[-0.2, 0.0], [0.2, 0.0]]), np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2), np.zeros(2), 1)
    ref = plan_numpy(obs, Scene(region=view), params)
    got = plan(obs, Scene(region=view), params, kernel="numba")
    assert got.choice.tolist() == ref.choice.tolist()


def test_kernels_agree_where_a_nearest_cells_ring_is_occupied():
    # A lab dry run's second S (2.4 m, 2.4 cm cells): tello1 and tello3 at rest above and below its bottom stroke,
    # 0.36 m apart. Every cell of each one's ring is within r_a of the other: both kernels look past the ring to
    # the nearest free cells, and the same candidate moves each of the two (not the zero input that held them).
    view = RegionView(Shape.from_text("S", 2.4, cell_size=0.024), centre=[1.8, 2.25])
    p = np.array([[1.819, 1.378], [1.797, 1.017], [2.360, 1.378], [2.429, 1.920]])
    z = np.zeros((4, 2))
    obs = observe(p, z, z, np.zeros(2), np.zeros(2), 3)
    scene = Scene(region=view, mean_shift=True)
    params = preset("real-cal")
    n, differ, err = compare(obs, scene, params)
    assert differ == 0 and err <= 1e-4
    got = plan(obs, scene, params, kernel="numba")
    assert np.all(np.linalg.norm(got.u_star[:2], axis=1) > 0), got.u_star[:2]


def test_kernel_is_selectable_by_name():
    assert KERNELS == ("numba", "numpy")
    with pytest.raises(InputError, match="kernel 'cuda'"):
        plan(
            Observation(*(np.zeros((1, 2)),) * 5, *(np.zeros((1, 0, 2)),) * 3, np.zeros((1, 0), dtype=bool)),
            Scene(),
            preset("sim2"),
            kernel="cuda",
        )
    with pytest.raises(InputError, match="kernel"):
        set_default_kernel("fortran")


def test_one_compiled_specialisation_serves_every_scene():
    """Every argument reaches the kernel with one array type (a second one would be compiled on the spot)."""
    from planner.kernel import plan_kernel

    for _, obs, scene in recorded()[::7]:
        for sc in (scene, Scene(scene.obstacles, None, True), Scene()):
            plan(obs, sc, preset("real-cal"), kernel="numba")
    frozen = Observation(
        *(np.broadcast_to(np.zeros(2), (1, 2)),) * 5, *(np.zeros((1, 2, 2)),) * 3, np.ones((1, 2), dtype=bool)
    )
    plan(frozen, Scene(), preset("sim1"), kernel="numba")
    assert len(plan_kernel.signatures) == 1


def test_parallel_kernel_equals_the_serial_one(monkeypatch):
    """plan_kernel_parallel (prange over blocks of cliques, M ≥ PARALLEL_M) gives the serial kernel's bits."""
    import planner.plan as plan_module
    from planner.kernel import plan_kernel_parallel

    cases = [(obs, scene) for _, obs, scene in recorded() if obs.m >= plan_module.PARALLEL_M]
    assert len(cases) >= 5
    for obs, scene in cases:
        params = preset("sim2-cal")
        monkeypatch.setattr(plan_module, "PARALLEL_M", 16)
        par = plan(obs, scene, params, kernel="numba")
        monkeypatch.setattr(plan_module, "PARALLEL_M", 10**9)
        ser = plan(obs, scene, params, kernel="numba")
        _same_result(par, ser)
    assert len(plan_kernel_parallel.signatures) == 1


def test_a_clique_gives_the_same_bits_in_any_thread_and_heap(monkeypatch):
    """The serial kernel run in other threads, after allocations of several sizes that move its scratch arrays about
    in that thread's heap, gives the main thread's bits. (LLVM guards a loop that stores into one array while it
    reads another by a run-time check of their distance; a loop whose sum is reassociated rounds otherwise in its
    vector and its scalar version, so such a loop must not depend on where the allocator put its arrays.)"""
    import planner.plan as plan_module

    monkeypatch.setattr(plan_module, "PARALLEL_M", 10**9)
    cases = [(obs, scene) for _, obs, scene in recorded() if obs.m >= 16][:4]
    params = preset("sim2-cal")
    want = [plan(obs, scene, params, kernel="numba") for obs, scene in cases]
    calls, failures = [0], []

    def planner_thread(pad: int) -> None:
        held = []
        for _ in range(12):
            held.append(np.empty(pad, dtype=np.uint8))  # the thread's heap, shifted
            del held[:-3]
            for (obs, scene), ref in zip(cases, want, strict=True):
                try:
                    _same_result(plan(obs, scene, params, kernel="numba"), ref)
                except AssertionError as exc:
                    failures.append((pad, str(exc)))
                calls[0] += 1

    for pad in (0, 16, 100, 1000, 3000, 9000, 30000):
        worker = threading.Thread(target=planner_thread, args=(pad,))
        worker.start()
        worker.join()
    assert calls[0] == 7 * 12 * len(cases) and not failures, failures[:3]


# The child of test_every_thread_count_gives_the_serial_bits_on_busy_cores: plans the recorded cliques and flies
# a short butterfly with 1, 2 and 4 numba threads, each against the serial kernel, and prints what differed.
_THREADS_CHILD = """
import json, sys, time
import numba
import numpy as np
sys.path.insert(0, sys.argv[1])
import test_grf_kernel as t
import planner.plan as plan_module
from planner.params import preset
from sim_backend import batch, methods, scenarios

def fly():
    sc = scenarios.build("butterfly", robots=50, seed=1, duration=6.0)
    tr = batch.run(sc, methods.make_method("grf", "sim2-cal"))
    return tr.p, tr.v, tr.u, tr.v_cmd, tr.choice, tr.sweeps

cases = [(obs, scene) for _, obs, scene in t.recorded() if obs.m >= 16]
params = preset("sim2-cal")
plan_module.PARALLEL_M = 10**9
serial = [plan_module.plan(obs, scene, params, kernel="numba") for obs, scene in cases]
serial_flight = fly()
plan_module.PARALLEL_M = 16
out = {}
for threads in (1, 2, 4):
    numba.set_num_threads(threads)
    calls = differ = 0
    end = time.monotonic() + float(sys.argv[2])
    while calls < 2 * len(cases) or (calls < 50 * len(cases) and time.monotonic() < end):
        for (obs, scene), ref in zip(cases, serial):
            try:
                t._same_result(plan_module.plan(obs, scene, params, kernel="numba"), ref)
            except AssertionError:
                differ += 1
            calls += 1
    flight = fly()
    out[threads] = {
        "threads": numba.get_num_threads(),
        "calls": calls,
        "differ": differ,
        "flight_same": all(np.array_equal(a, b) for a, b in zip(flight, serial_flight)),
    }
print(json.dumps(out))
"""


def test_every_thread_count_gives_the_serial_bits_on_busy_cores():
    """With a busy process on every core (each ends by itself within a minute), the parallel kernel at 1, 2 and 4
    threads gives the serial kernel's bits on every recorded clique, and a 50-robot butterfly flown at each thread
    count has the serial flight's trace."""
    cores = len(os.sched_getaffinity(0))
    spin = "import time\nend = time.monotonic() + 60\nwhile time.monotonic() < end:\n    pass\n"
    busy = [subprocess.Popen([sys.executable, "-c", spin]) for _ in range(cores)]
    try:
        child = subprocess.run(
            [sys.executable, "-c", _THREADS_CHILD, str(Path(__file__).parent), "2"],
            env={**os.environ, "NUMBA_NUM_THREADS": "4"},
            capture_output=True,
            text=True,
            timeout=240,
        )
        still_busy = [p.poll() is None for p in busy]
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert child.returncode == 0, child.stderr[-2000:]
    assert all(still_busy), "the cores were not kept busy for the whole comparison"
    result = json.loads(child.stdout.strip().splitlines()[-1])
    for threads in ("1", "2", "4"):
        got = result[threads]
        assert got["threads"] == int(threads) and got["calls"] >= 20, got
        assert got["differ"] == 0 and got["flight_same"], result


def test_neighbour_rows_are_a_hint_that_changes_no_bit():
    """observe() tells the kernel which row each neighbour is (nbr_row): its candidates are then predicted once per
    robot, not once per clique. Without the hint, and with wrong ones (another robot's row, rows out of range), the
    kernel computes them itself: the results are the same bits."""
    cases = [(obs, scene) for _, obs, scene in recorded() if obs.nbr_row is not None]
    assert len(cases) >= 20
    rng = np.random.default_rng(7)
    shared = 0
    for obs, scene in cases[::3]:
        params = preset("sim2-cal")
        hinted = plan(obs, scene, params, kernel="numba")
        _same_result(hinted, plan(dataclasses.replace(obs, nbr_row=None), scene, params, kernel="numba"))
        wrong = np.where(
            rng.random(obs.nbr_row.shape) < 0.5, rng.integers(-3, 2 * obs.m, obs.nbr_row.shape), obs.nbr_row
        )
        _same_result(hinted, plan(dataclasses.replace(obs, nbr_row=wrong), scene, params, kernel="numba"))
        rows = obs.nbr_row[obs.nbr_valid]
        assert np.array_equal(obs.p[rows], obs.nbr_p[obs.nbr_valid])
        shared += rows.size
    assert shared >= 1000


def test_observe_names_neighbour_rows_only_for_the_whole_swarm():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    z = np.zeros((3, 2))
    obs = observe(p, z, z, np.zeros(2), np.zeros(2), 3)
    assert obs.nbr_row.tolist() == [[1, 2, -1], [0, 2, -1], [0, 1, -1]]
    assert obs.nbr_valid.tolist() == [[True, True, False]] * 3
    assert observe(p, z, z, np.zeros(2), np.zeros(2), 2, rows=[1]).nbr_row is None
    with pytest.raises(ValueError, match="nbr_row"):
        dataclasses.replace(obs, nbr_row=np.zeros((3, 2), dtype=np.int64))


def test_nearest_free_cell_past_the_ring_is_the_full_scans():
    """Where a node's whole ring is occupied the kernel looks over the shape, row by row outward and only over the
    columns that can still beat its best: it finds the cell a scan of every cell in Shape.cells order finds."""
    from numba import njit

    from planner import kernel
    from planner.plan import _region_args

    @njit(**{**kernel._OPTS, "cache": False})
    def full_scan(n, nodes, px, py, ok, rg, cells):
        best, bx, by, found = np.inf, 0.0, 0.0, False
        for k in range(cells.shape[0]):
            x, y = kernel._cell_world(k, cells, rg)
            d2 = (x - px[n]) ** 2 + (y - py[n]) ** 2
            if d2 < best and not kernel._occupied(x, y, n, nodes, px, py, ok, rg[9]):
                best, bx, by, found = d2, x, y, True
        return found, bx, by

    rng = np.random.default_rng(11)
    params = preset("sim2-cal")
    shapes = [
        Shape.butterfly(4.4, 9752),
        Shape(np.ones((3, 5), dtype=bool), 0.1),
        Shape(rng.random((40, 60)) > 0.5, 0.05),
    ]
    checked = found = 0
    for shape in shapes:
        for _ in range(400):
            region = RegionView(shape, rng.normal(size=2), rng.uniform(-np.pi, np.pi))
            rg, _, _, _, _, _, _, index, _, cells = _region_args(Scene(region=region), params)
            rg = rg.copy()
            rg[9] = rng.choice([0.05, 0.3, 1.0, 3.0])  # r_occ: from a few cells to most of the shape
            world = region.cells_world()
            span = shape.mask.shape[0] * shape.cell_size
            pts = np.where(
                rng.random((4, 1)) < 0.5,
                world[rng.integers(len(world), size=4)] + rng.normal(size=(4, 2)) * 0.05,
                region.centre + rng.normal(size=(4, 2)) * span,
            )
            ok = rng.random(4) < 0.8
            ok[0] = True
            px, py = np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1])
            want = full_scan(0, 4, px, py, ok, rg, cells)
            got = kernel._nearest_free_anywhere(0, 4, px, py, ok, rg, index, cells)
            assert got[0] == want[0]
            np.testing.assert_allclose(got[1:], want[1:], rtol=0, atol=1e-12)
            checked += 1
            found += want[0]
    assert checked == 1200 and 300 < found < 1200  # both outcomes: a free cell, and none
    px[0] = np.nan  # no position: nothing found, and no row index made of it
    assert kernel._nearest_free_anywhere(0, 4, px, py, ok, rg, index, cells) == (False, 0.0, 0.0)
