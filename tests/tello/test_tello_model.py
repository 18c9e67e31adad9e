"""Tello-like behaviour on a simulated clock (no sockets): takeoff, land, emergency, rc, lag, timeouts, battery."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from planner.errors import InputError
from sim_backend.tello_model import Await, Mode, TelloParams
from sim_backend.world import World, line_start
from tello.sdk import Command


def airborne_world(n: int = 1, params: TelloParams = TelloParams(), yaw0: float = 0.0) -> World:  # noqa: B008 - frozen
    world = World([f"t{k}" for k in range(n)], line_start(n), yaw0, params)
    for i in range(n):
        assert world.command(i, Command("takeoff")) is Await.TAKEOFF
    world.step_to(world.t + 4.0)
    assert all(world.settle(i, Await.TAKEOFF) == "ok" for i in range(n))
    return world


def test_tello_model_takeoff_climbs_to_about_90cm_in_a_few_seconds() -> None:
    world = World(["t"], line_start(1))
    assert world.command(0, Command("takeoff")) is Await.TAKEOFF
    t_ok = None
    while world.t < 6.0:
        world.step_to(world.t + 0.05)
        if t_ok is None and world.settle(0, Await.TAKEOFF) == "ok":
            t_ok = world.t
    assert t_ok is not None and 1.5 < t_ok < 4.0
    z = world.pose(0)[0][2]
    assert 0.8 <= z <= 1.0
    assert Mode(world.state.mode[0]) is Mode.FLYING


def test_tello_model_land_descends_and_answers_on_touchdown() -> None:
    world = airborne_world()
    assert world.command(0, Command("land")) is Await.LAND
    world.step_to(world.t + 1.0)
    assert world.settle(0, Await.LAND) is None and 0.3 < world.pose(0)[0][2] < 0.7
    world.step_to(world.t + 2.5)
    assert world.settle(0, Await.LAND) == "ok" and world.pose(0)[0][2] == 0.0


def test_tello_model_emergency_cuts_motors_and_gives_no_reply() -> None:
    world = airborne_world()
    world.command(0, Command("rc", (0, 80, 0, 0)))
    world.step_to(world.t + 1.0)
    assert world.command(0, Command("emergency")) is None
    assert Mode(world.state.mode[0]) is Mode.FALLING
    world.step_to(world.t + 0.3)
    assert world.state.v[0, 2] < -2.0  # free fall (≈ −g·t), not a controlled descent
    world.step_to(world.t + 0.5)
    assert Mode(world.state.mode[0]) is Mode.LANDED and world.pose(0)[0][2] == 0.0
    assert world.command(0, Command("rc", (0, 50, 0, 0))) == "error Not joystick"


@pytest.mark.parametrize(
    ("yaw_deg", "sticks", "direction"),
    [
        (0, (0, 50, 0, 0), (1, 0)),  # facing +x, forward -> +x
        (0, (50, 0, 0, 0), (0, -1)),  # facing +x, right -> −y
        (90, (0, 50, 0, 0), (0, 1)),  # facing +y, forward -> +y
        (90, (50, 0, 0, 0), (1, 0)),  # facing +y, right -> +x
        (180, (0, 50, 0, 0), (-1, 0)),  # facing −x, forward -> −x
        (180, (-50, 0, 0, 0), (0, -1)),  # facing −x, left -> −y
    ],
)
def test_tello_model_rc_moves_in_the_body_frame(yaw_deg: float, sticks: tuple, direction: tuple) -> None:
    world = airborne_world(yaw0=math.radians(yaw_deg))
    p0 = world.pose(0)[0]
    assert world.command(0, Command("rc", sticks)) is None
    world.step_to(world.t + 3.0)
    d = world.pose(0)[0] - p0
    speed = TelloParams().gain_xy * 0.5
    # 3 s at 0.5 m/s minus the lag's τ·v: ≈ 1.25 m along the expected direction, nothing across
    assert np.dot(d[:2], direction) == pytest.approx(speed * (3.0 - TelloParams().tau_xy), rel=0.03)
    assert abs(d[0] * direction[1] - d[1] * direction[0]) < 1e-6 and abs(d[2]) < 1e-3


def test_tello_model_climb_and_turn_signs() -> None:
    world = airborne_world()
    z0, yaw0 = world.pose(0)[0][2], world.pose(0)[1]
    world.command(0, Command("rc", (0, 0, 50, 0)))
    world.step_to(world.t + 1.0)
    assert world.pose(0)[0][2] - z0 == pytest.approx(0.3 * (1.0 - 0.3), rel=0.05)  # 0.6·0.5 m/s, τ 0.3 s
    world.command(0, Command("rc", (0, 0, 0, 50)))  # +d = clockwise = mocap yaw decreasing
    world.step_to(world.t + 1.0)
    assert world.pose(0)[1] - yaw0 == pytest.approx(-1.55 * 0.5 * (1.0 - 0.2), rel=0.05)
    assert world.report(0).yaw > 30  # Tello's own yaw is CW-positive


def test_tello_model_first_order_lag_with_gain_and_accel_limit() -> None:
    params = TelloParams(gain_xy=0.8, tau_xy=0.4)
    world = airborne_world(params=params)
    world.command(0, Command("rc", (0, 50, 0, 0)))
    world.step_to(world.t + 0.4)  # one τ: 1 − 1/e of 0.4 m/s
    assert world.state.v[0, 0] == pytest.approx(0.4 * (1 - math.exp(-1)), rel=0.02)
    world.step_to(world.t + 3.0)
    assert world.state.v[0, 0] == pytest.approx(0.4, rel=1e-3)
    world.command(0, Command("rc", (0, -100, 0, 0)))  # 1.2 m/s change / 0.4 s would be 3 m/s²: limited to 1.55
    v_before = world.state.v[0, 0]
    world.step_to(world.t + 0.2)
    assert (v_before - world.state.v[0, 0]) / 0.2 == pytest.approx(1.55, rel=0.02)


def test_tello_model_dead_time_holds_new_sticks_back_then_the_lag_follows() -> None:
    """DJITelloPy#96: nothing moves for the dead time after a command, then the velocity ramps with τ."""
    world = airborne_world(params=TelloParams(gain_xy=1.2, tau_xy=0.8, delay_xy=0.3))
    world.command(0, Command("rc", (0, 40, 30, 0)))  # forward, and up (no vertical dead time)
    t0 = world.t
    world.step_to(t0 + 0.29)
    assert world.state.v[0, 0] == 0.0 and world.report(0).vgx == 0  # the drone's own report says 0 too
    assert world.state.v[0, 2] > 0.05  # the vertical channel answers at once
    world.step_to(t0 + 0.3 + 0.8)  # one τ after the dead time: 1 − 1/e of 0.48 m/s
    assert world.state.v[0, 0] == pytest.approx(0.48 * (1 - math.exp(-1)), rel=0.02)
    world.command(0, Command("rc", (0, 0, 0, 0)))
    v = world.state.v[0, 0]
    world.step_to(world.t + 0.25)  # the old sticks go on acting through the dead time
    assert world.state.v[0, 0] > v
    world.step_to(world.t + 6.0)
    assert abs(world.state.v[0, 0]) < 1e-3 and world.state.rc[0].tolist() == [0, 0, 0, 0]


def test_tello_model_stop_drops_the_sticks_still_in_their_dead_time() -> None:
    world = airborne_world(params=TelloParams(delay_xy=0.5))
    world.command(0, Command("rc", (0, 100, 0, 0)))
    world.step_to(world.t + 0.2)
    assert world.command(0, Command("stop")) == "ok"
    world.step_to(world.t + 2.0)
    assert np.abs(world.state.v[0, :2]).max() < 1e-12 and world.state.rc[0].tolist() == [0, 0, 0, 0]


def test_tello_model_each_drone_flies_its_own_gain_tau_and_dead_time() -> None:
    base = TelloParams()
    each = [base, replace(base, gain_xy=1.2), replace(base, tau_xy=0.8, delay_xy=0.3)]
    world = airborne_world(3, each)
    for i in range(3):
        world.command(i, Command("rc", (0, 50, 0, 0)))
    t0 = world.t
    world.step_to(t0 + 0.5)
    v = world.state.v[:, 0]
    assert v[0] == pytest.approx(0.5 * (1 - math.exp(-1)), rel=0.02)  # τ 0.5: one τ
    assert v[1] == pytest.approx(1.2 * v[0], rel=1e-9)  # the same lag, 1.2× the gain
    assert v[2] == pytest.approx(0.5 * (1 - math.exp(-0.2 / 0.8)), rel=0.03)  # 0.2 s past its dead time, τ 0.8
    world.step_to(t0 + 8.0)
    assert world.state.v[:, 0] == pytest.approx([0.5, 0.6, 0.5], rel=1e-3)
    with pytest.raises(InputError, match="may differ only in gain_xy"):
        World(["a", "b"], line_start(2), params=[base, replace(base, takeoff_height=1.5)])
    with pytest.raises(InputError, match="2 drones but 3 TelloParams"):
        World(["a", "b"], line_start(2), params=each)


def test_tello_model_default_fleet_is_the_single_params_fleet_to_the_bit() -> None:
    """Per-drone parameters that all agree fly the path of one shared set (scalar arithmetic): the same bits."""
    one, each = airborne_world(2), airborne_world(2, [TelloParams()] * 2)
    for world in (one, each):
        world.command(0, Command("rc", (30, 70, -20, 40)))
        world.command(1, Command("forward", ("50",)))
        world.step_to(world.t + 3.0)
    assert one.state.p.tobytes() == each.state.p.tobytes() and one.state.v.tobytes() == each.state.v.tobytes()


def test_tello_model_keeps_last_rc_until_zero_rc() -> None:
    world = airborne_world()
    world.command(0, Command("rc", (0, 40, 0, 0)))
    world.step_to(world.t + 10.0)
    assert world.state.v[0, 0] == pytest.approx(0.4, rel=1e-3)  # still executing after 10 s of silence
    world.command(0, Command("rc", (0, 0, 0, 0)))
    world.step_to(world.t + 3.0)
    assert abs(world.state.v[0, 0]) < 1e-3 and Mode(world.state.mode[0]) is Mode.FLYING


@pytest.mark.slow
def test_tello_model_auto_lands_15_s_after_the_last_command() -> None:
    world = airborne_world()
    world.command(0, Command("rc", (0, 30, 0, 0)))
    t_cmd = world.t
    world.step_to(t_cmd + 14.9)
    assert Mode(world.state.mode[0]) is Mode.FLYING and world.state.v[0, 0] > 0.29
    world.step_to(t_cmd + 15.1)
    assert Mode(world.state.mode[0]) is Mode.LANDING
    world.step_to(t_cmd + 19.0)
    assert Mode(world.state.mode[0]) is Mode.LANDED and world.pose(0)[0][2] == 0.0


def test_tello_model_command_timeout_is_configurable() -> None:
    world = World(["t"], line_start(1), params=TelloParams(command_timeout=5.0))
    world.command(0, Command("takeoff"))
    world.step_to(3.0)
    world.command(0, Command("rc", (0, 0, 0, 0)))
    world.step_to(7.9)
    assert Mode(world.state.mode[0]) is Mode.FLYING
    world.step_to(8.1)
    assert Mode(world.state.mode[0]) is Mode.LANDING


@pytest.mark.slow
def test_tello_model_battery_drains_in_flight_and_low_battery_refuses_takeoff() -> None:
    world = World(["full", "low"], line_start(2), battery=np.array([100.0, 9.0]), physics_hz=50.0)
    assert world.command(0, Command("takeoff")) is Await.TAKEOFF
    assert world.command(1, Command("takeoff")) == "error"
    assert Mode(world.state.mode[1]) is Mode.LANDED
    for t in range(10, 70, 10):  # keep it alive: 60 s of flight
        world.step_to(float(t))
        world.command(0, Command("keepalive"))
    assert Mode(world.state.mode[0]) is Mode.FLYING
    drop_flying, drop_idle = 100.0 - world.state.battery[0], 9.0 - world.state.battery[1]
    assert drop_flying == pytest.approx(60.0 * 100.0 / 780.0, rel=0.01)  # ≈ 13 min on a full battery
    assert 0 < drop_idle < 0.1 * drop_flying
    assert world.command(0, Command("battery?")) == str(round(world.state.battery[0]))


def test_tello_model_auto_lands_on_critical_battery() -> None:
    world = World(["t"], line_start(1), params=TelloParams(drain_flying=1.0), battery=np.array([11.0]))
    world.command(0, Command("takeoff"))
    world.step_to(5.5)  # 11 % − 5.5 s · 1 %/s = 5.5 %: still flying
    assert Mode(world.state.mode[0]) is Mode.FLYING
    world.step_to(6.1)
    assert Mode(world.state.mode[0]) is Mode.LANDING


@pytest.mark.parametrize(
    "cmd",
    [Command("rc", (0, 10, 0, 0)), Command("forward", (50,)), Command("cw", (90,)), Command("land"), Command("stop")],
)
def test_tello_model_refuses_flight_commands_on_the_ground(cmd: Command) -> None:
    world = World(["t"], line_start(1))
    before = world.state
    reply = world.command(0, cmd)
    assert isinstance(reply, str) and reply.startswith("error")
    assert np.array_equal(world.state.rc, before.rc) and world.state.mode[0] == Mode.LANDED


def test_tello_model_move_commands_reach_their_targets() -> None:
    world = airborne_world(yaw0=math.radians(90))
    p0 = world.pose(0)[0]
    assert world.command(0, Command("forward", (100,))) is Await.MOVE
    world.step_to(world.t + 4.0)
    assert world.settle(0, Await.MOVE) == "ok"
    np.testing.assert_allclose(world.pose(0)[0] - p0, [0.0, 1.0, 0.0], atol=0.03)  # facing +y
    world.command(0, Command("cw", (90,)))
    world.step_to(world.t + 3.0)
    assert world.settle(0, Await.MOVE) == "ok" and abs(world.pose(0)[1]) < math.radians(3)
    p1 = world.pose(0)[0]
    world.command(0, Command("go", (0, 50, -30, 50)))  # facing +x now: left is +y, 0.3 m down
    world.step_to(world.t + 4.0)
    np.testing.assert_allclose(world.pose(0)[0] - p1, [0.0, 0.5, -0.3], atol=0.03)
    assert world.command(0, Command("speed?")) == "50"


def test_tello_model_report_reflects_the_flight() -> None:
    world = airborne_world(yaw0=math.radians(30))
    world.command(0, Command("rc", (0, 100, 0, 0)))
    world.step_to(world.t + 3.0)
    r = world.report(0)
    assert r.yaw == 0  # zeroed at power-on
    assert r.vgx == 10 and r.vgy == 0  # 1 m/s forward in the power-on frame, dm/s
    assert 85 <= r.h <= 95 and r.time >= 6 and r.agz == pytest.approx(-1000, abs=5)


def test_tello_model_bad_params_name_the_field() -> None:
    with pytest.raises(InputError, match="tau_xy"):
        TelloParams(tau_xy=0.0)
    with pytest.raises(InputError, match=r"TelloParams.tau_xy must be within \(0, 3\] s, got 30"):
        TelloParams(tau_xy=30.0)
    with pytest.raises(InputError, match="TelloParams.delay_z must be a finite number ≥ 0, got -0.1"):
        TelloParams(delay_z=-0.1)
    with pytest.raises(InputError, match="TelloParams.delay_xy must be within"):
        TelloParams().with_overrides({"delay_xy": "3"})
    with pytest.raises(InputError, match="unknown Tello parameter 'gian_xy'"):
        TelloParams().with_overrides({"gian_xy": "1"})
    assert TelloParams().with_overrides({"gain_xy": "0.7"}).gain_xy == 0.7
