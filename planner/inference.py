"""Mean-field inference of the GRF over each robot's local clique (eq. criterion), batched over M cliques.

Graph. Robot i's clique is a star: node 0 is i itself, nodes 1..k are its k observed neighbours, and the
only pairwise factors are the i–j edges. i observes its neighbours' states relative to itself but not whom
they see, so an edge j–j' in i's model would be a guess; the star is a tree, on which the mean field is
well-behaved, and it costs k·C² table entries per clique instead of k(k+1)/2·C².

Tables. psi_i[j, a, b, m] = ψ_inter(x_i(a), x_j(b)) enters Q_i; psi_j[j, a, b, m] = ψ_inter(x_j(b), x_i(a))
enters Q_j (the alignment term is asymmetric: d_i = ‖v_i‖·t uses the first robot's predicted speed); both
at the candidates' predicted states. Repulsion is exactly 0 unless a pair can come within r_a over the
horizon (a bound on each robot's reach): when most robots have such a pair it is computed for all of them,
otherwise only for those that do.

Layout. The robot axis m is last everywhere ((k, C, C, M) tables, (1+k, C, M) node arrays): the C × C outer
products then run with M-long contiguous inner loops, and M = 1 costs no more than a single clique.

Sweeps (Gauss–Seidel over the star). Start from Q uniform; one sweep is
    Q_i(a) ∝ exp(−unary_i(a) − w_o,i Σ_j Σ_b Q_j(b) psi_i[j, a, b]),
    Q_j(b) ∝ exp(−unary_j(b) − w_o,j Σ_a Q_i(a) psi_j[j, a, b])   (using the new Q_i);
a clique stops when max|ΔQ| < tol over its valid nodes, or after max_sweeps. A clique without valid
neighbours has no interaction: Q_i is the softmax of −unary_i and its sweep count is 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt

from planner.energies import EPS, psi_a

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

TABLE_DTYPE = np.float32
"""The C × C tables are float32: half the memory traffic of float64, and numpy vectorises float32 sin/exp."""


FLUSH_BELOW = -80.0
"""softmin floors exponents at −80: no Q falls below e^−80 ≈ 2e-35 of its largest entry, where float32 would hold
subnormal numbers (< 1.2e-38) on which arithmetic runs many times slower (the sweeps' products)."""


COMPACT_FROM = 16
"""Smallest working set of cliques that mean_field compacts to its active ones (see there)."""


class Scratch:
    """Reusable work buffers by name: big tables allocated once per shape instead of page-faulted every call.

    Whatever a function returns from a Scratch is overwritten by the next call that uses the same Scratch.
    """

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype: type = TABLE_DTYPE) -> np.ndarray:
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape or buf.dtype != dtype:
            buf = self._buffers[name] = np.empty(shape, dtype=dtype)
        return buf


def _empty(scratch: Scratch | None, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """A table-sized buffer: the scratch's if given, else a fresh one."""
    return np.empty(shape, dtype=TABLE_DTYPE) if scratch is None else scratch.get(name, shape)


@dataclass(frozen=True)
class PairTables:
    """Pairwise energies of the M stars: psi_i, psi_j (k, C, C, M) as in the module docstring, and their
    repulsion part rep (k, C, C, R) for the robots cols (R,) that have a neighbour within reach."""

    psi_i: Array
    psi_j: Array
    cols: IntArray
    rep: Array


@dataclass(frozen=True)
class MeanField:
    """Final marginals in the tables' precision: q_i (C, M) of each robot, q_j (k, C, M) of its neighbours
    (0 for padded ones); sweeps (M,) run."""

    q_i: Array
    q_j: Array
    sweeps: IntArray


def pair_tables(
    pp: Array,
    speed: Array,
    theta: Array,
    reach: Array,
    pos: Array,
    valid: BoolArray,
    k_a: float,
    r_a: float,
    k_align: float,
    k_l: float,
    t: float,
    scratch: Scratch | None = None,
) -> PairTables:
    """ψ_inter tables of every star from its nodes' predicted states (node 0 = the robot, 1..k neighbours).

    pp (2, 1+k, C, M): predicted positions [m]; speed, theta (1+k, C, M): predicted speed [m/s] and heading
    [rad]; reach (1+k, M): bound on ‖pp − pos‖ [m]; pos (2, 1+k, M): current positions [m];
    valid (k, M): neighbour mask; t: the evaluation horizon [s] (d_i = speed·t); with a scratch the tables
    live in its buffers (valid until its next use), otherwise they are fresh arrays.
    """
    nodes, c, m = speed.shape
    shape = (nodes - 1, c, c, m)
    # Robot i's per-candidate values are spread over b first ((C, C, M), contiguous): every table-sized pass then
    # broadcasts only over the outer axes j (and a, for the neighbours' values) and runs (C·M)-long inner loops.
    # Three table buffers: repulsion first (psi_j's buffer as its scratch), then Δθ and the two ψ_inter tables.
    gap = np.hypot(pos[0, 1:] - pos[0, :1], pos[1, 1:] - pos[1, :1]) - reach[1:] - reach[:1]
    near = (valid & (gap < r_a)).any(axis=0)
    if 2 * np.count_nonzero(near) >= m:  # mostly packed: all robots, in place (0 where none is near)
        cols, x = np.arange(m), pp.astype(TABLE_DTYPE)
    else:
        cols = np.flatnonzero(near)
        x = pp[..., cols].astype(TABLE_DTYPE)
    rep_shape = shape[:3] + (len(cols),)
    d2 = np.subtract(_spread(x[0, 0], c), x[0, 1:, None], out=_empty(scratch, "rep", rep_shape))
    np.square(d2, out=d2)
    dy = np.subtract(_spread(x[1, 0], c), x[1, 1:, None], out=_empty(scratch, "psi_j", shape)[..., : len(cols)])
    np.square(dy, out=dy)
    d2 += dy
    rep = psi_a(np.sqrt(d2, out=d2), k_a, r_a, out=d2)

    th = theta.astype(TABLE_DTYPE)
    # |Δθ| ∈ [0, π] between robot i's candidate a and neighbour j's candidate b (0 if either is at rest).
    dtheta = np.subtract(_spread(th[0], c), th[1:, None], out=_empty(scratch, "psi_j", shape))
    np.abs(dtheta, out=dtheta)
    spare = np.subtract(TABLE_DTYPE(2.0 * np.pi), dtheta, out=_empty(scratch, "psi_i", shape))
    np.minimum(dtheta, spare, out=dtheta)
    moving = speed > EPS
    if not moving.all():
        dtheta *= _spread(moving[0], c) & moving[1:, None]
    gain = (speed * (t / k_l)).astype(TABLE_DTYPE)
    psi_i = np.multiply(dtheta, _spread(gain[0], c), out=spare)
    np.exp(psi_i, out=psi_i)
    psi_i *= TABLE_DTYPE(k_align)
    psi_j = np.multiply(dtheta, gain[1:, None], out=dtheta)
    np.exp(psi_j, out=psi_j)
    psi_j *= TABLE_DTYPE(k_align)
    if len(cols) == m:
        psi_i += rep
        psi_j += rep
    elif len(cols):
        psi_i[..., cols] += rep
        psi_j[..., cols] += rep
    return PairTables(psi_i, psi_j, cols.astype(np.int64), rep)


def _spread(own: np.ndarray, c: int) -> np.ndarray:
    """Robot i's values (C, M) per candidate a, repeated over the neighbours' candidates b: (C, C, M) contiguous."""
    return own[:, None, :].repeat(c, axis=1)


def softmin(energy: Array, out: Array | None = None) -> Array:
    """Q ∝ exp(−energy) over the candidate axis (−2), normalised; stable for large energies (see FLUSH_BELOW).

    With `out` (energy's shape) Q is written there; energy may itself be `out`.
    """
    q = np.subtract(np.minimum.reduce(energy, axis=-2, keepdims=True), energy, out=out)
    np.maximum(q, FLUSH_BELOW, out=q)
    np.exp(q, out=q)
    q /= np.add.reduce(q, axis=-2, keepdims=True)
    return q


def mean_field(
    unary_i: Array,
    unary_j: Array,
    tables: PairTables,
    w_i: Array,
    w_j: Array,
    valid: BoolArray,
    tol: float,
    max_sweeps: int,
) -> MeanField:
    """Run the sweeps of the module docstring.

    unary_i (C, M), unary_j (k, C, M): each node's unary energy per candidate; w_i (M,), w_j (k, M): the
    nodes' obstacle weights w_o; valid (k, M) neighbour mask; tol on max|ΔQ|; max_sweeps ≥ 1.

    The sweeps run on a working set of cliques (all, at first): once three quarters of a working set of at least
    COMPACT_FROM cliques have converged, the rest is gathered into smaller arrays, so that late sweeps cost what
    their active cliques cost (below that size a sweep is cheaper than the gathering).
    """
    c, m = unary_i.shape
    dt = tables.psi_i.dtype  # the sweeps run in the tables' precision, on unaries shifted to a 0 minimum
    unary_i, unary_j = ((a - a.min(axis=-2, keepdims=True)).astype(dt) for a in (unary_i, unary_j))
    weighted = not ((w_i == 1.0).all() and (w_j == 1.0).all())  # w_o ≡ 1 without obstacles: skip the products
    padded = not valid.all()
    mask = valid[:, None, :].astype(dt)
    active = cast(BoolArray, valid.any(axis=0))  # with an axis, an array (numpy's stubs: or a scalar)
    # q[0] = Q_i, q[1:] = Q_j, one (1+k, C, M) array so that ΔQ and the freeze of converged cliques are one pass.
    q = np.empty((1 + len(valid), c, m), dtype=dt)
    q[0] = dt.type(1.0 / c)
    if not active.all():
        q[0] = np.where(active, q[0], softmin(unary_i))
    np.divide(mask, dt.type(c), out=q[1:])  # Q_j of a padded (invalid) neighbour is kept at 0: it contributes nothing
    sweeps = np.zeros(m, dtype=np.int64)
    # The working set (rows of the cliques, None = all) and its arrays; q and sweeps are written back on compaction.
    rows: IntArray | None = None
    psi_i, psi_j, w_i, w_j, work, done = tables.psi_i, tables.psi_j, w_i.astype(dt), w_j.astype(dt)[:, None], q, sweeps
    new = np.empty_like(work)
    for _ in range(max_sweeps):
        count = np.count_nonzero(active)
        if not count:
            break
        if 4 * count <= len(active) and len(active) >= COMPACT_FROM:  # compact the working set to its active cliques
            keep = np.flatnonzero(active)
            if rows is None:  # done is sweeps itself so far; work may be q's twin buffer
                np.copyto(q, work)
                rows = keep
            else:
                q[..., rows], sweeps[rows] = work, done
                rows = rows[keep]
            psi_i, psi_j, unary_i, unary_j = psi_i[..., keep], psi_j[..., keep], unary_i[..., keep], unary_j[..., keep]
            w_i, w_j, mask, work = w_i[..., keep], w_j[..., keep], mask[..., keep], work[..., keep]
            done, active = done[..., keep], active[..., keep]
            new = np.empty_like(work)
        e_i = np.einsum("jabm,jbm->am", psi_i, work[1:])
        if weighted:
            e_i *= w_i
        e_i += unary_i
        softmin(e_i, out=new[0])
        e_j = np.einsum("jabm,am->jbm", psi_j, new[0])
        if weighted:
            e_j *= w_j
        e_j += unary_j
        softmin(e_j, out=new[1:])
        if padded:
            new[1:] *= mask
        change = np.maximum.reduce(np.abs(new - work), axis=(0, 1))
        if count == len(active):
            work, new = new, work
        else:
            np.copyto(work, new, where=active)
        done += active
        active &= change >= tol
    if rows is None:
        q = work
    else:
        q[..., rows], sweeps[rows] = work, done
    return MeanField(q[0], q[1:], sweeps)
