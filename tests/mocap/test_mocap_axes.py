"""Up-axis conversion: Motive's Y-up (x forward, y up, z right) -> world Z-up (x forward, y left, z up)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mocap import axes
from mocap.axes import frame_to_world, stream_to_world, world_to_stream
from mocap.errors import MocapInputError
from mocap.natnet import FrameOfData, RigidBody


def test_y_up_axes_map_to_world_axes():
    # Motive: up is +y, right is +z. World: up is +z, left is +y.
    stream = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [2.0, 3.0, 4.0]])
    p, _ = stream_to_world(stream, np.tile([0.0, 0.0, 0.0, 1.0], (4, 1)), "y")
    np.testing.assert_array_equal(p, [[1, 0, 0], [0, 0, 1], [0, -1, 0], [2, -4, 3]])


def test_yaw_about_motive_up_becomes_yaw_about_world_up():
    yaw = 0.7
    q_stream = Rotation.from_rotvec([0.0, yaw, 0.0]).as_quat()[None]  # about Motive's up (y)
    _, q = stream_to_world(np.zeros((1, 3)), q_stream, "y")
    np.testing.assert_allclose(Rotation.from_quat(q).as_rotvec(), [[0.0, 0.0, yaw]], atol=1e-12)


def test_orientation_conversion_is_conjugation_of_the_axis_change():
    rng = np.random.default_rng(0)
    r_stream = Rotation.random(200, random_state=1)
    p_stream = rng.normal(size=(200, 3))
    p, q = stream_to_world(p_stream, r_stream.as_quat(), "y")
    c = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # world <- stream
    expected = c @ r_stream.as_matrix() @ c.T
    np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(), expected, atol=1e-12)
    np.testing.assert_allclose(p, p_stream @ c.T)
    # A marker fixed on the body lands at the same world point either way.
    offset = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(p + Rotation.from_quat(q).apply(c @ offset), (p_stream + r_stream.apply(offset)) @ c.T)


@pytest.mark.parametrize("up", ["y", "z"])
def test_world_to_stream_inverts_stream_to_world(up):
    rng = np.random.default_rng(2)
    p, q = rng.normal(size=(30, 3)), Rotation.random(30, random_state=3).as_quat()
    back = stream_to_world(*world_to_stream(p, q, up), up)
    np.testing.assert_allclose(back[0], p, atol=1e-15)
    np.testing.assert_allclose(back[1], q, atol=1e-15)


def test_z_up_is_identity_and_frames_convert_bodies():
    frame = FrameOfData(3, (RigidBody(1, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3, 0.9), 0.5, False),), 1.5)
    assert frame_to_world(frame, "z") is frame
    world = frame_to_world(frame, "y")
    body = world.rigid_bodies[0]
    assert body.position == (1.0, -3.0, 2.0)
    assert body.quaternion == pytest.approx((0.1, -0.3, 0.2, 0.9))
    assert (body.id, body.mean_error, body.tracking_valid, world.timestamp) == (1, 0.5, False, 1.5)


def test_frame_to_world_is_stream_to_world_body_by_body():
    rng = np.random.default_rng(4)
    p_stream, q_stream = rng.normal(size=(20, 3)), Rotation.random(20, random_state=2).as_quat()
    frame = FrameOfData(
        7, tuple(RigidBody(i, tuple(p), tuple(q)) for i, (p, q) in enumerate(zip(p_stream, q_stream, strict=True)))
    )
    world = frame_to_world(frame, "y")
    p, q = stream_to_world(p_stream, q_stream, "y")
    np.testing.assert_array_equal([b.position for b in world.rigid_bodies], p)
    np.testing.assert_array_equal([b.quaternion for b in world.rigid_bodies], q)
    assert [b.id for b in world.rigid_bodies] == list(range(20)) and world.frame_number == 7


def test_bad_up_axis_and_shapes_are_named():
    with pytest.raises(MocapInputError, match="up_axis"):
        stream_to_world(np.zeros((1, 3)), np.zeros((1, 4)), "x")
    with pytest.raises(MocapInputError, match=r"\(n, 3\)"):
        stream_to_world(np.zeros((2, 3)), np.zeros((1, 4)), "y")


def test_yaw_is_scipys_first_zyx_angle():
    rng = np.random.default_rng(5)
    angles = np.column_stack(
        [rng.uniform(-np.pi, np.pi, 500), rng.uniform(-1.4, 1.4, 500), rng.uniform(-np.pi, np.pi, 500)]
    )
    q = Rotation.from_euler("ZYX", angles).as_quat() * rng.choice([-1.0, 1.0], (500, 1))  # q and −q: one rotation
    np.testing.assert_allclose(axes.yaw(q), angles[:, 0], atol=1e-12)
    assert axes.yaw((0.0, 0.0, np.sin(0.35), np.cos(0.35))) == pytest.approx(0.7)
    assert axes.yaw(q[:7].reshape(7, 1, 4)).shape == (7, 1)
