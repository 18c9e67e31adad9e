"""Flocking and shape metrics on hand-computed configurations."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from planner import metrics
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.shapes import RegionView, Shape


def pair_order(v0, v1):
    v = np.array([v0, v1], dtype=float)
    return metrics.order(v, np.array([[1], [0]]))


def test_order_of_aligned_opposite_and_perpendicular_pairs():
    assert pair_order([1, 0], [3, 0]) == pytest.approx(1.0)
    assert pair_order([1, 1], [-2, -2]) == pytest.approx(-1.0)
    assert pair_order([0, 2], [0.5, 0]) == pytest.approx(0.0)
    assert pair_order([1, 0], [0, 0]) == pytest.approx(0.0)  # a still robot has no direction


def test_order_divides_by_the_valid_neighbour_count():
    v = np.array([[1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    idx = np.array([[1, 2], [0, 2], [0, 1]])
    # robot 0: (1 − 1)/2 = 0; robot 1 sees only robot 0: 1; robot 2 sees nobody: 0  →  mean 1/3
    valid = np.array([[True, True], [True, False], [False, False]])
    assert metrics.order(v, idx, valid) == pytest.approx(1 / 3)


def test_nn_distances_on_a_3_4_5_triangle():
    p = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    assert metrics.nn_distances(p) == pytest.approx((3.0, (3 + 3 + 4) / 3, 4.0))
    assert metrics.nn_distances(p[:1]) == (math.inf, math.inf, math.inf)


def test_collisions_count_pairs_strictly_closer_than_r_coll():
    p = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1], [5.0, 5.0], [5.2, 5.0]])
    assert metrics.collisions(p, 0.15) == 3  # the triangle's three pairs (legs 0.1, hypotenuse 0.141)
    assert metrics.collisions(p, 0.2) == 3  # 5.0 → 5.2 is exactly 0.2: not closer
    assert metrics.collisions(p, 0.12) == 2
    assert metrics.collisions(p[:1], 1.0) == 0
    assert metrics.collision_pairs(p, 0.12) == {(0, 1), (0, 2)}
    # 3-D positions (the flight report's): the 0.1 m vertical gap counts, exactly 0.2 m does not
    q = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.1], [0.0, 0.2, 1.0]])
    assert metrics.collision_pairs(q, 0.2) == {(0, 1)}


def test_obstacle_clearance_to_a_circle_and_a_square():
    circle = Obstacles.build(circles=[(0.0, 0.0, 1.0)])
    square = Obstacles.build(polygons=[[(2, -1), (4, -1), (4, 1), (2, 1)]])
    both = Obstacles.build(circles=[(0.0, 0.0, 1.0)], polygons=[[(2, -1), (4, -1), (4, 1), (2, 1)]])
    p = np.array([[0.0, 1.5], [1.2, 0.0]])
    assert metrics.obstacle_clearance(p, circle) == pytest.approx(0.2)
    assert metrics.obstacle_clearance(p, square) == pytest.approx(0.8)
    assert metrics.obstacle_clearance(np.array([[3.0, 0.5]]), square) == pytest.approx(-0.5)  # inside
    assert metrics.obstacle_clearance(p, Obstacles.empty()) == math.inf
    assert metrics.obstacle_contacts(p, both, 0.3) == 1
    assert metrics.obstacle_contacts(p, both, 0.6) == 2


def tiny_square():
    """3 × 3 cells of 0.1 m centred on (10, 0): cell centres at 9.9, 10, 10.1 along x and y."""
    return RegionView(Shape(np.ones((3, 3), dtype=bool), 0.1), centre=[10.0, 0.0])


def test_coverage_and_entering_on_a_tiny_square():
    region = tiny_square()
    p = np.array([[9.9, 0.1], [10.1, -0.1], [12.0, 0.0], [10.02, 0.03]])
    assert metrics.entering_rate(p, region) == pytest.approx(3 / 4)
    # r = 0.05 covers only the cells the robots sit on: (9.9, .1), (10.1, −.1), (10, 0)
    assert metrics.coverage_rate(p, region, 0.05) == pytest.approx(3 / 9)
    # r = 0.101 adds the 4-neighbours of those: all but the corners (10.1, .1) (0.106 from the 4th robot), (9.9, −.1)
    assert metrics.coverage_rate(p, region, 0.101) == pytest.approx(7 / 9)
    assert metrics.coverage_rate(p, region, 0.5) == 1.0


def test_polarisation_and_distance_variance_by_hand():
    assert metrics.polarisation(np.array([[1.0, 0.0], [0.0, 1.0]])) == pytest.approx(math.sqrt(2) / 2)
    assert metrics.polarisation(np.array([[1.0, 0.0], [-1.0, 0.0]])) == pytest.approx(0.0)
    assert metrics.polarisation(np.zeros((3, 2))) == 0.0
    # nearest distances 1, 1, 2 (the robot 3 m away is capped to r_sense = 2): mean 4/3, Σ dev² = 1/9 + 1/9 + 4/9
    p = np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0]])
    d = np.array([1.0, 1.0, 2.0])
    assert metrics.distance_variance(p, 2.0) == pytest.approx(np.sum((d - 4 / 3) ** 2))
    assert metrics.distance_variance(p, 2.0) == pytest.approx(2 / 3)


def test_region_attraction_energy():
    region = tiny_square()
    inside = np.array([[10.0, 0.0], [9.9, 0.1]])
    assert metrics.region_attraction_energy(inside, region, 25.0) == 0.0
    one_out = np.vstack([inside, [[11.1, 0.0]]])  # 1 m from the nearest cell centre (10.1, 0)
    assert metrics.region_attraction_energy(one_out, region, 25.0) == pytest.approx(25.0 * (math.e - 1.0))


def test_smoothness_of_an_input_series():
    u = np.zeros((4, 2, 2))
    u[1:, 0] = [3.0, 4.0]  # robot 0 jumps by 5 at step 1 and holds
    assert metrics.mean_abs_du(u) == pytest.approx(5.0 / 6)  # 3 steps × 2 robots
    assert metrics.rms_jerk(u, 0.1) == pytest.approx(math.sqrt(25.0 / 6) / 0.1)
    assert metrics.mean_abs_du(u[:1]) == 0.0


def test_convergence_time_needs_the_series_to_hold():
    t = np.arange(10.0)
    x = np.array([0.0, 0.95, 0.5, 0.92, 0.93, 0.99, 0.91, 0.2, 0.95, 0.96])
    assert metrics.convergence_time(t, x, 0.9, 2.0) == 3.0  # 0.95 at t = 1 does not hold; 3..6 does
    assert metrics.convergence_time(t, x, 0.9, 4.0) is None
    assert metrics.convergence_time(t, x, 0.9, 1.0) == 3.0
    assert metrics.convergence_time(t, x, 0.9, 0.0) == 1.0


def test_step_metrics_and_summary_are_json_safe():
    region = tiny_square()
    p = np.array([[9.9, 0.0], [10.1, 0.0], [10.0, 0.5]])
    v = np.array([[0.1, 0.0], [0.1, 0.0], [0.1, 0.0]])
    step = metrics.step_metrics(p, v, np.zeros((3, 2)), k=2, r_coll=0.15, region=region, r_cover=0.1, k_ro=1.0)
    assert step.order == pytest.approx(1.0) and step.entering == pytest.approx(2 / 3)
    assert step.d_min == pytest.approx(0.2) and step.collisions == 0 and step.clearance == math.inf
    assert step.region_energy == pytest.approx(math.expm1(0.4))  # (10, 0.5) is 0.4 m from the cell (10, 0.1)
    bare = metrics.step_metrics(p, v, np.zeros((3, 2)))
    assert bare.coverage is None and bare.region_energy is None
    t = np.arange(5) * 0.5
    summary = metrics.summarise(t, [step] * 5, np.zeros((5, 3, 2)))
    json.dumps(summary, allow_nan=False)
    assert summary["steps"] == 5 and summary["duration"] == 2.0 and summary["t_order"] == 0.0
    assert summary["clearance_min"] is None and summary["entering_final"] == pytest.approx(2 / 3)
    assert summary["t_entering"] is None and summary["t_region_energy_zero"] is None and summary["rms_jerk"] == 0.0


def test_bad_metric_inputs_name_the_culprit():
    with pytest.raises(InputError, match="p must"):
        metrics.collisions(np.zeros((3, 3)), 0.1)
    with pytest.raises(InputError, match="nbr_idx"):
        metrics.order(np.zeros((3, 2)), np.zeros((2, 1), dtype=int))
    with pytest.raises(InputError, match="u must"):
        metrics.mean_abs_du(np.zeros((3, 2)))
    with pytest.raises(InputError, match="same robots"):
        metrics.step_metrics(np.zeros((3, 2)), np.zeros((2, 2)), np.zeros((3, 2)))
    with pytest.raises(InputError, match="one time per step"):
        metrics.summarise(np.arange(3.0), [])
