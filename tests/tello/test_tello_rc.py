"""World → body rc mapping: each sign convention, clamping, and the mapping closing the loop on a simulated Tello."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fleet.node.rc import RcGains, rc_command
from planner.errors import InputError
from sim_backend.tello_model import TelloParams
from sim_backend.world import World, line_start
from tello.sdk import Command

GAINS = RcGains(k_v=100.0, k_z=150.0, k_yaw=60.0)


def sticks(v_xy, yaw, z=0.9, z_ref=0.9, yaw_ref=None, gains=GAINS):
    yaw_ref = yaw if yaw_ref is None else yaw_ref
    return rc_command(np.array([v_xy], float), np.array([z]), np.array([yaw]), z_ref, yaw_ref, gains)[0].tolist()


@pytest.mark.parametrize(
    ("yaw_deg", "v_xy", "expected"),
    [
        (0, (0.3, 0.0), [0, 30, 0, 0]),  # facing +x, fly +x: forward
        (0, (0.0, 0.3), [-30, 0, 0, 0]),  # facing +x, fly +y (left): a < 0
        (90, (0.0, 0.3), [0, 30, 0, 0]),  # facing +y, fly +y: forward
        (90, (0.3, 0.0), [30, 0, 0, 0]),  # facing +y, fly +x: right
        (180, (0.3, 0.0), [0, -30, 0, 0]),  # facing −x, fly +x: backward
        (180, (0.0, 0.3), [30, 0, 0, 0]),  # facing −x, fly +y: right
        (-90, (0.3, 0.0), [-30, 0, 0, 0]),  # facing −y, fly +x: left
    ],
)
def test_tello_rc_planar_signs(yaw_deg: float, v_xy: tuple, expected: list) -> None:
    assert sticks(v_xy, math.radians(yaw_deg)) == expected


def test_tello_rc_altitude_hold_climbs_when_low() -> None:
    assert sticks((0, 0), 0.0, z=0.7, z_ref=0.9) == [0, 0, 30, 0]  # 0.2 m low · 150 = +30 (up)
    assert sticks((0, 0), 0.0, z=1.0, z_ref=0.9) == [0, 0, -15, 0]
    assert sticks((0, 0), 0.0, z=0.0, z_ref=2.0)[2] == 100  # clamped


def test_tello_rc_yaw_hold_turns_the_short_way() -> None:
    # heading 0, want +0.5 rad (CCW): d is CW-positive, so d < 0
    assert sticks((0, 0), 0.0, yaw_ref=0.5) == [0, 0, 0, -30]
    assert sticks((0, 0), 0.5, yaw_ref=0.0) == [0, 0, 0, 30]
    # from +170° to −170° is +20° CCW across the wrap, not 340° CW
    assert sticks((0, 0), math.radians(170), yaw_ref=math.radians(-170)) == [0, 0, 0, round(-60 * math.radians(20))]


def test_tello_rc_planar_clamp_keeps_direction() -> None:
    a, b, _, _ = sticks((3.0, -1.5), 0.0)  # 300 forward, 150 right before the clamp
    assert (a, b) == (50, 100)
    out = rc_command(np.array([[5.0, 5.0], [0.1, 0.0]]), np.array([0.9, 0.9]), np.zeros(2), 0.9, 0.0, GAINS)
    assert out.tolist() == [[-100, 100, 0, 0], [0, 10, 0, 0]] and out.dtype == np.int64


def test_tello_rc_gains_from_calibration() -> None:
    gains = RcGains.from_calibration(0.8, k_z=120.0)
    assert gains.k_v == pytest.approx(125.0) and gains.k_z == 120.0
    assert sticks((0.4, 0.0), 0.0, gains=gains) == [0, 50, 0, 0]  # 0.4 m/s on a 0.8 m/s-per-100 drone


@pytest.mark.parametrize(
    ("call", "culprit"),
    [
        (lambda: rc_command(np.zeros(2), np.zeros(1), np.zeros(1), 0, 0, GAINS), "v_xy"),
        (lambda: rc_command(np.zeros((2, 2)), np.zeros(1), np.zeros(2), 0, 0, GAINS), "z and yaw"),
        (lambda: rc_command(np.array([[np.nan, 0]]), np.zeros(1), np.zeros(1), 0, 0, GAINS), "v_xy is not finite"),
        (lambda: rc_command(np.zeros((1, 2)), np.zeros(1), np.array([np.inf]), 0, 0, GAINS), "yaw is not finite"),
        (lambda: rc_command(np.zeros((1, 2)), np.zeros(1), np.zeros(1), 0, np.nan, GAINS), "yaw_ref is not finite"),
        (lambda: rc_command(np.full((1, 2), 1e307), np.zeros(1), np.zeros(1), 0, 0, GAINS), "inputs too large"),
        (lambda: rc_command(np.zeros((2, 2)), np.zeros(2), np.zeros(2), np.zeros(3), 0, GAINS), "z_ref and yaw_ref"),
        (lambda: RcGains(k_v=-1.0), "k_v"),
        (lambda: RcGains(rc_max=150), "rc_max"),
        (lambda: RcGains.from_calibration(0.0), "gain_xy"),
    ],
)
def test_tello_rc_bad_input_names_the_culprit(call, culprit: str) -> None:
    with pytest.raises(InputError, match=culprit):
        call()


def test_tello_rc_closes_the_loop_on_a_simulated_tello() -> None:
    """A drone facing −y flown at (0.3, 0.2) m/s in the world with altitude and yaw hold, at 20 Hz."""
    params = TelloParams(gain_xy=0.8)
    world = World(["t"], line_start(1), yaw0=-math.pi / 2, params=params)
    world.command(0, Command("takeoff"))
    world.step_to(4.0)
    gains = RcGains.from_calibration(params.gain_xy)
    v_ref = np.array([[0.3, 0.2]])
    z_ref, yaw_ref = 1.2, 0.3
    for _ in range(120):  # 6 s
        p, yaw = world.pose(0)
        rc = rc_command(v_ref, np.array([p[2]]), np.array([yaw]), z_ref, yaw_ref, gains)[0]
        world.command(0, Command("rc", tuple(int(x) for x in rc)))
        world.step_to(world.t + 0.05)
    p, yaw = world.pose(0)
    np.testing.assert_allclose(world.state.v[0, :2], v_ref[0], atol=0.01)
    assert abs(p[2] - z_ref) < 0.02 and abs(yaw - yaw_ref) < 0.02
