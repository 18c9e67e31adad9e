"""The paper's simulations reproduced in the batch simulator (issue 2, "what it must show").

Runs are spread over two spawned worker processes; each run is deterministic given its seed.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from sim_backend import batch, methods, report, scenarios

pytestmark = pytest.mark.slow  # the paper's scenarios over twenty seeds
SEEDS = range(20)


def _summary(job: tuple[str, int, float | None, bool]) -> dict:
    name, seed, duration, mean_shift = job
    scenario = replace(scenarios.build(name, seed=seed, duration=duration), mean_shift=mean_shift)
    method = methods.make_method("grf", f"{scenario.grf_preset}-cal")
    trace = batch.run(scenario, method)
    return report.summarise(scenario, "grf", trace, report.step_table(scenario, trace, method.k))


def _run_all(jobs: list[tuple[str, int, float | None, bool]]) -> list[dict]:
    with ProcessPoolExecutor(2) as pool:
        return list(pool.map(_summary, jobs))


@pytest.fixture(scope="module")
def passage_runs() -> list[dict]:
    return _run_all([("passage", s, None, True) for s in SEEDS])


@pytest.fixture(scope="module")
def butterfly_runs() -> tuple[list[dict], list[dict]]:
    runs = _run_all([("butterfly", s, 30.0, ms) for ms in (True, False) for s in SEEDS])
    return runs[: len(SEEDS)], runs[len(SEEDS) :]


def test_passage_twenty_seeds_no_collision_no_obstacle_contact(passage_runs):
    assert [r["collisions"] for r in passage_runs] == [0] * len(SEEDS)
    assert [r["obstacle_contacts"] for r in passage_runs] == [0] * len(SEEDS)
    assert min(r["obstacle_d_min"] for r in passage_runs) > 0.1  # centre stays a body radius off every obstacle
    assert min(r["d_min"] for r in passage_runs) >= 0.2
    # the whole flock goes through the gap and keeps up with the route's virtual leader, aligned
    assert max(r["goal_distance_final_max"] for r in passage_runs) < 2.0
    assert min(r["order_final"] for r in passage_runs) > 0.9


def test_butterfly_twenty_seeds_enters_without_collision(butterfly_runs):
    with_ms, _ = butterfly_runs
    assert [r["collisions"] for r in with_ms] == [0] * len(SEEDS)
    assert min(r["entering_rate_final"] for r in with_ms) >= 0.95
    # the region-attraction energy reaches 0: every robot inside at some step, within 10 s
    times = [r["phases"][0]["time_to_enter_s"] for r in with_ms]
    assert all(t is not None and t < 10.0 for t in times)
    assert all(r["phases"][0]["entering_rate_max"] == 1.0 for r in with_ms)


def test_mean_shift_covers_more_than_the_ablation(butterfly_runs):
    with_ms, without = butterfly_runs
    cov_ms = np.array([r["coverage_rate_final"] for r in with_ms])
    cov_no = np.array([r["coverage_rate_final"] for r in without])
    assert cov_ms.mean() > cov_no.mean() + 0.1
    assert np.all(cov_ms > cov_no)
    # Sun 2023's distance variance (Σ_i (d_i^min − mean)²): lower on average with mean shift; the effect is
    # small (README, "Results"), so it is asserted over the 20 seeds, not per seed
    dv_ms = np.mean([r["distance_variance_final"] for r in with_ms])
    dv_no = np.mean([r["distance_variance_final"] for r in without])
    assert dv_ms < dv_no
    assert [r["collisions"] for r in without] == [0] * len(SEEDS)


def test_letters_each_shape_entered_within_its_hold():
    for r in _run_all([("letters", s, None, True) for s in (0, 1)]):
        assert r["collisions"] == 0
        assert [p["label"] for p in r["phases"]] == ["S", "Y", "S", "U"]
        for phase in r["phases"]:
            assert phase["entering_rate_max"] >= 0.9, phase
            assert phase["time_to_enter_s"] is not None and phase["time_to_enter_s"] < 25.0, phase


# Where the lab mission's Y left the drones (a dry run's recording, at the start of the second S): the Y's stem
# leaves tello1 (1.82, 1.44) and tello3 (1.80, 0.95) above and below the S's bottom stroke (y 1.07..1.33 there).
LAB_END_OF_Y = [
    [1.819, 1.441], [1.645, 1.889], [1.797, 0.951], [1.53, 2.337], [1.277, 2.751],
    [2.184, 2.495], [2.04, 2.065], [1.006, 3.149], [2.408, 2.869], [2.711, 3.196],
]  # fmt: skip


@pytest.mark.parametrize("kernel", ["numba", "numpy"])
def test_second_s_entered_from_where_the_lab_missions_y_left_the_drones(kernel):
    """Each of the two aims at the S's nearest cell the other leaves free, not at the occupied cell between them
    (there they held each other at 0.36 m by repulsion: entering 0.8 for the whole hold)."""
    from planner.obstacles import Obstacles
    from planner.shapes import Shape
    from planner.trajectory import Static

    s = Shape.from_text("S", 2.4, cell_size=0.024)  # the lab mission's letter (fleet.commands.dryrun.world.mission_of)
    phase = scenarios.ShapePhase("S", s, Static(np.array([1.8, 2.25])), 0.0, 12.0)
    scenario = scenarios.Scenario(
        "lab-y-to-s", 0, np.array(LAB_END_OF_Y), 12.0, "velocity_tracking", Obstacles.empty(), None, (phase,), "real"
    )
    method = methods.make_method("grf", "real-cal", kernel=kernel)
    trace = batch.run(scenario, method)
    (summary,) = report.summarise(scenario, "grf", trace, report.step_table(scenario, trace, method.k))["phases"]
    assert summary["entering_rate_max"] == 1.0, summary
    assert summary["time_to_enter_s"] is not None and summary["time_to_enter_s"] < 8.0, summary


def test_runs_are_deterministic_given_the_seed():
    a, b = (_summary(("passage", 3, 8.0, True)) for _ in range(2))
    for key in ("collisions", "d_min", "obstacle_d_min", "order_final", "mean_abs_du"):
        assert a[key] == b[key]
