"""The mission on the bus: MissionState every tick; ObstacleSet and every RouteDef at 1 Hz; ShapeDefs in turn (the
current phase's and, alternately, every other of the mission's). Each message is logged as published."""

from __future__ import annotations

import math
import time
from typing import Any

from fleet.hub.mission import FollowRoute, Form, Hold, MissionPlan
from fleet.wire import bus
from fleet.wire.messages import PHASE_KINDS, MissionState, ObstacleSet, RouteDef, ShapeDef

SHAPE_EVERY = 5  # ticks between ShapeDefs: the current phase's and the next of the mission's, alternately


class MissionFeed:
    """Publishes one mission's phases on the hub session, logging each message in `flight_log`."""

    def __init__(self, hub: Any, mission: MissionPlan, flight_height: float, flight_log: Any) -> None:
        self.mission, self.flight_height, self.flight_log = mission, flight_height, flight_log
        self._pub_mission = hub.declare_publisher(bus.KEY_MISSION)
        self._pub_shape = hub.declare_publisher(bus.KEY_SHAPE)
        self._pub_obstacles = hub.declare_publisher(bus.KEY_OBSTACLES)
        self._pub_route = hub.declare_publisher(bus.KEY_ROUTE)
        self._logged_shapes: set[int] = set()

    def publish(self, seq: int, t_mission: float, phase: Any, statics: bool) -> None:
        """MissionState now; with `statics` the phase's ObstacleSet and every RouteDef too (ShapeDefs in turn)."""
        region = phase.region
        shape_id = self._shape_id(phase.index) if region is not None else 0
        centre = tuple(region.centre) if region is not None else (math.nan, math.nan)
        heading = region.heading if region is not None else 0.0
        goal = tuple(phase.target) if phase.target is not None else (math.nan, math.nan)
        vel = tuple(phase.velocity)
        msg = MissionState(
            seq,
            t_mission,
            phase.index if t_mission >= 0 else -1,
            PHASE_KINDS.index(phase.kind),
            shape_id,
            centre if region is not None else (0.0, 0.0),
            heading,
            vel,
            goal,
            vel,
            self.flight_height,
            region is not None,
            0 if phase.route_step is None else phase.route_step + 1,
            phase.t_route,
        )  # id: 1 + step
        payload = msg.encode()
        self._pub_mission.put(payload)
        now = time.monotonic_ns()
        self.flight_log.mission(now, phase.index, shape_id, centre, heading)
        if region is not None and shape_id not in self._logged_shapes:
            self._logged_shapes.add(shape_id)
            form = self._form_step(shape_id)
            self.flight_log.shape(shape_id, region.shape, form.shape.text or str(form.shape.image))
            self.flight_log.region_cells(now, region.cells_world(), self.flight_height)
        self.flight_log.published(now, msg, payload)
        if statics:
            obstacles = ObstacleSet.of(phase.obstacles)
            self._put_logged(self._pub_obstacles, obstacles, now)
            for i, step in enumerate(self.mission.steps):
                if isinstance(step, FollowRoute):
                    self._put_logged(self._pub_route, RouteDef.of(i + 1, step.route), now)
        ids = self._mission_shapes()
        if seq % SHAPE_EVERY == 0 and ids:  # the current shape and, in turn, every other one (planners keep the newest)
            pick = (
                shape_id if (seq // SHAPE_EVERY) % 2 == 0 and shape_id else ids[(seq // (2 * SHAPE_EVERY)) % len(ids)]
            )
            self._put_logged(self._pub_shape, ShapeDef.of(pick, self._form_shape(pick)), time.monotonic_ns())

    def _put_logged(self, pub: Any, msg: Any, now_ns: int) -> None:
        """Publish a planner input and log it (the flight log keeps each definition once)."""
        payload = msg.encode()
        pub.put(payload)
        self.flight_log.published(now_ns, msg, payload)

    def _mission_shapes(self) -> list[int]:
        return [i + 1 for i, s in enumerate(self.mission.steps) if isinstance(s, Form)]

    def _form_shape(self, shape_id: int) -> Any:
        return self._form_step(shape_id).shape.shape

    def _form_step(self, shape_id: int) -> Form:
        """The Form step of a shape id (1 + its index in the mission's steps)."""
        step = self.mission.steps[shape_id - 1]
        assert isinstance(step, Form)  # shape ids number the Form steps only
        return step

    def _shape_id(self, index: int) -> int:
        """The shape id of the region at step `index`: 1 + the index of the Form step it comes from."""
        steps = self.mission.steps
        j = index
        while j > 0 and isinstance(steps[j], Hold):
            j -= 1
        return j + 1
