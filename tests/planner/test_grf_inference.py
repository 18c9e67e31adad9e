"""Mean-field sweeps worked by hand, and the pairwise tables checked against planner.energies."""

import numpy as np
import pytest

from planner.candidates import candidate_inputs, predict
from planner.energies import psi_a, psi_inter
from planner.inference import PairTables, Scratch, mean_field, pair_tables, softmin

# A 3-candidate star with one neighbour (k = 1, M = 1), tables laid out (k, C, C, M).
T = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [2.0, 0.0, 0.0]])


def _star(table_i, table_j, m=1):
    none = np.zeros(0, dtype=np.int64)
    return PairTables(
        np.repeat(table_i[None, :, :, None], m, 3),
        np.repeat(table_j[None, :, :, None], m, 3),
        none,
        np.zeros((1, 3, 3, 0)),
    )


def test_one_sweep_by_hand():
    # Sweep 1 starts from Q_j uniform: E_i(a) = unary_i(a) + w·Σ_b T[a, b]/3 = [0 + 1/3, 1 + 0, 2 + 2/3];
    # exp(−E_i) = [0.716531, 0.367879, 0.069483], Z = 1.153894 -> Q_i = [0.620968, 0.318816, 0.060216].
    # Then Q_j from the new Q_i: E_j(b) = Σ_a Q_i(a) T[a, b] = [2·0.060216, 0.620968, 0] = [0.120433, 0.620968, 0];
    # exp(−E_j) = [0.886537, 0.537424, 1], Z = 2.423961 -> Q_j = [0.365739, 0.221713, 0.412548].
    field = mean_field(
        np.array([[0.0], [1.0], [2.0]]),
        np.zeros((1, 3, 1)),
        _star(T, T),
        np.ones(1),
        np.ones((1, 1)),
        np.ones((1, 1), dtype=bool),
        tol=1e-12,
        max_sweeps=1,
    )
    np.testing.assert_allclose(field.q_i[:, 0], [0.62096794, 0.31881557, 0.06021648], atol=1e-7)
    np.testing.assert_allclose(field.q_j[0, :, 0], [0.36573884, 0.22171318, 0.41254798], atol=1e-7)
    assert field.sweeps.tolist() == [1]


def test_weight_scales_the_pairwise_term():
    # w_o,i = 0: the neighbour is ignored and Q_i is the unary softmax
    # exp(−[0, 1, 2])/Z = [1, 0.367879, 0.135335]/1.503215 = [0.665241, 0.244728, 0.090031].
    field = mean_field(
        np.array([[0.0], [1.0], [2.0]]),
        np.zeros((1, 3, 1)),
        _star(T, T),
        np.zeros(1),
        np.ones((1, 1)),
        np.ones((1, 1), dtype=bool),
        tol=1e-12,
        max_sweeps=3,
    )
    np.testing.assert_allclose(field.q_i[:, 0], [0.66524096, 0.24472847, 0.09003057], atol=1e-7)


def test_converged_marginals_are_a_fixed_point():
    rng = np.random.default_rng(0)
    ti, tj = rng.uniform(0, 3, (3, 3)), rng.uniform(0, 3, (3, 3))
    ui, uj = rng.uniform(0, 2, (3, 1)), rng.uniform(0, 2, (1, 3, 1))
    field = mean_field(
        ui, uj, _star(ti, tj), np.ones(1), np.ones((1, 1)), np.ones((1, 1), dtype=bool), tol=1e-9, max_sweeps=200
    )
    qi, qj = field.q_i[:, 0], field.q_j[0, :, 0]
    again_i = softmin((ui[:, 0] + ti @ qj)[:, None])[:, 0]
    again_j = softmin((uj[0, :, 0] + qi @ tj)[:, None])[:, 0]
    np.testing.assert_allclose(again_i, qi, atol=1e-8)
    np.testing.assert_allclose(again_j, qj, atol=1e-8)
    assert 2 <= field.sweeps[0] < 200


def test_lonely_and_padded_cliques_skip_the_sweeps():
    # Clique 0 has a valid neighbour, clique 1 only a padded one: its Q_i is the unary softmax, 0 sweeps,
    # and its padded Q_j stays 0.
    ui = np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]])
    field = mean_field(
        ui,
        np.zeros((1, 3, 2)),
        _star(T, T, m=2),
        np.ones(2),
        np.ones((1, 2)),
        np.array([[True, False]]),
        tol=1e-6,
        max_sweeps=10,
    )
    np.testing.assert_allclose(field.q_i[:, 1], [0.66524096, 0.24472847, 0.09003057], atol=1e-7)
    assert field.sweeps[1] == 0 and field.sweeps[0] >= 1
    assert np.all(field.q_j[0, :, 1] == 0.0)


def _scene(seed=1, m=3, k=2, t=0.5, v_max=0.4):
    """Random stars in the component-first layout of pair_tables, plus the same states row-major."""
    rng = np.random.default_rng(seed)
    u = candidate_inputs(6, 1 / 6, 0.7)
    pos = rng.uniform(-0.3, 0.3, (2, 1 + k, m))
    vel = rng.normal(0, 0.2, (2, 1 + k, m))
    pp, vp = predict(pos[:, :, None, :], vel[:, :, None, :], u.T[:, None, :, None], t, v_max, axis=0)
    speed = np.hypot(vp[0], vp[1])
    return pos, vel, pp, vp, speed, np.arctan2(vp[1], vp[0])


def test_tables_equal_the_energies_at_predicted_states():
    k_a, r_a, k_align, k_l, t = 7.0, 0.3, 0.2, 4.0, 0.5
    pos, vel, pp, vp, speed, theta = _scene(t=t)
    reach = np.full(pos.shape[1:], 10.0)  # every pair can touch: repulsion everywhere
    valid = np.ones((2, 3), dtype=bool)
    tab = pair_tables(pp, speed, theta, reach, pos, valid, k_a, r_a, k_align, k_l, t)
    # Row-major states: robot i's candidate a against neighbour j's candidate b.
    pi, vi = pp[:, 0].transpose(2, 1, 0)[:, None, :, None, :], vp[:, 0].transpose(2, 1, 0)[:, None, :, None, :]
    pj, vj = pp[:, 1:].transpose(3, 1, 2, 0)[:, :, None, :, :], vp[:, 1:].transpose(3, 1, 2, 0)[:, :, None, :, :]
    want_i = psi_inter(pi, vi, pj, vj, k_a, r_a, k_align, k_l, t)  # (M, k, C, C)
    want_j = psi_inter(pj, vj, pi, vi, k_a, r_a, k_align, k_l, t)
    np.testing.assert_allclose(np.moveaxis(tab.psi_i, -1, 0), want_i, rtol=2e-5, atol=2e-5)
    np.testing.assert_allclose(np.moveaxis(tab.psi_j, -1, 0), want_j, rtol=2e-5, atol=2e-5)
    rep = psi_a(np.linalg.norm(pi - pj, axis=-1), k_a, r_a)
    np.testing.assert_allclose(np.moveaxis(tab.rep, -1, 0), rep, atol=2e-5)
    assert rep.max() > 1.0 and (want_i != want_j).any()  # the scene really has repulsion and asymmetric alignment


def test_reach_bound_skips_only_zero_repulsion():
    # Spread the stars out: with the true reach bound some robots need no repulsion; the tables must equal
    # those computed with repulsion for every pair (where it is then exactly 0).
    pos, vel, pp, vp, speed, theta = _scene(seed=2, m=8)
    shift = np.array([[0.0, 0, 0, 5, 5, 5, 5, 5], [0, 0, 0, 0, 0, 0, 0, 0]])
    spread = np.array([0.0, 1.5, 3.0])[None, :, None]  # neighbours 1.5 m and 3 m away for robots 3..7
    pos = pos + shift[:, None, :] + np.where(shift[:, None, :] > 0, spread, 0.0)
    pp = pp + (shift[:, None, :] + np.where(shift[:, None, :] > 0, spread, 0.0))[:, :, None, :]
    s0 = np.hypot(vel[0], vel[1])
    reach = 0.25 * (s0 + np.minimum(s0 + 0.35, 0.4))
    valid = np.ones((2, 8), dtype=bool)
    args = (7.0, 0.3, 0.2, 4.0, 0.5)
    fast = pair_tables(pp, speed, theta, reach, pos, valid, *args)
    full = pair_tables(pp, speed, theta, np.full_like(reach, 10.0), pos, valid, *args)
    assert len(fast.cols) < 8 and len(full.cols) == 8
    np.testing.assert_allclose(fast.psi_i, full.psi_i, atol=1e-6)
    np.testing.assert_allclose(fast.psi_j, full.psi_j, atol=1e-6)


def test_scratch_reuses_buffers():
    pos, vel, pp, vp, speed, theta = _scene()
    scratch = Scratch()
    valid = np.ones((2, 3), dtype=bool)
    a = pair_tables(pp, speed, theta, np.full((3, 3), 10.0), pos, valid, 7.0, 0.3, 0.2, 4.0, 0.5, scratch)
    first = a.psi_i.copy()
    b = pair_tables(pp, speed, theta, np.full((3, 3), 10.0), pos, valid, 7.0, 0.3, 0.2, 4.0, 0.5, scratch)
    assert b.psi_i is a.psi_i and np.array_equal(b.psi_i, first)
    fresh = pair_tables(pp, speed, theta, np.full((3, 3), 10.0), pos, valid, 7.0, 0.3, 0.2, 4.0, 0.5)
    assert fresh.psi_i is not a.psi_i


@pytest.mark.parametrize("at_rest", [0, 1])
def test_alignment_ignores_a_node_at_rest(at_rest):
    # A node whose velocity and candidate are both 0 has no heading: Δθ := 0, so ψ_align = k_align = 0.2.
    pos, vel, pp, vp, speed, theta = _scene(m=1, k=1)
    speed[at_rest, 0, 0] = 0.0
    theta[at_rest, 0, 0] = 2.0  # arbitrary: must not matter
    tab = pair_tables(
        pp,
        speed,
        theta,
        np.zeros((2, 1)),
        pos + 50.0 * np.array([0, 1])[None, :, None],
        np.ones((1, 1), dtype=bool),
        7.0,
        0.3,
        0.2,
        4.0,
        0.5,
    )
    for table in (tab.psi_i, tab.psi_j):
        line = table[0, 0, :, 0] if at_rest == 0 else table[0, :, 0, 0]
        np.testing.assert_allclose(line, 0.2, rtol=1e-6)
