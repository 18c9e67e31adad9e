"""The candidate set (eq. discretizedInput) and the double-integrator prediction."""

import math

import numpy as np
import pytest

from planner.candidates import candidate_inputs, clip_speed, predict


def test_table_one_gives_25_candidates():
    u = candidate_inputs(6, 1 / 6, 0.7)
    # u_max/Δu = 4.2 -> magnitudes 1/6, 2/6, 3/6, 4/6 (5/6 > 0.7): 1 + 6·4 = 25.
    assert u.shape == (25, 2)
    assert np.all(u[0] == 0.0)
    mags = np.linalg.norm(u[1:], axis=1)
    np.testing.assert_allclose(np.sort(np.unique(np.round(mags, 12))), [1 / 6, 2 / 6, 3 / 6, 4 / 6])
    assert np.all(np.bincount(np.rint(mags * 6).astype(int))[1:] == 6)
    # Direction k = 1 is e_u(π/3) = [sin 60°, cos 60°] = [0.866025, 0.5], at magnitudes Δu..4Δu (rows 1..4);
    # k = 6 is e_u(2π) = [0, 1] (rows 21..24).
    np.testing.assert_allclose(u[1:5] / mags[:4, None], [[math.sqrt(3) / 2, 0.5]] * 4, atol=1e-12)
    np.testing.assert_allclose(u[21:25] / mags[20:24, None], [[0.0, 1.0]] * 4, atol=1e-12)
    np.testing.assert_allclose(u[4], [4 / 6 * math.sqrt(3) / 2, 4 / 6 * 0.5])


def test_candidates_are_cached_and_read_only():
    u = candidate_inputs(6, 1 / 6, 0.7)
    assert candidate_inputs(6, 1 / 6, 0.7) is u
    with pytest.raises(ValueError):
        u[0, 0] = 1.0


def test_magnitude_at_u_max_is_kept():
    # Δu = 0.35, u_max = 0.7: 0.35 and 0.70 (= u_max within 1e-9); n_a = 2: e_u(π) = [0, −1], e_u(2π) = [0, 1].
    u = candidate_inputs(2, 0.35, 0.7)
    np.testing.assert_allclose(u, [[0, 0], [0, -0.35], [0, -0.7], [0, 0.35], [0, 0.7]], atol=1e-12)


def test_prediction_is_the_double_integrator():
    # p = 0, v = (0.2, 0), u = (0, 0.5), t = 0.5: v' = (0.2, 0.25); p' = v t + ½ u t² = (0.1, 0.0625).
    p, v = np.zeros((3, 1, 2)), np.tile([0.2, 0.0], (3, 1, 1))
    u = np.array([[0.0, 0.5], [0.0, 0.0]])
    pp, vp = predict(p, v, u, 0.5)
    assert pp.shape == vp.shape == (3, 2, 2)
    np.testing.assert_allclose(vp[:, 0], [[0.2, 0.25]] * 3)
    np.testing.assert_allclose(pp[:, 0], [[0.1, 0.0625]] * 3)
    np.testing.assert_allclose(pp[:, 1], [[0.1, 0.0]] * 3)


def test_prediction_clips_the_speed():
    # v + u t = (0.2, 0.25), ‖·‖ = 0.320156 > 0.3 -> v' = (0.2, 0.25)·0.3/0.320156 = (0.187409, 0.234261);
    # p' = ½(v + v')t = (0.096852, 0.058565).
    pp, vp = predict(np.zeros((1, 2)), np.array([[0.2, 0.0]]), np.array([[0.0, 0.5]]), 0.5, v_max=0.3)
    np.testing.assert_allclose(vp, [[0.1874085, 0.2342606]], atol=1e-6)
    np.testing.assert_allclose(pp, [[0.0968521, 0.0585652]], atol=1e-6)


def test_component_first_axis_matches_last_axis():
    rng = np.random.default_rng(3)
    p, v, u = rng.normal(size=(4, 1, 2)), rng.normal(0, 0.3, size=(4, 1, 2)), candidate_inputs(6, 1 / 6, 0.7)
    pp, vp = predict(p, v, u, 0.4, v_max=0.4)
    pp0, vp0 = predict(np.moveaxis(p, -1, 0), np.moveaxis(v, -1, 0), u.T[:, None, :], 0.4, v_max=0.4, axis=0)
    np.testing.assert_allclose(np.moveaxis(pp0, 0, -1), pp)
    np.testing.assert_allclose(np.moveaxis(vp0, 0, -1), vp)
    assert np.linalg.norm(vp, axis=-1).max() <= 0.4 + 1e-12


def test_clip_speed_returns_the_norm():
    v, speed = clip_speed(np.array([[3.0, 4.0], [0.3, 0.0]]), 1.0)
    np.testing.assert_allclose(v, [[0.6, 0.8], [0.3, 0.0]])
    np.testing.assert_allclose(speed, [1.0, 0.3])
