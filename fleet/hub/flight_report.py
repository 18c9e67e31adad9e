"""Metrics of a flight from what was recorded: the same function serves the live summary and `replay --report`.

A flight is the swarm poses per mocap frame and the mission's region over time, both as logged to rerun
(positions and velocities float32, times integer nanoseconds of flight time), so a report recomputed from the
.rrd alone gives the live summary's numbers. World frame Z-up, metres, seconds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from fleet.hub import watchdog
from planner import metrics
from planner.neighbours import knn
from planner.shapes import RegionView, Shape

Array = npt.NDArray[np.float64]
R_COLL = 0.2  # two drone centres closer than this [m] collide (as sim_backend.scenarios)
FINAL_S = 3.0  # the "final" rates are means over the last FINAL_S seconds of a shape's phase


@dataclass(frozen=True, eq=False)
class FlightData:
    """A recorded flight.

    names     : (N,) drone names, in drone-id order
    t_ns      : (F,) flight time of each mocap frame [ns]; p, v (F, N, 3) float32 [m, m/s]; tracked (F, N)
    mission_ns: (M,) flight time of each mission row [ns]; phase (M,) step index; region (M, 4) shape_id, centre
                x, y, heading [rad] (shape_id 0: no region)
    shapes    : shape_id -> Shape
    modes     : (t_ns, drone index, mode code) of every mode change
    events    : (t_ns, level name, text) failsafe and mission events
    """

    names: tuple[str, ...]
    t_ns: npt.NDArray[np.int64]
    p: npt.NDArray[np.float32]
    v: npt.NDArray[np.float32]
    tracked: npt.NDArray[np.bool_]
    mission_ns: npt.NDArray[np.int64]
    phase: npt.NDArray[np.int64]
    region: Array
    shapes: Mapping[int, Shape]
    modes: Sequence[tuple[int, int, int]] = ()
    events: Sequence[tuple[int, str, str]] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)


def frame_table(data: FlightData, r_cover: float, k: int = 3) -> dict[str, Array]:
    """Per-frame columns (F,): t [s], phase, order, d_min [m], collisions (pairs < R_COLL), entering and
    coverage rate (NaN without a region). The region of a frame is the latest mission row at or before it."""
    f = len(data.t_ns)
    cols = {
        name: np.full(f, np.nan)
        for name in ("t", "phase", "order", "d_min", "collisions", "entering_rate", "coverage_rate")
    }
    cols["t"] = data.t_ns / 1e9
    row = np.searchsorted(data.mission_ns, data.t_ns, side="right") - 1
    regions: dict[tuple[float, ...], RegionView] = {}
    for s in range(f):
        p = data.p[s].astype(np.float64)
        ok = np.isfinite(p).all(axis=1)
        q = p[ok]
        if len(q) >= 2:
            tree = cKDTree(q)
            cols["d_min"][s] = tree.query(q, k=2)[0][:, 1].min()
            cols["collisions"][s] = len(metrics.collision_pairs(q, R_COLL))
            idx, valid = knn(q[:, :2], k)
            cols["order"][s] = metrics.order(data.v[s][ok][:, :2].astype(np.float64), idx, valid)
        if row[s] < 0:
            continue
        cols["phase"][s] = data.phase[row[s]]
        key = tuple(data.region[row[s]])
        if key[0] <= 0 or key[0] not in data.shapes or not len(q):
            continue
        region = regions.get(key)
        if region is None:
            region = regions[key] = RegionView(data.shapes[int(key[0])], np.array(key[1:3]), key[3])
        cols["entering_rate"][s] = metrics.entering_rate(q[:, :2], region)
        cols["coverage_rate"][s] = metrics.coverage_rate(q[:, :2], region, r_cover)
    return cols


def collision_pairs(data: FlightData) -> list[tuple[str, str]]:
    """Distinct drone pairs whose centres came closer than R_COLL [m] (3-D) in any frame."""
    pairs: set[tuple[int, int]] = set()
    for s in range(len(data.t_ns)):
        p = data.p[s].astype(np.float64)
        ok = np.flatnonzero(np.isfinite(p).all(axis=1))
        if len(ok) >= 2:
            pairs |= {(int(ok[i]), int(ok[j])) for i, j in metrics.collision_pairs(p[ok], R_COLL)}
    return sorted((data.names[i], data.names[j]) for i, j in pairs)


def _nanmax(x: Array) -> float | None:
    return None if not np.any(np.isfinite(x)) else float(np.nanmax(x))


def shape_summary(data: FlightData, table: Mapping[str, Array]) -> list[dict[str, Any]]:
    """Per mission phase with a region: its entering and coverage rates reached (max, and final mean)."""
    out = []
    for idx in np.unique(data.phase[data.region[:, 0] > 0]):
        sel = (table["phase"] == idx) & np.isfinite(table["entering_rate"])
        if not np.any(sel):
            continue
        t, enter, cover = table["t"][sel], table["entering_rate"][sel], table["coverage_rate"][sel]
        tail = t >= t[-1] - FINAL_S
        entered = metrics.convergence_time(t, enter, metrics.ENTER_THRESHOLD, 0.0)
        shape_id = int(data.region[np.flatnonzero(data.phase == idx)[0], 0])
        out.append(
            {
                "phase": int(idx),
                "shape_id": shape_id,
                "label": str(data.extra.get("labels", {}).get(str(shape_id), shape_id)),
                "duration_s": float(t[-1] - t[0]),
                "entering_rate_max": float(np.max(enter)),
                "entering_rate_final": float(np.mean(enter[tail])),
                "coverage_rate_max": float(np.max(cover)),
                "coverage_rate_final": float(np.mean(cover[tail])),
                "time_to_enter_s": None if entered is None else entered - float(t[0]),
            }
        )
    return out


def summarise(data: FlightData, table: Mapping[str, Array]) -> dict[str, Any]:
    """The flight's numbers: drones, duration, collisions, d_min, order, per-shape rates, mode changes, events."""
    pairs = collision_pairs(data)
    duration = float((data.t_ns[-1] - data.t_ns[0]) / 1e9) if len(data.t_ns) else 0.0
    return {
        "drones": len(data.names),
        "names": list(data.names),
        "duration_s": duration,
        "frames_logged": int(len(data.t_ns)),
        "collisions": len(pairs),
        "collision_pairs": [list(p) for p in pairs],
        "r_coll": R_COLL,
        "d_min": float(np.nanmin(table["d_min"])) if np.any(np.isfinite(table["d_min"])) else None,
        "order_max": _nanmax(table["order"]),
        "shapes": shape_summary(data, table),
        "modes": {name: mode_sequence(data, i) for i, name in enumerate(data.names)},
        "failsafe_events": [
            text
            for _, level, text in data.events
            if level in ("WARN", "ERROR", "CRITICAL") and not text.startswith(watchdog.TEXT_PREFIX)
        ],
        "mocap_watchdog_events": [text for _, _, text in data.events if text.startswith(watchdog.TEXT_PREFIX)],
    }


def mode_sequence(data: FlightData, drone: int) -> list[str]:
    """The names of the modes drone `drone` went through, in order, repeats collapsed."""
    from fleet.wire.modes import Mode

    out: list[str] = []
    for _, i, code in data.modes:
        if i == drone and (not out or out[-1] != Mode(code).name):
            out.append(Mode(code).name)
    return out


def write_plots(out: Path, data: FlightData, table: Mapping[str, Array]) -> list[Path]:
    """trajectories.png (planar paths and the regions flown), metrics.png (order, d_min) and shapes.png."""
    from planner.obstacles import Obstacles
    from viz import plots

    regions = []
    for key in {tuple(r) for r in data.region if r[0] > 0 and int(r[0]) in data.shapes}:
        view = RegionView(data.shapes[int(key[0])], np.array(key[1:3]), key[3])
        regions.append((str(data.extra.get("labels", {}).get(str(int(key[0])), int(key[0]))), view.cells_world()))
    paths = [out / "trajectories.png", out / "metrics.png", out / "shapes.png"]
    p = data.p[:, :, :2].astype(np.float64)
    plots.plot_trajectories(paths[0], p, Obstacles.empty(), regions, None, f"flight · N={len(data.names)}")
    t = table["t"]
    plots.plot_series(
        paths[1], t, {"order": table["order"], "d_min": table["d_min"]}, "order / d_min [m]", hline=R_COLL
    )
    plots.plot_series(
        paths[2],
        t,
        {"entering_rate": table["entering_rate"], "coverage_rate": table["coverage_rate"]},
        "rate",
        hline=metrics.ENTER_THRESHOLD,
    )
    return paths


def write_report(
    out: Path, data: FlightData | None, r_cover: float, extra: Mapping[str, Any] = {}, *, plots: bool = True
) -> dict[str, Any]:
    """Compute the table and summary, write DIR/summary.json (summary merged with `extra`) and the plots. A flight
    without a recorded frame (None, or none logged) leaves `extra` alone in summary.json."""
    out.mkdir(parents=True, exist_ok=True)
    summary = dict(extra)
    if data is not None and len(data.t_ns):
        table = frame_table(data, r_cover)
        summary = {**summarise(data, table), **extra}
        if plots:
            write_plots(out, data, table)
    (out / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2) + "\n")
    return summary


def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
