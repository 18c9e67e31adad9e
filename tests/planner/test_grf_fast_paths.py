"""The batched planner's shortcuts give what the plain computation gives: compacted mean-field sweeps, the
subnormal-free softmin, and a large batch (region, obstacles, padded neighbours) against one robot at a time."""

import numpy as np
import pytest

from planner.inference import COMPACT_FROM, PairTables, mean_field, softmin
from planner.neighbours import observe
from planner.obstacles import Obstacles
from planner.params import preset
from planner.plan import TERMS, plan
from planner.shapes import RegionView, Shape
from planner.types import Observation, Scene

MOVES = preset("sim2").with_overrides({"t_eval": 0.5, "k_acc": 1.0, "k_a": 7.0, "k_vel": 1.0})


def _random_stars(m, k=2, c=5, seed=0):
    """Random unaries and tables; cliques 0..3 get a coupling 40× stronger, so they need many more sweeps."""
    rng = np.random.default_rng(seed)
    psi_i = rng.uniform(0.0, 0.3, (k, c, c, m)).astype(np.float32)
    psi_j = rng.uniform(0.0, 0.3, (k, c, c, m)).astype(np.float32)
    psi_i[..., :4] *= 40.0
    psi_j[..., :4] *= 40.0
    tables = PairTables(psi_i, psi_j, np.zeros(0, dtype=np.int64), np.zeros((k, c, c, 0), dtype=np.float32))
    valid = np.ones((k, m), dtype=bool)
    valid[1, 5] = False  # one padded neighbour
    return rng.uniform(0.0, 2.0, (c, m)), rng.uniform(0.0, 2.0, (k, c, m)), tables, valid


@pytest.mark.parametrize("tol", [1e-3, 1e-2, 0.2])  # loose ones too: a stale Q would show
def test_compacted_sweeps_equal_each_clique_alone(tol):
    m = 40
    assert m >= COMPACT_FROM
    unary_i, unary_j, tables, valid = _random_stars(m)
    w_i, w_j = np.full(m, 0.8), np.full((2, m), 0.9)
    batch = mean_field(unary_i, unary_j, tables, w_i, w_j, valid, tol, 30)
    # Most cliques converge in a few sweeps and the strongly coupled ones take longer: the working set shrinks.
    slow, rest = batch.sweeps[:4], batch.sweeps[4:]
    assert np.median(rest) <= 4 and slow.min() > rest.max()  # so the last sweeps run on a compacted set
    for r in range(m):
        cut = slice(r, r + 1)
        one_tables = PairTables(tables.psi_i[..., cut], tables.psi_j[..., cut], tables.cols, tables.rep)
        one = mean_field(unary_i[:, cut], unary_j[..., cut], one_tables, w_i[cut], w_j[:, cut], valid[:, cut], tol, 30)
        assert one.sweeps[0] == batch.sweeps[r]
        # float32 sums (in another order), amplified by the strong coupling
        np.testing.assert_allclose(one.q_i[:, 0], batch.q_i[:, r], atol=1e-4)
        np.testing.assert_allclose(one.q_j[..., 0], batch.q_j[..., r], atol=1e-4)
    assert np.all(batch.q_j[1, :, 5] == 0.0)  # the padded neighbour keeps Q_j = 0


def test_softmin_has_no_subnormal_probabilities():
    energy = np.array([[0.0], [1.0], [95.0], [300.0]], dtype=np.float32)
    q = softmin(energy)
    tiny = np.finfo(np.float32).tiny
    assert q.sum() == pytest.approx(1.0, abs=1e-6)
    assert q[1, 0] == pytest.approx(np.exp(-1.0) / (1.0 + np.exp(-1.0)), rel=1e-6)
    assert np.all(q >= tiny) and q[3, 0] < 1e-34  # e^-300 would be 0 (or subnormal); it is floored at e^-80


@pytest.mark.parametrize("mean_shift", [True, False])
def test_large_batch_equals_one_robot_at_a_time(mean_shift):
    rng = np.random.default_rng(7)
    n = 40
    side = np.arange(n) % 8, np.arange(n) // 8
    p = 0.3 * np.stack(side, axis=1) + rng.uniform(-0.06, 0.06, (n, 2)) - np.array([1.0, 0.6])
    v, u_last = rng.normal(0, 0.15, (n, 2)), rng.normal(0, 0.2, (n, 2))
    region = RegionView(Shape(np.ones((24, 30), dtype=bool), 0.05), np.array([0.2, 0.1]), 0.4, np.array([0.05, 0.0]))
    scene = Scene(Obstacles.build(circles=[(1.35, 0.3, 0.12)]), region, mean_shift)
    batch = plan(observe(p, v, u_last, np.array([0.1, 0.0]), np.zeros(2), 3), scene, MOVES)
    inside = region.inside(p)
    assert inside.any() and (~inside).any() and batch.sweeps.max() >= 3 and np.any(batch.terms["obstacle"] > 0)
    for i in range(n):
        one = plan(observe(p, v, u_last, np.array([0.1, 0.0]), np.zeros(2), 3, rows=[i]), scene, MOVES)
        assert one.choice[0] == batch.choice[i] and one.sweeps[0] == batch.sweeps[i]
        np.testing.assert_allclose(one.u[0], batch.u[i], atol=1e-12)
        for name in TERMS:
            assert one.terms[name][0] == pytest.approx(batch.terms[name][i], rel=1e-5, abs=1e-6), name


def test_padded_slots_of_a_batch_are_ignored():
    # Two robots see each other; the third slot of each is padding with garbage positions: same plan as k = 1.
    p = np.array([[0.0, 0.0], [0.35, 0.05]])
    v = np.array([[0.1, 0.0], [-0.1, 0.02]])
    full = observe(p, v, np.zeros((2, 2)), np.array([0.1, 0.0]), np.zeros(2), 1)
    pad = lambda a: np.concatenate([a, np.full((2, 2, 2), 7.0)], axis=1)  # noqa: E731
    padded = Observation(
        full.p,
        full.v,
        full.u_last,
        full.v_d,
        full.goal,
        pad(full.nbr_p),
        pad(full.nbr_v),
        pad(full.nbr_u),
        np.concatenate([full.nbr_valid, np.zeros((2, 2), dtype=bool)], axis=1),
    )
    region = RegionView(Shape(np.ones((10, 10), dtype=bool), 0.05), np.array([0.2, 0.0]))
    a, b = plan(full, Scene(region=region), MOVES), plan(padded, Scene(region=region), MOVES)
    np.testing.assert_array_equal(a.choice, b.choice)
    np.testing.assert_allclose(a.terms["total"], b.terms["total"], rtol=1e-6)
