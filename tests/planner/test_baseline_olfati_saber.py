"""Olfati-Saber 2006 Algorithm 3 baseline: building blocks and control terms against hand-computed numbers.

Lab preset: d = 0.4 m = 7 paper units, so one unit L = 0.4/7 = 0.0571429 m; ε = 0.1, a = b = 5, h_α = 0.2,
h_β = 0.9; d_α = ‖7‖_σ = 10(√5.9 − 1) = 14.28992, r_α = ‖8.4‖_σ = 18.38309, d_β = ‖4.2‖_σ = 6.62528,
r′ = 1.2·0.6·0.4 = 0.288 m; c1α = 2, c1γ = 3, c1β = 10, c2 = 2√c1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.baselines import olfati_saber as osb
from planner.errors import InputError
from planner.neighbours import observe
from planner.obstacles import Obstacles
from planner.types import Scene

LAB = osb.PRESETS["default"]
NO_GAMMA = LAB.with_overrides({"c1_gamma": 0})
WALL = Obstacles.build(walls=[[(-1.0, 0.0), (1.0, 0.0)]])  # the x axis from -1 to 1


def solo(p, v=(0.0, 0.0), goal=None, v_d=(0.0, 0.0)):
    """Observation of one robot at p with velocity v, no neighbours; goal defaults to its own position."""
    p = np.array([p], dtype=float)
    z = np.zeros((1, 2))
    return observe(p, np.array([v], dtype=float), z, np.array([v_d]), p if goal is None else np.array([goal]), 3)


def pair(dx):
    """Two robots at rest at (0, 0) and (dx, 0), each other's only neighbour, goal at their own positions."""
    p = np.array([[0.0, 0.0], [dx, 0.0]])
    z = np.zeros((2, 2))
    return observe(p, z, z, z, p, 3)


def test_sigma_norm_and_gradient_at_a_point():
    z = np.array([3.0, 4.0])
    # ‖z‖² = 25: (√(1 + 2.5) − 1)/0.1 = (1.8708287 − 1)/0.1 = 8.708287; σ_ε = z/√3.5 = (1.603567, 2.138090)
    assert osb.sigma_norm(z, 0.1) == pytest.approx(8.708287, abs=1e-6)
    np.testing.assert_allclose(osb.sigma_grad(z, 0.1), [1.603567, 2.138090], atol=1e-6)
    h = 1e-6  # and it is the gradient of the σ-norm
    fd = [(osb.sigma_norm(z + h * e, 0.1) - osb.sigma_norm(z - h * e, 0.1)) / (2 * h) for e in np.eye(2)]
    np.testing.assert_allclose(fd, osb.sigma_grad(z, 0.1), atol=1e-6)


def test_bump_function_values():
    # h = 0.2: 1 on [0, h); at (1+h)/2 = 0.6: ½(1 + cos(π·0.4/0.8)) = ½; at 1: ½(1 + cos π) = 0; 0 outside [0, 1]
    got = osb.rho_h(np.array([0.0, 0.2, 0.6, 1.0, 1.2, -0.1]), 0.2)
    np.testing.assert_allclose(got, [1.0, 1.0, 0.5, 0.0, 0.0, 0.0], atol=1e-12)


def test_phi_sign_and_equilibrium():
    # a = b = 5: c = 0 and φ(z) = 5σ1(z): φ(1) = 5/√2 = 3.535534; uneven a = 2, b = 5 still has φ(0) = 0
    assert osb.phi(np.array(1.0), 5.0, 5.0) == pytest.approx(3.535534, abs=1e-6)
    assert osb.phi(np.array(0.0), 2.0, 5.0) == pytest.approx(0.0, abs=1e-12)
    d_a, r_a = LAB.d_alpha, LAB.r_alpha
    assert (d_a, r_a) == pytest.approx((14.289916, 18.383094), abs=1e-6)
    assert osb.phi_alpha(np.array(10.0), LAB) < 0  # repulsive below d_α
    assert osb.phi_alpha(np.array(d_a), LAB) == pytest.approx(0.0, abs=1e-12)  # the equilibrium
    assert osb.phi_alpha(np.array(16.0), LAB) > 0  # attractive between d_α and r_α
    np.testing.assert_array_equal(osb.phi_alpha(np.array([r_a, r_a + 0.1, 30.0]), LAB), 0.0)  # none beyond r_α


def test_two_agents_closer_than_d_push_apart_by_hand():
    res = osb.plan(pair(0.3), Scene(), NO_GAMMA)
    # 0.3 m = 5.25 units: z = 10(√(1 + 2.75625) − 1) = 9.381047, z/r_α = 0.510308, ρ_0.2 = 0.672490,
    # φ(z − d_α = −4.908868) = −4.899374, n = 5.25/1.938105 = 2.708832:
    # u* = L·c1α·ρ·φ·n = 0.0571429 · 2 · 0.672490 · (−4.899374) · 2.708832 = −1.020001 m/s² (along +x)
    np.testing.assert_allclose(res.u_star, [[-1.020001, 0.0], [1.020001, 0.0]], atol=1e-6)
    np.testing.assert_allclose(res.u, [[-0.7, 0.0], [0.7, 0.0]], atol=1e-12)  # clipped to u_max
    np.testing.assert_allclose(res.terms["alpha_grad"], [1.020001, 1.020001], atol=1e-6)
    np.testing.assert_array_equal(res.choice, [-1, -1])
    np.testing.assert_array_equal(res.sweeps, [0, 0])


def test_two_agents_farther_than_d_pull_together_and_beyond_r_ignore():
    res = osb.plan(pair(0.45), Scene(), NO_GAMMA)
    # 0.45 m = 7.875 units: z = 16.835727, z/r_α = 0.915827, ρ = 0.027068, φ(2.545812) = 4.653845,
    # n = 2.934521: u* = 0.0571429 · 2 · 0.027068 · 4.653845 · 2.934521 = 0.042247 m/s² towards the other
    np.testing.assert_allclose(res.u_star, [[0.042247, 0.0], [-0.042247, 0.0]], atol=1e-6)
    far = osb.plan(pair(0.5), Scene(), NO_GAMMA)  # 0.5 m > r = 0.48 m
    np.testing.assert_array_equal(far.u_star, 0.0)


def test_consensus_term_matches_velocities():
    p = np.array([[0.0, 0.0], [0.4, 0.0]])
    v = np.array([[0.0, 0.0], [0.0, 0.2]])
    res = osb.plan(observe(p, v, np.zeros((2, 2)), v, p, 3), Scene(), NO_GAMMA)
    # at d: a_ij = ρ_0.2(14.289916/18.383094 = 0.777340) = ½(1 + cos(π·0.577340/0.8)) = 0.179265;
    # robot 0: c2α a_ij (p_1 − p_0) = 2√2 · 0.179265 · 0.2 = 0.101408 m/s² along +y (gradient is 0 at d)
    np.testing.assert_allclose(res.u_star[0], [0.0, 0.101408], atol=1e-6)
    np.testing.assert_allclose(res.u_star[1], [0.0, -0.101408], atol=1e-6)


def test_gamma_term_pulls_to_the_goal_and_matches_its_velocity():
    res = osb.plan(solo((0.0, 0.0), goal=(1.0, 0.0)), Scene(), LAB)
    # q − q_r = −1 m = −17.5 units: −c1γ σ1 = 3 · 17.5/√307.25 = 2.995121 units/s² = 0.171150 m/s²
    np.testing.assert_allclose(res.u_star, [[0.171150, 0.0]], atol=1e-6)
    moving = osb.plan(solo((0.0, 0.0), v=(0.1, 0.0), v_d=(0.0, 0.0)), Scene(), LAB)
    # at the goal: −c2γ (p − p_r) = −2√3 · 0.1 = −0.346410 m/s² (the unit cancels)
    np.testing.assert_allclose(moving.u_star, [[-0.346410, 0.0]], atol=1e-6)
    assert moving.terms["gamma"][0] == pytest.approx(0.346410, abs=1e-6)


def test_beta_term_pushes_away_from_a_wall_and_keeps_tangential_velocity():
    res = osb.plan(solo((0.0, 0.15)), Scene(WALL), NO_GAMMA)
    # 0.15 m = 2.625 units: z = 10(√1.6890625 − 1) = 2.996396, z/d_β = 0.452267 < h_β so b = ρ = 1,
    # φ_β = σ1(−3.628885) − 1 = −1.964064, ‖n̂‖ = 2.625/1.299639 = 2.019792:
    # u* = L · 10 · 1.964064 · 2.019792 = 2.266858 m/s², +y (away from the wall)
    np.testing.assert_allclose(res.u_star, [[0.0, 2.266858]], atol=1e-5)
    towards = osb.plan(solo((0.0, 0.15), v=(0.1, -0.1)), Scene(WALL), NO_GAMMA)
    # β-agent velocity p̂ = P p = (0.1, 0): c2β (p̂ − p) = 2√10 · (0, 0.1) = (0, 0.632456) added; x untouched
    np.testing.assert_allclose(towards.u_star, [[0.0, 2.266858 + 0.632456]], atol=1e-5)
    out_of_range = osb.plan(solo((0.0, 0.3)), Scene(WALL), NO_GAMMA)  # 0.3 m > r′ = 0.288 m
    np.testing.assert_array_equal(out_of_range.u_star, 0.0)


def test_beta_term_pushes_away_from_a_circle_with_mu_projection():
    circle = Obstacles.build(circles=[(0.0, 0.0, 0.2)])
    res = osb.plan(solo((0.35, 0.0), v=(0.0, 0.1)), Scene(circle), NO_GAMMA)
    # surface 0.15 m away: the same gradient as the wall, +x; μ = 0.2/0.35 = 0.571429 and p̂ = μ P p = μ p:
    # c2β (μ − 1) p = 2√10 · (−0.428571) · 0.1 = −0.271052 along y
    np.testing.assert_allclose(res.u_star, [[2.266858, -0.271052]], atol=1e-5)
    inside = osb.plan(solo((0.15, 0.0)), Scene(circle), NO_GAMMA)  # 0.05 m inside: pushed out, not in
    assert inside.u_star[0, 0] > 0 and inside.u_star[0, 1] == pytest.approx(0.0, abs=1e-12)


def test_paper_preset_is_the_lab_preset_at_paper_scale():
    # Lengths × 7/0.4 with the paper preset (d = 7 m, no limits) give the same law: u × 7/0.4.
    rng = np.random.default_rng(3)
    p = rng.uniform(-0.6, 0.6, (6, 2))
    v = rng.uniform(-0.2, 0.2, (6, 2))
    goal = np.array([1.0, 0.5])
    s = 7.0 / 0.4

    def course(k: float) -> Scene:
        return Scene(Obstacles.build(circles=[(0.8 * k, 0.0, 0.2 * k)], walls=[[(-k, -0.7 * k), (k, -0.7 * k)]]))

    z = np.zeros_like(p)
    lab = osb.plan(observe(p, v, z, v, goal, 3), course(1.0), LAB)
    paper = osb.plan(observe(s * p, s * v, z, s * v, s * goal, 3), course(s), osb.PRESETS["paper"])
    np.testing.assert_allclose(paper.u_star, s * lab.u_star, rtol=1e-9, atol=1e-12)
    assert np.abs(lab.u_star).max() > 0.1  # the configuration does exercise the law


def test_lab_preset_keeps_the_paper_ratios_and_gain_order():
    assert (LAB.d, LAB.r_ratio, LAB.d_prime_ratio, LAB.r_prime_ratio) == (0.4, 1.2, 0.6, 1.2)
    assert (LAB.eps, LAB.a, LAB.b, LAB.h_alpha, LAB.h_beta) == (0.1, 5.0, 5.0, 0.2, 0.9)
    assert LAB.c1_alpha < LAB.c1_gamma < LAB.c1_beta
    assert LAB.r_prime == pytest.approx(0.288)


def test_velocity_command_is_v_plus_u_dt_cmd():
    res = osb.plan(solo((0.0, 0.0), v=(0.1, 0.0), goal=(0.0, 1.0), v_d=(0.1, 0.0)), Scene(), LAB)
    # u* = (0, 0.171150) (γ pull, 1 m away), unclipped: v_cmd = (0.1, 0) + 0.35 · u = (0.1, 0.059903)
    np.testing.assert_allclose(res.v_cmd, [[0.1, 0.059903]], atol=1e-6)


@pytest.mark.parametrize(
    ("overrides", "culprit"),
    [
        ({"eps": -1.0}, "eps"),
        ({"h_alpha": 1.5}, "h_alpha"),
        ({"h_beta": 0.0}, "h_beta"),
        ({"d": math.nan}, "d"),
        ({"c1_beta": -2.0}, "c1_beta"),
        ({"u_max": 0.0}, "u_max"),
        ({"a": 6.0}, "a"),
        ({"d": "far"}, "d"),
        ({"dt_cmd": True}, "dt_cmd"),
        ({"c_alpha": 1.0}, "c_alpha"),
    ],
)
def test_bad_parameters_name_the_field(overrides, culprit):
    with pytest.raises(InputError, match=culprit):
        LAB.with_overrides(overrides)


def test_string_overrides_are_numbers():
    params = LAB.with_overrides({"d": "0.5", "v_max": "inf"})
    assert params.d == 0.5 and params.v_max == math.inf and params.unit == pytest.approx(0.5 / 7)
