"""Scripted pose sources: shapes, speeds and headings as documented; bad shapes named."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap.errors import MocapInputError
from mocap.sources import SCRIPTED_SOURCES, CircleSource, StaticSource


@pytest.mark.parametrize("speed", [0.8, -0.5])
def test_circle_bodies_fly_at_speed_facing_their_travel(speed):
    source = CircleSource(5, radius=2.0, speed=speed, height=1.3, center=(1.0, -1.0))
    assert source.bodies() == tuple((i, f"tello{i}") for i in range(1, 6))
    ids, p0, q, tracked = source.sample(3.0)
    _, p1, _, _ = source.sample(3.0 + 1e-6)
    velocity = (p1 - p0) / 1e-6
    np.testing.assert_allclose(np.linalg.norm(velocity, axis=1), abs(speed), rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(p0[:, :2] - [1.0, -1.0], axis=1), 2.0)
    np.testing.assert_allclose(p0[:, 2], 1.3)
    forward = Rotation.from_quat(q).apply([1.0, 0.0, 0.0])  # body x axis in the world
    np.testing.assert_allclose(forward, velocity / abs(speed), atol=1e-5)
    assert ids.tolist() == [1, 2, 3, 4, 5] and tracked.all()
    gaps = np.diff(np.unwrap(np.arctan2(p0[:, 1] + 1.0, p0[:, 0] - 1.0)))
    np.testing.assert_allclose(gaps, 2 * np.pi / 5)  # evenly spaced


def test_static_source_holds_its_poses_and_checks_shapes():
    source = StaticSource([(3, "x"), (9, "y")], [[1, 2, 3], [4, 5, 6]], [[0, 0, 0, 1], [0, 0, 1, 0]])
    ids, p, q, tracked = source.sample(100.0)
    assert ids.tolist() == [3, 9] and tracked.tolist() == [True, True]
    np.testing.assert_array_equal(p, [[1, 2, 3], [4, 5, 6]])
    p[0] = 0.0  # callers own what they get
    np.testing.assert_array_equal(source.sample(0.0)[1][0], [1, 2, 3])
    assert StaticSource([], []).sample(0.0)[1].shape == (0, 3)
    with pytest.raises(MocapInputError, match=r"positions \(2, 3\)"):
        StaticSource([(1, "a"), (2, "b")], [[1, 2, 3]])
    with pytest.raises(MocapInputError, match="unique"):
        StaticSource([(1, "a"), (1, "b")], [[1, 2, 3], [4, 5, 6]])
    with pytest.raises(MocapInputError, match="radius"):
        CircleSource(2, radius=0.0)


def test_scripted_static_rests_where_the_circle_starts():
    resting = SCRIPTED_SOURCES["static"](3, 1.5, 9.0, 2.0)
    np.testing.assert_allclose(resting.sample(5.0)[1], CircleSource(3, 1.5, 1.0, 2.0).sample(0.0)[1])
