"""Properties both baselines share: output limits, one robot planned alone = the same robot in the batch."""

from __future__ import annotations

import numpy as np
import pytest

from planner.baselines import olfati_saber, vasarhelyi
from planner.neighbours import observe
from planner.obstacles import Obstacles
from planner.types import Scene

MODULES = [olfati_saber, vasarhelyi]
OBSTACLES = Obstacles.build(
    circles=[(0.5, 0.4, 0.2)],
    polygons=[[(-0.9, -0.9), (-0.3, -0.9), (-0.3, -0.5)]],
    walls=[[(-1.2, 1.0), (1.2, 1.0)]],
)


def crowd(seed: int, n: int = 9):
    """A dense random crowd (some robots touching or inside obstacles) moving fast in random directions."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(-0.9, 0.9, (n, 2))
    v = rng.uniform(-0.4, 0.4, (n, 2))
    v_d = rng.uniform(-0.5, 0.5, (n, 2))
    return p, v, v_d, rng.uniform(-2.0, 2.0, 2)


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__.rsplit(".", 1)[1])
def test_outputs_respect_u_max_and_v_max(module):
    params = module.PRESETS["default"]
    worst_u_star = 0.0
    for seed in range(20):
        p, v, v_d, goal = crowd(seed)
        res = module.plan(observe(p, v, np.zeros_like(p), v_d, goal, 3), Scene(OBSTACLES), params)
        assert np.linalg.norm(res.u, axis=1).max() <= params.u_max + 1e-9
        assert np.linalg.norm(res.v_cmd, axis=1).max() <= params.v_max + 1e-9
        assert np.all(np.isfinite(res.u_star))
        worst_u_star = max(worst_u_star, float(np.linalg.norm(res.u_star, axis=1).max()))
    assert worst_u_star > 2 * params.u_max  # the limits were actually needed


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__.rsplit(".", 1)[1])
def test_one_robot_alone_equals_the_same_robot_in_the_batch(module):
    params = module.PRESETS["default"]
    p, v, v_d, goal = crowd(7)
    u_last = np.zeros_like(p)
    batch = module.plan(observe(p, v, u_last, v_d, goal, 3), Scene(OBSTACLES), params)
    for i in range(len(p)):
        alone = module.plan(observe(p, v, u_last, v_d, goal, 3, rows=[i]), Scene(OBSTACLES), params)
        np.testing.assert_allclose(alone.u, batch.u[i : i + 1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(alone.v_cmd, batch.v_cmd[i : i + 1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(alone.u_star, batch.u_star[i : i + 1], rtol=1e-12, atol=1e-15)
        for name, values in batch.terms.items():
            np.testing.assert_allclose(alone.terms[name], values[i : i + 1], rtol=1e-12, atol=1e-15)
    assert np.linalg.norm(batch.u, axis=1).min() > 0  # every robot is being steered


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.__name__.rsplit(".", 1)[1])
def test_a_lone_robot_in_an_empty_scene_follows_navigation(module):
    p = np.array([[0.0, 0.0]])
    v = np.array([[0.1, 0.0]])
    res = module.plan(observe(p, v, np.zeros_like(p), np.array([[0.1, 0.0]]), p, 3), Scene(), module.PRESETS["default"])
    # at the goal and at the desired velocity: nothing to correct (no neighbours, no obstacles)
    np.testing.assert_allclose(res.u, 0.0, atol=1e-12)
    np.testing.assert_allclose(res.v_cmd, v, atol=1e-12)
    assert set(res.terms) == (
        {"alpha_grad", "alpha_cons", "beta", "gamma"} if module is olfati_saber else {"self", "rep", "frict", "shill"}
    )
