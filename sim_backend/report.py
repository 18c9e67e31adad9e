"""Metrics of a batch run: one row per control step (metrics.csv) and the run's summary (summary.json)."""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from planner import metrics
from planner.neighbours import knn
from planner.params import preset as grf_preset
from sim_backend.batch import Trace
from sim_backend.scenarios import Scenario

Array = npt.NDArray[np.float64]

ORDER_THRESHOLD = 0.9  # order convergence: first time it stays at or above this ...
ORDER_HOLD_S = 2.0  # ... for this long


def step_table(scenario: Scenario, trace: Trace, k: int = 3) -> dict[str, Array]:
    """Per-step metric columns, each (T,): the paper's order and distance metrics, obstacle clearance,
    collisions (pairs in contact), Sun 2023's shape metrics (NaN without a shape) and planner cost.

    The numbers of planner.metrics' per-step functions, computed for all steps at once: the neighbour metrics
    from one KD-tree over every step (`_neighbours`), the shape metrics with one query per shape."""
    ref = grf_preset(scenario.grf_preset)
    steps, n = trace.p.shape[:2]
    cols: dict[str, Array] = {name: np.full(steps, np.nan) for name in COLUMNS}
    cols["t"] = trace.t
    cols["phase"] = trace.phase.astype(float)
    du = np.linalg.norm(np.diff(trace.u, axis=0, prepend=np.zeros((1, *trace.u.shape[1:]))), axis=-1)
    cols["mean_abs_du"] = du.mean(axis=1)
    cols["plan_ms"] = trace.plan_s * 1e3
    cols["sweeps_mean"] = trace.sweeps.mean(axis=1)
    speed = np.linalg.norm(trace.v, axis=-1)
    total = speed.sum(axis=1)
    cols["polarisation"] = np.where(
        total > 0, np.linalg.norm(trace.v.sum(axis=1), axis=-1) / np.where(total > 0, total, 1.0), 0.0
    )
    variance = np.zeros(steps)
    if n:
        nearest, idx, valid, cols["collisions"] = _neighbours(trace.p, k, np.nextafter(scenario.r_coll, 0.0))
        cols["order"] = metrics.orders(trace.v, idx, valid)
        cols["d_min"], cols["d_avg"], cols["d_max"] = nearest.min(axis=1), nearest.mean(axis=1), nearest.max(axis=1)
        if scenario.phases:
            d = np.minimum(nearest, ref.r_sen)
            variance = np.sum((d - d.mean(axis=1, keepdims=True)) ** 2, axis=1)
    else:
        cols["order"], cols["collisions"] = np.zeros(steps), np.zeros(steps)
    if scenario.obstacles.count and n:
        clearance = scenario.obstacles.distance(trace.p.reshape(-1, 2)).reshape(steps, n)
        cols["obstacle_d"] = clearance.min(axis=1)
        cols["obstacle_contacts"] = np.count_nonzero(clearance < scenario.r_body, axis=1).astype(float)
    regions = [scenario.region(t - scenario.dt) for t in trace.t]
    for shape in {id(r.shape): r.shape for r in regions if r is not None}.values():
        at = np.array([s for s, r in enumerate(regions) if r is not None and r.shape is shape])
        posed = [regions[s] for s in at.tolist()]
        assert all(r is not None for r in posed)
        centres = np.array([r.centre for r in posed])
        headings = np.array([r.heading for r in posed])
        cols["distance_variance"][at] = variance[at]
        cols["coverage_rate"][at] = metrics.coverage_rates(trace.p[at], shape, centres, headings, ref.r_a)
        cols["entering_rate"][at], cols["region_energy"][at] = metrics.region_rates(trace.p[at], posed, ref.k_ro)
    return cols


def _neighbours(p: Array, k: int, r_pair: float) -> tuple[Array, npt.NDArray[np.int64], npt.NDArray[np.bool_], Array]:
    """For robots p (T, N ≥ 1, 2): each one's nearest-neighbour distance (T, N) (inf when alone), its k nearest
    others as knn() gives them (indices and valid mask, (T, N, k)) and per step the pairs closer than r_pair (T,).

    One KD-tree over all steps, step s lifted to the plane z = s·L with L four times the span of every position:
    a query bounded by L / 2 never reaches another step, and each distance is the planar one to the last bit."""
    steps, n = p.shape[:2]
    span = float(np.ptp(p.reshape(-1, 2), axis=0).max())
    lift = float(np.ceil(4.0 * span + 4.0))
    z = np.repeat(np.arange(steps) * lift, n)
    tree = cKDTree(np.column_stack([p.reshape(-1, 2), z]))
    want = max(k + 1, 2)
    dist, idx = tree.query(tree.data, k=want, distance_upper_bound=lift / 2)
    nearest = dist[:, 1].reshape(steps, n)
    own = np.arange(steps * n)
    if np.array_equal(idx[:, 0], own):  # every robot is its own nearest: its k nearest others follow
        valid = np.isfinite(dist[:, 1 : k + 1])
        nbr = np.where(valid, idx[:, 1 : k + 1] - (own - own % n)[:, None], 0).astype(np.int64)
        nbr_idx, nbr_valid = nbr.reshape(steps, n, k), valid.reshape(steps, n, k)
    else:  # coincident robots: knn()'s tie rules, step by step
        found = [knn(q, k) for q in p]
        nbr_idx, nbr_valid = np.array([a for a, _ in found]), np.array([b for _, b in found])
    close = tree.query_pairs(r_pair, output_type="ndarray")
    contacts = np.bincount(close[:, 0] // n, minlength=steps).astype(float)
    return nearest, nbr_idx, nbr_valid, contacts


COLUMNS = (
    "t",
    "phase",
    "order",
    "d_min",
    "d_avg",
    "d_max",
    "obstacle_d",
    "collisions",
    "obstacle_contacts",
    "polarisation",
    "entering_rate",
    "coverage_rate",
    "distance_variance",
    "region_energy",
    "mean_abs_du",
    "plan_ms",
    "sweeps_mean",
)


def collision_pairs(trace: Trace, r_coll: float) -> set[tuple[int, int]]:
    """Distinct robot pairs that came closer than r_coll at any control step."""
    pairs: set[tuple[int, int]] = set()
    for p in trace.p:
        pairs |= metrics.collision_pairs(p, r_coll)
    return pairs


def _tail_mean(x: Array, frac: float = 0.1) -> float | None:
    tail = x[-max(1, int(len(x) * frac)) :]
    return None if np.all(np.isnan(tail)) else float(np.nanmean(tail))


def _finite(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def phase_summary(scenario: Scenario, table: Mapping[str, Array]) -> list[dict[str, Any]]:
    """Per shape phase: the entering and coverage rates reached and when entering first reached 0.9."""
    out = []
    for i, phase in enumerate(scenario.phases):
        sel = table["phase"] == i
        if not np.any(sel):
            continue
        t, enter, cover = table["t"][sel], table["entering_rate"][sel], table["coverage_rate"][sel]
        entered = metrics.convergence_time(t, enter, metrics.ENTER_THRESHOLD, 0.0)
        out.append(
            {
                "label": phase.label,
                "t_start": float(phase.t_start),
                "t_end": _finite(min(phase.t_end, scenario.duration)),
                "entering_rate_max": float(np.nanmax(enter)),
                "entering_rate_final": _tail_mean(enter, 0.1),
                "coverage_rate_max": float(np.nanmax(cover)),
                "coverage_rate_final": _tail_mean(cover, 0.1),
                "distance_variance_final": _tail_mean(table["distance_variance"][sel], 0.1),
                "time_to_enter_s": None if entered is None else entered - float(phase.t_start),
            }
        )
    return out


def summarise(scenario: Scenario, method_name: str, trace: Trace, table: Mapping[str, Array]) -> dict[str, Any]:
    """summary.json: the issue's keys plus convergence, smoothness and cost figures."""
    has_shape = bool(scenario.phases)
    order_conv = metrics.convergence_time(table["t"], table["order"], ORDER_THRESHOLD, ORDER_HOLD_S)
    obstacle_d = table["obstacle_d"]
    t_last = trace.t[-1] - scenario.dt
    goal, _ = scenario.navigation(t_last, trace.p[-1], scenario.region(t_last), 1.0)
    return {
        "scenario": scenario.name,
        "method": method_name,
        "seed": scenario.seed,
        "robots": scenario.n,
        "duration_s": float(scenario.duration),
        "model": scenario.model,
        "collisions": len(collision_pairs(trace, scenario.r_coll)),
        "collision_steps": int(np.nansum(table["collisions"])),
        "r_coll": scenario.r_coll,
        "d_min": float(np.nanmin(table["d_min"])),
        "d_avg_mean": float(np.nanmean(table["d_avg"])),
        "d_max_mean": float(np.nanmean(table["d_max"])),
        "d_band_mean": float(np.nanmean(table["d_max"] - table["d_min"])),
        "obstacle_d_min": None if np.all(np.isnan(obstacle_d)) else float(np.nanmin(obstacle_d)),
        "obstacle_contacts": int(np.nansum(table["obstacle_contacts"])) if scenario.obstacles.count else 0,
        "order_final": _tail_mean(table["order"]),
        "order_convergence_s": _finite(order_conv) if order_conv is not None else None,
        "entering_rate_final": _tail_mean(table["entering_rate"]) if has_shape else None,
        "coverage_rate_final": _tail_mean(table["coverage_rate"]) if has_shape else None,
        "distance_variance_final": _tail_mean(table["distance_variance"]) if has_shape else None,
        "region_energy_final": _tail_mean(table["region_energy"]) if has_shape else None,
        "phases": phase_summary(scenario, table),
        "goal_distance_final_max": float(np.max(np.linalg.norm(trace.p[-1] - goal, axis=1))),
        "mean_abs_du": float(metrics.mean_abs_du(trace.u)),
        "rms_jerk": float(metrics.rms_jerk(trace.u, scenario.dt)),
        "plan_ms_median": float(np.median(trace.plan_s) * 1e3),
        "wall_s": float(trace.wall_s),
        "realtime_factor": float(scenario.duration / trace.wall_s) if trace.wall_s > 0 else None,
    }


def write_csv(path: Path, table: Mapping[str, Array]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(COLUMNS)
        for row in zip(*(table[c] for c in COLUMNS), strict=True):
            writer.writerow(["" if np.isnan(x) else f"{x:.6g}" for x in row])
