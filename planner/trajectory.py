"""How a region moves: a pose (centre, heading, velocity) as a function of time, world frame, metres and seconds.

Moving paths are polylines traversed at constant speed along their arc length (precomputed once); the region
translates with a fixed heading and stops at the end of its path. Before t = 0 it waits at the start.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from planner.errors import InputError

Array = npt.NDArray[np.float64]
Pose = tuple[Array, float, Array]

_SCURVE_SAMPLES = 4097  # chord error of one sine period with amplitude A over length L: ≈ A·(2π/4096)²/8 ≪ 1 mm


class Trajectory(Protocol):
    """Anything that poses a region at time t [s]: centre (2,) [m], heading [rad], velocity (2,) [m/s]."""

    def pose(self, t: float) -> Pose: ...


@dataclass(frozen=True, eq=False)
class Static:
    """A region that stays at `centre` (2,) [m] with `heading` [rad]."""

    centre: Array
    heading: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", _vector(self.centre, "Static centre"))

    def pose(self, t: float) -> Pose:
        return self.centre.copy(), float(self.heading), np.zeros(2)


@dataclass(frozen=True, eq=False)
class Route:
    """Piecewise-linear path through waypoints (W, 2) [m] at constant `speed` [m/s]; stops at the last waypoint."""

    waypoints: Array
    speed: float
    heading: float = 0.0
    _arc: Array = field(init=False, repr=False)
    _arc_list: list[float] = field(init=False, repr=False)  # _arc as Python floats: pose() bisects them
    _columns: tuple[list[float], list[float]] = field(init=False, repr=False)  # waypoints' x and y, Python floats
    _velocity: dict[int, Array] = field(init=False, repr=False)  # each segment's velocity, once asked for

    def __post_init__(self) -> None:
        pts = np.asarray(self.waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or not np.all(np.isfinite(pts)):
            raise InputError(f"route waypoints must be finite (W, 2) positions, got shape {pts.shape}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise InputError(f"route speed must be a positive number of m/s, got {self.speed!r}")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 0])
        pts = pts[keep]
        if len(pts) < 2:
            raise InputError("route waypoints must contain at least 2 distinct positions")
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        for a in (pts, arc):
            a.setflags(write=False)
        object.__setattr__(self, "waypoints", pts)
        object.__setattr__(self, "_arc", arc)
        object.__setattr__(self, "_arc_list", arc.tolist())
        object.__setattr__(self, "_columns", (pts[:, 0].tolist(), pts[:, 1].tolist()))
        object.__setattr__(self, "_velocity", {})

    @property
    def length(self) -> float:
        """Path length [m]."""
        return self._arc_list[-1]

    @property
    def duration(self) -> float:
        """Time to reach the end [s]."""
        return self.length / self.speed

    def arc_at(self, t: float) -> float:
        """Arc length [m] travelled at time t [s]: speed·t, clipped to [0, length]."""
        return min(max(float(t), 0.0) * self.speed, self.length)

    def pose(self, t: float) -> Pose:
        s = self.arc_at(t)
        arc = self._arc_list
        j = bisect.bisect_right(arc, s) - 1  # arc[j] ≤ s < arc[j + 1], or the last point
        centre = np.array([_interp(s, arc, column, j) for column in self._columns])
        if not 0.0 <= t < self.duration:
            return centre, float(self.heading), np.zeros(2)
        seg = min(j, len(arc) - 2)
        if (velocity := self._velocity.get(seg)) is None:
            step = self.waypoints[seg + 1] - self.waypoints[seg]
            velocity = self._velocity[seg] = step / math.sqrt(step.dot(step)) * self.speed  # as np.linalg.norm
        return centre, float(self.heading), velocity.copy()

    def project(self, points: Array) -> tuple[Array, Array, Array]:
        """Nearest point of the path to each of points (P, 2): (closest (P, 2), unit tangent (P, 2), arc length (P,));
        of two segments equally near (at a corner) the later one."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        a, b = self.waypoints[:-1], self.waypoints[1:]
        seg = b - a
        seg_len = np.diff(self._arc)
        f = np.clip(np.einsum("psk,sk->ps", pts[:, None, :] - a[None], seg) / seg_len**2, 0.0, 1.0)
        foot = a[None] + f[..., None] * seg[None]
        # ties go to the later segment: a robot past a convex corner is as near to both (at the corner) and must
        # follow the next leg, not the tangent of the one it has finished
        n_seg = len(seg)
        best = n_seg - 1 - np.argmin(np.linalg.norm(pts[:, None, :] - foot, axis=-1)[:, ::-1], axis=1)
        rows = np.arange(len(pts))
        tangent = seg[best] / seg_len[best, None]
        return foot[rows, best], tangent, self._arc[best] + f[rows, best] * seg_len[best]


def _interp(s: float, arc: list[float], values: list[float], j: int) -> float:
    """np.interp(s, arc, values) for arc[j] ≤ s < arc[j + 1] (j = len − 1: the last value), with its arithmetic."""
    if j >= len(arc) - 1 or arc[j] == s:
        return values[min(j, len(arc) - 1)]
    return (values[j + 1] - values[j]) / (arc[j + 1] - arc[j]) * (s - arc[j]) + values[j]


def SCurve(start: npt.ArrayLike, end: npt.ArrayLike, speed: float, amplitude: float, heading: float = 0.0) -> Route:
    """One sine period of `amplitude` [m] across the start→end line (positive first to the line's left), as a Route.

    Sim 2 moves the butterfly along such a curve at 0.12 m/s. Sampled finely enough to be exact to ≪ 1 mm.
    """
    a, b = _vector(start, "SCurve start"), _vector(end, "SCurve end")
    line = b - a
    length = float(np.linalg.norm(line))
    if length == 0:
        raise InputError("SCurve start and end must differ")
    if not math.isfinite(amplitude):
        raise InputError(f"SCurve amplitude must be a finite number of metres, got {amplitude!r}")
    u = np.linspace(0.0, 1.0, _SCURVE_SAMPLES)
    normal = np.array([-line[1], line[0]]) / length
    pts = a + u[:, None] * line + (amplitude * np.sin(2.0 * np.pi * u))[:, None] * normal
    return Route(pts, speed, heading)


def _vector(value: npt.ArrayLike, name: str) -> Array:
    v = np.array(value, dtype=float)
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise InputError(f"{name} must be a finite (x, y) position, got {value!r}")
    v.setflags(write=False)
    return v
