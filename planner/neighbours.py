"""k-nearest-neighbour perception (the paper's neighbour set) and the batched Observation built from it."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from planner.errors import InputError
from planner.types import Observation

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]


def _query(tree: cKDTree, points: Array, rows: IntArray, k: int, exclude_self: bool) -> tuple[IntArray, BoolArray]:
    """k nearest tree points to points (R, 2) (the tree's rows `rows`), dropping each row itself if asked."""
    n = tree.n
    want = k + 1 if exclude_self else k
    if want == 0 or n == 0:
        return np.zeros((len(points), k), dtype=np.int64), np.zeros((len(points), k), dtype=bool)
    dist, idx = tree.query(points, k=want)
    dist, idx = dist.reshape(len(points), want), idx.reshape(len(points), want)
    if exclude_self and n >= want and len(points) and (idx[:, 0] == rows).all():
        # the common case: k others for every row (a tree holds finite points only), and each row came back first
        return np.ascontiguousarray(idx[:, 1:], dtype=np.int64), np.ones((len(points), k), dtype=bool)
    keep = np.isfinite(dist)
    if exclude_self and len(points) and (idx[:, 0] == rows).all() and keep[:, 0].all():
        return np.where(keep[:, 1:], idx[:, 1:], 0).astype(np.int64), np.ascontiguousarray(keep[:, 1:])
    if exclude_self:
        not_self = idx != rows[:, None]
        # Coincident points may push the row itself out of the answer: then drop the farthest instead.
        not_self[not_self.all(axis=1), -1] = False
        order = np.argsort(~not_self, axis=1, kind="stable")[:, :k]
        idx, keep = np.take_along_axis(idx, order, 1), np.take_along_axis(keep, order, 1)
    idx = np.where(keep, idx, 0).astype(np.int64)
    return idx, keep


def _rows_of(value: npt.ArrayLike, n: int, name: str, sel: IntArray | None = None) -> Array:
    """A (2,) or (N, 2) argument as the (R, 2) rows `sel` (all N when None)."""
    arr = np.asarray(value, dtype=float)
    if arr.shape not in ((2,), (n, 2)):
        raise InputError(f"observe: {name} must have shape (2,) or ({n}, 2), got {arr.shape}")
    if arr.ndim == 1:
        rows = np.empty((n if sel is None else len(sel), 2))  # not np.broadcast_to: slower, and the kernel copies it
        rows[:] = arr
        return rows
    return arr if sel is None else arr[sel]


def knn(points: Array, k: int, exclude_self: bool = True, tree: cKDTree | None = None) -> tuple[IntArray, BoolArray]:
    """Indices (N, k) of each point's k nearest others (cKDTree), nearest first, and a valid mask (N, k).

    With fewer than k others a row is padded with index 0 and valid False. points (N, 2) [m]; tree: a cKDTree
    of the same points, if the caller has one.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"knn points must have shape (N, 2), got {pts.shape}")
    if k < 0:
        raise InputError(f"knn k must be non-negative, got {k}")
    return _query(cKDTree(pts) if tree is None else tree, pts, np.arange(len(pts)), k, exclude_self)


def observe(
    p: Array,
    v: Array,
    u_last: Array,
    v_d: Array,
    goal: Array,
    k: int,
    rows: npt.ArrayLike | None = None,
) -> Observation:
    """The Observation of robots `rows` (default all) from the whole swarm's arrays.

    p, v, u_last (N, 2): positions [m], velocities [m/s], last applied accelerations [m/s²] of every robot;
    v_d, goal: (N, 2) or (2,) desired velocity [m/s] and navigation target [m]; k neighbours each (k-NN).
    """
    p, v, u_last = (np.asarray(a, dtype=float) for a in (p, v, u_last))
    n = len(p)
    for name, arr in (("p", p), ("v", v), ("u_last", u_last)):
        if arr.shape != (n, 2):
            raise InputError(f"observe: {name} must have shape ({n}, 2), got {arr.shape}")
    if k < 0:
        raise InputError(f"observe: k must be non-negative, got {k}")
    if rows is None:
        sel = None
        mine = (p, v, u_last)
        idx, valid = _query(cKDTree(p), p, np.arange(n), k, exclude_self=True)
    else:
        sel = np.asarray(rows, dtype=np.int64).reshape(-1)
        if sel.size and (sel.min() < 0 or sel.max() >= n):
            raise InputError(f"observe: rows must index the {n} robots, got {sel.min()}..{sel.max()}")
        mine = (p[sel], v[sel], u_last[sel])
        idx, valid = _query(cKDTree(p), mine[0], sel, k, exclude_self=True)
    vd, gl = (_rows_of(a, n, name, sel) for a, name in ((v_d, "v_d"), (goal, "goal")))
    nbr = [a.take(idx, axis=0) for a in (p, v, u_last)]  # (R, k, 2) each (take: a quarter of p[idx]'s time)
    every = valid.all()
    if not every:
        for a in nbr:
            a[~valid] = 0.0
    nbr_row = None if sel is not None else idx if every else np.where(valid, idx, -1)
    return Observation(
        p=mine[0],
        v=mine[1],
        u_last=mine[2],
        v_d=vd,
        goal=gl,
        nbr_p=nbr[0],
        nbr_v=nbr[1],
        nbr_u=nbr[2],
        nbr_valid=valid,
        nbr_row=nbr_row,
    )
