"""The compiled (numba) GRF step behind planner.plan: the numpy code of planner.plan is its reference.

One call plans M cliques (M = 1 in a drone's process, M = N in the batch simulator) with the arithmetic of
the numpy reference, clique by clique: predicted states, unary energies (obstacles from β-agents found in
numpy, the shape term from the shape's grid tables: planner.shapes `_Nearest` and `_Stencil`), the float32
ψ_inter tables, the Gauss–Seidel mean-field sweeps, the MAP choice, the filter and the terms. Also the counting
loop of the coverage metric (planner.metrics.coverage_rates).

Exponentials are inlined polynomials (Cody–Waite range reduction, 2ⁿ from the exponent bits): they contain no
calls, so LLVM vectorises the table loops (PyPI's llvmlite has no SVML, and libm's exp is scalar).
Compiled code is cached on disk (numba's cache=True: __pycache__ beside this file, or NUMBA_CACHE_DIR);
`python -m planner.warm` compiles or loads it once before planners are spawned.
`plan_kernel` plans in the calling thread (a planner process starts no worker threads); `plan_kernel_parallel`
spreads the cliques over numba's threads (prange) for the batch simulator. numba's OpenMP layer spins its idle
workers by default, which doubled the CPU time of a 50-robot step on a busy machine: OMP_WAIT_POLICY is PASSIVE
unless set.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal, TypedDict, cast

import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

if TYPE_CHECKING:
    from numba.core.base import BaseContext
    from numba.core.types import Type
    from numba.core.typing.context import BaseContext as Context
    from numba.core.typing.templates import Signature

    Codegen = Callable[[BaseContext, ir.IRBuilder, Signature, list[ir.Value]], ir.Value]


class _JitOptions(TypedDict):
    """The njit options of every function here (typed, so that mypy checks them against njit's)."""

    cache: bool
    nogil: bool
    error_model: Literal["python", "numpy"]
    fastmath: set[str]


os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # read when numba first starts its threads

_F64s = npt.NDArray[np.float64]
_F32s = npt.NDArray[np.float32]
_Ints = npt.NDArray[np.int64]
_I32s = npt.NDArray[np.int32]
_Bools = npt.NDArray[np.bool_]
_Bytes = npt.NDArray[np.uint8]

_F32 = np.float32
_LOG2E = 1.4426950408889634
_LN2_HI = 0.693145751953125  # ln 2 split so that n·_LN2_HI is exact for |n| < 2¹¹
_LN2_LO = 1.4286068203094172321e-6
_PI = math.pi
_OPTS: _JitOptions = {"cache": True, "nogil": True, "error_model": "numpy", "fastmath": {"reassoc", "contract"}}
N_TERMS = 8  # planner.plan.TERMS order
# Rows of a node's float32 candidate features (nodes, 5, C): what the ψ_inter tables read, in one array so that a
# table loop reads one array (LLVM's run-time alias checks give up on loops over many).
_X, _Y, _GAIN, _MOVING, _HEADING = 0, 1, 2, 3, 4
_GRID_BIG = 4.0 * 2.0**40  # grid coordinates are clamped to ± this before they become integers


@intrinsic
def _f32_bits_ir(typingctx: Context, bits: Type) -> tuple[Signature, Codegen] | None:
    """The float32 whose IEEE bits are the int32 `bits`."""
    if bits != types.int32:
        return None

    def codegen(context: BaseContext, builder: ir.IRBuilder, sig: Signature, args: list[ir.Value]) -> ir.Value:
        return builder.bitcast(args[0], ir.FloatType())

    return types.float32(types.int32), codegen


@intrinsic
def _f64_bits_ir(typingctx: Context, bits: Type) -> tuple[Signature, Codegen] | None:
    """The float64 whose IEEE bits are the int64 `bits`."""
    if bits != types.int64:
        return None

    def codegen(context: BaseContext, builder: ir.IRBuilder, sig: Signature, args: list[ir.Value]) -> ir.Value:
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


# The intrinsics as jitted code calls them (numba passes the typing context itself).
_f32_bits = cast("Callable[[np.int32], np.float32]", _f32_bits_ir)
_f64_bits = cast("Callable[[np.int64], np.float64]", _f64_bits_ir)


@njit(inline="always", **_OPTS)
def exp32(x: np.float32) -> np.float32:
    """e^x for float32 x ∈ [−87, 88] (clamped): degree-6 polynomial after Cody–Waite reduction, rel. err ≈ 1e-7."""
    x = min(max(x, _F32(-87.0)), _F32(88.0))
    n = np.floor(x * _F32(_LOG2E) + _F32(0.5))
    r: np.float32 = x - n * _F32(_LN2_HI) - n * _F32(_LN2_LO)
    p = _F32(1.0 / 720.0)
    p = p * r + _F32(1.0 / 120.0)
    p = p * r + _F32(1.0 / 24.0)
    p = p * r + _F32(1.0 / 6.0)
    p = p * r + _F32(0.5)
    p = p * r + _F32(1.0)
    p = p * r + _F32(1.0)
    return p * _f32_bits(np.int32((np.int64(n) + 127) << 23))


@njit(inline="always", **_OPTS)
def _expm1_poly(r: float) -> float:
    """e^r − 1 for |r| ≤ ln2/2 (Taylor to r¹³, rel. err < 1e-15)."""
    p = 1.0 / 6227020800.0
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    return p * r


@njit(inline="always", **_OPTS)
def exp64(x: float) -> float:
    """e^x for float64 x ∈ [−708, 709] (clamped), rel. err ≈ 1e-15."""
    x = min(max(x, -708.0), 709.0)
    n = np.floor(x * _LOG2E + 0.5)
    r = x - n * _LN2_HI - n * _LN2_LO
    return (1.0 + _expm1_poly(r)) * _f64_bits((np.int64(n) + np.int64(1023)) << np.int64(52))


@njit(inline="always", **_OPTS)
def expm1_64(x: float) -> float:
    """e^x − 1, accurate near 0 as well."""
    if abs(x) < 0.34657359027997264:
        return _expm1_poly(x)
    return exp64(x) - 1.0


@njit(inline="always", **_OPTS)
def atan2_64(y: float, x: float) -> float:
    """atan2(y, x) [rad] up to a sign at y = ±0, abs. err < 1e-9: octant reduction, |t| ≤ tan π/8, odd Taylor
    series to t¹⁹; written with selects only, so that loops over it vectorise."""
    ax, ay = abs(x), abs(y)
    hi, lo = max(ax, ay), min(ax, ay)
    t = lo / max(hi, 1e-300)
    big = t > 0.41421356237309503
    t = (t - 1.0) / (t + 1.0) if big else t
    s = t * t
    p = -1.0 / 19.0
    p = p * s + 1.0 / 17.0
    p = p * s - 1.0 / 15.0
    p = p * s + 1.0 / 13.0
    p = p * s - 1.0 / 11.0
    p = p * s + 1.0 / 9.0
    p = p * s - 1.0 / 7.0
    p = p * s + 1.0 / 5.0
    p = p * s - 1.0 / 3.0
    a = t + t * s * p + (0.25 * _PI if big else 0.0)
    a = 0.5 * _PI - a if ay > ax else a
    a = _PI - a if x < 0.0 else a
    return -a if y < 0.0 else a


@njit(inline="always", **_OPTS)
def _sin_quarter(x: np.float32) -> np.float32:
    """sin x for float32 x ∈ [0, π/2] (odd Taylor series to x¹¹, abs. err ≈ 1e-7)."""
    s = x * x
    p = _F32(-1.0 / 39916800.0)
    p = p * s + _F32(1.0 / 362880.0)
    p = p * s + _F32(-1.0 / 5040.0)
    p = p * s + _F32(1.0 / 120.0)
    p = p * s + _F32(-1.0 / 6.0)
    return x + x * s * p


@njit(inline="always", **_OPTS)
def _headings(vx: _F64s, vy: _F64s, feat: _F32s, n: int) -> None:
    """feat[n, _HEADING] = atan2(vy[n], vx[n]) as float32 (a branch-free loop that vectorises)."""
    for i in range(vx.shape[1]):
        feat[n, _HEADING, i] = _F32(atan2_64(vy[n, i], vx[n, i]))


@njit(inline="always", **_OPTS)
def _align_row(
    feat: _F32s, j: int, a: int, psi_i: _F32s, psi_j: _F32s, two_pi: np.float32, k_align: np.float32
) -> None:
    """Row a of the ψ_align tables of edge (0, j): psi_i = k_align·e^{g_0(a)Δθ}, psi_j = k_align·e^{g_j(b)Δθ}."""
    t0, g0, m0 = feat[0, _HEADING, a], feat[0, _GAIN, a], feat[0, _MOVING, a]
    for b in range(feat.shape[2]):
        dt = abs(t0 - feat[j, _HEADING, b])
        dt = min(dt, two_pi - dt) * (m0 * feat[j, _MOVING, b])
        psi_i[a, j - 1, b] = k_align * exp32(dt * g0)
        psi_j[a, j - 1, b] = k_align * exp32(dt * feat[j, _GAIN, b])


@njit(inline="always", **_OPTS)
def _predict(
    n: int,
    px: float,
    py: float,
    vx: float,
    vy: float,
    cand: _F64s,
    t: float,
    v_max: float,
    gain_scale: float,
    eps: float,
    ppx: _F64s,
    ppy: _F64s,
    vpx: _F64s,
    vpy: _F64s,
    feat: _F32s,
) -> None:
    """Node n's candidates at the horizon (planner.candidates.predict, speed clipped to v_max), branch-free; in
    loops of few arrays each, so that LLVM vectorises them (its run-time alias checks stop at a handful of arrays)."""
    for a in range(cand.shape[0]):
        wx, wy = vx + cand[a, 0] * t, vy + cand[a, 1] * t
        s = math.sqrt(wx * wx + wy * wy)
        f = v_max / s if s > v_max else 1.0
        vpx[n, a], vpy[n, a] = wx * f, wy * f
    for a in range(cand.shape[0]):
        ppx[n, a] = px + 0.5 * t * (vx + vpx[n, a])
        ppy[n, a] = py + 0.5 * t * (vy + vpy[n, a])
    for a in range(cand.shape[0]):
        feat[n, _X, a], feat[n, _Y, a] = _F32(ppx[n, a]), _F32(ppy[n, a])
    for a in range(cand.shape[0]):
        wx, wy = vpx[n, a], vpy[n, a]
        speed = math.sqrt(wx * wx + wy * wy)
        feat[n, _GAIN, a] = _F32(speed * gain_scale)
        feat[n, _MOVING, a] = _F32(1.0) if speed > eps else _F32(0.0)


@njit(**_OPTS)
def _node_work(
    n: int,
    px: float,
    py: float,
    vx: float,
    vy: float,
    lx: float,
    ly: float,
    cand: _F64s,
    cand_f: _F64s,
    par: _F64s,
    ppx: _F64s,
    ppy: _F64s,
    vpx: _F64s,
    vpy: _F64s,
    feat: _F32s,
    acc: _F64s,
) -> None:
    """Row n of what a node's candidates are whichever clique it is in: the predicted states (_predict), their
    headings and ψ_acc (its turn term against the node's last input (lx, ly))."""
    t, v_max, k_acc, k_d, eps = par[0], par[1], par[3], par[4], 1e-9
    _predict(n, px, py, vx, vy, cand, t, v_max, t / par[10], eps, ppx, ppy, vpx, vpy, feat)
    _headings(vpx, vpy, feat, n)
    turn0 = math.atan2(ly, lx)
    last_moving = 1.0 if math.sqrt(lx * lx + ly * ly) > eps else 0.0
    for a in range(cand.shape[0]):
        turn = abs(cand_f[1, a] - turn0)
        turn = min(turn, 2.0 * _PI - turn) * (last_moving * cand_f[2, a])
        acc[n, a] = cand_f[0, a] + k_acc * exp64(turn / k_d)


@njit(inline="always", **_OPTS)
def _state_of(r: int, p: _F64s, v: _F64s, u_last: _F64s) -> tuple[float, float, float, float, float, float]:
    """Row r's position, velocity and last input: (x, y, vx, vy, ux, uy)."""
    return p[r, 0], p[r, 1], v[r, 0], v[r, 1], u_last[r, 0], u_last[r, 1]


@njit(inline="always", **_OPTS)
def _holds(
    q: int, m: int, p: _F64s, v: _F64s, u_last: _F64s, px: float, py: float, vx: float, vy: float, lx: float, ly: float
) -> bool:
    """Whether q is one of the M rows and holds this very state (position, velocity, last input)."""
    return q < m and _state_of(q, p, v, u_last) == (px, py, vx, vy, lx, ly)


@njit(inline="always", **_OPTS)
def _copy_row(src: np.ndarray, q: int, dst: np.ndarray, n: int) -> None:
    """dst[n] = src[q] (rows of two (·, C) arrays of one dtype)."""
    for a in range(src.shape[1]):
        dst[n, a] = src[q, a]


@njit(**_OPTS)
def _own_rows(
    lo: int,
    hi: int,
    p: _F64s,
    v: _F64s,
    u_last: _F64s,
    cand: _F64s,
    cand_f: _F64s,
    par: _F64s,
    own64: _F64s,
    own32: _F32s,
) -> None:
    """_node_work of robots lo..hi − 1 into their rows of own64 (5, M, C: ppx, ppy, vpx, vpy, ψ_acc) and own32
    (M, 5, C: the features): computed once per robot, and copied into every clique the robot is
    a neighbour in (nbr_row)."""
    for r in range(lo, hi):
        x, y, vx, vy, ux, uy = _state_of(r, p, v, u_last)
        _node_work(
            r,
            x,
            y,
            vx,
            vy,
            ux,
            uy,
            cand,
            cand_f,
            par,
            own64[0],
            own64[1],
            own64[2],
            own64[3],
            own32,
            own64[4],
        )


@njit(inline="always", **_OPTS)
def exp32_small(x: np.float32) -> np.float32:
    """e^x for float32 |x| ≤ ln2/2 without range reduction (Taylor to x⁶, rel. err ≈ 1.2e-7)."""
    p = _F32(1.0 / 720.0)
    p = p * x + _F32(1.0 / 120.0)
    p = p * x + _F32(1.0 / 24.0)
    p = p * x + _F32(1.0 / 6.0)
    p = p * x + _F32(0.5)
    p = p * x + _F32(1.0)
    return p * x + _F32(1.0)


@njit(inline="always", **_OPTS)
def _align_row_small(
    feat: _F32s, j: int, a: int, psi_i: _F32s, psi_j: _F32s, two_pi: np.float32, k_align: np.float32
) -> None:
    """_align_row when every exponent is at most ln2/2 (π·v_max·t/k_l ≤ ln2/2, as in the presets)."""
    t0, g0, m0 = feat[0, _HEADING, a], feat[0, _GAIN, a], feat[0, _MOVING, a]
    for b in range(feat.shape[2]):
        dt = abs(t0 - feat[j, _HEADING, b])
        dt = min(dt, two_pi - dt) * (m0 * feat[j, _MOVING, b])
        psi_i[a, j - 1, b] = k_align * exp32_small(dt * g0)
        psi_j[a, j - 1, b] = k_align * exp32_small(dt * feat[j, _GAIN, b])


@njit(inline="always", **_OPTS)
def _psi_a(feat: _F32s, a: int, j: int, b: int, r_a: np.float32, k_a: np.float32, scale: np.float32) -> np.float32:
    """ψ_a = k_a(1 − sin(π d / 2r_a)) of candidates a of node 0 and b of node j, d clipped to r_a (as the float32
    reference)."""
    dx, dy = feat[0, _X, a] - feat[j, _X, b], feat[0, _Y, a] - feat[j, _Y, b]
    d = min(math.sqrt(dx * dx + dy * dy), r_a)
    return k_a - k_a * _sin_quarter(d * scale)  # type: ignore[operator]  # mypy: float sqrt, min a protocol


@njit(inline="always", **_OPTS)
def _repulsion_row(
    feat: _F32s, j: int, a: int, psi_i: _F32s, psi_j: _F32s, r_a: np.float32, k_a: np.float32, scale: np.float32
) -> None:
    """Row a of ψ_a of edge (0, j) added to the ψ_inter tables."""
    for b in range(feat.shape[2]):
        ra = _psi_a(feat, a, j, b, r_a, k_a, scale)
        psi_i[a, j - 1, b] += ra
        psi_j[a, j - 1, b] += ra


@njit(inline="always", **_OPTS)
def _pair_row_small(
    feat: _F32s,
    j: int,
    a: int,
    psi_i: _F32s,
    psi_j: _F32s,
    two_pi: np.float32,
    k_align: np.float32,
    r_a: np.float32,
    k_a: np.float32,
    scale: np.float32,
) -> None:
    """_align_row_small and _repulsion_row in one pass (the common case): each table entry stored once."""
    t0, g0, m0 = feat[0, _HEADING, a], feat[0, _GAIN, a], feat[0, _MOVING, a]
    for b in range(feat.shape[2]):
        dt = abs(t0 - feat[j, _HEADING, b])
        dt = min(dt, two_pi - dt) * (m0 * feat[j, _MOVING, b])
        ra = _psi_a(feat, a, j, b, r_a, k_a, scale)
        psi_i[a, j - 1, b] = k_align * exp32_small(dt * g0) + ra
        psi_j[a, j - 1, b] = k_align * exp32_small(dt * feat[j, _GAIN, b]) + ra


@njit(inline="always", **_OPTS)
def _dot(table: _F32s, a: int, q: _F32s) -> np.float32:
    """Σ_x table[a, x]·q[x]: row a of a (C, k·C) table against the neighbours' Q flattened (k·C,)."""
    s = _F32(0.0)
    for x in range(table.shape[1]):
        s += table[a, x] * q[x]
    return s


@njit(inline="always", **_OPTS)
def _axpy(alpha: np.float32, table: _F32s, a: int, e: _F32s) -> None:
    """e[x] += alpha·table[a, x] over a row of a (C, k·C) table."""
    for x in range(table.shape[1]):
        e[x] += alpha * table[a, x]


@njit(inline="always", **_OPTS)
def _phi_beta(z: float, d_beta: float, h: float) -> float:
    """φ_β(z) = ρ_h(z/d_β)(σ(z − d_β) − 1) (planner.energies.phi_beta)."""
    q = z / d_beta
    if q >= 0.0 and q < h:
        rho = 1.0
    elif q >= h and q < 1.0:
        rho = 0.5 * (1.0 + math.cos(_PI * (q - h) / (1.0 - h)))
    else:
        rho = 0.0
    e = z - d_beta
    return rho * (e / math.sqrt(1.0 + e * e) - 1.0)


@njit(inline="always", **_OPTS)
def _clip2(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to norm ≤ limit (planner.candidates.clip_speed)."""
    s = math.sqrt(x * x + y * y)
    if s > limit:
        f = limit / s
        return x * f, y * f
    return x, y


@njit(inline="always", **_OPTS)
def _softmin(e: _F32s, n: int) -> None:
    """e[n] ← Q ∝ exp(−e[n]), normalised, exponents floored at −80 (planner.inference.softmin); e (·, C) float32.

    In place: the loop that sums the exponentials stores into the row it reads, so LLVM vectorises it without a
    run-time alias check. Into another array, the check's outcome would depend on where the allocator placed the
    two (a store within 256 bytes after the load takes the scalar loop), and the scalar sum rounds differently
    from the vector one: the result would depend on the heap and the thread.
    The helpers take whole arrays and row indices: a view made per row would cost two atomic reference-count
    updates, and a computed flat index a wrap-around check per element (which stops vectorisation)."""
    c = e.shape[1]
    mn = e[n, 0]
    for a in range(1, c):
        mn = min(mn, e[n, a])
    total = _F32(0.0)
    for a in range(c):
        v = exp32(max(mn - e[n, a], _F32(-80.0)))
        e[n, a] = v
        total += v
    for a in range(c):
        e[n, a] = e[n, a] / total


@njit(inline="always", **_OPTS)
def _grid_at(x: float, y: float, rg: _F64s) -> tuple[float, float]:
    """Fractional grid (row, col) of world point (x, y) in region rg, clamped to ±_GRID_BIG."""
    dx, dy = x - rg[0], y - rg[1]
    c, s, cell = rg[2], rg[3], rg[4]
    gr = dx * (s / cell) + dy * (-c / cell) + rg[5]
    gc = dx * (c / cell) + dy * (s / cell) + rg[6]
    return min(max(gr, -_GRID_BIG), _GRID_BIG), min(max(gc, -_GRID_BIG), _GRID_BIG)


@njit(inline="always", **_OPTS)
def _cell(x: float, y: float, rg: _F64s) -> tuple[np.int64, np.int64]:
    """Grid (row, col) of world point (x, y) in region rg (RegionView._cell)."""
    gr, gc = _grid_at(x, y, rg)
    return np.int64(np.rint(gr)), np.int64(np.rint(gc))


@njit(inline="always", **_OPTS)
def _cell_world(k: int, cells: _F64s, rg: _F64s) -> tuple[float, float]:
    """World centre of shape cell k (RegionView.to_world of Shape.cells[k])."""
    qx, qy = cells[k, 0], cells[k, 1]
    c, s = rg[2], rg[3]
    return c * qx - s * qy + rg[0], s * qx + c * qy + rg[1]


@njit(**_OPTS)
def _occupied(wx: float, wy: float, n: int, nodes: int, px: _F64s, py: _F64s, ok: _Bools, r_occ: float) -> bool:
    """Whether a valid clique node other than n lies within r_occ of (wx, wy)."""
    for f in range(nodes):
        if f != n and ok[f]:
            dx, dy = wx - px[f], wy - py[f]
            if math.sqrt(dx * dx + dy * dy) < r_occ:
                return True
    return False


@njit(**_OPTS)
def _nearest_free(
    n: int,
    nodes: int,
    row: int,
    col: int,
    px: _F64s,
    py: _F64s,
    ok: _Bools,
    rg: _F64s,
    ri: _Ints,
    near: _I32s,
    ring: _I32s,
    cells: _F64s,
    index: _I32s,
) -> tuple[float, float]:
    """RegionView._nearest_free for clique node n (its fellows: the other valid nodes): the nearest free cell of
    k0's ring, else of the whole shape, else the nearest ring cell."""
    pad, hn, wn = ri[4], near.shape[0], near.shape[1]
    r_occ = rg[9]
    k0 = near[min(max(row + pad, 0), hn - 1), min(max(col + pad, 0), wn - 1)]
    best_d2, best_x, best_y = np.inf, 0.0, 0.0
    free_d2, free_x, free_y = np.inf, 0.0, 0.0
    for o in range(ring.shape[1]):
        x, y = _cell_world(ring[k0, o], cells, rg)
        dx, dy = x - px[n], y - py[n]
        d2 = dx * dx + dy * dy
        if d2 < best_d2:
            best_d2, best_x, best_y = d2, x, y
        if d2 < free_d2 and not _occupied(x, y, n, nodes, px, py, ok, r_occ):
            free_d2, free_x, free_y = d2, x, y
    if free_d2 < np.inf:
        return free_x, free_y
    found, free_x, free_y = _nearest_free_anywhere(n, nodes, px, py, ok, rg, index, cells)
    return (free_x, free_y) if found else (best_x, best_y)


@njit(**_OPTS)
def _nearest_free_anywhere(
    n: int, nodes: int, px: _F64s, py: _F64s, ok: _Bools, rg: _F64s, index: _I32s, cells: _F64s
) -> tuple[bool, float, float]:
    """The free shape cell nearest to node n, of the lowest Shape.cells index among equally near ones (what a scan of
    every cell in that order finds), and whether there is one. The grid's rows are visited outward from the node's
    and each row only over the columns that can still beat the best so far: a cell of row r lies at least
    |r − row|·l from the node (l the cell size), of column c at least |c − col|·l."""
    h, w = index.shape
    cell = rg[4]
    gr, gc = _grid_at(px[n], py[n], rg)
    if not (math.isfinite(gr) and math.isfinite(gc)):
        return False, 0.0, 0.0  # no position, no row to start from (a full scan finds no nearer cell either)
    slack = 1.0 + 1e-9  # the bounds come from another rounding of the same distances
    best_d2, best_k, best_x, best_y = np.inf, np.int64(-1), 0.0, 0.0
    up = np.int64(min(max(np.rint(gr), 0.0), h - 1.0))  # the next row to visit above and below
    down = up - 1
    up_open, down_open = True, True
    while (up_open and up < h) or (down_open and down >= 0):
        gap_up = abs(up - gr) * cell if up_open and up < h else np.inf
        gap_down = abs(gr - down) * cell if down_open and down >= 0 else np.inf
        take_up = gap_up <= gap_down
        r, gap = (up, gap_up) if take_up else (down, gap_down)
        room = best_d2 * slack - gap * gap
        if room < 0.0:  # every farther row on this side is farther still
            if take_up:
                up_open = False
            else:
                down_open = False
            continue
        if take_up:
            up += 1
        else:
            down -= 1
        half = math.sqrt(room) / cell + 1.0 if room < np.inf else _GRID_BIG
        lo = np.int64(max(math.floor(gc - half), 0.0))
        hi = np.int64(min(math.ceil(gc + half), w - 1.0))
        for col in range(lo, hi + 1):
            k = index[r, col]
            if k < 0:
                continue
            x, y = _cell_world(k, cells, rg)
            dx, dy = x - px[n], y - py[n]
            d2 = dx * dx + dy * dy
            if (d2 < best_d2 or (d2 == best_d2 and k < best_k)) and not _occupied(x, y, n, nodes, px, py, ok, rg[9]):
                best_d2, best_k, best_x, best_y = d2, np.int64(k), x, y
    return bool(best_k >= 0), best_x, best_y


@njit(cache=True, nogil=True, error_model="numpy")
def _stencil_sums(free: _Bytes, byte_sums: _F64s) -> tuple[float, float, float]:
    """The stencil's weight sums over the free bits of a patch (B,), byte by byte in order: compiled without reassoc,
    so LLVM keeps that order (the traces are bit-identical to the inner loop over fellows this replaced; ψ_ri may
    differ from it in the last bits)."""
    w_sum = w_row = w_col = 0.0
    for b in range(free.shape[0]):
        at = 256 * b + np.int64(free[b])
        w_sum += byte_sums[at, 0]
        w_row += byte_sums[at, 1]
        w_col += byte_sums[at, 2]
    return w_sum, w_row, w_col


@njit(**_OPTS)
def _mean_shift(
    n: int,
    nodes: int,
    patch: int,
    rows: _Ints,
    cols: _Ints,
    px: _F64s,
    py: _F64s,
    ok: _Bools,
    rg: _F64s,
    ri: _Ints,
    patches: _Bytes,
    occupied: _Bytes,
    byte_sums: _F64s,
    occ: _Ints,
    free: _Bytes,
) -> tuple[float, float]:
    """RegionView._mean_shift for clique node n from the bit-packed stencil tables (byte_sums transposed,
    (B·256, 3)); occ, free: scratch for the fellows' rows of `occupied` and the patch's free bits (B,)."""
    reach = ri[3]
    span = 2 * reach + 1
    n_bytes = patches.shape[1]
    count = 0
    for f in range(nodes):
        if f == n or not ok[f]:
            continue
        d_row, d_col = rows[f] - rows[n] + reach, cols[f] - cols[n] + reach
        if 0 <= d_row < span and 0 <= d_col < span:
            occ[count] = d_row * span + d_col
            count += 1
    w_sum = w_row = w_col = 0.0
    if count == 0:
        for b in range(n_bytes):
            at = 256 * b + np.int64(patches[patch, b])
            w_sum += byte_sums[at, 0]
            w_row += byte_sums[at, 1]
            w_col += byte_sums[at, 2]
    else:
        for b in range(n_bytes):
            free[b] = patches[patch, b]
        for f in range(count):
            o = occ[f]
            for b in range(n_bytes):
                free[b] &= ~occupied[o, b]
        w_sum, w_row, w_col = _stencil_sums(free, byte_sums)
    if not w_sum > 0.0:
        return px[n], py[n]
    gr = w_row / w_sum + rows[n] - rg[5]
    gc = w_col / w_sum + cols[n] - rg[6]
    c, s, cell = rg[2], rg[3], rg[4]
    return gr * (cell * s) + gc * (cell * c) + rg[0], gr * (-cell * c) + gc * (cell * s) + rg[1]


@njit(**_OPTS)
def _plan_rows(
    lo: int,
    hi: int,
    p: _F64s,
    v: _F64s,
    u_last: _F64s,
    v_d: _F64s,
    nbr_p: _F64s,
    nbr_v: _F64s,
    nbr_u: _F64s,
    nbr_valid: _Bools,
    cand: _F64s,
    cand_f: _F64s,
    par: _F64s,
    beta_q: _F64s,
    beta_d: _F64s,
    beta_seen: _Bools,
    rg: _F64s,
    ri: _Ints,
    patches: _Bytes,
    tab_inside: _Bools,
    occupied: _Bytes,
    byte_sums: _F64s,
    near: _I32s,
    index: _I32s,
    ring: _I32s,
    cells: _F64s,
    out_u: _F64s,
    out_vcmd: _F64s,
    out_ustar: _F64s,
    out_choice: _Ints,
    out_sweeps: _Ints,
    out_terms: _F64s,
    out_qpeak: _F64s,
    nbr_row: _Ints,
    own64: _F64s,
    own32: _F32s,
) -> None:
    """Plan cliques lo..hi − 1 of the M (see the module docstring); writes their rows of out_*. Shapes:

    p, v, u_last, v_d (M, 2); nbr_* (M, k, 2), nbr_valid (M, k); cand (C, 2); cand_f (3, C): acc_mag, heading,
    moving; par: see planner.plan._kernel_constants; beta_q (M, 1+k, B, 2), beta_d, beta_seen (M, 1+k, B)
    (B = 0 without obstacles); rg, ri: region pose and sizes (planner.plan._region_args, ri[0] = 0: no region); the
    shape's tables; out_terms (8, M) in planner.plan.TERMS order; out_qpeak (M,) the chosen candidate's Q_i;
    nbr_row (M, k): each neighbour's row among the M (−1: none), own64, own32: the M rows' _own_rows, copied for
    the robot and for a neighbour whose row holds the same state (else computed here).
    """
    m, k = nbr_valid.shape
    c = cand.shape[0]
    nodes = k + 1
    t, v_max, u_max, k_vel, k_v = par[0], par[1], par[2], par[5], par[6]
    k_a, r_a, k_align, k_l, tol, max_sweeps = par[7], par[8], par[9], par[10], par[11], np.int64(par[12])
    k_o, d_beta, h, k_ro, ro_lin, k_ri, alpha, t_p = (
        par[13],
        par[14],
        par[15],
        par[16],
        par[17],
        par[18],
        par[19],
        par[20],
    )
    has_region, mean_shift = ri[0] != 0, ri[1] != 0
    radius, pad_h, pad_w = ri[2], ri[5], ri[6]
    last_patch = tab_inside.shape[0] - 1
    n_beta = beta_q.shape[2]
    beta_range = 1.0 + d_beta / math.sqrt(1.0 + d_beta * d_beta)
    exp_lin = math.exp(ro_lin) if ro_lin < np.inf else 0.0
    r_a32, reps32, k_a32 = _F32(r_a), _F32(_PI / (2.0 * r_a)), _F32(k_a)
    two_pi32, k_align32, tol32 = _F32(2.0 * _PI), _F32(k_align), _F32(tol)
    gain_scale = t / k_l
    small_align = _PI * v_max * gain_scale <= 0.34657359027997264  # the largest ψ_align exponent (speeds ≤ v_max)

    px, py = np.empty(nodes), np.empty(nodes)
    vx, vy = np.empty(nodes), np.empty(nodes)
    ok = np.empty(nodes, dtype=np.bool_)
    reach = np.empty(nodes)
    ppx, ppy = np.empty((nodes, c)), np.empty((nodes, c))
    feat = np.empty((nodes, 5, c), dtype=np.float32)
    vpx, vpy = np.empty((nodes, c)), np.empty((nodes, c))
    acc = np.empty((nodes, c))
    vel = np.empty((nodes, c))
    obst = np.zeros((nodes, c))
    r_out = np.zeros((nodes, c))
    r_in = np.zeros((nodes, c))
    w = np.ones(nodes)
    unary = np.zeros((nodes, c), dtype=np.float32)
    rows, cols = np.empty(nodes, dtype=np.int64), np.empty(nodes, dtype=np.int64)
    occ = np.empty(nodes, dtype=np.int64)
    free = np.empty(patches.shape[1], dtype=np.uint8)
    # Tables (C, k, C): [a, j − 1, b] for the robot's candidate a and neighbour j's b, also read as (C, k·C) rows;
    # the neighbours' Q, the new Q and energies as (k, C), also read flat (k·C,); the robot's as (1, C).
    psi_i, psi_j = np.zeros((c, k * c), dtype=np.float32), np.zeros((c, k * c), dtype=np.float32)
    psi_i3, psi_j3 = psi_i.reshape(c, k, c), psi_j.reshape(c, k, c)
    rep = np.zeros((1, k * c), dtype=np.float32)  # the chosen candidate's ψ_a row, for its term
    qn, en = np.zeros(k * c, dtype=np.float32), np.zeros(k * c, dtype=np.float32)
    qn2, en2 = qn.reshape(k, c), en.reshape(k, c)
    qi, ei = np.zeros((1, c), dtype=np.float32), np.zeros((1, c), dtype=np.float32)

    for r in range(lo, hi):
        # 1. clique nodes and their candidates' predicted states (eq. dynamics, speed clipped to v_max)
        for n in range(nodes):
            if n == 0:
                px[n], py[n], vx[n], vy[n], lx, ly = _state_of(r, p, v, u_last)
                ok[n] = True
            else:
                px[n], py[n], vx[n], vy[n] = (
                    nbr_p[r, n - 1, 0],
                    nbr_p[r, n - 1, 1],
                    nbr_v[r, n - 1, 0],
                    nbr_v[r, n - 1, 1],
                )
                lx, ly, ok[n] = nbr_u[r, n - 1, 0], nbr_u[r, n - 1, 1], nbr_valid[r, n - 1]
            if not ok[n]:
                continue
            s0 = math.sqrt(vx[n] * vx[n] + vy[n] * vy[n])
            reach[n] = 0.5 * t * (s0 + min(s0 + u_max * t, v_max))
            q = r if n == 0 else nbr_row[r, n - 1]
            if n > 0 and q >= 0 and not _holds(q, m, p, v, u_last, px[n], py[n], vx[n], vy[n], lx, ly):
                q = -1
            if q >= 0:
                _copy_row(own64[0], q, ppx, n)
                _copy_row(own64[1], q, ppy, n)
                _copy_row(own64[2], q, vpx, n)
                _copy_row(own64[3], q, vpy, n)
                _copy_row(own64[4], q, acc, n)
                for f in range(5):
                    for a in range(c):
                        feat[n, f, a] = own32[q, f, a]
            else:
                _node_work(
                    n,
                    px[n],
                    py[n],
                    vx[n],
                    vy[n],
                    lx,
                    ly,
                    cand,
                    cand_f,
                    par,
                    ppx,
                    ppy,
                    vpx,
                    vpy,
                    feat,
                    acc,
                )
            for a in range(c):
                dvx, dvy = vpx[n, a] - v_d[r, 0], vpy[n, a] - v_d[r, 1]
                vel[n, a] = k_vel * expm1_64(math.sqrt(dvx * dvx + dvy * dvy) / k_v)
        # 2a. obstacles: Σ_β Q_β ψ_o over the β-agents each valid node perceives, w_o of the nearest
        for n in range(nodes):
            w[n] = 1.0
            seen, nearest = 0, np.inf
            for b in range(n_beta):
                if beta_seen[r, n, b]:
                    seen += 1
                    nearest = min(nearest, max(beta_d[r, n, b], 0.0))
            for a in range(c):
                obst[n, a] = 0.0
            if seen == 0 or not ok[n]:
                continue
            for b in range(n_beta):
                if not beta_seen[r, n, b]:
                    continue
                qx, qy = beta_q[r, n, b, 0], beta_q[r, n, b, 1]
                sg = np.sign(beta_d[r, n, b])
                ox, oy = (px[n] - qx) * sg, (py[n] - qy) * sg
                for a in range(c):
                    rx, ry = ppx[n, a] - qx, ppy[n, a] - qy
                    d = math.sqrt(rx * rx + ry * ry)
                    if rx * ox + ry * oy < 0.0:
                        d = 0.0
                    obst[n, a] += k_o * exp64(-_phi_beta(d, d_beta, h))
            for a in range(c):
                obst[n, a] /= seen
            w[n] = min(max(1.0 - abs(_phi_beta(nearest, d_beta, h)) / beta_range, 0.0), 1.0)
        # 2b. shape: ψ_ro towards the nearest free cell outside, ψ_ri towards the mean-shift target inside
        if has_region:
            for n in range(nodes):
                rows[n], cols[n] = _cell(px[n], py[n], rg)
            for n in range(nodes):
                for a in range(c):
                    r_out[n, a] = 0.0
                    r_in[n, a] = 0.0
                if not ok[n]:
                    continue
                pr, pc = rows[n] + radius, cols[n] + radius
                patch = pr * pad_w + pc if 0 <= pr < pad_h and 0 <= pc < pad_w else last_patch
                if mean_shift:
                    inside = tab_inside[patch]
                else:
                    inside = (
                        0 <= rows[n] < index.shape[0] and 0 <= cols[n] < index.shape[1] and index[rows[n], cols[n]] >= 0
                    )
                if not inside:
                    tx, ty = _nearest_free(n, nodes, rows[n], cols[n], px, py, ok, rg, ri, near, ring, cells, index)
                elif mean_shift:
                    tx, ty = _mean_shift(
                        n, nodes, patch, rows, cols, px, py, ok, rg, ri, patches, occupied, byte_sums, occ, free
                    )
                else:
                    continue
                tx += rg[7]
                ty += rg[8]
                if inside:
                    for a in range(c):
                        dx, dy = ppx[n, a] - tx, ppy[n, a] - ty
                        r_in[n, a] = k_ri * expm1_64(math.sqrt(dx * dx + dy * dy))
                else:
                    for a in range(c):
                        dx, dy = ppx[n, a] - tx, ppy[n, a] - ty
                        d = math.sqrt(dx * dx + dy * dy)
                        lin = k_ro * (exp_lin * (1.0 + d - ro_lin) - 1.0)
                        r_out[n, a] = k_ro * expm1_64(d) if d <= ro_lin else lin
        # unaries shifted to a 0 minimum, in the tables' precision
        for n in range(nodes):
            if not ok[n]:
                continue
            mn = np.inf
            for a in range(c):
                mn = min(mn, acc[n, a] + vel[n, a] + obst[n, a] + r_out[n, a] + r_in[n, a])
            for a in range(c):
                unary[n, a] = _F32(acc[n, a] + vel[n, a] + obst[n, a] + r_out[n, a] + r_in[n, a] - mn)
        # 3. ψ_inter tables of the valid edges (repulsion only when a pair can come within r_a)
        near_pair = False
        active: bool | np.bool_ = False
        for j in range(1, nodes):
            if ok[j]:
                active = True
                gx, gy = px[j] - px[0], py[j] - py[0]
                if math.sqrt(gx * gx + gy * gy) - reach[j] - reach[0] < r_a:
                    near_pair = True
        for j in range(1, nodes):
            if not ok[j]:
                for a in range(c):  # read as 0·table by the sweeps: zeros, not the previous clique's table
                    for b in range(c):
                        psi_i3[a, j - 1, b] = _F32(0.0)
                        psi_j3[a, j - 1, b] = _F32(0.0)
                continue
            if small_align and near_pair:
                for a in range(c):
                    _pair_row_small(feat, j, a, psi_i3, psi_j3, two_pi32, k_align32, r_a32, k_a32, reps32)
                continue
            for a in range(c):
                if small_align:
                    _align_row_small(feat, j, a, psi_i3, psi_j3, two_pi32, k_align32)
                else:
                    _align_row(feat, j, a, psi_i3, psi_j3, two_pi32, k_align32)
                if near_pair:
                    _repulsion_row(feat, j, a, psi_i3, psi_j3, r_a32, k_a32, reps32)
        # 4. mean field over the star (planner.inference.mean_field), clique by clique
        w_i = _F32(w[0])
        sweeps = 0
        for j in range(k):
            for b in range(c):
                qn2[j, b] = _F32(1.0) / _F32(c) if ok[j + 1] else _F32(0.0)
        if active:
            for a in range(c):
                qi[0, a] = _F32(1.0 / c)
        else:
            for a in range(c):
                qi[0, a] = unary[0, a]
            _softmin(qi, 0)
        while active and sweeps < max_sweeps:
            for a in range(c):
                ei[0, a] = _dot(psi_i, a, qn) * w_i + unary[0, a]
            _softmin(ei, 0)
            change = _F32(0.0)
            for a in range(c):
                change = max(change, abs(ei[0, a] - qi[0, a]))
                qi[0, a] = ei[0, a]
            for x in range(k * c):
                en[x] = _F32(0.0)
            for a in range(c):
                _axpy(qi[0, a], psi_j, a, en)
            for j in range(k):
                if not ok[j + 1]:
                    for b in range(c):
                        en2[j, b] = _F32(0.0)  # a padded neighbour's Q stays 0
                    continue
                w_j = _F32(w[j + 1])
                for b in range(c):
                    en2[j, b] = en2[j, b] * w_j + unary[j + 1, b]
                _softmin(en2, j)
            for x in range(k * c):
                change = max(change, abs(en[x] - qn[x]))
                qn[x] = en[x]
            sweeps += 1
            active = change >= tol32
        # 5. MAP, terms, filter and limits
        best = 0
        for a in range(1, c):
            if qi[0, a] > qi[0, best]:
                best = a
        pair = _dot(psi_i, best, qn)
        rep_e = _F32(0.0)
        if near_pair:
            for j in range(1, nodes):
                for b in range(c):
                    rep[0, (j - 1) * c + b] = _psi_a(feat, best, j, b, r_a32, k_a32, reps32) if ok[j] else _F32(0.0)
            rep_e = _dot(rep, 0, qn)
        out_terms[0, r] = rep_e
        out_terms[1, r] = np.float64(pair) - np.float64(rep_e)
        out_terms[2, r] = obst[0, best]
        out_terms[3, r] = acc[0, best]
        out_terms[4, r] = vel[0, best]
        out_terms[5, r] = r_out[0, best]
        out_terms[6, r] = r_in[0, best]
        out_terms[7, r] = w[0] * np.float64(pair) + (
            obst[0, best] + acc[0, best] + vel[0, best] + r_out[0, best] + r_in[0, best]
        )
        out_choice[r] = best
        out_qpeak[r] = qi[0, best]
        out_sweeps[r] = sweeps
        usx, usy = cand[best, 0], cand[best, 1]
        out_ustar[r, 0], out_ustar[r, 1] = usx, usy
        ux, uy = _clip2((1.0 - alpha) * u_last[r, 0] + alpha * usx, (1.0 - alpha) * u_last[r, 1] + alpha * usy, u_max)
        out_u[r, 0], out_u[r, 1] = ux, uy
        out_vcmd[r, 0], out_vcmd[r, 1] = _clip2(v[r, 0] + ux * t_p, v[r, 1] + uy * t_p, v_max)


@njit(**_OPTS)
def plan_kernel(
    p: _F64s,
    v: _F64s,
    u_last: _F64s,
    v_d: _F64s,
    nbr_p: _F64s,
    nbr_v: _F64s,
    nbr_u: _F64s,
    nbr_valid: _Bools,
    cand: _F64s,
    cand_f: _F64s,
    par: _F64s,
    beta_q: _F64s,
    beta_d: _F64s,
    beta_seen: _Bools,
    rg: _F64s,
    ri: _Ints,
    patches: _Bytes,
    tab_inside: _Bools,
    occupied: _Bytes,
    byte_sums: _F64s,
    near: _I32s,
    index: _I32s,
    ring: _I32s,
    cells: _F64s,
    out_u: _F64s,
    out_vcmd: _F64s,
    out_ustar: _F64s,
    out_choice: _Ints,
    out_sweeps: _Ints,
    out_terms: _F64s,
    out_qpeak: _F64s,
    nbr_row: _Ints,
) -> None:
    """Plan all M cliques in this thread (`_plan_rows`; arguments as there): a planner process (M = 1) starts no
    worker threads."""
    m, c = nbr_valid.shape[0], cand.shape[0]
    own64, own32 = np.empty((5, m, c)), np.empty((m, 5, c), dtype=np.float32)
    _own_rows(0, m, p, v, u_last, cand, cand_f, par, own64, own32)
    _plan_rows(
        0,
        nbr_valid.shape[0],
        p,
        v,
        u_last,
        v_d,
        nbr_p,
        nbr_v,
        nbr_u,
        nbr_valid,
        cand,
        cand_f,
        par,
        beta_q,
        beta_d,
        beta_seen,
        rg,
        ri,
        patches,
        tab_inside,
        occupied,
        byte_sums,
        near,
        index,
        ring,
        cells,
        out_u,
        out_vcmd,
        out_ustar,
        out_choice,
        out_sweeps,
        out_terms,
        out_qpeak,
        nbr_row,
        own64,
        own32,
    )


@njit(parallel=True, **_OPTS)
def plan_kernel_parallel(
    p: _F64s,
    v: _F64s,
    u_last: _F64s,
    v_d: _F64s,
    nbr_p: _F64s,
    nbr_v: _F64s,
    nbr_u: _F64s,
    nbr_valid: _Bools,
    cand: _F64s,
    cand_f: _F64s,
    par: _F64s,
    beta_q: _F64s,
    beta_d: _F64s,
    beta_seen: _Bools,
    rg: _F64s,
    ri: _Ints,
    patches: _Bytes,
    tab_inside: _Bools,
    occupied: _Bytes,
    byte_sums: _F64s,
    near: _I32s,
    index: _I32s,
    ring: _I32s,
    cells: _F64s,
    out_u: _F64s,
    out_vcmd: _F64s,
    out_ustar: _F64s,
    out_choice: _Ints,
    out_sweeps: _Ints,
    out_terms: _F64s,
    out_qpeak: _F64s,
    nbr_row: _Ints,
    blocks: int,
) -> None:
    """Plan all M cliques as `plan_kernel` does, in `blocks` contiguous blocks of cliques spread over numba's threads
    (prange; blocks = the thread count, passed in: numba cannot cache a function that asks for it). Each clique is
    independent and every block runs the same compiled `_plan_rows`: the results are bit-identical."""
    m, c = nbr_valid.shape[0], cand.shape[0]
    blocks = max(1, min(m, blocks))
    own64, own32 = np.empty((5, m, c)), np.empty((m, 5, c), dtype=np.float32)
    for b in prange(blocks):
        _own_rows(b * m // blocks, (b + 1) * m // blocks, p, v, u_last, cand, cand_f, par, own64, own32)
    for b in prange(blocks):
        _plan_rows(
            b * m // blocks,
            (b + 1) * m // blocks,
            p,
            v,
            u_last,
            v_d,
            nbr_p,
            nbr_v,
            nbr_u,
            nbr_valid,
            cand,
            cand_f,
            par,
            beta_q,
            beta_d,
            beta_seen,
            rg,
            ri,
            patches,
            tab_inside,
            occupied,
            byte_sums,
            near,
            index,
            ring,
            cells,
            out_u,
            out_vcmd,
            out_ustar,
            out_choice,
            out_sweeps,
            out_terms,
            out_qpeak,
            nbr_row,
            own64,
            own32,
        )


@njit(**_OPTS)
def cover_counts(u_row: _F64s, u_col: _F64s, offsets: _Ints, index: _Ints, reach2: float) -> _F64s:
    """Per step, the number of shape cells within √reach2 cells of some robot (planner.metrics.coverage_rates):
    robots at fractional grid coordinates u_row, u_col (T, N); offsets (S, 2) the cell offsets to try around a
    robot's own cell; index (H, W) each bitmap cell's number, −1 off the shape."""
    steps, n = u_row.shape
    h, w = index.shape
    stamp = np.zeros(h * w, dtype=np.int64)
    out = np.zeros(steps)
    for t in range(steps):
        count = 0
        for i in range(n):
            r0, c0 = np.rint(u_row[t, i]), np.rint(u_col[t, i])
            f_row, f_col = r0 - u_row[t, i], c0 - u_col[t, i]
            for s in range(offsets.shape[0]):
                g_row, g_col = f_row + offsets[s, 0], f_col + offsets[s, 1]
                if g_row * g_row + g_col * g_col > reach2:
                    continue
                row, col = r0 + offsets[s, 0], c0 + offsets[s, 1]
                if row < 0 or row >= h or col < 0 or col >= w:
                    continue
                at = np.int64(row) * w + np.int64(col)
                if index[np.int64(row), np.int64(col)] >= 0 and stamp[at] != t + 1:
                    stamp[at] = t + 1
                    count += 1
        out[t] = count
    return out
