"""Region trajectories: constant speed along the arc, stopping at the end, and their input errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.errors import InputError
from planner.trajectory import Route, SCurve, Static


def positions(traj, t):
    return np.array([traj.pose(ti)[0] for ti in t])


def test_scurve_is_traversed_at_constant_speed():
    curve = SCurve(start=(0.0, 0.0), end=(6.0, 0.0), speed=0.12, amplitude=1.0)
    t = np.arange(0.0, curve.duration, 0.5)
    speeds = np.linalg.norm(np.diff(positions(curve, t), axis=0), axis=1) / 0.5
    assert np.abs(speeds - 0.12).max() < 2e-4  # chords of a curve are a hair shorter than its arc
    # one sine period: starts on the line heading left of it, crosses at the middle, ends at `end`
    p = positions(curve, np.linspace(0, curve.duration, 2001))
    assert p[:, 1].max() == pytest.approx(1.0, abs=1e-3) and p[:, 1].min() == pytest.approx(-1.0, abs=1e-3)
    assert np.argmax(p[:, 1]) < np.argmin(p[:, 1])
    assert curve.pose(curve.duration + 5.0)[0] == pytest.approx([6.0, 0.0])
    # the reported velocity is the finite-difference velocity
    c0, heading, v = curve.pose(10.0)
    c1 = curve.pose(10.001)[0]
    assert v == pytest.approx((c1 - c0) / 0.001, abs=1e-4) and heading == 0.0
    # arc length of one sine period, amplitude 1 over 6 m (elliptic integral, numerically)
    u = np.linspace(0, 1, 200001)
    arc = np.trapezoid(np.hypot(6.0, 2 * math.pi * np.cos(2 * math.pi * u)), u)
    assert curve.length == pytest.approx(arc, rel=1e-6)


def test_route_is_piecewise_linear_and_stops_at_the_end():
    route = Route([(0.0, 0.0), (3.0, 0.0), (3.0, 0.0), (3.0, 4.0)], speed=0.5, heading=0.4)
    assert route.length == pytest.approx(7.0) and route.duration == pytest.approx(14.0)
    c, h, v = route.pose(2.0)
    assert c == pytest.approx([1.0, 0.0]) and v == pytest.approx([0.5, 0.0]) and h == 0.4
    c, _, v = route.pose(8.0)  # 4 m along: 1 m up the second leg
    assert c == pytest.approx([3.0, 1.0]) and v == pytest.approx([0.0, 0.5])
    for t in (14.0, 20.0, 1e6):
        c, _, v = route.pose(t)
        assert c == pytest.approx([3.0, 4.0]) and v == pytest.approx([0.0, 0.0])
    c, _, v = route.pose(-1.0)
    assert c == pytest.approx([0.0, 0.0]) and v == pytest.approx([0.0, 0.0])
    t = np.linspace(0, 13.9, 140)
    speeds = np.linalg.norm(np.diff(positions(route, t), axis=0), axis=1) / np.diff(t)
    assert np.abs(speeds[(t[1:] < 5.9) | (t[:-1] > 6.1)] - 0.5).max() < 1e-9  # away from the corner


def test_static_holds_its_pose():
    c, h, v = Static([1.0, -2.0], heading=1.5).pose(123.0)
    assert c == pytest.approx([1.0, -2.0]) and h == 1.5 and v == pytest.approx([0.0, 0.0])


@pytest.mark.parametrize(
    "build, culprit",
    [
        (lambda: Route([(0, 0)], 1.0), "at least 2"),
        (lambda: Route([(0, 0), (0, 0)], 1.0), "at least 2"),
        (lambda: Route([(0, 0), (1, 0)], 0.0), "speed"),
        (lambda: Route([(0, 0, 0), (1, 0, 0)], 1.0), "waypoints"),
        (lambda: SCurve((0, 0), (0, 0), 0.1, 1.0), "differ"),
        (lambda: SCurve((0, 0), (1, 0), -0.1, 1.0), "speed"),
        (lambda: SCurve((0, 0), (1, 0), 0.1, math.inf), "amplitude"),
        (lambda: Static([0.0]), "centre"),
    ],
)
def test_bad_trajectories_name_the_culprit(build, culprit):
    with pytest.raises(InputError, match=culprit):
        build()


def test_route_pose_is_np_interp_bit_for_bit():
    """pose() bisects the arc lengths as Python floats; the centre is what np.interp gives, to the last bit, at and
    between the waypoints, before the start and past the end; the velocity is the segment's direction × speed."""
    for route in (
        SCurve((0.0, 0.0), (4.0, 1.0), 0.12, 0.8),
        Route(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [3.0, 2.5]]), 0.3),
    ):
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route.waypoints, axis=0), axis=1))])
        knots = arc / route.speed
        times = np.concatenate([np.linspace(-1.0, route.duration + 1.0, 4001), knots, [route.duration]])
        for t in times:
            s = min(max(t, 0.0) * route.speed, route.length)
            centre, heading, velocity = route.pose(float(t))
            want = [np.interp(s, arc, route.waypoints[:, k]) for k in range(2)]
            assert centre.tolist() == want, t
            assert heading == route.heading
            if 0.0 <= t < route.duration:
                seg = min(int(np.searchsorted(arc, s, side="right")) - 1, len(arc) - 2)
                step = route.waypoints[seg + 1] - route.waypoints[seg]
                assert velocity.tolist() == (step / np.linalg.norm(step) * route.speed).tolist()
            else:
                assert velocity.tolist() == [0.0, 0.0]
        velocity[0] = 99.0  # the returned velocity is the caller's
        assert route.pose(0.5 * route.duration)[2][0] != 99.0
