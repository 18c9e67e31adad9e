"""Motive's streaming axes <-> the tello-fleet world frame (x forward, y left, z up), positions and quaternions.

Motive streams Y-up by default (x forward, y up, z right). The world is Z-up, reached by a +90° rotation about
x: (x, y, z) -> (x, -z, y). A quaternion's vector part maps the same way and w is kept (conjugation by that
rotation, so body axes are re-expressed too): a yaw about Motive's y becomes a yaw about the world's z. With
Motive's "Up Axis" set to Z the streaming frame already is the world frame.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import numpy.typing as npt

from mocap.errors import MocapInputError
from mocap.natnet import FrameOfData, RigidBody

Array = npt.NDArray[np.float64]

UP_AXES = ("y", "z")

# world <- stream rotation for each up axis.
_WORLD_FROM_STREAM = {
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
    "z": np.eye(3),
}


# The same rotations as signed permutations: world axis a is sign · stream axis index, for a = x, y, z.
_AXES_FROM_STREAM = {
    up: tuple((int(np.argmax(np.abs(row))), float(row[np.argmax(np.abs(row))])) for row in rotation)
    for up, rotation in _WORLD_FROM_STREAM.items()
}


def check_up_axis(up_axis: str) -> str:
    """The up axis, or MocapInputError naming it."""
    if up_axis not in UP_AXES:
        raise MocapInputError(f"up_axis must be one of {', '.join(UP_AXES)}; got {up_axis!r}")
    return up_axis


def world_from_stream(up_axis: str) -> Array:
    """The (3, 3) rotation taking streamed vectors to world vectors (points as rows: p_world = p_stream @ R.T)."""
    return _WORLD_FROM_STREAM[check_up_axis(up_axis)]


def _rotate(rotation: Array, positions: npt.ArrayLike, quaternions: npt.ArrayLike) -> tuple[Array, Array]:
    p = np.asarray(positions, dtype=float)
    q = np.asarray(quaternions, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or q.shape != (p.shape[0], 4):
        raise MocapInputError(f"positions must be (n, 3) and quaternions (n, 4); got {p.shape} and {q.shape}")
    return p @ rotation.T, np.concatenate([q[:, :3] @ rotation.T, q[:, 3:]], axis=1)


def stream_to_world(positions: npt.ArrayLike, quaternions: npt.ArrayLike, up_axis: str) -> tuple[Array, Array]:
    """Streamed positions (n, 3) [m] and quaternions (n, 4) xyzw -> the same in the Z-up world frame."""
    return _rotate(world_from_stream(up_axis), positions, quaternions)


def world_to_stream(positions: npt.ArrayLike, quaternions: npt.ArrayLike, up_axis: str) -> tuple[Array, Array]:
    """World positions (n, 3) [m] and quaternions (n, 4) xyzw -> what Motive streams with this up axis."""
    return _rotate(world_from_stream(up_axis).T, positions, quaternions)


def frame_to_world(frame: FrameOfData, up_axis: str) -> FrameOfData:
    """The frame with every rigid body's pose in the world frame (the frame itself when up_axis is z).

    The rotation is a signed permutation of the axes: applied to each body's tuples directly (the mocap receive
    thread runs this on every frame), with the same numbers as stream_to_world.
    """
    if check_up_axis(up_axis) == "z" or not frame.rigid_bodies:
        return frame
    (i, si), (j, sj), (k, sk) = _AXES_FROM_STREAM[up_axis]

    def world(v: tuple[float, ...]) -> tuple[float, float, float]:  # a position or a quaternion's vector part
        return si * v[i], sj * v[j], sk * v[k]

    bodies = tuple(
        RigidBody(b.id, world(b.position), (*world(b.quaternion), b.quaternion[3]), b.mean_error, b.tracking_valid)
        for b in frame.rigid_bodies
    )
    return dataclasses.replace(frame, rigid_bodies=bodies)


def yaw(quaternions: npt.ArrayLike) -> Array:
    """Heading ψ [rad, CCW+ about world +z] of body → world quaternions (..., 4) (x, y, z, w): the first angle of
    intrinsic Z-Y-X (yaw, pitch, roll) Euler angles, = scipy's as_euler("ZYX")[..., 0] away from ±90° pitch."""
    q = np.asarray(quaternions, dtype=float)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    result: Array = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return result
