"""A route step in a dry run (3 drones, real processes): an L-shaped route past a post at 0.2 m/s, then a hold.
The planners fly planner.navigation's law on the RouteDef the manager sends: they turn the 90° corner without
leaving the geofence, keep clear of the post, and gather at the route's end during the hold. The leading drone
overshoots the corner by ≈ 1 m (it follows its flock-mates' heading; README, Method), so the corner has room."""

from __future__ import annotations

import numpy as np
import pytest

from fleet.commands.dryrun.world import spawned_dry_run
from fleet.hub.mission import FollowRoute, Hold, Land, MissionPlan, TakeOff
from fleet.offline.replay import load_flight
from planner.obstacles import Obstacles
from planner.trajectory import Route

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

ROUTE = Route(np.array([(0.3, 0.5), (2.0, 0.5), (2.0, 3.0)]), speed=0.2)  # 21 s; the corner 1.7 m from the fence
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
    # the corner is turned, not run through: the flock comes back to the second leg
    assert np.linalg.norm(p.reshape(-1, 2) - closest, axis=1).max() < 1.4
    assert p[..., 0].max() < 3.4  # 0.3 m inside the geofence (x ≤ 3.7) at least
    end = p[t[flying] > t_route + ROUTE.duration + 6.0]  # the last 2 s of the hold
    # gathered at the end: 0.48–0.54 m measured (repulsion spreads three drones over ≈ 1 m; the flock drifted
    # further while the leader kept its speed past the end)
    assert np.linalg.norm(end.mean(axis=1) - ROUTE.waypoints[-1], axis=-1).max() < 0.8
