"""A route step in a dry run (3 drones, real processes): an L-shaped route past a post at 0.2 m/s, then a hold.
The planners fly planner.navigation's law on the RouteDef the manager sends: they turn the 90° corner without
leaving the geofence, keep clear of the post, and gather at the route's end during the hold."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.dryrun import spawned_dry_run
from fleet.mission import FollowRoute, Hold, Land, MissionPlan, TakeOff
from fleet.replay import load_flight
from planner.obstacles import Obstacles
from planner.trajectory import Route

pytestmark = pytest.mark.timeout(150)

ROUTE = Route(np.array([(0.3, 0.5), (2.5, 0.5), (2.5, 3.0)]), speed=0.2)  # 23.5 s
POST = (1.4, 1.15, 0.15)  # beside the first leg, in the way of the drone flying at y ≈ 1
NORMAL = ["CONNECTED", "TAKING_OFF", "PLANNER", "LANDING", "LANDED"]


def test_route_with_a_corner_a_post_and_a_hold_at_its_end(tmp_path):
    plan = MissionPlan.compile([TakeOff(1.0), FollowRoute(ROUTE, Obstacles.build(circles=[POST])), Hold(8.0), Land()])
    s = spawned_dry_run(3, tmp_path, mission=plan)
    assert s["exit_code"] == 0 and s["collisions"] == 0, s["collision_pairs"]
    assert s["rrd_verified"], s["rrd_verify_output"]
    assert all(seq == NORMAL for seq in s["modes"].values()), s["modes"]  # no failsafe landed anyone early
    data = load_flight(next(tmp_path.glob("flight-*.rrd")))
    t = (data.t_ns - data.t_ns[0]) / 1e9
    t_route = (data.mission_ns[np.argmax(data.phase == 1)] - data.t_ns[0]) / 1e9
    flying = (t > t_route) & (t < t_route + ROUTE.duration + 8.0)
    p = data.p[flying][..., :2].astype(float)  # (F, 3, 2)
    clearance = np.linalg.norm(p - POST[:2], axis=-1) - POST[2]
    assert clearance.min() > 0.1, clearance.min()  # the planners' β-agent kept them off the post
    closest, _, _ = ROUTE.project(p.reshape(-1, 2))
    # the corner is turned, not overshot: 0.58–0.84 m at most in four runs (1.07 m with real-cal k_vel 1, the
    # drone then 0.13 m from the geofence; 1.36 m and a geofence landing when the finished leg led past a corner)
    assert np.linalg.norm(p.reshape(-1, 2) - closest, axis=1).max() < 1.0
    assert p[..., 0].max() < 3.6  # inside the geofence (x ≤ 3.7) with a margin: 2.99–3.34 m measured
    end = p[t[flying] > t_route + ROUTE.duration + 6.0]  # the last 2 s of the hold
    assert np.linalg.norm(end.mean(axis=1) - ROUTE.waypoints[-1], axis=-1).max() < 0.5  # gathered at the end
