"""Path following along a Route: the desired velocity v_d that keeps a flock with a virtual leader on the route.

v_d = s_dot·tangent + lateral at each robot's closest point of the route (Route.project): the speed along the
route s_dot = v_leader + k_nav·(s_leader − s), clipped to [0, 0.9 v_max], keeps the flock with the leader (robots
behind hurry, robots ahead wait; v_leader is the route's speed, 0 once the leader has reached the end, where the
flock then gathers and stays); the lateral pull k_nav·(closest − p) is capped at lat_max, so that progress
along the route dominates and a robot beside an obstacle slides past it instead of being pulled into it; v_d is
capped at 0.9 v_max. The batch simulator (sim_backend.scenarios) and the planner process (fleet.node.process)
both fly this law. World frame, metres, seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from planner.limits import clip_norm
from planner.trajectory import Route

Array = npt.NDArray[np.float64]
V_SHARE = 0.9  # v_d stays within this share of v_max, leaving the planner room to avoid and separate


@dataclass(frozen=True)
class PathFollowing:
    """Gains of the path-following law: k_nav pull towards the leader and the route [1/s], lat_max cap of the
    lateral pull [m/s]."""

    k_nav: float = 0.6
    lat_max: float = 0.15

    def __post_init__(self) -> None:
        for name in ("k_nav", "lat_max"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InputError(f"path following {name} must be a finite number ≥ 0, got {value!r}")


def follow_route(route: Route, t: float, p: Array, v_max: float, gains: PathFollowing = PathFollowing()) -> Array:
    """v_d (N, 2) [m/s] of robots at p (N, 2) [m] whose leader has followed `route` for t [s] (module docstring)."""
    closest, tangent, s = route.project(p)
    leader_speed = route.speed if t < route.duration else 0.0  # the leader stops at the route's end
    s_dot = np.clip(leader_speed + gains.k_nav * (route.arc_at(t) - s), 0.0, V_SHARE * v_max)
    lateral = clip_norm(gains.k_nav * (closest - p), gains.lat_max)
    return clip_norm(s_dot[:, None] * tangent + lateral, V_SHARE * v_max)
