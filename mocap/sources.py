"""Scripted pose sources for the fake NatNet server: bodies at rest, bodies flying a circle.

Each implements `mocap.fake_server.PoseSource`: `bodies()` -> (id, name) pairs and `sample(t)` -> ids (n,),
positions (n, 3) [m, Z-up world], quaternions (n, 4) xyzw (body -> world), tracked (n,) bool, at t [s] since
the server started. Bodies are numbered 1..n and named tello<id> unless given.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from mocap.errors import MocapInputError

Array = npt.NDArray[np.float64]
Sample = tuple[npt.NDArray[np.int64], Array, Array, npt.NDArray[np.bool_]]


def yaw_quaternions(yaw: npt.ArrayLike) -> Array:
    """Quaternions (n, 4) xyzw of rotations by yaw (n,) [rad] about the world z axis."""
    half = 0.5 * np.asarray(yaw, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def _rows(values: npt.ArrayLike, width: int) -> Array:
    """A float array, empty input as (0, width)."""
    a = np.array(values, dtype=float)
    return a.reshape(0, width) if a.size == 0 else a


def _numbered(n: int) -> tuple[tuple[int, str], ...]:
    return tuple((i, f"tello{i}") for i in range(1, n + 1))


class StaticSource:
    """Bodies that never move: `bodies` (id, name) with positions (n, 3) [m] and quaternions (n, 4) xyzw."""

    def __init__(
        self,
        bodies: Sequence[tuple[int, str]],
        positions: npt.ArrayLike,
        quaternions: npt.ArrayLike | None = None,
    ) -> None:
        self._bodies = tuple((int(i), str(name)) for i, name in bodies)
        n = len(self._bodies)
        self._ids = np.array([i for i, _ in self._bodies], dtype=np.int64)
        self._p = _rows(positions, 3)
        self._q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if quaternions is None else _rows(quaternions, 4)
        if self._p.shape != (n, 3) or self._q.shape != (n, 4):
            raise MocapInputError(
                f"StaticSource: {n} bodies need positions ({n}, 3) and quaternions ({n}, 4); "
                f"got {self._p.shape} and {self._q.shape}"
            )
        if len(set(self._ids.tolist())) != n:
            raise MocapInputError(f"StaticSource: rigid body ids must be unique, got {self._ids.tolist()}")

    def bodies(self) -> tuple[tuple[int, str], ...]:
        return self._bodies

    def sample(self, t: float) -> Sample:
        return self._ids.copy(), self._p.copy(), self._q.copy(), np.ones(len(self._ids), dtype=bool)


class CircleSource:
    """n bodies evenly spaced on a horizontal circle, flying it at `speed` [m/s] (counter-clockwise when > 0),
    each facing its direction of travel; radius and height [m], centre (x, y) [m]."""

    def __init__(
        self,
        n: int,
        radius: float = 1.0,
        speed: float = 0.5,
        height: float = 1.0,
        center: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        if n < 1 or not radius > 0:
            raise MocapInputError(f"CircleSource needs n >= 1 and radius > 0; got n={n}, radius={radius}")
        self._bodies = _numbered(n)
        self._ids = np.arange(1, n + 1, dtype=np.int64)
        self._phase = 2.0 * np.pi * np.arange(n) / n
        self._omega = speed / radius
        self._radius, self._height, self._center = float(radius), float(height), np.asarray(center, dtype=float)

    def bodies(self) -> tuple[tuple[int, str], ...]:
        return self._bodies

    def sample(self, t: float) -> Sample:
        angle = self._phase + self._omega * t
        xy = self._center + self._radius * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
        p = np.column_stack([xy, np.full(len(angle), self._height)])
        heading = angle + np.copysign(0.5 * np.pi, self._omega)
        return self._ids.copy(), p, yaw_quaternions(heading), np.ones(len(angle), dtype=bool)


def _resting(n: int, radius: float, speed: float, height: float) -> StaticSource:
    return StaticSource(_numbered(n), CircleSource(n, radius, 0.0, height).sample(0.0)[1])


# The scripted sources `tello-fleet fake-mocap --source` offers: name -> factory(n, radius, speed, height).
SCRIPTED_SOURCES: dict[str, Callable[[int, float, float, float], StaticSource | CircleSource]] = {
    "static": _resting,
    "circle": CircleSource,
}
