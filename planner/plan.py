"""plan(): the GRF predictive flocking step for M robots at once (M = 1 in a drone's process, M = N in the
batch simulator), with no Python loop over robots.

Per robot i (see planner.inference for the graph and the sweeps):
1. Clique nodes: i and its valid neighbours, each with the same candidate set (eq. discretizedInput),
   predicted from its observed state over the evaluation horizon t = params.horizon (t_p in Table I);
   a neighbour's u_last is its observed last acceleration, its v_d is i's own (one flocking velocity).
   Predicted speeds are clipped to v_max (as the simulator's double integrator does), so a candidate that
   would overshoot v_max is judged at the speed it can actually reach; ψ_acc still charges its full ‖u‖.
2. Unary energy of a node's candidate: Σ_β Q_β ψ_o + ψ_acc + ψ_vel + ψ_ro + ψ_ri.
   - Obstacles: β-agents perceived within d_β at the node's current position, Q_β = 1/card(N_β); the
     distance is from the candidate's predicted position to that β point, and 0 once the prediction has
     crossed the β point's tangent line (into the obstacle). w_o of the node is that of its nearest
     perceived β-agent (1 when none).
   - Shape (scene.region not None): outside the region, ψ_ro to the nearest region cell; inside, ψ_ri to
     the mean-shift target if scene.mean_shift (else 0), with the other clique nodes as occupiers (r_a).
     Targets come once per node from its current position, shifted by region.velocity·t to where the
     region will be at the horizon; ψ_ro/ψ_ri are then evaluated at every candidate's predicted position.
3. Mean field over the star (planner.inference), MAP of Q_i -> u*. ψ_inter is judged at the same horizon
   (ψ_align's d_i = ‖v_i‖·t). obs.goal is not used: the paper has no γ-agent term, a route enters via v_d.
4. u = (1 − α) u_last + α u* (eq. filter), ‖u‖ ≤ u_max; v_cmd = v + u·t_p with ‖v_cmd‖ ≤ v_max
   (eq. velocity command).

PlanResult.terms holds, for the chosen candidate of each robot, the terms of its exponent in Q_i:
"repulsion", "alignment" (expectations over the final Q_j, summed over neighbours, before w_o),
"obstacle", "acc", "vel", "region_out", "region_in", and "total" = w_o·(repulsion + alignment) + the rest.
"""

from __future__ import annotations

import functools
import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from common.arrays import compiled_arg
from planner.candidates import candidate_inputs, clip_speed, predict
from planner.energies import EPS, phi_beta, psi_o, psi_ri_at, psi_ro_at, w_o
from planner.errors import InputError
from planner.inference import MeanField, PairTables, Scratch, mean_field, pair_tables
from planner.params import GRFParams
from planner.types import Observation, PlanResult, Scene

if TYPE_CHECKING:
    from planner.shapes import Shape

Array = npt.NDArray[np.float64]
_LOCAL = threading.local()  # one Scratch per thread: plan() never hands its tables out
TERMS = ("repulsion", "alignment", "obstacle", "acc", "vel", "region_out", "region_in", "total")


@dataclass(frozen=True)
class _Constants:
    """Per-parameter constants: candidates u (C, 2) and component-first u_cf (2, 1, C, 1), ψ_acc's magnitude
    part (C, 1), candidate headings (C, 1) and which candidates are non-zero (C, 1)."""

    u: Array
    u_cf: Array
    acc_mag: Array
    u_theta: Array
    u_moving: npt.NDArray[np.bool_]


@functools.lru_cache(maxsize=16)
def _constants(params: GRFParams) -> _Constants:
    u = candidate_inputs(params.n_a, params.delta_u, params.u_max)
    mag = np.hypot(u[:, 0], u[:, 1])[:, None]
    return _Constants(
        u=u,
        u_cf=u.T[:, None, :, None],
        acc_mag=params.k_acc * np.exp(mag / params.k_c),
        u_theta=np.arctan2(u[:, 1], u[:, 0])[:, None],
        u_moving=mag > EPS,
    )


def _scratch() -> Scratch:
    """This thread's work buffers for the C × C tables."""
    scratch = getattr(_LOCAL, "scratch", None)
    if scratch is None:
        scratch = _LOCAL.scratch = Scratch()
    return scratch


@functools.lru_cache(maxsize=8)
def _fellows(nodes: int, m: int) -> npt.NDArray[np.int64]:
    """(nodes·M, nodes − 1): for each clique node (row n·M + r, node-major), the rows of its clique's other nodes."""
    idx = np.arange(nodes)
    others = np.stack([np.delete(idx, n) for n in idx]) if nodes > 1 else np.zeros((1, 0), dtype=np.int64)
    out = (others[:, None, :] * m + np.arange(m)[None, :, None]).reshape(nodes * m, nodes - 1)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class _Clique:
    """Every star's nodes (node 0 = the robot, 1..k its neighbours), robot axis last, component axis first.

    pos, vel, last (2, 1+k, M): observed position, velocity, last input; valid (k, M), node_valid (1+k, M);
    pp, vp (2, 1+k, C, M): predicted position and velocity of every candidate at the horizon; speed, theta
    (1+k, C, M): ‖vp‖ and its heading; reach (1+k, M): bound on ‖pp − pos‖ over the horizon.
    """

    pos: Array
    vel: Array
    last: Array
    valid: npt.NDArray[np.bool_]
    node_valid: npt.NDArray[np.bool_]
    pp: Array
    vp: Array
    speed: Array
    theta: Array
    reach: Array


def _clique(obs: Observation, const: _Constants, params: GRFParams) -> _Clique:
    """The stars of obs with every node's candidates predicted over the horizon (eq. dynamics)."""
    t = params.horizon
    own = np.array([obs.p, obs.v, obs.u_last])[:, :, None]  # (3, M, 1, 2)
    nbr = np.array([obs.nbr_p, obs.nbr_v, obs.nbr_u])  # (3, M, k, 2)
    pos, vel, last = np.concatenate([own, nbr], axis=2).transpose(0, 3, 2, 1).copy()  # each (2, 1+k, M)
    valid = np.ascontiguousarray(obs.nbr_valid.T)
    pp, vp = predict(pos[:, :, None, :], vel[:, :, None, :], const.u_cf, t, params.v_max, axis=0)
    s0 = np.sqrt(vel[0] * vel[0] + vel[1] * vel[1])
    return _Clique(
        pos=pos,
        vel=vel,
        last=last,
        valid=valid,
        node_valid=np.concatenate([np.ones((1, obs.m), dtype=bool), valid]),
        pp=pp,
        vp=vp,
        speed=np.sqrt(vp[0] * vp[0] + vp[1] * vp[1]),
        theta=np.arctan2(vp[1], vp[0]),
        reach=0.5 * t * (s0 + np.minimum(s0 + params.u_max * t, params.v_max)),
    )


@dataclass(frozen=True)
class _Unary:
    """Unary energies per node and candidate (1+k, C, M) (None: absent) and the nodes' w_o (1+k, M)."""

    acc: Array
    vel: Array
    obstacle: Array | None
    region_out: Array | None
    region_in: Array | None
    w: Array

    def total(self) -> Array:
        out = self.acc + self.vel
        for extra in (self.obstacle, self.region_out, self.region_in):
            if extra is not None:
                out += extra
        return out


def _unary(cl: _Clique, obs: Observation, scene: Scene, const: _Constants, params: GRFParams) -> _Unary:
    """ψ_acc, ψ_vel, Σ_β Q_β ψ_o, ψ_ro, ψ_ri of every node's candidates (module docstring, step 2)."""
    dvx, dvy = cl.vp[0] - obs.v_d[:, 0], cl.vp[1] - obs.v_d[:, 1]
    obstacle, w = _obstacle_energy(scene, cl, params)
    region_out, region_in = _region_energy(scene, cl, params)
    return _Unary(
        acc=const.acc_mag + params.k_acc * np.exp(_turn(const, cl.last) / params.k_d),
        vel=params.k_vel * np.expm1(np.sqrt(dvx * dvx + dvy * dvy) / params.k_v),
        obstacle=obstacle,
        region_out=region_out,
        region_in=region_in,
        w=w,
    )


KERNELS = ("numba", "numpy")
_DEFAULT = ["numba"]


def set_default_kernel(kernel: str) -> None:
    """Choose the implementation plan() uses when its `kernel` is None: "numba" (compiled) or "numpy" (reference)."""
    _DEFAULT[0] = _kernel_name(kernel)


def _kernel_name(kernel: str) -> str:
    if kernel not in KERNELS:
        raise InputError(f"unknown planner kernel {kernel!r}; known: {', '.join(KERNELS)}")
    return kernel


def plan(obs: Observation, scene: Scene, params: GRFParams, kernel: str | None = None) -> PlanResult:
    """One GRF step for the M robots of obs: (u, v_cmd, u*, choice, sweeps, terms), see the module docstring.

    kernel: "numba" (planner.kernel, compiled) or "numpy" (this module, the reference); None: the default
    (set_default_kernel, initially "numba"). Both compute the same numbers (tests/planner/test_grf_kernel.py).
    """
    if (kernel or _DEFAULT[0]) == "numba":
        return _plan_numba(obs, scene, params)
    _kernel_name(kernel or _DEFAULT[0])
    return plan_numpy(obs, scene, params)


def infer(
    obs: Observation, scene: Scene, params: GRFParams, scratch: Scratch
) -> tuple[_Constants, _Unary, PairTables, MeanField]:
    """Steps 1–3 of the module docstring for the M robots of obs: candidates, unary terms, pair tables and the
    mean-field Q_i (plan_numpy chooses from them; planner.explain shows them)."""
    const = _constants(params)
    cl = _clique(obs, const, params)
    un = _unary(cl, obs, scene, const, params)
    unary = un.total()
    tables = pair_tables(
        cl.pp,
        cl.speed,
        cl.theta,
        cl.reach,
        cl.pos,
        cl.valid,
        params.k_a,
        params.r_a,
        params.k_align,
        params.k_l,
        params.horizon,
        scratch,
    )
    field = mean_field(unary[0], unary[1:], tables, un.w[0], un.w[1:], cl.valid, params.tol, params.max_sweeps)
    return const, un, tables, field


def plan_numpy(obs: Observation, scene: Scene, params: GRFParams) -> PlanResult:
    """plan() by the numpy reference implementation."""
    const, un, tables, field = infer(obs, scene, params, _scratch())
    choice = np.argmax(field.q_i, axis=0)
    u_star = const.u[choice]
    u, _ = clip_speed((1.0 - params.alpha) * obs.u_last + params.alpha * u_star, params.u_max)
    v_cmd, _ = clip_speed(obs.v + u * params.t_p, params.v_max)
    return PlanResult(
        u=u,
        v_cmd=v_cmd,
        u_star=u_star,
        choice=choice.astype(np.int64),
        sweeps=field.sweeps,
        terms=_terms(choice, un, tables, field.q_j),
        q_peak=field.q_i.max(axis=0).astype(float),
    )


def _terms(choice: npt.NDArray[np.int64], un: _Unary, tables: PairTables, q_j: Array) -> dict[str, Array]:
    """The chosen candidate's terms per robot (module docstring), each (M,)."""
    rows = np.arange(len(choice))
    pair = np.einsum("mjb,jbm->m", tables.psi_i[:, choice, :, rows], q_j)
    rep = np.zeros(len(choice))
    cols = tables.cols
    if cols.size:
        rep[cols] = np.einsum("rjb,jbr->r", tables.rep[:, choice[cols], :, np.arange(cols.size)], q_j[..., cols])
    terms = {
        "repulsion": rep,
        "alignment": pair - rep,
        "obstacle": _at(un.obstacle, choice),
        "acc": un.acc[0, choice, rows],
        "vel": un.vel[0, choice, rows],
        "region_out": _at(un.region_out, choice),
        "region_in": _at(un.region_in, choice),
    }
    terms["total"] = un.w[0] * pair + sum(terms[name] for name in TERMS[2:-1])
    return {name: np.asarray(value, dtype=float) for name, value in terms.items()}


def _at(energy: Array | None, choice: npt.NDArray[np.int64]) -> Array:
    """Node 0's energy (1+k, C, M) at each robot's chosen candidate, (M,); zeros when the term is absent."""
    return np.zeros(len(choice)) if energy is None else energy[0, choice, np.arange(len(choice))]


def _turn(const: _Constants, last: Array) -> Array:
    """δθ (1+k, C, M): angle between each candidate and the node's last input (2, 1+k, M), 0 where either is ~0."""
    turn: Array = np.abs(const.u_theta - np.arctan2(last[1], last[0])[:, None, :])
    np.minimum(turn, 2.0 * np.pi - turn, out=turn)
    turn *= (np.sqrt(last[0] * last[0] + last[1] * last[1]) > EPS)[:, None, :] & const.u_moving
    return turn


def _rows(pp: Array, node: npt.NDArray[np.int64], robot: npt.NDArray[np.int64]) -> Array:
    """Predicted positions (R, C, 2) of the nodes (node, robot) from pp (2, 1+k, C, M)."""
    return pp[:, node, :, robot].transpose(0, 2, 1)


def _obstacle_energy(scene: Scene, cl: _Clique, params: GRFParams) -> tuple[Array | None, Array]:
    """Σ_β Q_β ψ_o per node and candidate (1+k, C, M), None without perceived obstacles; w_o (1+k, M)."""
    pos, pp = cl.pos, cl.pp
    _, nodes, c, m = pp.shape
    w = np.ones((nodes, m))
    if scene.obstacles.count == 0:
        return None, w
    node, robot = np.nonzero(cl.node_valid)
    q, dist, seen = scene.obstacles.beta_agents(pos[:, node, robot].T, params.d_beta)
    hit = seen.any(axis=1)
    if not hit.any():
        return None, w
    node, robot, q, dist, seen = node[hit], robot[hit], q[hit], dist[hit], seen[hit]
    here = pos[:, node, robot].T
    outward = (here[:, None, :] - q) * np.sign(dist)[..., None]  # (R, B, 2): from the β point, out of the obstacle
    rel = _rows(pp, node, robot)[:, :, None, :] - q[:, None, :, :]  # (R, C, B, 2)
    d = np.sqrt(np.einsum("rcbk,rcbk->rcb", rel, rel))
    d = np.where(np.einsum("rcbk,rbk->rcb", rel, outward) < 0.0, 0.0, d)
    energy = np.zeros((nodes, c, m))
    energy[node, :, robot] = (psi_o(d, params.k_o, params.d_beta, params.h) * seen[:, None, :]).sum(axis=-1) / seen.sum(
        axis=-1
    )[:, None]
    nearest = np.where(seen, np.maximum(dist, 0.0), np.inf).min(axis=1)
    w[node, robot] = w_o(phi_beta(nearest, params.d_beta, params.h), params.d_beta, params.h)
    return energy, w


def _region_energy(scene: Scene, cl: _Clique, params: GRFParams) -> tuple[Array | None, Array | None]:
    """ψ_ro and ψ_ri per node and candidate (1+k, C, M); None when there is no region (ψ_ri: or no mean shift)."""
    region = scene.region
    if region is None:
        return None, None
    pos, pp = cl.pos, cl.pp
    _, nodes, c, m = pp.shape
    valid = cl.node_valid.reshape(-1)  # nodes flattened node-major: node n of robot r is row n·M + r
    inside, target = region.clique_targets(
        pos.reshape(2, -1).T, valid, _fellows(nodes, m), params.r_sen, params.r_a, scene.mean_shift
    )
    target += region.velocity * params.horizon
    dx = pp[0] - target[:, 0].reshape(nodes, 1, m)
    dy = pp[1] - target[:, 1].reshape(nodes, 1, m)
    d = np.sqrt(dx * dx + dy * dy)
    out = np.where((valid & ~inside).reshape(nodes, 1, m), psi_ro_at(d, params.k_ro, params.ro_lin), 0.0)
    if not scene.mean_shift:
        return out, None
    return out, np.where(inside.reshape(nodes, 1, m), psi_ri_at(d, params.k_ri), 0.0)


# ---- the compiled kernel (planner.kernel): argument packing --------------------------------------------------

# the shape's tables as the kernel reads them: patches, inside, occupied, byte_sums (B·256, 3), near, index, ring, cells
_ShapeTables = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
_RegionArgs = tuple[np.ndarray, np.ndarray, *_ShapeTables]  # rg, ri, then the shape's tables
_NO_REGION: _RegionArgs = (
    np.zeros(10),
    np.zeros(7, dtype=np.int64),
    np.zeros((1, 1), dtype=np.uint8),
    np.zeros(1, dtype=np.bool_),
    np.zeros((1, 1), dtype=np.uint8),
    np.zeros((256, 3)),
    np.zeros((1, 1), dtype=np.int32),
    np.full((1, 1), -1, dtype=np.int32),
    np.zeros((1, 1), dtype=np.int32),
    np.zeros((1, 2)),
)


@functools.lru_cache(maxsize=16)
def _kernel_constants(params: GRFParams) -> tuple[Array, Array, Array]:
    """Candidates (C, 2), their (acc_mag, heading, moving) (3, C) and the scalar parameters the kernel reads."""
    const = _constants(params)
    par = np.array(
        [
            params.horizon,
            params.v_max,
            params.u_max,
            params.k_acc,
            params.k_d,
            params.k_vel,
            params.k_v,
            params.k_a,
            params.r_a,
            params.k_align,
            params.k_l,
            params.tol,
            params.max_sweeps,
            params.k_o,
            params.d_beta,
            params.h,
            params.k_ro,
            params.ro_lin,
            params.k_ri,
            params.alpha,
            params.t_p,
        ],
        dtype=float,
    )
    cand_f = np.ascontiguousarray(
        np.stack([const.acc_mag[:, 0], const.u_theta[:, 0], const.u_moving[:, 0]]), dtype=float
    )
    return const.u.copy(), cand_f, par  # writable, as every kernel argument (compiled_arg)


def _region_args(scene: Scene, params: GRFParams) -> _RegionArgs:
    """The region's pose (rg), sizes (ri) and the shape's grid tables, as planner.kernel.plan_kernel reads them."""
    region = scene.region
    if region is None:
        return _NO_REGION
    shape = region.shape
    ri, tables = _region_tables(shape, float(params.r_sen), float(params.r_a))
    r0, c0 = shape.origin
    shift = region.velocity * params.horizon
    rg = np.array(
        [
            region.centre[0],
            region.centre[1],
            math.cos(region.heading),
            math.sin(region.heading),
            shape.cell_size,
            r0,
            c0,
            shift[0],
            shift[1],
            params.r_a,
        ]
    )
    return (rg, ri[int(scene.mean_shift)], *tables)


@functools.lru_cache(maxsize=16)
def _region_tables(shape: Shape, r_sen: float, r_occ: float) -> tuple[tuple[np.ndarray, np.ndarray], _ShapeTables]:
    """The kernel's sizes (ri without and with mean shift) and tables of a shape (planner.shapes `_Stencil`,
    `_Nearest`)."""
    from planner.shapes import _nearest_tables, _stencil_tables

    st, nt = _stencil_tables(shape, r_sen, r_occ), _nearest_tables(shape)
    ri = tuple(np.array([1, ms, st.radius, st.reach, nt.pad, st.grid[0], st.grid[1]], dtype=np.int64) for ms in (0, 1))
    h, w = shape.mask.shape
    index = np.full((h, w), -1, dtype=np.int32)
    index[shape.mask] = np.arange(shape.n, dtype=np.int32)  # row-major, as Shape.cells
    tables = tuple(
        compiled_arg(a, a.dtype)
        for a in (st.patches, st.inside, st.occupied, st.byte_sums.T, nt.near, index, nt.ring, shape.cells)
    )
    return ri, tables  # type: ignore[return-value]


def _beta_args(obs: Observation, scene: Scene, params: GRFParams) -> tuple[Array, Array, np.ndarray]:
    """β-agents every clique node perceives: q (M, 1+k, B, 2), distance and seen (M, 1+k, B); B = 0 without
    obstacles."""
    m, k = obs.m, obs.k
    if scene.obstacles.count == 0:
        return _NO_BETA
    pts = np.concatenate([obs.p[:, None, :], obs.nbr_p], axis=1).reshape(-1, 2)
    q, dist, seen = scene.obstacles.beta_agents(pts, params.d_beta)
    b = q.shape[1]
    seen = seen.reshape(m, 1 + k, b)
    seen[:, 1:] &= obs.nbr_valid[:, :, None]
    return (
        compiled_arg(q.reshape(m, 1 + k, b, 2), float),
        compiled_arg(dist.reshape(m, 1 + k, b), float),
        compiled_arg(seen, np.bool_),
    )


_NO_BETA = (np.zeros((1, 1, 0, 2)), np.zeros((1, 1, 0)), np.zeros((1, 1, 0), dtype=np.bool_))


@functools.lru_cache(maxsize=8)
def _no_rows(m: int, k: int) -> npt.NDArray[np.int64]:
    """An (m, k) nbr_row of −1 (no neighbour is a row of the observation: a planner process), made once; the kernel
    only reads it (writable all the same: a read-only array is another numba type)."""
    return np.full((m, k), -1, dtype=np.int64)


PARALLEL_M = 16  # cliques from which a call is spread over numba's threads (a planner process plans M = 1)


def _plan_numba(obs: Observation, scene: Scene, params: GRFParams) -> PlanResult:
    """plan() by planner.kernel.plan_kernel, or its prange twin plan_kernel_parallel for M ≥ PARALLEL_M."""
    from planner import kernel

    cand, cand_f, par = _kernel_constants(params)
    m = obs.m
    parallel = m >= PARALLEL_M
    f = compiled_arg
    out_u, out_vcmd, out_ustar = np.empty((m, 2)), np.empty((m, 2)), np.empty((m, 2))
    choice, sweeps, terms = np.empty(m, dtype=np.int64), np.empty(m, dtype=np.int64), np.empty((len(TERMS), m))
    q_peak = np.empty(m)
    args = (
        f(obs.p, dtype=float),
        f(obs.v, dtype=float),
        f(obs.u_last, dtype=float),
        f(obs.v_d, dtype=float),
        f(obs.nbr_p, dtype=float),
        f(obs.nbr_v, dtype=float),
        f(obs.nbr_u, dtype=float),
        f(obs.nbr_valid, dtype=np.bool_),
        cand,
        cand_f,
        par,
        *_beta_args(obs, scene, params),
        *_region_args(scene, params),
        out_u,
        out_vcmd,
        out_ustar,
        choice,
        sweeps,
        terms,
        q_peak,
        _no_rows(m, obs.k) if obs.nbr_row is None else f(obs.nbr_row, dtype=np.int64),
    )
    if parallel:
        from numba import get_num_threads  # starts numba's worker threads

        kernel.plan_kernel_parallel(*args, get_num_threads())
    else:
        kernel.plan_kernel(*args)
    return PlanResult(
        u=out_u,
        v_cmd=out_vcmd,
        u_star=out_ustar,
        choice=choice,
        sweeps=sweeps,
        terms=dict(zip(TERMS, terms, strict=True)),
        q_peak=q_peak,
    )
