"""Write one batch run's outputs: summary.json, metrics.csv, PNG plots and a rerun recording.

The plots and the recording are drawn from plain arrays (map_inputs, series_inputs, recording_inputs) so that a spawned
`Writer` process can draw them while this one computes the metrics. This module imports numpy only: the
Writer's process starts light and imports matplotlib and rerun while the run simulates.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sim_backend.batch import Trace
    from sim_backend.scenarios import Scenario


class Writer:
    """Spawned processes that draw the PNG plots (matplotlib) and write the recording (rerun) while this one goes
    on: each takes the next job submitted when it is free.

    Started first, they import matplotlib and rerun while the run simulates (one process by default: on two shared
    cores a second one cost more in its imports than it saved in drawing). `close()` waits for every job and
    re-raises the first error; `abort()` stops the processes at once. Should a process not start or die (e.g. a
    caller's main module without the `__main__` guard that spawning needs), close() does its jobs here, in order.
    Jobs must not depend on each other's order (each writes its own files)."""

    def __init__(self, processes: int = 1) -> None:
        import multiprocessing

        self._jobs: list[tuple[Callable[..., Any], tuple[Any, ...]]] = []
        ctx = multiprocessing.get_context("spawn")
        self._todo: Any = ctx.Queue()  # a feeder thread sends: submit() never waits for a process
        self._done: Any = ctx.Queue()
        self._procs: list[Any] = []
        for i in range(processes):
            proc = ctx.Process(target=_serve, args=(self._todo, self._done), daemon=True, name=f"writer-{i}")
            try:
                proc.start()
            except (OSError, RuntimeError):
                break
            self._procs.append(proc)

    def submit(self, job: Callable[..., Any], *args: Any) -> None:
        """Run job(*args) (a module-level function with picklable arguments) in a process."""
        if self._procs:
            self._todo.put((len(self._jobs), job, args))
        self._jobs.append((job, args))

    def close(self) -> None:
        """Wait for every job (re-raising the first job's error) and stop the processes."""
        import queue

        jobs = list(self._jobs)
        results: dict[int, BaseException | None] = {}
        try:
            for _ in self._procs:
                self._todo.put(None)
            while len(results) < len(jobs) and self._procs:
                try:
                    index, failure = self._done.get(timeout=0.2)
                    results[index] = failure
                except queue.Empty:
                    if not any(proc.is_alive() for proc in self._procs):
                        break  # a job whose process died never reports: done here below
            for index in sorted(results):
                if (error := results[index]) is not None:
                    raise error
            for proc in self._procs:
                proc.join(timeout=10.0)
        finally:
            self.abort()
        for index, (job, args) in enumerate(jobs):
            if index not in results:
                job(*args)

    def abort(self) -> None:
        """Stop the processes; the jobs not done are dropped."""
        self._jobs.clear()
        for proc in self._procs:
            if proc.is_alive():
                proc.terminate()
            proc.join()
        self._procs.clear()
        for q in (self._todo, self._done):
            q.cancel_join_thread()
            q.close()


def _serve(todo: Any, done: Any) -> None:
    """A Writer's process: import the writers, then run jobs until None."""
    import pickle

    from viz import plots, rrd  # noqa: F401

    while (job := todo.get()) is not None:
        index, fn, args = job
        try:
            fn(*args)
        except Exception as exc:  # noqa: BLE001 - handed to close(), which raises it
            try:
                pickle.dumps(exc)
            except Exception:  # noqa: BLE001 - an error that cannot travel goes as its text
                exc = RuntimeError(f"{type(exc).__name__}: {exc}")
            done.put((index, exc))
        else:
            done.put((index, None))


def map_inputs(scenario: Scenario, trace: Trace) -> dict[str, Any]:
    """What draw_maps shows: the paths, obstacles, route and each shape phase's region and last seconds."""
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
        "route": None if scenario.route is None else np.asarray(scenario.route.waypoints, dtype=float),
        "shaped": bool(scenario.phases),
    }


def series_inputs(scenario: Scenario, table: dict[str, np.ndarray]) -> dict[str, Any]:
    """What draw_series shows: the metrics and their reference lines."""
    return {
        "table": table,
        "has_obstacles": scenario.obstacles.count > 0,
        "shaped": bool(scenario.phases),
        "r_coll": scenario.r_coll,
        "r_body": scenario.r_body,
    }


def draw_maps(out: Path, inputs: dict[str, Any], title: str) -> list[Path]:
    """The plots of map_inputs(): where the robots went (trajectories.png, shapes.png), which need no metrics."""
    from viz import plots

    paths = [out / "trajectories.png"]
    plots.plot_trajectories(paths[0], inputs["p"], inputs["obstacles"], inputs["regions"], inputs["route"], title)
    if inputs["shaped"]:
        paths.append(out / "shapes.png")
        plots.plot_phase_snapshots(paths[-1], inputs["snaps"], title)
    return paths


def draw_series(out: Path, inputs: dict[str, Any], title: str) -> list[Path]:
    """The plots of series_inputs(): order, distances, and obstacle clearance / shape metrics if any."""
    plots = series_plots(out, inputs, title)
    for path, args, kwargs in plots:
        draw_series_plot(path, args, kwargs)
    return [path for path, _, _ in plots]


def draw_series_plot(path: Path, args: tuple[Any, ...], kwargs: dict[str, Any]) -> None:
    """One plot of series_plots() (a job for a Writer)."""
    from viz import plots

    plots.plot_series(path, *args, **kwargs)


def series_plots(out: Path, inputs: dict[str, Any], title: str) -> list[tuple[Path, tuple[Any, ...], dict[str, Any]]]:
    """The viz.plots.plot_series calls of draw_series: (path, arguments after the path, keyword arguments)."""
    table = inputs["table"]
    t = table["t"]
    plots: list[tuple[Path, tuple[Any, ...], dict[str, Any]]] = [
        (out / "order.png", (t, {"order": table["order"]}, "order", title), {"hline": 0.9}),
        (
            out / "distance.png",
            (
                t,
                {"d_min": table["d_min"], "d_avg": table["d_avg"], "d_max": table["d_max"]},
                "nearest-neighbour distance [m]",
                title,
            ),
            {"band": (table["d_min"], table["d_max"]), "hline": inputs["r_coll"]},
        ),
    ]
    if inputs["has_obstacles"]:
        clearance = {"d_beta_min": table["obstacle_d"]}
        plots.append(
            (
                out / "obstacle_distance.png",
                (t, clearance, "obstacle clearance [m]", title),
                {"hline": inputs["r_body"]},
            )
        )
    if inputs["shaped"]:
        energy = {"region_energy": table["region_energy"]}
        rates = {"entering_rate": table["entering_rate"], "coverage_rate": table["coverage_rate"]}
        plots += [
            (out / "region_energy.png", (t, energy, "region-attraction energy Σψ_ro", title), {}),
            (out / "shape_rates.png", (t, rates, "rate", title), {"hline": 0.9}),
        ]
    return plots


def recording_inputs(
    scenario: Scenario,
    trace: Trace,
    table: dict[str, np.ndarray],
    recording_id: str,
    method: Any,
    summary: dict[str, Any],
) -> dict[str, Any]:
    """Everything run.rrd holds, as plain arrays and JSON (to send to a Writer): the swarm, each shape phase's
    region as it starts, the metrics and the input log (log_inputs)."""
    import dataclasses

    n, steps = scenario.n, len(trace.t)
    regions, last = [], -2
    for s, idx in enumerate(trace.phase):
        if idx != last and idx >= 0:
            region = scenario.region(trace.t[s] - scenario.dt)
            assert region is not None  # a time of phase idx
            regions.append((float(trace.t[s]), region.cells_world(), scenario.phases[idx].label))
        last = idx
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
    phases = [
        {
            "mask": np.packbits(phase.shape.mask, axis=None),
            "height": phase.shape.mask.shape[0],
            "width": phase.shape.mask.shape[1],
            "cell_size": float(phase.shape.cell_size),
            "label": phase.label,
            "t_start": float(phase.t_start),
            "t_end": float(phase.t_end),
        }
        for phase in scenario.phases
    ]
    return {
        "recording_id": recording_id,
        "obstacles": scenario.obstacles,
        "t": trace.t,
        "p": trace.p,
        "v": trace.v,
        "regions": regions,
        "metrics": {k: v for k, v in table.items() if k not in ("t", "phase") and not np.all(np.isnan(v))},
        "batch": {"settings": json.dumps(settings), "params": json.dumps(params), "summary": json.dumps(summary)},
        "start": {"p0": scenario.p0.astype(float).reshape(-1), "v0": v0.reshape(-1)},
        "phases": phases,
        "steps": {
            "t": trace.t - scenario.dt,
            "p": p_in,
            "v": v_in,
            "u_last": u_in,
            "v_d": v_d,
            "goal": goal,
            "region": pose,
            "u": trace.u,
            "v_cmd": trace.v_cmd,
            "choice": trace.choice,
        },
    }


def draw_recording(path: Path, inputs: dict[str, Any]) -> None:
    """run.rrd from recording_inputs(): the swarm, the regions, the metrics and the input log."""
    from viz import rrd as recording

    rec = recording.open_recording(path, inputs["recording_id"])
    recording.log_obstacles(rec, inputs["obstacles"])
    recording.send_swarm(rec, inputs["t"], inputs["p"], inputs["v"])
    for t, cells, label in inputs["regions"]:
        recording.log_region(rec, t, cells, label)
    recording.send_metrics(rec, inputs["t"], inputs["metrics"])
    log_inputs(rec, inputs)
    recording.close(rec)


def log_inputs(rec: Any, inputs: dict[str, Any]) -> None:
    """The run's input log, so that `tello-fleet replay run.rrd --replan/--resim` can re-decide and re-fly it:
    inputs/batch (scenario settings, method, parameters, this run's summary; static), inputs/start (p0, v0),
    inputs/obstacles, inputs/phases/<i> (shape mask, times), and per control step inputs/steps: the states
    planned on (p, v, u_last), v_d and goal, the region's pose (phase, centre, heading, velocity) and the
    decision (u, v_cmd, choice) — float64 throughout."""
    import rerun as rr

    from viz import rrd

    rec.log("inputs/batch", rr.AnyValues(**inputs["batch"]), static=True)
    rec.log("inputs/start", rr.AnyValues(**inputs["start"]), static=True)
    rrd.log_obstacle_arrays(rec, "inputs/obstacles", inputs["obstacles"])
    for i, phase in enumerate(inputs["phases"]):
        rec.log(f"inputs/phases/{i}", rr.AnyValues(**phase), static=True)
    steps = len(inputs["steps"]["t"])
    rrd.send_values(rec, "inputs/steps", [rr.TimeColumn("step", sequence=np.arange(steps))], **inputs["steps"])


def write_run(
    out: Path,
    scenario: Scenario,
    trace: Trace,
    table: dict[str, np.ndarray],
    summary: dict[str, Any],
    method: Any,
    writer: Writer | None = None,
) -> None:
    """Every output of a run: write_maps and write_results (by `writer` if given, see there)."""
    write_maps(out, scenario, trace, summary["method"], writer)
    write_results(out, scenario, trace, table, summary, method, writer)


def write_maps(out: Path, scenario: Scenario, trace: Trace, method_name: str, writer: Writer | None = None) -> None:
    """trajectories.png and shapes.png, which need no metrics (by `writer` while this process computes them)."""
    out.mkdir(parents=True, exist_ok=True)
    inputs, title = map_inputs(scenario, trace), _title(scenario, method_name)
    if writer is None:
        draw_maps(out, inputs, title)
    else:
        writer.submit(draw_maps, out, inputs, title)


def write_results(
    out: Path,
    scenario: Scenario,
    trace: Trace,
    table: dict[str, np.ndarray],
    summary: dict[str, Any],
    method: Any,
    writer: Writer | None = None,
) -> None:
    """summary.json, metrics.csv, the metrics' plots and run.rrd with the run's input log (method: the run's, for
    replay --replan / --resim); the plots and recording by `writer` if given, while this process writes the rest
    (`writer.close()` waits for them)."""
    from sim_backend.report import write_csv

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    series, title = series_inputs(scenario, table), _title(scenario, summary["method"])
    if writer is not None:
        for path, args, kwargs in series_plots(out, series, title):
            writer.submit(draw_series_plot, path, args, kwargs)
    rec = recording_inputs(
        scenario, trace, table, f"{scenario.name}-{summary['method']}-{scenario.seed}", method, summary
    )
    if writer is None:
        draw_series(out, series, title)
        draw_recording(out / "run.rrd", rec)
    else:
        writer.submit(draw_recording, out / "run.rrd", rec)
    write_csv(out / "metrics.csv", table)


def _title(scenario: Scenario, method_name: str) -> str:
    return f"{scenario.name} · {method_name} · seed {scenario.seed} · N={scenario.n}"
