"""The manager <-> planner messages: round trips, exact sizes, and rejections that name the field."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.hub.mission import Hold, Land, TakeOff, step_kind
from fleet.wire.messages import (
    PHASE_KINDS,
    DroneMode,
    MissionState,
    ObstacleSet,
    PlannerDiag,
    RouteDef,
    ShapeDef,
    decode,
)
from fleet.wire.modes import Mode
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.plan import TERMS
from planner.shapes import Shape
from planner.trajectory import Route


def _mission(**kw) -> MissionState:
    base = dict(
        seq=2**32 - 1,
        t_mission=-1.25,
        phase_index=-1,
        phase_kind=0,
        shape_id=0,
        centre=(1.5, -2.0),
        heading=math.pi / 3,
        region_velocity=(0.1, -0.05),
        goal=(math.nan, math.nan),
        v_d=(0.2, 0.0),
        height=1.2,
        mean_shift=True,
    )
    base.update(kw)
    return MissionState(**base)


def _diag() -> PlannerDiag:
    return PlannerDiag(
        9,
        123,
        2**64 - 1,
        77,
        3.5,
        812.25,
        17,
        4,
        (0.5, -0.25),
        (0.375, 0.125),
        (-100, 100, 7, -3),
        tuple(float(i) / 4 for i in range(len(TERMS))),
        False,
        True,
    )


@pytest.mark.parametrize(
    ("msg", "size"),
    [
        (DroneMode(255, Mode.PLANNER, 2**32 - 1, 2**64 - 1), 2 + 2 + 1 + 4 + 8),
        (_mission(), 2 + 4 + 8 + 2 + 1 + 4 + 16 + 8 + 16 + 16 + 16 + 8 + 1 + 4 + 8),
        (_mission(phase_index=3, phase_kind=1, shape_id=5, goal=(3.0, 4.0), mean_shift=False), 114),
        (_mission(phase_index=2, phase_kind=3, goal=(3.0, 4.0), route_id=3, t_route=12.5), 114),
        (
            _diag(),
            2 + 2 + 4 + 8 + 4 + 4 + 4 + 2 + 2 + 8 + 8 + 8 + 32 + 1 + 1 + 4 + 4 + 4 + 16 + 16 + 8 + 8 + 4 + 1 + 4 + 8,
        ),
    ],
    ids=["DroneMode", "MissionState", "MissionState-form", "MissionState-route", "PlannerDiag"],
)
def test_fixed_round_trip(msg, size):
    wire = msg.encode()
    assert len(wire) == size == msg.size
    back = decode(wire)
    assert type(back) is type(msg)
    for name in msg.LAYOUT:
        a, b = np.asarray(getattr(msg, name[0]), float), np.asarray(getattr(back, name[0]), float)
        assert np.array_equal(a, b, equal_nan=True), name


def test_mode_decodes_to_the_enum_and_rejects_unknown_codes():
    back = decode(DroneMode(2, Mode.HOVER, 1, 5).encode())
    assert back.mode is Mode.HOVER and back.drone_id == 2
    wire = bytearray(DroneMode(2, Mode.HOVER, 1, 5).encode())
    wire[4] = 42
    with pytest.raises(InputError, match="'mode' is 42"):
        decode(bytes(wire))


def test_phase_kinds_are_the_missions_step_kinds():
    assert PHASE_KINDS[0] == step_kind(TakeOff(1.0)) and PHASE_KINDS[-1] == step_kind(Land())
    assert PHASE_KINDS[2] == step_kind(Hold(1.0))
    assert set(PHASE_KINDS) == {"takeoff", "form", "hold", "route", "land"}
    assert _mission(phase_kind=3).kind == "route"
    with pytest.raises(InputError, match="'phase_kind' is 5"):
        _mission(phase_kind=5)


def test_shape_def_round_trip_rebuilds_the_shape():
    shape = Shape.from_text("Y", 1.6, cell_size=0.04)
    d = ShapeDef.of(7, shape)
    wire = d.encode()
    h, w = shape.mask.shape
    assert len(wire) == d.size == 2 + 4 + 8 + 2 + 2 + math.ceil(h * w / 8)
    back = ShapeDef.decode(wire).shape()
    assert back.cell_size == shape.cell_size and np.array_equal(back.mask, shape.mask)
    assert np.allclose(back.cells, shape.cells) and back.n == shape.n > 100


@pytest.mark.parametrize("hw", [(1, 1), (3, 5), (8, 8), (17, 2)])
def test_shape_def_odd_sizes(hw):
    rng = np.random.default_rng(hw[0] * 100 + hw[1])
    mask = rng.random(hw) < 0.5
    mask[0, 0] = True
    back = decode(ShapeDef(1, 0.25, mask).encode())
    assert back.mask.shape == hw and np.array_equal(back.mask, mask)


def test_shape_def_rejections():
    wire = ShapeDef(3, 0.1, np.ones((4, 9), bool)).encode()  # 36 bits -> 5 bytes
    with pytest.raises(InputError, match="'size'.*'mask'"):
        ShapeDef.decode(wire[:-1])
    with pytest.raises(InputError, match="'size' is 24 bytes, expected 23"):
        ShapeDef.decode(wire + b"\0")
    with pytest.raises(InputError, match="shape_id"):
        ShapeDef(0, 0.1, np.ones((2, 2), bool))
    with pytest.raises(InputError, match="ShapeDef.mask"):
        ShapeDef(1, 0.1, np.ones(4, bool))
    with pytest.raises(InputError, match="at least one cell"):
        decode(ShapeDef(1, 0.1, np.zeros((2, 2), bool)).encode()).shape()


def test_mission_state_version_2_carries_the_route():
    wire = _mission(phase_kind=3, route_id=2**32 - 1, t_route=7.25).encode()
    assert wire[1] == MissionState.VERSION == 2
    back = MissionState.decode(wire)
    assert back.route_id == 2**32 - 1 and back.t_route == 7.25 and back.kind == "route"
    assert _mission().route_id == 0  # no route unless one is named
    with pytest.raises(InputError, match="'version' is 1, expected 2"):
        MissionState.decode(wire[:1] + b"\x01" + wire[2:])


def test_route_def_round_trip_rebuilds_the_route():
    route = Route([(0.5, 2.25), (3.0, 2.25), (3.0, 2.25), (4.0, 3.5)], speed=0.2, heading=1.0)
    d = RouteDef.of(4, route)
    wire = d.encode()
    assert len(wire) == d.size == 2 + 4 + 8 + 2 + 3 * 16  # the repeated waypoint is not sent
    back = decode(wire)
    assert type(back) is RouteDef and back.route_id == 4 and back.speed == 0.2
    assert np.array_equal(back.route.waypoints, route.waypoints) and back.route.length == route.length
    assert back.route.duration == pytest.approx((2.5 + math.hypot(1.0, 1.25)) / 0.2)
    pts = np.random.default_rng(1).uniform(0, 4, (20, 2))
    for a, b in zip(back.route.project(pts), route.project(pts), strict=True):
        assert np.array_equal(a, b)


def test_route_def_rejections_name_the_field():
    wire = RouteDef(1, 0.3, np.array([[0.0, 0.0], [1.0, 0.0]])).encode()
    with pytest.raises(InputError, match="too short for 'waypoints'"):
        RouteDef.decode(wire[:-8])
    with pytest.raises(InputError, match="'size' is 49 bytes, expected 48"):
        RouteDef.decode(wire + b"\0")
    with pytest.raises(InputError, match="'version' is 9"):
        RouteDef.decode(wire[:1] + b"\x09" + wire[2:])
    bad_speed = bytearray(wire)
    bad_speed[6:14] = np.float64(-0.3).tobytes()
    with pytest.raises(InputError, match="RouteDef: route speed must be a positive number of m/s, got -0.3"):
        decode(bytes(bad_speed))
    with pytest.raises(InputError, match="route_id"):
        RouteDef(0, 0.3, np.zeros((2, 2)))
    with pytest.raises(InputError, match=r"RouteDef.waypoints .* got shape \(1, 2\)"):
        RouteDef(1, 0.3, np.zeros((1, 2)))
    with pytest.raises(InputError, match="at least 2 distinct"):
        RouteDef(1, 0.3, np.zeros((3, 2)))
    with pytest.raises(InputError, match="RouteDef.speed"):
        RouteDef(1, "fast", np.eye(2))


def test_obstacle_set_round_trip_rebuilds_the_obstacles():
    obs = Obstacles.build(
        circles=[(1.0, 2.0, 0.3), (-1.0, 0.5, 0.15)],
        polygons=[[(0, 0), (1, 0), (1, 1), (0, 1)]],
        walls=[[(3, 3), (4, 4), (5, 3)], [(-2, -2), (-2, 2)]],
    )
    msg = ObstacleSet.of(obs)
    wire = msg.encode()
    assert len(wire) == msg.size == 2 + 4 + 2 * 24 + 3 * 3 + 16 * (4 + 3 + 2)
    back = decode(wire).obstacles()
    for name in ("centres", "radii", "segments", "owner", "closed"):
        assert np.array_equal(getattr(back, name), getattr(obs, name)), name
    pts = np.random.default_rng(0).uniform(-3, 6, (50, 2))
    assert np.array_equal(back.distance(pts), obs.distance(pts))


def test_obstacle_set_empty_and_rejections():
    empty = decode(ObstacleSet.of(Obstacles.empty()).encode())
    assert empty.obstacles().count == 0 and ObstacleSet.of(Obstacles.empty()).size == 6
    wire = ObstacleSet.of(Obstacles.build(walls=[[(0, 0), (1, 0)]])).encode()
    with pytest.raises(InputError, match="too short for 'vertices'"):
        ObstacleSet.decode(wire[:-8])
    with pytest.raises(InputError, match="'size'"):
        ObstacleSet.decode(wire + b"\0")
    with pytest.raises(InputError, match=r"polylines\[0\].*V ≥ 3"):
        ObstacleSet(np.zeros((0, 3)), (np.zeros((2, 2)),), (True,))
    with pytest.raises(InputError, match="radius"):
        ObstacleSet(np.array([[0.0, 0.0, -1.0]]), (), ()).obstacles()


def test_diag_terms_follow_the_planner_order_and_wire_is_f32():
    back = decode(_diag().encode())
    assert PlannerDiag.TERMS == TERMS and len(back.terms) == len(TERMS) == 8
    assert back.terms[3] == 0.75 and back.rc == (-100, 100, 7, -3) and back.stale is False and back.enabled is True
    with pytest.raises(InputError, match="does not fit"):
        PlannerDiag(0, 0, 0, 0, 0.0, 0.0, 0, 0, (0, 0), (0, 0), (40000, 0, 0, 0), (0.0,) * 8, False, False).encode()
