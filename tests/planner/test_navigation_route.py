"""Path following along a route (planner.navigation): the leader's arc, the law's caps, and its gains' errors."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InputError
from planner.navigation import PathFollowing, follow_route
from planner.trajectory import Route

ROUTE = Route([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0)], speed=0.25)


def test_leader_arc_is_clipped_to_the_route():
    assert [ROUTE.arc_at(t) for t in (-3.0, 0.0, 6.0, 16.0, 100.0)] == [0.0, 0.0, 1.5, 4.0, 4.0]
    assert np.allclose(ROUTE.pose(10.0)[0], [2.0, 0.5])


def test_follow_route_along_the_tangent_with_a_capped_lateral_pull():
    p = np.array([[1.0, 0.0], [2.3, 1.0], [2.0, 3.0], [0.0, -0.1]])
    v_d = follow_route(ROUTE, 10.0, p, 0.4)  # leader at arc 2.5 = (2.0, 0.5)
    # on the line 1.5 m behind: 0.25 + 0.6·1.5 capped at 0.36 along +x
    # beside the second leg 0.5 m ahead: along +y at 0.25 − 0.3 → 0, lateral 0.6·0.3 = 0.18 capped at 0.15
    # beyond the end (closest: the end, 1.5 m ahead): waits, lateral 0.6 m/s towards the end capped at 0.15
    # 0.1 m beside the start 2.5 m behind: 0.36 along +x plus 0.06 back to the line, the sum capped at 0.36
    want = np.array([[0.36, 0.0], [-0.15, 0.0], [0.0, -0.15], [0.36, 0.06]])
    want[3] *= 0.36 / np.hypot(0.36, 0.06)
    np.testing.assert_allclose(v_d, want, atol=1e-12)
    free = follow_route(ROUTE, 10.0, p, 0.4, PathFollowing(k_nav=0.0))  # no pull: the route's speed, tangent
    np.testing.assert_allclose(free, [[0.25, 0.0], [0.0, 0.25], [0.0, 0.25], [0.25, 0.0]], atol=1e-12)


@pytest.mark.parametrize(
    ("kw", "name"), [({"k_nav": -0.1}, "k_nav"), ({"lat_max": float("nan")}, "lat_max"), ({"k_nav": "fast"}, "k_nav")]
)
def test_path_following_gains_must_be_finite_and_not_negative(kw, name):
    with pytest.raises(InputError, match=f"path following {name} must be a finite number ≥ 0"):
        PathFollowing(**kw)


def test_past_a_corner_the_next_leg_leads():
    """A robot outside the 90° corner (2, 0) is as near to both legs: it follows the second (+y), not +x."""
    closest, tangent, s = ROUTE.project(np.array([[2.4, -0.3]]))
    np.testing.assert_allclose(closest, [[2.0, 0.0]])
    np.testing.assert_allclose(tangent, [[0.0, 1.0]])
    assert s[0] == pytest.approx(2.0)
    # leader at the corner: 0.25 along +y, plus the lateral 0.6·(−0.4, 0.3) capped at 0.15 = (−0.12, 0.09) back
    # towards the corner (not on along +x), the sum (−0.12, 0.34) capped at 0.36
    v_d = follow_route(ROUTE, 8.0, np.array([[2.4, -0.3]]), 0.4)
    want = np.array([-0.12, 0.34]) * 0.36 / np.hypot(0.12, 0.34)
    np.testing.assert_allclose(v_d[0], want, atol=1e-12)


def test_once_the_leader_is_at_the_end_the_flock_gathers_there_and_stays():
    at_end, behind = np.array([[2.0, 2.0]]), np.array([[2.0, 1.5]])
    np.testing.assert_allclose(follow_route(ROUTE, 30.0, at_end, 0.4), [[0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(follow_route(ROUTE, 30.0, behind, 0.4), [[0.0, 0.3]], atol=1e-12)  # 0.6·0.5
    # while the leader moves, a robot at the leader's point moves with it at the route's speed
    np.testing.assert_allclose(follow_route(ROUTE, 14.0, np.array([[2.0, 1.5]]), 0.4), [[0.0, 0.25]], atol=1e-12)
