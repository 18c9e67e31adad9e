"""Compiled (numba) loops of the batch simulator's control step: the physics substeps and the k-NN observation.

They compute what sim_backend.dynamics (`DoubleIntegrator.advance`, `VelocityTracking.advance`) and
planner.neighbours.observe compute, row by row in one call instead of a dozen numpy calls: the physics with the
same floating-point operations in the same order (no fastmath), the neighbours by exact squared distances, nearest
first, ties to the lower index (a sweep along x, not a KD-tree). Cached on disk like planner.kernel (cache=True).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

_F64s = npt.NDArray[np.float64]
_Bools = npt.NDArray[np.bool_]
_Ints = npt.NDArray[np.int64]


@njit(cache=True, nogil=True, inline="always")
def _clip2(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to norm ≤ limit, as planner.limits.clip_norm does it."""
    scale = min(1.0, limit / max(math.sqrt(x * x + y * y), 1e-12))
    return x * scale, y * scale


@njit(cache=True, nogil=True)
def double_integrator_advance(
    p: _F64s, v: _F64s, u: _F64s, dt: float, substeps: int, v_max: float, u_max: float, out_p: _F64s, out_v: _F64s
) -> None:
    """`DoubleIntegrator.advance` into out_p, out_v (N, 2): closed form where the speed limit is idle on the first
    and the last substep, else `substeps` clipped steps."""
    h = dt / substeps
    v2 = v_max**2
    for i in range(p.shape[0]):
        ux, uy = _clip2(u[i, 0], u[i, 1], u_max)
        px, py, vx, vy = p[i, 0], p[i, 1], v[i, 0], v[i, 1]
        nvx, nvy = vx + ux * dt, vy + uy * dt
        fx, fy = vx + ux * h, vy + uy * h
        if fx * fx + fy * fy > v2 or nvx * nvx + nvy * nvy > v2:
            ax, ay = ux * h, uy * h
            qx, qy, wx, wy = px, py, vx, vy
            for _ in range(substeps):
                nx, ny = _clip2(wx + ax, wy + ay, v_max)
                qx = qx + (wx + nx) * (0.5 * h)
                qy = qy + (wy + ny) * (0.5 * h)
                wx, wy = nx, ny
            out_p[i, 0], out_p[i, 1], out_v[i, 0], out_v[i, 1] = qx, qy, wx, wy
        else:
            out_p[i, 0] = px + (vx + (0.5 * dt) * ux) * dt
            out_p[i, 1] = py + (vy + (0.5 * dt) * uy) * dt
            out_v[i, 0], out_v[i, 1] = nvx, nvy


@njit(cache=True, nogil=True)
def velocity_tracking_advance(
    p: _F64s,
    v: _F64s,
    v_cmd: _F64s,
    dt: float,
    substeps: int,
    v_max: float,
    d: float,
    d_n: float,
    a_max: float,
    out_p: _F64s,
    out_v: _F64s,
) -> None:
    """`VelocityTracking.advance` into out_p, out_v (N, 2); d = e^{−h/τ} of the substep h = dt/substeps and
    d_n = d**substeps (Python's pow, as the numpy code has it)."""
    h = dt / substeps
    gain = 0.5 * (1.0 + d) * (1.0 - d_n) / (1.0 - d)
    step_max = a_max * h
    for i in range(p.shape[0]):
        cx, cy = _clip2(v_cmd[i, 0], v_cmd[i, 1], v_max)
        ex, ey = v[i, 0] - cx, v[i, 1] - cy
        if (ex * ex + ey * ey) * (1.0 - d) ** 2 > step_max**2:
            qx, qy, wx, wy = p[i, 0], p[i, 1], v[i, 0], v[i, 1]
            for _ in range(substeps):
                sx, sy = _clip2((cx - wx) * (1.0 - d), (cy - wy) * (1.0 - d), step_max)
                nx, ny = wx + sx, wy + sy
                qx = qx + (wx + nx) * (0.5 * h)
                qy = qy + (wy + ny) * (0.5 * h)
                wx, wy = nx, ny
            out_p[i, 0], out_p[i, 1], out_v[i, 0], out_v[i, 1] = qx, qy, wx, wy
        else:
            out_p[i, 0] = p[i, 0] + h * (substeps * cx + ex * gain)
            out_p[i, 1] = p[i, 1] + h * (substeps * cy + ey * gain)
            out_v[i, 0], out_v[i, 1] = cx + ex * d_n, cy + ey * d_n


@njit(cache=True, nogil=True, inline="always")
def _offer(d2: float, j: int, found: int, best_d: _F64s, best_j: _Ints) -> int:
    """Insert candidate j at squared distance d2 into the sorted best lists (ties: the lower index first); returns
    the new count."""
    k = best_d.shape[0]
    if found == k and (d2 > best_d[k - 1] or (d2 == best_d[k - 1] and j > best_j[k - 1])):
        return found
    at = found if found < k else k - 1
    while at > 0 and (best_d[at - 1] > d2 or (best_d[at - 1] == d2 and best_j[at - 1] > j)):
        best_d[at], best_j[at] = best_d[at - 1], best_j[at - 1]
        at -= 1
    best_d[at], best_j[at] = d2, j
    return min(found + 1, k)


@njit(cache=True, nogil=True)
def gather_neighbours(
    p: _F64s, v: _F64s, u_last: _F64s, nbr_p: _F64s, nbr_v: _F64s, nbr_u: _F64s, valid: _Bools
) -> None:
    """Each robot's k = valid.shape[1] nearest others (exact squared distances, nearest first, ties to the lower
    index) and their p, v, u_last into nbr_* (N, k, 2); rows short of k others are padded with zeros, valid False.

    The robots are sorted by x once; each one scans outwards in that order and stops where the x gap alone exceeds
    its k-th distance so far.
    """
    n, k = valid.shape
    order = np.argsort(p[:, 0], kind="mergesort")
    xs = p[order, 0]
    best_d = np.empty(k)
    best_j = np.empty(k, dtype=np.int64)
    for a in range(n):
        i = order[a]
        found = 0
        for step in (1, -1):
            b = a + step
            while 0 <= b < n:
                gap = xs[b] - xs[a]
                if found == k and gap * gap > best_d[k - 1]:
                    break
                j = order[b]
                dx, dy = p[j, 0] - p[i, 0], p[j, 1] - p[i, 1]
                found = _offer(dx * dx + dy * dy, j, found, best_d, best_j)
                b += step
        for s in range(k):
            ok = s < found
            valid[i, s] = ok
            j = best_j[s] if ok else 0
            for c in range(2):
                nbr_p[i, s, c] = p[j, c] if ok else 0.0
                nbr_v[i, s, c] = v[j, c] if ok else 0.0
                nbr_u[i, s, c] = u_last[j, c] if ok else 0.0
