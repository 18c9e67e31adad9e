"""The batch simulator's compiled observation (sim_backend.batch._observe) equals planner.neighbours.observe."""

import numpy as np
import pytest

from planner.neighbours import observe
from sim_backend.batch import _observe


@pytest.mark.parametrize("n, k", [(1, 3), (3, 3), (4, 3), (50, 3), (300, 6)])
def test_compiled_observation_equals_the_kd_tree_one(n, k):
    rng = np.random.default_rng(n + k)
    p, v, u = rng.uniform(-3.0, 3.0, (n, 2)), rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    v_d, goal = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    want, got = observe(p, v, u, v_d, goal, k), _observe(p, v, u, v_d, goal, k)
    for name in ("p", "v", "u_last", "v_d", "goal", "nbr_p", "nbr_v", "nbr_u", "nbr_valid"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert got.nbr_valid.sum() == n * min(k, n - 1)  # rows short of k others are padded (n ≤ k)


def test_compiled_observation_orders_neighbours_nearest_first():
    p = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 0.0], [0.0, -2.0], [10.0, 0.0]])
    z = np.zeros_like(p)
    obs = _observe(p, z, z, z, z, 3)
    np.testing.assert_array_equal(obs.nbr_p[0], [[1.0, 0.0], [0.0, -2.0], [3.0, 0.0]])
    np.testing.assert_array_equal(obs.nbr_p[4], [[3.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
