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

import numpy as np
import numpy.typing as npt

from planner.energies import EPS, psi_a

Array = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

TABLE_DTYPE = np.float32
"""The C × C tables are float32: half the memory traffic of float64, and numpy vectorises float32 sin/exp."""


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
    pp: Array, speed: Array, theta: Array, reach: Array, pos: Array, valid: BoolArray,
    k_a: float, r_a: float, k_align: float, k_l: float, t: float, scratch: Scratch | None = None,
) -> PairTables:
    """ψ_inter tables of every star from its nodes' predicted states (node 0 = the robot, 1..k neighbours).

    pp (2, 1+k, C, M): predicted positions [m]; speed, theta (1+k, C, M): predicted speed [m/s] and heading
    [rad]; reach (1+k, M): bound on ‖pp − pos‖ [m]; pos (2, 1+k, M): current positions [m];
    valid (k, M): neighbour mask; t: the evaluation horizon [s] (d_i = speed·t); with a scratch the tables
    live in its buffers (valid until its next use), otherwise they are fresh arrays.
    """
    nodes, c, m = speed.shape
    shape = (nodes - 1, c, c, m)
    # |Δθ| ∈ [0, π] between robot i's candidate a and neighbour j's candidate b (0 if either is at rest).
    th = theta.astype(TABLE_DTYPE)
    dtheta = np.subtract(th[:1, :, None, :], th[1:, None, :, :], out=_empty(scratch, "psi_j", shape))
    np.abs(dtheta, out=dtheta)
    spare = np.subtract(TABLE_DTYPE(2.0 * np.pi), dtheta, out=_empty(scratch, "psi_i", shape))
    np.minimum(dtheta, spare, out=dtheta)
    moving = speed > EPS
    if not moving.all():
        dtheta *= moving[:1, :, None, :] & moving[1:, None, :, :]
    gain = (speed * (t / k_l)).astype(TABLE_DTYPE)
    psi_i = np.multiply(dtheta, gain[:1, :, None, :], out=spare)
    np.exp(psi_i, out=psi_i)
    psi_i *= TABLE_DTYPE(k_align)
    psi_j = np.multiply(dtheta, gain[1:, None, :, :], out=dtheta)
    np.exp(psi_j, out=psi_j)
    psi_j *= TABLE_DTYPE(k_align)

    gap = np.hypot(pos[0, 1:] - pos[0, :1], pos[1, 1:] - pos[1, :1]) - reach[1:] - reach[:1]
    near = (valid & (gap < r_a)).any(axis=0)
    if 2 * np.count_nonzero(near) >= m:  # mostly packed: all robots, in place (0 where none is near)
        cols, x = np.arange(m), pp.astype(TABLE_DTYPE)
    else:
        cols = np.flatnonzero(near)
        x = pp[..., cols].astype(TABLE_DTYPE)
    rep_shape = shape[:3] + (len(cols),)
    d2 = np.subtract(x[0, :1, :, None, :], x[0, 1:, None, :, :], out=_empty(scratch, "rep", rep_shape))
    np.square(d2, out=d2)
    dy = np.subtract(x[1, :1, :, None, :], x[1, 1:, None, :, :], out=_empty(scratch, "dy", rep_shape))
    np.square(dy, out=dy)
    d2 += dy
    rep = psi_a(np.sqrt(d2, out=d2), k_a, r_a, out=d2)
    if len(cols) == m:
        psi_i += rep
        psi_j += rep
    elif len(cols):
        psi_i[..., cols] += rep
        psi_j[..., cols] += rep
    return PairTables(psi_i, psi_j, cols.astype(np.int64), rep)


def softmin(energy: Array) -> Array:
    """Q ∝ exp(−energy) over the candidate axis (−2), normalised; stable for large energies."""
    q = np.exp(energy.min(axis=-2, keepdims=True) - energy)
    q /= q.sum(axis=-2, keepdims=True)
    return q


def mean_field(
    unary_i: Array, unary_j: Array, tables: PairTables, w_i: Array, w_j: Array, valid: BoolArray,
    tol: float, max_sweeps: int,
) -> MeanField:
    """Run the sweeps of the module docstring.

    unary_i (C, M), unary_j (k, C, M): each node's unary energy per candidate; w_i (M,), w_j (k, M): the
    nodes' obstacle weights w_o; valid (k, M) neighbour mask; tol on max|ΔQ|; max_sweeps ≥ 1.
    """
    c, m = unary_i.shape
    dt = tables.psi_i.dtype  # the sweeps run in the tables' precision, on unaries shifted to a 0 minimum
    unary_i, unary_j = ((a - a.min(axis=-2, keepdims=True)).astype(dt) for a in (unary_i, unary_j))
    w_i, w_j = w_i.astype(dt), w_j.astype(dt)
    mask = valid[:, None, :].astype(dt)
    active = valid.any(axis=0)
    q_i = np.where(active, dt.type(1.0 / c), softmin(unary_i))
    q_j = mask / dt.type(c)  # Q_j of a padded (invalid) neighbour is kept at 0: it contributes nothing
    sweeps = np.zeros(m, dtype=np.int64)
    for sweep in range(1, max_sweeps + 1):
        count = np.count_nonzero(active)
        if not count:
            break
        # Sweeping all cliques beats gathering the tables of the active ones, unless few are left.
        sub = slice(None) if 4 * count > m else np.flatnonzero(active)
        e_i = np.einsum("jabm,jbm->am", tables.psi_i[..., sub], q_j[..., sub])
        qi_new = softmin(unary_i[:, sub] + w_i[sub] * e_i)
        e_j = np.einsum("jabm,am->jbm", tables.psi_j[..., sub], qi_new)
        qj_new = softmin(unary_j[..., sub] + w_j[:, None, sub] * e_j)
        qj_new *= mask[..., sub]
        change = np.maximum(np.abs(qi_new - q_i[:, sub]).max(axis=0),
                            np.abs(qj_new - q_j[..., sub]).max(axis=(0, 1)))
        if isinstance(sub, slice):
            q_i = np.where(active, qi_new, q_i)
            q_j = np.where(active, qj_new, q_j)
            sweeps[active] = sweep
            active &= change >= tol
        else:
            q_i[:, sub], q_j[..., sub] = qi_new, qj_new
            sweeps[sub] = sweep
            active[sub[change < tol]] = False
    return MeanField(q_i, q_j, sweeps)
