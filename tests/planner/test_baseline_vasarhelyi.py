"""Vásárhelyi 2018 baseline: braking curve, repulsion, friction and shill terms against hand-computed numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.baselines import vasarhelyi as vsk
from planner.errors import InputError
from planner.neighbours import observe
from planner.obstacles import Obstacles
from planner.types import Scene

LAB = vsk.PRESETS["default"]
# Round numbers for hand checks: no repulsion unless asked, friction slack 0.05 m/s, braking a = 1, p = 2.
ROUND = LAB.with_overrides(
    {
        "p_rep": 0.0,
        "c_frict": 0.5,
        "v_frict": 0.05,
        "r0_frict": 0.2,
        "a_frict": 1.0,
        "p_frict": 2.0,
        "v_shill": 1.0,
        "r0_shill": 0.05,
        "a_shill": 1.0,
        "p_shill": 2.0,
        "v_max": 2.0,
        "u_max": 100.0,
    }
)


def swarm(p, v, v_d=(0.0, 0.0)):
    p, v = np.asarray(p, dtype=float), np.asarray(v, dtype=float)
    return observe(p, v, np.zeros_like(p), np.asarray(v_d, dtype=float), p, 3)


def test_braking_curve_three_branches():
    # a = 2, p = 4, a/p = 0.5: r ≤ 0 -> 0; r = 0.1: r·p = 0.4 < 0.5 -> 0.4; r = 1: √(2·2·1 − 0.25) = 1.936492
    got = vsk.braking_curve(np.array([-1.0, 0.0, 0.1, 1.0]), 2.0, 4.0)
    np.testing.assert_allclose(got, [0.0, 0.0, 0.4, 1.936492], atol=1e-6)
    # continuous where the branches meet, r = a/p² = 0.125: both give a/p = 0.5
    assert vsk.braking_curve(np.array([0.125 - 1e-9, 0.125 + 1e-9]), 2.0, 4.0) == pytest.approx([0.5, 0.5], abs=1e-6)


def test_repulsion_by_hand_for_two_robots():
    params = ROUND.with_overrides({"p_rep": 1.0, "r0_rep": 0.5, "c_frict": 0.0})
    res = vsk.plan(swarm([[0.0, 0.0], [0.3, 0.0]], np.zeros((2, 2))), Scene(), params)
    # p_rep (r0 − r) = 1 · (0.5 − 0.3) = 0.2 m/s, each away from the other
    np.testing.assert_allclose(res.v_cmd, [[-0.2, 0.0], [0.2, 0.0]], atol=1e-12)
    np.testing.assert_allclose(res.terms["rep"], [0.2, 0.2], atol=1e-12)
    # u = (v_des − v)/τ_acc = ∓0.2/0.1 = ∓2 m/s²
    np.testing.assert_allclose(res.u, [[-2.0, 0.0], [2.0, 0.0]], atol=1e-12)
    beyond = vsk.plan(swarm([[0.0, 0.0], [0.6, 0.0]], np.zeros((2, 2))), Scene(), params)
    np.testing.assert_array_equal(beyond.v_cmd, 0.0)


def test_friction_only_above_the_braking_allowance():
    p = [[0.0, 0.0], [0.3, 0.0]]
    # r − r0_frict = 0.1: r·p = 0.2 < a/p = 0.5, so D = 0.2 and v_ij^max = max(0.05, 0.2) = 0.2 m/s.
    fast = vsk.plan(swarm(p, [[0.0, 0.0], [0.3, 0.0]]), Scene(), ROUND)
    # relative speed 0.3 > 0.2: robot 0 gets C (0.3 − 0.2) along v_1 − v_0 = 0.5 · 0.1 = 0.05 m/s (+x)
    np.testing.assert_allclose(fast.terms["frict"], [0.05, 0.05], atol=1e-12)
    # the desired velocity is the sum of the terms alone (v_d = 0 here), not added to the current velocity
    np.testing.assert_allclose(fast.v_cmd, [[0.05, 0.0], [-0.05, 0.0]], atol=1e-12)
    slow = vsk.plan(swarm(p, [[0.0, 0.0], [0.15, 0.0]]), Scene(), ROUND)  # 0.15 ≤ 0.2: no friction
    np.testing.assert_array_equal(slow.terms["frict"], 0.0)
    near = [[0.0, 0.0], [0.15, 0.0]]  # r − r0_frict < 0: D = 0, so the slack v_frict = 0.05 m/s applies
    slack = vsk.plan(swarm(near, [[0.0, 0.0], [0.1, 0.0]]), Scene(), ROUND)
    np.testing.assert_allclose(slack.terms["frict"], [0.025, 0.025], atol=1e-12)  # 0.5 · (0.1 − 0.05)
    within = vsk.plan(swarm(near, [[0.0, 0.0], [0.04, 0.0]]), Scene(), ROUND)
    np.testing.assert_array_equal(within.terms["frict"], 0.0)
    far = vsk.plan(swarm([[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [0.5, 0.0]]), Scene(), ROUND)
    # 1 m apart: D(0.8) = √(1.6 − 0.25) = 1.161895 > 0.5, so even 0.5 m/s of difference is allowed
    np.testing.assert_array_equal(far.terms["frict"], 0.0)


def test_shill_term_near_a_wall_by_hand():
    wall = Obstacles.build(walls=[[(-1.0, 0.0), (1.0, 0.0)]])
    res = vsk.plan(swarm([[0.0, 0.1]], [[0.0, 0.0]]), Scene(wall), ROUND)
    # shill at (0, 0) moving (0, 1); r − r0 = 0.05: r·p = 0.1 < 0.5 -> allowance 0.1; (1 − 0.1) · (0, 1)
    np.testing.assert_allclose(res.v_cmd, [[0.0, 0.9]], atol=1e-12)
    np.testing.assert_allclose(res.terms["shill"], [0.9], atol=1e-12)
    far = vsk.plan(swarm([[0.0, 3.0]], [[0.0, 0.0]]), Scene(wall), ROUND)  # D(2.95) = 2.377 > 1: nothing
    np.testing.assert_array_equal(far.v_cmd, 0.0)


def test_shill_term_with_the_lab_preset_near_a_wall():
    wall = Obstacles.build(walls=[[(-1.0, 0.0), (1.0, 0.0)]])
    res = vsk.plan(swarm([[0.0, 0.1]], [[0.0, 0.0]]), Scene(wall), LAB)
    # r − r0_shill = 0.0952 m, r·p = 1.207 > a/p = 0.048612: allowance √(2·0.616327·0.0952 − 0.048612²) =
    # 0.339095 m/s; v_shill = 0.777143: shill (0, 0.438048) m/s, cut off at v_max = 0.4
    np.testing.assert_allclose(res.terms["shill"], [0.438048], atol=1e-6)
    np.testing.assert_allclose(res.v_cmd, [[0.0, 0.4]], atol=1e-12)


def test_shill_points_out_of_circles_and_polygons():
    circle = Obstacles.build(circles=[(0.0, 0.0, 0.4)])
    res = vsk.plan(swarm([[0.5, 0.0]], [[0.0, 0.0]]), Scene(circle), ROUND)
    # 0.1 m from the surface: allowance D(0.05) = 0.1 -> (0.9, 0) along the outward normal
    np.testing.assert_allclose(res.v_cmd, [[0.9, 0.0]], atol=1e-12)
    square = Obstacles.build(polygons=[[(0.0, -1.0), (1.0, -1.0), (1.0, 1.0), (0.0, 1.0)]])
    inside = vsk.plan(swarm([[0.15, 0.0]], [[0.0, 0.0]]), Scene(square), ROUND)
    # 0.15 m inside: the signed distance gives allowance 0 (not D(0.1) = 0.2), the full v_shill out (−x)
    np.testing.assert_allclose(inside.v_cmd, [[-1.0, 0.0]], atol=1e-12)


def test_self_propulsion_is_v_d_and_output_is_capped():
    cruise = vsk.plan(swarm([[0.0, 0.0]], [[0.2, 0.0]], v_d=[0.2, 0.0]), Scene(), LAB)
    np.testing.assert_allclose(cruise.v_cmd, [[0.2, 0.0]], atol=1e-12)
    np.testing.assert_allclose(cruise.u, 0.0, atol=1e-12)
    assert cruise.terms["self"][0] == pytest.approx(0.2)
    fast = vsk.plan(swarm([[0.0, 0.0]], [[0.0, 0.0]], v_d=[0.6, 0.8]), Scene(), LAB)
    # sum (0.6, 0.8) cut off at v_max = 0.4: (0.24, 0.32); u = v_des/τ = (2.4, 3.2) clipped to 0.7: (0.42, 0.56)
    np.testing.assert_allclose(fast.v_cmd, [[0.24, 0.32]], atol=1e-12)
    np.testing.assert_allclose(fast.u, [[0.42, 0.56]], atol=1e-12)
    np.testing.assert_allclose(fast.u_star, [[6.0, 8.0]], atol=1e-12)  # (unclipped sum − v)/τ_acc


def test_lab_preset_is_the_scaled_paper_set():
    # lengths × 0.016, speeds × 0.4/7, slopes × 3.571429, accelerations × 0.204082
    assert (LAB.r0_rep, LAB.r0_frict, LAB.r0_shill) == pytest.approx((0.4, 1.3648, 0.0048))
    assert (LAB.v_frict, LAB.v_shill, LAB.v_max) == pytest.approx((0.036, 0.777143, 0.4), abs=1e-6)
    assert (LAB.p_rep, LAB.p_frict, LAB.p_shill) == pytest.approx((1.428571, 11.428571, 12.678571), abs=1e-6)
    assert (LAB.a_frict, LAB.a_shill) == pytest.approx((0.848980, 0.616327), abs=1e-6)
    assert (LAB.u_max, LAB.c_frict, LAB.tau_acc) == (0.7, 0.05, 0.1)


def test_scaled_model_gives_scaled_velocities():
    rng = np.random.default_rng(5)
    p = rng.uniform(-0.5, 0.5, (7, 2))
    v = rng.uniform(-0.3, 0.3, (7, 2))
    v_d = np.array([0.25, 0.1])
    length, speed = 3.0, 2.0

    def course(s: float) -> Scene:
        return Scene(Obstacles.build(circles=[(0.7 * s, 0.0, 0.2 * s)], walls=[[(-s, -0.6 * s), (s, -0.6 * s)]]))

    z = np.zeros_like(p)
    small = vsk.plan(observe(p, v, z, v_d, p, 3), course(1.0), LAB)
    large_obs = observe(length * p, speed * v, z, speed * v_d, length * p, 3)
    large = vsk.plan(large_obs, course(length), LAB.scaled(length, speed))
    np.testing.assert_allclose(large.v_cmd, speed * small.v_cmd, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(large.u, speed**2 / length * small.u, rtol=1e-9, atol=1e-12)
    assert small.terms["rep"].max() > 0 and small.terms["shill"].max() > 0  # the terms are exercised


@pytest.mark.parametrize(
    ("overrides", "culprit"),
    [
        ({"p_frict": 0.0}, "p_frict"),
        ({"a_shill": -1.0}, "a_shill"),
        ({"c_frict": math.nan}, "c_frict"),
        ({"tau_acc": math.inf}, "tau_acc"),
        ({"v_max": -0.4}, "v_max"),
        ({"r0_rep": "wide"}, "r0_rep"),
        ({"v_flock": 0.3}, "v_flock"),
    ],
)
def test_bad_parameters_name_the_field(overrides, culprit):
    with pytest.raises(InputError, match=culprit):
        LAB.with_overrides(overrides)
