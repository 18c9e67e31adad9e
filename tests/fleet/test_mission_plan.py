"""Mission plans: step order, the timeline, and what phase_at(t) returns along it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.hub.config import dryrun_config
from fleet.hub.mission import FollowRoute, Form, Hold, Land, MissionPlan, ShapeSource, TakeOff
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.shapes import Shape
from planner.trajectory import Route, SCurve, Static

S = ShapeSource(2.0, text="S")


def test_default_mission_forms_s_y_s_u_then_lands():
    plan = dryrun_config(10).mission
    assert plan.timeline() == [
        (0, "takeoff", -math.inf, 0.0),
        (1, "form", 0.0, 25.0),
        (2, "form", 25.0, 50.0),
        (3, "form", 50.0, 75.0),
        (4, "form", 75.0, 100.0),
        (5, "land", 100.0, math.inf),
    ]
    assert plan.duration == 100.0
    assert plan.phase_at(-3.0).kind == "takeoff" and plan.phase_at(-3.0).region is None
    letters = [plan.phase_at(t).region for t in (0.0, 30.0, 60.0, 99.9)]
    for region, letter in zip(letters, "SYSU", strict=True):
        assert region.centre.tolist() == [1.8, 2.25] and region.heading == 0.0
        assert region.shape.n == Shape.from_text(letter, 2.4).n
    assert letters[0].shape.n == letters[2].shape.n != letters[1].shape.n
    assert letters[0].inside(letters[0].cells_world()).all()
    land = plan.phase_at(100.0)
    assert land.kind == "land" and land.index == 5 and land.region is None and land.target is None


def build() -> MissionPlan:
    curve = SCurve(np.array([0.0, 0.0]), np.array([2.0, 0.0]), speed=0.1, amplitude=0.3)
    route = Route(np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]]), speed=0.5)
    posts = Obstacles.build(circles=[(1.5, 0.4, 0.2), (2.0, -0.4, 0.2)])
    return MissionPlan.compile(
        [
            TakeOff(1.0),
            Hold(2.0),
            Form(S, curve, hold_s=5.0),
            Hold(3.0),
            FollowRoute(route, posts),
            Hold(1.0),
            Land(),
        ]
    )


def test_timeline_adds_trajectory_and_hold_times():
    plan = build()
    curve_s = plan.steps[2].trajectory.duration
    assert curve_s > 20.0  # the sine is longer than its 2 m chord at 0.1 m/s
    ends = [2.0, 2.0 + curve_s + 5.0, 2.0 + curve_s + 8.0, 2.0 + curve_s + 8.0 + 14.0, 2.0 + curve_s + 23.0]
    assert plan.ends[1:-1] == pytest.approx(ends)
    assert plan.duration == pytest.approx(ends[-1])
    assert [plan.index_at(t) for t in (-0.1, 0.0, 1.999, 2.0, ends[0] + curve_s, ends[1])] == [0, 1, 1, 2, 2, 3]
    assert plan.phase_at(1e9).kind == "land"
    with pytest.raises(InputError, match="finite"):
        plan.phase_at(math.nan)


def test_phases_give_region_target_velocity_and_obstacles():
    plan = build()
    hold = plan.phase_at(1.0)
    assert hold.kind == "hold" and hold.region is None and hold.target is None and hold.velocity.tolist() == [0, 0]
    t0 = plan.starts[2]
    curve = plan.steps[2].trajectory
    moving = plan.phase_at(t0 + 7.0)
    centre, _, velocity = curve.pose(7.0)
    assert moving.region.centre == pytest.approx(centre) and np.linalg.norm(moving.velocity) == pytest.approx(0.1)
    assert moving.region.velocity == pytest.approx(velocity) and moving.obstacles.count == 0
    settled = plan.phase_at(t0 + curve.duration + 1.0)
    assert settled.region.centre == pytest.approx([2.0, 0.0]) and settled.velocity == pytest.approx([0, 0])
    held = plan.phase_at(plan.starts[3] + 1.0)
    assert held.kind == "hold" and held.region.centre == pytest.approx([2.0, 0.0]) and held.region.shape is S.shape
    r0 = plan.starts[4]
    flock = plan.phase_at(r0 + 2.0)
    assert flock.kind == "route" and flock.region is None
    assert flock.target == pytest.approx([1.0, 0.0]) and flock.velocity == pytest.approx([0.5, 0.0])
    assert flock.obstacles.count == 2
    turn = plan.phase_at(r0 + 8.0)  # 4 m along: 1 m up the second leg
    assert turn.target == pytest.approx([3.0, 1.0]) and turn.velocity == pytest.approx([0.0, 0.5])
    after = plan.phase_at(plan.starts[5] + 0.5)
    assert after.target == pytest.approx([3.0, 4.0]) and after.velocity == pytest.approx([0, 0])
    assert after.obstacles.count == 2
    # the route leads its phase and the hold after it (its leader parked at the end: 14 s route + 0.5 s)
    assert (flock.route_step, flock.t_route) == (4, pytest.approx(2.0))
    assert (after.route_step, after.t_route) == (4, pytest.approx(14.5))
    assert (held.route_step, moving.route_step, hold.route_step) == (None, None, None)


def test_step_order_and_values_are_checked():
    form = Form(S, Static(np.array([0.0, 0.0])), hold_s=3.0)
    for steps, match in [
        ([form, Land()], "starts with takeoff and ends with land"),
        ([TakeOff(1.0), form], "starts with takeoff and ends with land"),
        ([TakeOff(1.0), Land(), form, Land()], "step 1 \\(land\\): takeoff and land only come first and last"),
        ([TakeOff(1.0), Form(S, Static(np.array([0.0, 0.0])), hold_s=0.0), Land()], "step 1 \\(form\\) lasts no time"),
        (
            [TakeOff(1.0), Form(ShapeSource(-1.0, text="S"), Static(np.array([0.0, 0.0])), 3.0), Land()],
            "step 1 \\(form\\): shape text 'S': size must be a positive number",
        ),
    ]:
        with pytest.raises(InputError, match=match):
            MissionPlan.compile(steps)
    for make, match in [
        (lambda: TakeOff(0.0), "height must be a positive"),
        (lambda: Hold(-1.0), "seconds must be a positive"),
        (lambda: Form(S, Static(np.zeros(2)), hold_s=math.inf), "hold_s must be zero or more"),
        (lambda: ShapeSource(1.0), "exactly one of text or image"),
    ]:
        with pytest.raises(InputError, match=match):
            make()
    assert MissionPlan.compile([TakeOff(1.0), Land()]).duration == 0.0
