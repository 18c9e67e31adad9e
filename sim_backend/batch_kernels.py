"""Compiled (numba) loops of the batch simulator's physics substeps.

They compute what sim_backend.dynamics (`DoubleIntegrator.advance`, `VelocityTracking.advance`) computes, row by
row in one call instead of a dozen numpy calls, with the same floating-point operations in the same order (no
fastmath). Cached on disk like planner.kernel (cache=True).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from numba import njit

_F64s = npt.NDArray[np.float64]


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
