"""Write one batch run's outputs: summary.json, metrics.csv, PNG plots and a rerun recording."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sim_backend.batch import Trace
from sim_backend.report import write_csv
from sim_backend.scenarios import Scenario


def write_plots(out: Path, scenario: Scenario, trace: Trace, table: dict[str, np.ndarray], title: str) -> list[Path]:
    from viz import plots

    paths = [out / name for name in ("trajectories.png", "order.png", "distance.png")]
    regions = []
    for i, phase in enumerate(scenario.phases):
        sel = np.flatnonzero(trace.phase == i)
        if sel.size:
            regions.append((phase.label, scenario.region(trace.t[sel[-1]] - scenario.dt).cells_world()))
    route = None if scenario.route is None else np.asarray(scenario.route.waypoints, dtype=float)
    plots.plot_trajectories(paths[0], trace.p, scenario.obstacles, regions, route, title)
    t = table["t"]
    plots.plot_series(paths[1], t, {"order": table["order"]}, "order", title, hline=0.9)
    plots.plot_series(
        paths[2], t, {"d_min": table["d_min"], "d_avg": table["d_avg"], "d_max": table["d_max"]},
        "nearest-neighbour distance [m]", title, band=(table["d_min"], table["d_max"]), hline=scenario.r_coll,
    )
    if scenario.obstacles.count:
        paths.append(out / "obstacle_distance.png")
        plots.plot_series(paths[-1], t, {"d_beta_min": table["obstacle_d"]}, "obstacle clearance [m]", title, hline=scenario.r_body)
    if scenario.phases:
        paths.append(out / "region_energy.png")
        plots.plot_series(paths[-1], t, {"region_energy": table["region_energy"]}, "region-attraction energy Σψ_ro", title)
        paths.append(out / "shapes.png")
        snaps = []
        for i, phase in enumerate(scenario.phases):
            sel = np.flatnonzero(trace.phase == i)
            if sel.size:
                last = sel[-1]
                trail = trace.p[max(sel[0], last - int(5.0 / scenario.dt)) : last + 1]
                speed = np.linalg.norm(trace.v[last], axis=1, keepdims=True)
                heading = np.where(speed > 1e-3, trace.v[last] / np.maximum(speed, 1e-9), 0.0)
                snaps.append((phase.label, scenario.region(trace.t[last] - scenario.dt).cells_world(), trail, heading))
        plots.plot_phase_snapshots(paths[-1], snaps, title)
        paths.append(out / "shape_rates.png")
        plots.plot_series(
            paths[-1], t, {"entering_rate": table["entering_rate"], "coverage_rate": table["coverage_rate"]},
            "rate", title, hline=0.9,
        )
    return paths


def write_recording(path: Path, scenario: Scenario, trace: Trace, table: dict[str, np.ndarray], recording_id: str) -> None:
    from viz import rrd as recording

    rec = recording.open_recording(path, recording_id)
    recording.log_obstacles(rec, scenario.obstacles)
    recording.send_swarm(rec, trace.t, trace.p, trace.v)
    last = -2
    for s, idx in enumerate(trace.phase):
        if idx != last and idx >= 0:
            phase = scenario.phases[idx]
            recording.log_region(rec, float(trace.t[s]), scenario.region(trace.t[s] - scenario.dt).cells_world(), phase.label)
        last = idx
    metric_cols = {k: v for k, v in table.items() if k not in ("t", "phase") and not np.all(np.isnan(v))}
    recording.send_metrics(rec, trace.t, metric_cols)
    recording.close(rec)


def write_run(out: Path, scenario: Scenario, trace: Trace, table: dict[str, np.ndarray], summary: dict[str, Any]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    write_csv(out / "metrics.csv", table)
    title = f"{scenario.name} · {summary['method']} · seed {scenario.seed} · N={scenario.n}"
    write_plots(out, scenario, trace, table, title)
    write_recording(out / "run.rrd", scenario, trace, table, f"{scenario.name}-{summary['method']}-{scenario.seed}")
