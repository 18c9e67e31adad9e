"""Write one batch run's outputs: summary.json, metrics.csv, PNG plots and a rerun recording."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sim_backend.batch import Trace
from sim_backend.report import write_csv
from sim_backend.scenarios import Scenario


class Plotter:
    """A spawned process that draws the PNG plots (matplotlib) while this one simulates and writes the recording.

    Started early, it imports matplotlib while the simulation runs; `close()` waits for its plots. Should the
    process not start or die (a caller's main module without the `__main__` guard spawning needs), the plots
    are drawn here instead."""

    def __init__(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._jobs: list[tuple[Path, dict[str, Any], str]] = []
        self._pending: list[Any] = []
        try:
            self._pool: Any = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"))
            self._pending.append(self._pool.submit(_import_plots))
        except (OSError, RuntimeError):
            self._pool = None

    def submit(self, out: Path, scenario: Scenario, trace: Trace, table: dict[str, np.ndarray], title: str) -> None:
        self._jobs.append((out, plot_inputs(scenario, trace, table), title))
        if self._pool is not None:
            try:
                self._pending.append(self._pool.submit(draw_plots, *self._jobs[-1]))
            except RuntimeError:  # the pool is broken: close() draws here
                self._pool = None

    def close(self) -> list[Path]:
        """Wait for every plot (re-raising a plotting error) and stop the process; the paths written."""
        from concurrent.futures.process import BrokenProcessPool

        try:
            if self._pool is not None:
                try:
                    return [path for job in self._pending for path in (job.result() or [])]
                except (BrokenProcessPool, RuntimeError):
                    pass
            return [path for job in self._jobs for path in draw_plots(*job)]
        finally:
            if self._pool is not None:
                self._pool.shutdown()


def _import_plots() -> list[Path]:
    from viz import plots  # noqa: F401

    return []


def plot_inputs(scenario: Scenario, trace: Trace, table: dict[str, np.ndarray]) -> dict[str, Any]:
    """Everything the plots of a run show, as plain arrays (to send to a Plotter)."""
    regions, snaps = [], []
    for i, phase in enumerate(scenario.phases):
        sel = np.flatnonzero(trace.phase == i)
        if sel.size:
            last = sel[-1]
            region = scenario.region(trace.t[last] - scenario.dt)
            assert region is not None  # a time of phase i
            cells = region.cells_world()
            regions.append((phase.label, cells))
            trail = trace.p[max(sel[0], last - int(5.0 / scenario.dt)) : last + 1]
            speed = np.linalg.norm(trace.v[last], axis=1, keepdims=True)
            heading = np.where(speed > 1e-3, trace.v[last] / np.maximum(speed, 1e-9), 0.0)
            snaps.append((phase.label, cells, trail, heading))
    return {
        "p": trace.p,
        "obstacles": scenario.obstacles,
        "regions": regions,
        "snaps": snaps,
        "table": table,
        "route": None if scenario.route is None else np.asarray(scenario.route.waypoints, dtype=float),
        "shaped": bool(scenario.phases),
        "r_coll": scenario.r_coll,
        "r_body": scenario.r_body,
    }


def write_plots(out: Path, scenario: Scenario, trace: Trace, table: dict[str, np.ndarray], title: str) -> list[Path]:
    return draw_plots(out, plot_inputs(scenario, trace, table), title)


def draw_plots(out: Path, inputs: dict[str, Any], title: str) -> list[Path]:
    """The PNG plots of plot_inputs(): trajectories, order, distances, and obstacle / shape ones if any."""
    from viz import plots

    table, obstacles = inputs["table"], inputs["obstacles"]
    paths = [out / name for name in ("trajectories.png", "order.png", "distance.png")]
    plots.plot_trajectories(paths[0], inputs["p"], obstacles, inputs["regions"], inputs["route"], title)
    t = table["t"]
    plots.plot_series(paths[1], t, {"order": table["order"]}, "order", title, hline=0.9)
    plots.plot_series(
        paths[2],
        t,
        {"d_min": table["d_min"], "d_avg": table["d_avg"], "d_max": table["d_max"]},
        "nearest-neighbour distance [m]",
        title,
        band=(table["d_min"], table["d_max"]),
        hline=inputs["r_coll"],
    )
    if obstacles.count:
        paths.append(out / "obstacle_distance.png")
        plots.plot_series(
            paths[-1], t, {"d_beta_min": table["obstacle_d"]}, "obstacle clearance [m]", title, hline=inputs["r_body"]
        )
    if inputs["shaped"]:
        paths.append(out / "region_energy.png")
        plots.plot_series(
            paths[-1], t, {"region_energy": table["region_energy"]}, "region-attraction energy Σψ_ro", title
        )
        paths.append(out / "shapes.png")
        plots.plot_phase_snapshots(paths[-1], inputs["snaps"], title)
        paths.append(out / "shape_rates.png")
        plots.plot_series(
            paths[-1],
            t,
            {"entering_rate": table["entering_rate"], "coverage_rate": table["coverage_rate"]},
            "rate",
            title,
            hline=0.9,
        )
    return paths


def write_recording(
    path: Path,
    scenario: Scenario,
    trace: Trace,
    table: dict[str, np.ndarray],
    recording_id: str,
    method: Any,
    summary: dict[str, Any],
) -> None:
    from viz import rrd as recording

    rec = recording.open_recording(path, recording_id)
    recording.log_obstacles(rec, scenario.obstacles)
    recording.send_swarm(rec, trace.t, trace.p, trace.v)
    last = -2
    for s, idx in enumerate(trace.phase):
        if idx != last and idx >= 0:
            phase = scenario.phases[idx]
            region = scenario.region(trace.t[s] - scenario.dt)
            assert region is not None  # a time of phase idx
            recording.log_region(rec, float(trace.t[s]), region.cells_world(), phase.label)
        last = idx
    metric_cols = {k: v for k, v in table.items() if k not in ("t", "phase") and not np.all(np.isnan(v))}
    recording.send_metrics(rec, trace.t, metric_cols)
    log_inputs(rec, scenario, trace, method, summary)
    recording.close(rec)


def log_inputs(rec: Any, scenario: Scenario, trace: Trace, method: Any, summary: dict[str, Any]) -> None:
    """The run's input log, so that `tello-fleet replay run.rrd --replan/--resim` can re-decide and re-fly it:
    inputs/batch (scenario settings, method, parameters, this run's summary; static), inputs/start (p0, v0),
    inputs/obstacles, inputs/phases/<i> (shape mask, times), and per control step inputs/steps: the states
    planned on (p, v, u_last), v_d and goal, the region's pose (phase, centre, heading, velocity) and the
    decision (u, v_cmd, choice) — float64 throughout."""
    import dataclasses

    import rerun as rr

    from viz import rrd

    n, steps = scenario.n, len(trace.t)
    p_in = np.concatenate([scenario.p0[None].astype(float), trace.p[:-1]])
    v0 = np.zeros_like(scenario.p0, dtype=float) if scenario.v0 is None else scenario.v0.astype(float)
    v_in = np.concatenate([v0[None], trace.v[:-1]])
    u_in = np.concatenate([np.zeros((1, n, 2)), trace.u[:-1]])
    v_d, goal, pose = np.empty((steps, n, 2)), np.empty((steps, n, 2)), np.zeros((steps, 6))
    for s in range(steps):
        t = s * scenario.dt
        region = scenario.region(t)
        goal[s], v_d[s] = scenario.navigation(t, p_in[s], region, float(method.params.v_max))
        if region is not None:
            pose[s] = (scenario.phase_index(t), *region.centre, region.heading, *region.velocity)
        else:
            pose[s, 0] = -1
    params = (
        dataclasses.asdict(method.params)
        if dataclasses.is_dataclass(method.params) and not isinstance(method.params, type)
        else {}
    )
    settings = {
        "scenario": scenario.name,
        "seed": scenario.seed,
        "n": n,
        "duration": scenario.duration,
        "model": scenario.model,
        "dt": scenario.dt,
        "substeps": scenario.substeps,
        "r_coll": scenario.r_coll,
        "r_body": scenario.r_body,
        "mean_shift": scenario.mean_shift,
        "grf_preset": scenario.grf_preset,
        "method": method.name,
        "k": method.k,
    }
    rec.log(
        "inputs/batch",
        rr.AnyValues(settings=json.dumps(settings), params=json.dumps(params), summary=json.dumps(summary)),
        static=True,
    )
    rec.log("inputs/start", rr.AnyValues(p0=scenario.p0.astype(float).reshape(-1), v0=v0.reshape(-1)), static=True)
    rrd.log_obstacle_arrays(rec, "inputs/obstacles", scenario.obstacles)
    for i, phase in enumerate(scenario.phases):
        h, w = phase.shape.mask.shape
        rec.log(
            f"inputs/phases/{i}",
            rr.AnyValues(
                mask=np.packbits(phase.shape.mask, axis=None),
                height=h,
                width=w,
                cell_size=float(phase.shape.cell_size),
                label=phase.label,
                t_start=float(phase.t_start),
                t_end=float(phase.t_end),
            ),
            static=True,
        )
    index = [rr.TimeColumn("step", sequence=np.arange(steps))]
    rrd.send_values(
        rec,
        "inputs/steps",
        index,
        t=trace.t - scenario.dt,
        p=p_in,
        v=v_in,
        u_last=u_in,
        v_d=v_d,
        goal=goal,
        region=pose,
        u=trace.u,
        v_cmd=trace.v_cmd,
        choice=trace.choice,
    )


def write_run(
    out: Path,
    scenario: Scenario,
    trace: Trace,
    table: dict[str, np.ndarray],
    summary: dict[str, Any],
    method: Any,
    plotter: Plotter | None = None,
) -> None:
    """summary.json, metrics.csv, the plots (by `plotter` while the recording is written, if given) and run.rrd
    with the run's input log (method: the run's, for replay --replan / --resim)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    title = f"{scenario.name} · {summary['method']} · seed {scenario.seed} · N={scenario.n}"
    if plotter is None:
        write_plots(out, scenario, trace, table, title)
    else:
        plotter.submit(out, scenario, trace, table, title)
    write_csv(out / "metrics.csv", table)
    write_recording(
        out / "run.rrd", scenario, trace, table, f"{scenario.name}-{summary['method']}-{scenario.seed}", method, summary
    )
