"""Flocking and shape-formation metrics: per time step (pure, vectorised) and a summary of a run.

Positions p (N, 2) [m], velocities v (N, 2) [m/s], accelerations u (N, 2) [m/s²], world frame. The paper's
metrics (order, nearest-neighbour distances, obstacle clearance d_β^min) plus Sun et al. 2023's shape metrics
(M1 coverage, M2 entering rate, M3 distance variance, M4 polarisation) and smoothness of the inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from planner.errors import InputError
from planner.neighbours import knn
from planner.obstacles import Obstacles
from planner.shapes import RegionView, Shape

Array = npt.NDArray[np.float64]

_STILL = 1e-9  # [m/s] a robot slower than this has no heading


def _xy(a: Array, name: str) -> Array:
    a = np.asarray(a, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InputError(f"{name} must have shape (N, 2), got {a.shape}")
    return a


def order(v: Array, nbr_idx: npt.NDArray[np.int64], nbr_valid: npt.NDArray[np.bool_] | None = None) -> float:
    """The paper's order metric: (1/N) Σ_i (1/card N_i) Σ_{j∈N_i} cos∠(v_i, v_j) (eq. order, N_i = card N_i + 1).

    nbr_idx (N, k) neighbour indices, nbr_valid (N, k) (all valid if None). A robot with (near) zero speed has
    no direction: its cosines count 0; a robot with no valid neighbour contributes 0 to the mean over N.
    """
    v = _xy(v, "v")
    idx = np.asarray(nbr_idx, dtype=np.int64)
    valid = np.ones(idx.shape, dtype=bool) if nbr_valid is None else np.asarray(nbr_valid, dtype=bool)
    if idx.shape != valid.shape or idx.ndim != 2 or idx.shape[0] != len(v):
        raise InputError(
            f"order nbr_idx and nbr_valid must both have shape ({len(v)}, k), got {idx.shape} and {valid.shape}"
        )
    if len(v) == 0:
        return 0.0
    return float(orders(v[None], idx[None], valid[None])[0])


def orders(v: Array, nbr_idx: npt.NDArray[np.int64], nbr_valid: npt.NDArray[np.bool_]) -> Array:
    """order() at T steps at once (the same numbers): v (T, N, 2), nbr_idx and nbr_valid (T, N, k) → (T,)."""
    steps, n, k = nbr_idx.shape
    speed = np.linalg.norm(v, axis=2)
    unit = np.where(speed[..., None] > _STILL, v / np.maximum(speed, _STILL)[..., None], 0.0).reshape(-1, 2)
    rows = (np.where(nbr_valid, nbr_idx, 0) + n * np.arange(steps)[:, None, None]).reshape(-1, k)
    valid = nbr_valid.reshape(-1, k)
    cos = np.einsum("nd,nkd->nk", unit, unit[rows]) * valid
    count = valid.sum(axis=1)
    per_robot = np.where(count > 0, cos.sum(axis=1) / np.maximum(count, 1), 0.0).reshape(steps, n)
    out: Array = np.mean(per_robot, axis=1)
    return out


def nearest_distances(p: Array) -> Array:
    """(N,) distance from each robot to its nearest other robot [m] (inf when alone)."""
    p = _xy(p, "p")
    if len(p) < 2:
        return np.full(len(p), np.inf)
    nearest: Array = cKDTree(p).query(p, k=2)[0][:, 1]
    return nearest


def nn_distances(p: Array) -> tuple[float, float, float]:
    """(d^min, d^avg, d^max) of the nearest-neighbour distances d_i^min (eq. distance) [m]; inf with < 2 robots."""
    d = nearest_distances(p)
    if len(d) == 0:
        return math.inf, math.inf, math.inf
    return float(d.min()), float(d.mean()), float(d.max())


def collision_pairs(p: Array, r_coll: float) -> set[tuple[int, int]]:
    """Index pairs (i < j) of robots whose centres are closer than r_coll [m]; p (N, D), any dimension D."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2:
        raise InputError(f"p must have shape (N, D), got {p.shape}")
    if len(p) < 2:
        return set()
    pairs: set[tuple[int, int]] = cKDTree(p).query_pairs(np.nextafter(r_coll, 0.0))
    return pairs


def collisions(p: Array, r_coll: float) -> int:
    """Number of robot pairs whose centres are closer than r_coll [m]."""
    return len(collision_pairs(_xy(p, "p"), r_coll))


def obstacle_clearance(p: Array, obstacles: Obstacles) -> float:
    """d_β^min (eq. obstacle): the smallest signed distance of any robot to an obstacle surface [m]; inf without any."""
    d = obstacles.distance(_xy(p, "p"))
    return float(d.min()) if len(d) else math.inf


def obstacle_contacts(p: Array, obstacles: Obstacles, r_body: float) -> int:
    """Number of robots whose clearance to the nearest obstacle surface is below r_body [m]."""
    return int(np.count_nonzero(obstacles.distance(_xy(p, "p")) < r_body))


def coverage_rate(p: Array, region: RegionView, r_cover: float) -> float:
    """Sun's M1: the fraction of region cells within r_cover [m] of some robot.

    Sun marks the (2⌊r_avoid/l⌋ + 1)² block of cells around each robot, an L∞ ball of radius ≈ r_avoid, where
    r_avoid is the spacing his cell-size rule packs the robots at. We use the Euclidean disc and take r_cover =
    r_a, the repulsion range the GRF robots settle apart at: an even spread covers every cell, a gap wider than
    2·r_a does not. (The disc is slightly stricter than Sun's square of the same radius.)
    """
    p = _xy(p, "p")
    return float(coverage_rates(p[None], region.shape, region.centre[None], np.array([region.heading]), r_cover)[0])


def coverage_rates(p: Array, shape: Shape, centres: Array, headings: Array, r_cover: float) -> Array:
    """coverage_rate at T steps at once: robots p (T, N, 2), the region `shape` posed at centres (T, 2) and
    headings (T,); (T,). Each robot marks the cells of its window of the grid within r_cover (exact distances)."""
    steps, n = p.shape[:2]
    if n == 0 or steps == 0:
        return np.zeros(steps)
    cell, (r0, c0) = shape.cell_size, shape.origin
    h, w = shape.mask.shape
    index = np.full(h * w, -1, dtype=np.int64)
    index[np.flatnonzero(shape.mask.reshape(-1))] = np.arange(shape.n)
    reach = r_cover / cell  # [cells]
    half = math.ceil(reach) + 1
    span = np.arange(-half, half + 1)
    d_row, d_col = (a.ravel() for a in np.meshgrid(span, span, indexing="ij"))
    # only the offsets some robot within its cell (±½ a cell off the centre) can reach
    can = np.maximum(np.abs(d_row) - 0.5, 0.0) ** 2 + np.maximum(np.abs(d_col) - 0.5, 0.0) ** 2 <= reach * reach
    offsets = np.ascontiguousarray(np.stack([d_row[can], d_col[can]], axis=1).astype(np.int64))
    cos, sin = np.cos(headings)[:, None], np.sin(headings)[:, None]
    d = p - centres[:, None, :]
    u_row = np.ascontiguousarray(r0 - (cos * d[..., 1] - sin * d[..., 0]) / cell)  # (T, N) fractional grid coordinates
    u_col = np.ascontiguousarray((cos * d[..., 0] + sin * d[..., 1]) / cell + c0)
    from planner.kernel import cover_counts

    return cover_counts(u_row, u_col, offsets, index.reshape(h, w), reach * reach) / shape.n


def load_coverage_kernel() -> None:
    """Load coverage_rates' compiled counter now (numba's import and its disk cache, ≈ 0.5 s), not at the first
    call: a flight's first live metrics would hold the manager's GIL that long."""
    from planner.kernel import cover_counts

    z = np.zeros((1, 1))
    cover_counts(z, z.copy(), np.zeros((1, 2), np.int64), np.full((1, 1), -1, np.int64), 1.0)


def entering_rate(p: Array, region: RegionView) -> float:
    """Sun's M2: the fraction of robots inside the region."""
    inside = region.inside(_xy(p, "p"))
    return float(inside.mean()) if len(inside) else 0.0


def region_rates(p: Array, regions: Sequence[RegionView], k_ro: float) -> tuple[Array, Array]:
    """entering_rate and region_attraction_energy at T steps at once (the same numbers): robots p (T, N, 2), the
    region of each step; ((T,), (T,)). The nearest cells of every outside robot come from one KD-tree query per
    shape."""
    steps = len(regions)
    entering, energy = np.zeros(steps), np.zeros(steps)
    if p.shape[1] == 0:
        return entering, energy
    outside: list[tuple[int, RegionView, Array]] = []  # (step, region, its outside robots)
    for s, region in enumerate(regions):
        inside = region.inside(p[s])
        entering[s] = inside.mean()
        if not inside.all():
            outside.append((s, region, p[s][~inside]))
    for shape in {id(r.shape): r.shape for _, r, _ in outside}.values():
        mine = [(s, r, q) for s, r, q in outside if r.shape is shape]
        local = np.concatenate([r.to_local(q) for _, r, q in mine])
        _, idx = shape.tree.query(local)
        start = 0
        for s, r, q in mine:
            nearest = r.to_world(shape.cells[idx[start : start + len(q)]])
            start += len(q)
            energy[s] = np.sum(k_ro * np.expm1(np.linalg.norm(q - nearest, axis=1)))
    return entering, energy


def distance_variance(p: Array, r_sense: float) -> float:
    """Sun's M3: Σ_i (d_i − mean d)² [m²] with d_i the nearest-neighbour distance, r_sense when none is within it."""
    d = np.minimum(nearest_distances(p), r_sense)
    return float(np.sum((d - d.mean()) ** 2)) if len(d) else 0.0


def polarisation(v: Array) -> float:
    """Sun's M4: ‖Σ v_i‖ / Σ ‖v_i‖ (0 when every robot is still)."""
    v = _xy(v, "v")
    total = float(np.linalg.norm(v, axis=1).sum())
    return float(np.linalg.norm(v.sum(axis=0))) / total if total > 0 else 0.0


def region_attraction_energy(p: Array, region: RegionView, k_ro: float) -> float:
    """Σ over robots outside the region of ψ_ro = k_ro(exp(‖p_i − p_target‖) − 1), p_target the nearest cell centre."""
    return float(region_rates(_xy(p, "p")[None], [region], k_ro)[1][0])


def _series(u: Array) -> Array:
    u = np.asarray(u, dtype=float)
    if u.ndim != 3 or u.shape[2] != 2:
        raise InputError(f"u must have shape (T, N, 2), got {u.shape}")
    return u


def mean_abs_du(u: Array) -> float:
    """Mean over steps and robots of ‖u_t − u_{t−1}‖ [m/s²] for u (T, N, 2); 0 with fewer than 2 steps."""
    du = np.diff(_series(u), axis=0)
    return float(np.linalg.norm(du, axis=2).mean()) if du.size else 0.0


def rms_jerk(u: Array, dt: float) -> float:
    """Root mean square over steps and robots of ‖(u_t − u_{t−1}) / dt‖ [m/s³] for u (T, N, 2)."""
    if not dt > 0:
        raise InputError(f"rms_jerk dt must be positive, got {dt!r}")
    du = np.diff(_series(u), axis=0)
    return float(np.sqrt(np.mean(np.sum(du**2, axis=2))) / dt) if du.size else 0.0


ENTER_THRESHOLD = 0.9  # a shape counts as entered once this fraction of the robots is inside it


def convergence_time(t: Array, series: Array, threshold: float, hold: float) -> float | None:
    """The first time t_k from which the series stays ≥ threshold for at least `hold` [s]; None if it never does."""
    t, x = np.asarray(t, dtype=float), np.asarray(series, dtype=float)
    if t.shape != x.shape or t.ndim != 1:
        raise InputError(f"convergence_time t and series must be 1-D of the same length, got {t.shape} and {x.shape}")
    above = x >= threshold
    below = np.append(np.flatnonzero(~above), len(x))  # with a sentinel past the end
    last_above = below[np.searchsorted(below, np.arange(len(x)))] - 1  # end of the run of ≥ starting at each k
    ok = np.flatnonzero(above & (t[last_above] - t >= hold))
    return float(t[ok[0]]) if len(ok) else None


@dataclass(frozen=True)
class StepMetrics:
    """The metrics of one time step; the region ones are None without a region. Distances [m], speeds [m/s]."""

    order: float
    polarisation: float
    mean_speed: float
    mean_u: float
    d_min: float
    d_avg: float
    d_max: float
    collisions: int
    clearance: float
    obstacle_contacts: int
    distance_variance: float
    coverage: float | None
    entering: float | None
    region_energy: float | None


def step_metrics(
    p: Array,
    v: Array,
    u: Array,
    *,
    k: int = 3,
    r_coll: float = 0.15,
    obstacles: Obstacles | None = None,
    region: RegionView | None = None,
    r_cover: float = 0.3,
    r_sense: float = 0.5,
    k_ro: float = 25.0,
) -> StepMetrics:
    """All per-step metrics. Defaults follow Sim 2: k = 3 nearest neighbours, r_cover = r_a = 0.3 m, r_sense =
    r_sen = 0.5 m, k_ro = 25; r_coll = 0.15 m (a Tello with guards; the paper gives none). An obstacle contact is
    a robot closer than r_coll / 2 (its body radius) to an obstacle surface.
    """
    p, v, u = _xy(p, "p"), _xy(v, "v"), _xy(u, "u")
    if not (len(p) == len(v) == len(u)):
        raise InputError(f"p, v and u must describe the same robots, got {len(p)}, {len(v)} and {len(u)} rows")
    obstacles = Obstacles.empty() if obstacles is None else obstacles
    idx, valid = knn(p, k)
    d_min, d_avg, d_max = nn_distances(p)
    return StepMetrics(
        order=order(v, idx, valid),
        polarisation=polarisation(v),
        mean_speed=float(np.linalg.norm(v, axis=1).mean()) if len(v) else 0.0,
        mean_u=float(np.linalg.norm(u, axis=1).mean()) if len(u) else 0.0,
        d_min=d_min,
        d_avg=d_avg,
        d_max=d_max,
        collisions=collisions(p, r_coll),
        clearance=obstacle_clearance(p, obstacles),
        obstacle_contacts=obstacle_contacts(p, obstacles, r_coll / 2.0),
        distance_variance=distance_variance(p, r_sense),
        coverage=None if region is None else coverage_rate(p, region, r_cover),
        entering=None if region is None else entering_rate(p, region),
        region_energy=None if region is None else region_attraction_energy(p, region, k_ro),
    )


def summarise(
    t: Array,
    steps: Sequence[StepMetrics],
    u: Array | None = None,
    *,
    order_threshold: float = 0.9,
    shape_threshold: float = 0.9,
    hold: float = 1.0,
) -> dict[str, float | int | None]:
    """A run as a flat, JSON-safe dict (non-finite values become None) for summary.json.

    For each StepMetrics field: `<name>_mean`, `_min`, `_max`, `_final`; plus `collisions_total` (pair-steps),
    `t_order` (convergence_time of order to order_threshold held `hold` s), `t_entering`, `t_coverage` (to
    shape_threshold, Sun's "time to 90 %") and `t_region_energy_zero`; with u (T, N, 2): mean_abs_du, rms_jerk.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) != len(steps) or len(t) == 0:
        raise InputError(f"summarise needs one time per step, got {t.shape} times for {len(steps)} steps")
    out: dict[str, float | int | None] = {"steps": len(t), "duration": float(t[-1] - t[0])}
    rows = [asdict(s) for s in steps]
    columns = {f.name: [row[f.name] for row in rows] for f in fields(StepMetrics)}
    for name, values in columns.items():
        if any(x is None for x in values):
            continue
        x = np.asarray(values, dtype=float)
        out.update({f"{name}_mean": x.mean(), f"{name}_min": x.min(), f"{name}_max": x.max(), f"{name}_final": x[-1]})
    out["collisions_total"] = int(np.sum(columns["collisions"]))
    out["t_order"] = convergence_time(t, np.asarray(columns["order"], dtype=float), order_threshold, hold)
    for name, key, threshold in (
        ("entering", "t_entering", shape_threshold),
        ("coverage", "t_coverage", shape_threshold),
    ):
        if f"{name}_mean" in out:
            out[key] = convergence_time(t, np.asarray(columns[name], dtype=float), threshold, hold)
    if "region_energy_mean" in out:
        out["t_region_energy_zero"] = convergence_time(t, -np.asarray(columns["region_energy"], dtype=float), 0.0, hold)
    if u is not None:
        dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
        out.update(mean_abs_du=mean_abs_du(u), rms_jerk=rms_jerk(u, dt))
    return {key: _json_safe(value) for key, value in out.items()}


def _json_safe(value: float | None) -> float | int | None:
    if value is None or isinstance(value, int):
        return value
    value = float(value)
    return value if math.isfinite(value) else None
