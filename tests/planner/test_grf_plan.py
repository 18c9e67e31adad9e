"""plan(): behaviour of the GRF step (numbers in the comments), batching, result layout, shape energies."""

import math

import numpy as np
import pytest

from planner.candidates import candidate_inputs, predict
from planner.energies import psi_acc, psi_ri, psi_ro, psi_vel
from planner.neighbours import observe
from planner.obstacles import Obstacles
from planner.params import preset
from planner.plan import TERMS, plan
from planner.shapes import RegionView, Shape
from planner.types import Observation, Scene

SIM2 = preset("sim2")
# The literal Table I presets barely move a robot (paper_notes "A warning"); behaviour tests use this explicit
# reading instead of the tunable "calibrated" preset: judged 0.5 s ahead, cheaper acceleration, stronger ψ_a, ψ_vel.
MOVES = SIM2.with_overrides({"t_eval": 0.5, "k_acc": 1.0, "k_a": 7.0, "k_vel": 1.0})


def lone(p, v, u_last=(0.0, 0.0), v_d=(0.0, 0.0)):
    """Observation of one robot with no neighbours (k = 3 padded slots)."""
    row = lambda x: np.asarray(x, dtype=float).reshape(1, 2)  # noqa: E731
    pad = np.zeros((1, 3, 2))
    return Observation(row(p), row(v), row(u_last), row(v_d), row(p), pad, pad, pad, np.zeros((1, 3), dtype=bool))


def test_literal_preset_keeps_a_lone_robot_still():
    # At rest with v_d = (0.3, 0), t_p = 0.15: the best move (1/6 m/s² at 30°) lowers ψ_vel by 0.07(e^0.15 − e^0.139)
    # ≈ 0.0009 but costs ψ_acc 10(e^(1/42) − 1) ≈ 0.24 more than u = 0, so u* = 0 and the robot stays.
    r = plan(lone([0, 0], [0, 0], v_d=[0.3, 0]), Scene(), SIM2)
    assert r.choice.tolist() == [0] and np.all(r.u == 0) and np.all(r.v_cmd == 0)
    assert r.terms["acc"][0] == pytest.approx(20.0)  # 10(e^0 + e^0)


def test_lone_robot_accelerates_toward_v_d():
    r = plan(lone([0, 0], [0, 0], v_d=[0.3, 0]), Scene(), MOVES)
    u = r.u_star[0]
    # The candidate directions nearest to +x are e_u(π/3) and e_u(2π/3), 30° either side.
    assert np.linalg.norm(u) > 0 and math.degrees(math.atan2(abs(u[1]), u[0])) == pytest.approx(30.0)
    assert r.u[0] == pytest.approx(0.9 * u)  # (1 − α)·0 + α·u*, α = 0.9
    assert r.v_cmd[0] == pytest.approx(0.15 * r.u[0])  # v + u t_p from rest
    assert r.sweeps.tolist() == [0]


def test_terms_of_a_lone_robot_are_its_energies():
    p, v, u_last, v_d = [0.5, -0.2], [0.1, 0.05], [0.2, -0.1], [0.3, 0.0]
    r = plan(lone(p, v, u_last, v_d), Scene(), MOVES)
    u = r.u_star[0]
    _, vp = predict(np.array(p)[None], np.array(v)[None], u[None], MOVES.horizon, MOVES.v_max)
    assert r.terms["acc"][0] == pytest.approx(psi_acc(u, u_last, MOVES.k_acc, MOVES.k_c, MOVES.k_d))
    assert r.terms["vel"][0] == pytest.approx(psi_vel(vp[0], v_d, MOVES.k_vel, MOVES.k_v))
    assert r.terms["total"][0] == pytest.approx(r.terms["acc"][0] + r.terms["vel"][0])
    for name in ("repulsion", "alignment", "obstacle", "region_out", "region_in"):
        assert r.terms[name][0] == 0.0


def two_robots(gap, speed):
    """Robots on the x axis `gap` apart, closing at `speed` each, as a batch of M = 2 that see each other."""
    p = np.array([[-gap / 2, 0.0], [gap / 2, 0.0]])
    v = np.array([[speed, 0.0], [-speed, 0.0]])
    return observe(p, v, np.zeros((2, 2)), np.zeros(2), np.zeros(2), 1)


def test_head_on_robots_increase_their_predicted_separation():
    # 0.4 m apart closing at 0.15 m/s each: with u = 0 they would be 0.4 − 2·0.15·0.5 = 0.25 m < r_a = 0.3 apart
    # at the horizon; the chosen inputs must open that up.
    obs = two_robots(0.4, 0.15)
    r = plan(obs, Scene(), MOVES)
    pp, _ = predict(obs.p, obs.v, np.zeros(2), MOVES.horizon)  # u = 0
    pp_star = obs.p + obs.v * MOVES.horizon + 0.5 * r.u_star * MOVES.horizon**2
    assert np.linalg.norm(pp[1] - pp[0]) == pytest.approx(0.25)
    assert np.linalg.norm(pp_star[1] - pp_star[0]) > 0.25 + 0.02
    assert r.u_star[0, 0] < 0 < r.u_star[1, 0]  # both brake
    assert np.all(r.terms["repulsion"] > 0) and np.all(r.sweeps >= 1)


def test_far_apart_robots_feel_no_repulsion():
    r = plan(two_robots(3.0, 0.0), Scene(), MOVES)
    assert np.all(r.terms["repulsion"] == 0.0) and np.all(r.choice == 0)


def test_robot_near_an_obstacle_is_pushed_away():
    # A disc of radius 0.2 at (0.35, 0): the robot at the origin is 0.15 m from its surface (inside d_β = 0.2),
    # moving towards it at 0.1 m/s. Without the obstacle u = 0 is best (v = v_d); with it the robot backs off.
    params = MOVES.with_overrides({"k_o": 5.0})
    obs = lone([0, 0], [0.1, 0], v_d=[0.1, 0])
    assert plan(obs, Scene(), params).choice.tolist() == [0]
    wall = Obstacles.build(circles=[(0.35, 0.0, 0.2)])
    r = plan(obs, Scene(obstacles=wall), params)
    assert r.u_star[0, 0] < 0
    # ψ_o ≥ k_o, and above k_o while the prediction is still within d_β of the β point (0.15, 0).
    assert r.terms["obstacle"][0] > 5.0
    # With no neighbour w_o multiplies nothing: total = the unary terms.
    assert r.terms["total"][0] == pytest.approx(r.terms["obstacle"][0] + r.terms["acc"][0] + r.terms["vel"][0])


def test_prediction_through_a_wall_counts_as_contact():
    # Wall y = 0.05; the robot at the origin moves at 0.2 m/s towards it and (k_acc huge) keeps u = 0: 0.5 s ahead it
    # would be at y = 0.1, past the wall. Its distance to the β point (0, 0.05) is then taken as 0, not 0.05:
    # ψ_o = k_o·exp(−φ_β(0)) = 3·3.307247 = 9.921741 (it would be 3·exp(1.148345) = 9.459 at 0.05).
    params = MOVES.with_overrides({"k_o": 3.0, "k_acc": 1000.0})
    wall = Obstacles.build(walls=[[(-1.0, 0.05), (1.0, 0.05)]])
    r = plan(lone([0, 0], [0, 0.2], v_d=[0, 0.2]), Scene(obstacles=wall), params)
    assert r.choice.tolist() == [0]
    assert r.terms["obstacle"][0] == pytest.approx(9.921741, abs=1e-5)


def test_obstacle_weight_damps_the_neighbour_term():
    # Two robots side by side 0.1 m from a wall: total = w_o·(repulsion + alignment) + unary with
    # w_o = 1 − |φ_β(0.1)|/range(φ_β) = 1 − 0.938485/1.196116 = 0.215390.
    wall = Obstacles.build(walls=[[(-1.0, 0.1), (1.0, 0.1)]])
    p = np.array([[0.0, 0.0], [0.25, 0.0]])
    obs = observe(p, np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(2), np.zeros(2), 1)
    r = plan(obs, Scene(obstacles=wall), MOVES)
    unary = sum(r.terms[n] for n in ("obstacle", "acc", "vel", "region_out", "region_in"))
    pair = r.terms["repulsion"] + r.terms["alignment"]
    np.testing.assert_allclose((r.terms["total"] - unary) / pair, 0.2153896, atol=1e-6)


def square_region(centre=(0.0, 0.0), velocity=(0.0, 0.0), cells=20, cell=0.05):
    """A 1 m × 1 m square region (20 × 20 cells of 5 cm) at `centre`."""
    return RegionView(
        Shape(np.ones((cells, cells), dtype=bool), cell), np.asarray(centre, float), 0.0, np.asarray(velocity, float)
    )


def test_robot_outside_the_region_heads_for_its_nearest_cell():
    region = square_region(centre=(2.0, 0.0), velocity=(0.1, 0.0))
    obs = lone([0, 0.04], [0, 0])
    r = plan(obs, Scene(region=region), MOVES)
    assert r.u_star[0, 0] > 0 and r.terms["region_in"][0] == 0.0
    # ψ_ro at the chosen prediction, towards the nearest cell (1.525, 0.025) shifted by v_region·t = (0.05, 0).
    pp, _ = predict(obs.p, obs.v, r.u_star, MOVES.horizon, MOVES.v_max)
    target = region.nearest_cell(obs.p) + region.velocity * MOVES.horizon
    np.testing.assert_allclose(target, [[1.575, 0.025]])
    assert r.terms["region_out"][0] == pytest.approx(psi_ro(pp[0], target[0], MOVES.k_ro, MOVES.ro_lin))


def test_robot_inside_the_region_uses_the_mean_shift_target():
    region = square_region()
    p = np.array([[0.3, 0.3], [0.45, 0.3], [0.3, 0.45]])  # a corner robot with two neighbours inside
    obs = observe(p, np.zeros((3, 2)), np.zeros((3, 2)), np.zeros(2), np.zeros(2), 2)
    r = plan(obs, Scene(region=region, mean_shift=True), MOVES)
    assert np.all(r.terms["region_out"] == 0.0)
    target = region.mean_shift_target(obs.p, obs.nbr_p, obs.nbr_valid, MOVES.r_sen, MOVES.r_a)
    pp, _ = predict(obs.p, obs.v, r.u_star, MOVES.horizon, MOVES.v_max)
    want = [psi_ri(pp[i], target[i], MOVES.k_ri) for i in range(3)]
    np.testing.assert_allclose(r.terms["region_in"], want, rtol=1e-9)
    assert r.terms["region_in"][0] > 0  # the corner robot's free cells lie away from its neighbours
    off = plan(obs, Scene(region=region, mean_shift=False), MOVES)
    assert np.all(off.terms["region_in"] == 0.0) and np.all(off.terms["region_out"] == 0.0)


def swarm(n=12, seed=4):
    rng = np.random.default_rng(seed)
    return (
        rng.uniform(-0.8, 0.8, (n, 2)),
        rng.normal(0, 0.15, (n, 2)),
        rng.normal(0, 0.2, (n, 2)),
        rng.normal(0, 0.1, (n, 2)),
    )


@pytest.mark.parametrize("params", [SIM2, MOVES], ids=["sim2", "moves"])
def test_one_robot_at_a_time_equals_the_batch(params):
    p, v, u_last, v_d = swarm()
    scene = Scene(
        obstacles=Obstacles.build(circles=[(0.9, 0.0, 0.2)], walls=[[(-1.0, -0.9), (1.0, -0.9)]]),
        region=square_region(centre=(0.3, 0.2), velocity=(0.05, 0.0)),
    )
    batch = plan(observe(p, v, u_last, v_d, np.zeros(2), 3), scene, params)
    for i in range(len(p)):
        one = plan(observe(p, v, u_last, v_d, np.zeros(2), 3, rows=[i]), scene, params)
        assert one.choice[0] == batch.choice[i]
        np.testing.assert_allclose(one.u[0], batch.u[i], atol=1e-12)
        np.testing.assert_allclose(one.v_cmd[0], batch.v_cmd[i], atol=1e-12)
        for name in TERMS:
            assert one.terms[name][0] == pytest.approx(batch.terms[name][i], rel=1e-5, abs=1e-6), name
    assert {int(s) for s in batch.sweeps} - {0} and np.any(batch.terms["obstacle"] > 0)


def test_result_layout_and_limits():
    p, v, u_last, v_d = swarm(n=7)
    u_last[:2] = [[8.0, 0.0], [0.0, -8.0]]  # 0.1·8 > u_max: the filtered input is clipped
    r = plan(observe(p, v, u_last, v_d, np.zeros(2), 3), Scene(), MOVES)
    for name in ("u", "v_cmd", "u_star"):
        assert getattr(r, name).shape == (7, 2)
    assert r.choice.shape == r.sweeps.shape == (7,) and r.choice.dtype == r.sweeps.dtype == np.int64
    assert set(r.terms) == set(TERMS) and all(t.shape == (7,) for t in r.terms.values())
    u = candidate_inputs(MOVES.n_a, MOVES.delta_u, MOVES.u_max)
    np.testing.assert_array_equal(r.u_star, u[r.choice])
    assert np.linalg.norm(r.u, axis=1).max() <= MOVES.u_max + 1e-12
    assert np.linalg.norm(r.v_cmd, axis=1).max() <= MOVES.v_max + 1e-12
    raw = 0.1 * u_last + 0.9 * r.u_star
    small = np.linalg.norm(raw, axis=1) <= MOVES.u_max
    assert small.any() and (~small).any()
    np.testing.assert_allclose(r.u[small], raw[small])
    np.testing.assert_allclose(r.u[~small], raw[~small] * (MOVES.u_max / np.linalg.norm(raw[~small], axis=1))[:, None])
    assert np.all((r.sweeps >= 1) & (r.sweeps <= MOVES.max_sweeps))


def test_padded_neighbours_change_nothing():
    obs = lone([0.1, 0.2], [0.1, 0.0], [0.1, 0.1], [0.2, 0.1])
    bare = Observation(
        obs.p,
        obs.v,
        obs.u_last,
        obs.v_d,
        obs.goal,
        np.zeros((1, 0, 2)),
        np.zeros((1, 0, 2)),
        np.zeros((1, 0, 2)),
        np.zeros((1, 0), dtype=bool),
    )
    a, b = plan(obs, Scene(), MOVES), plan(bare, Scene(), MOVES)
    assert a.choice == b.choice and a.terms["total"] == pytest.approx(b.terms["total"])


def test_empty_batch():
    z = np.zeros((0, 2))
    obs = Observation(
        z, z, z, z, z, np.zeros((0, 3, 2)), np.zeros((0, 3, 2)), np.zeros((0, 3, 2)), np.zeros((0, 3), dtype=bool)
    )
    r = plan(obs, Scene(), MOVES)
    assert r.u.shape == (0, 2) and r.choice.shape == (0,) and r.terms["total"].shape == (0,)
