"""Obstacles as seen by a robot: circles and polygons (or open wall polylines), each one source of β-agents.

A β-agent is the point of an obstacle's boundary nearest to a robot (Olfati-Saber 2006, Sec. VII); the paper
perceives it when it lies within d_β. Distances are signed: negative inside a circle or a closed polygon.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Obstacles:
    """circles: centres (C, 2) and radii (C,); segments (S, 2, 2) with owner (S,) in C..C+P-1 and closed (P,)."""

    centres: Array
    radii: Array
    segments: Array
    owner: npt.NDArray[np.int64]
    closed: npt.NDArray[np.bool_]

    @classmethod
    def empty(cls) -> Obstacles:
        return cls.build()

    @classmethod
    def build(
        cls,
        circles: Sequence[tuple[float, float, float]] = (),
        polygons: Sequence[npt.ArrayLike] = (),
        walls: Sequence[npt.ArrayLike] = (),
    ) -> Obstacles:
        """circles as (x, y, r); polygons as closed vertex lists (≥ 3); walls as open polylines (≥ 2 vertices);
        a vertex list: (x, y) pairs or a (V, 2) array."""
        c = np.asarray(circles, dtype=float).reshape(-1, 3)
        if np.any(c[:, 2] <= 0):
            raise ValueError("obstacle circle radius must be positive")
        segs, owner, closed = [], [], []
        for idx, (verts, is_closed) in enumerate([(p, True) for p in polygons] + [(w, False) for w in walls]):
            v = np.asarray(verts, dtype=float)
            need = 3 if is_closed else 2
            if v.ndim != 2 or v.shape[1] != 2 or len(v) < need:
                kind = "polygon" if is_closed else "wall"
                raise ValueError(f"obstacle {kind} {idx} needs at least {need} (x, y) vertices, got shape {v.shape}")
            ends = np.roll(v, -1, axis=0) if is_closed else v[1:]
            starts = v if is_closed else v[:-1]
            segs.append(np.stack([starts, ends], axis=1))
            owner.append(np.full(len(starts), len(c) + idx))
            closed.append(is_closed)
        return cls(
            centres=c[:, :2].copy(),
            radii=c[:, 2].copy(),
            segments=np.concatenate(segs) if segs else np.zeros((0, 2, 2)),
            owner=np.concatenate(owner).astype(np.int64) if owner else np.zeros(0, dtype=np.int64),
            closed=np.asarray(closed, dtype=bool),
        )

    @property
    def count(self) -> int:
        """Number of obstacles (circles first, then polygons and walls in the order given)."""
        return len(self.radii) + len(self.closed)

    def nearest(self, points: Array) -> tuple[Array, Array]:
        """Nearest boundary point of every obstacle to every point, and the signed distance.

        points (P, 2) -> q (P, B, 2), d (P, B) with B = count; d < 0 inside a circle or closed polygon.
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        n_c, n_p = len(self.radii), len(self.closed)
        q = np.empty((len(pts), n_c + n_p, 2))
        d = np.empty((len(pts), n_c + n_p))
        if n_c:
            rel = pts[:, None, :] - self.centres[None]
            dist = np.linalg.norm(rel, axis=-1)
            safe = np.where(dist > 0, dist, 1.0)
            unit = np.where(dist[..., None] > 0, rel / safe[..., None], np.array([1.0, 0.0]))
            q[:, :n_c] = self.centres[None] + unit * self.radii[None, :, None]
            d[:, :n_c] = dist - self.radii[None]
        if n_p:
            a, b = self.segments[:, 0], self.segments[:, 1]
            ab = b - a
            t = np.einsum("psk,sk->ps", pts[:, None, :] - a[None], ab) / np.maximum(
                np.einsum("sk,sk->s", ab, ab), 1e-18
            )
            foot = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
            seg_d = np.linalg.norm(pts[:, None, :] - foot, axis=-1)
            for j in range(n_p):
                sel = np.flatnonzero(self.owner == n_c + j)
                best = sel[np.argmin(seg_d[:, sel], axis=1)]
                q[:, n_c + j] = foot[np.arange(len(pts)), best]
                dj = seg_d[np.arange(len(pts)), best]
                if self.closed[j]:
                    dj = np.where(_inside(pts, self.segments[sel]), -dj, dj)
                d[:, n_c + j] = dj
        return q, d

    def distance(self, points: Array) -> Array:
        """Signed distance from each point to the nearest obstacle surface, (P,); +inf with no obstacles."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if self.count == 0:
            return np.full(len(pts), np.inf)
        result: Array = self.nearest(pts)[1].min(axis=1)
        return result

    def beta_agents(self, points: Array, d_beta: float) -> tuple[Array, Array, npt.NDArray[np.bool_]]:
        """β-agents perceived within d_β: q (P, B, 2), distance (P, B), perceived mask (P, B)."""
        q, d = self.nearest(points)
        return q, d, d <= d_beta


def _inside(points: Array, segments: Array) -> npt.NDArray[np.bool_]:
    """Even-odd point-in-polygon test of points (P, 2) against a closed polygon's edges (S, 2, 2)."""
    a, b = segments[None, :, 0], segments[None, :, 1]
    x, y = points[:, None, 0], points[:, None, 1]
    straddles = (a[..., 1] > y) != (b[..., 1] > y)
    dy = np.where(b[..., 1] != a[..., 1], b[..., 1] - a[..., 1], 1.0)
    x_cross = a[..., 0] + (y - a[..., 1]) * (b[..., 0] - a[..., 0]) / dy
    result: npt.NDArray[np.bool_] = (np.count_nonzero(straddles & (x < x_cross), axis=1) % 2) == 1
    return result
