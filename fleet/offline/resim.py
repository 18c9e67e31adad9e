"""`replay FILE --resim`: re-fly a recorded mission in the batch simulator (sim_backend.batch) from the recorded
start poses, with the recorded or other GRF parameters, and put its metrics beside the recorded ones.

From a flight: the drones' planar positions when the mission's first step began, every shape the mission formed
at its recorded poses (MissionState rows, held between them), the planners' control rate, Tello-like
(velocity-tracking) dynamics; the recorded metrics are the flight report's (fleet.hub.flight_report). From a batch
run.rrd: its scenario as recorded (fleet.offline.batch_replay.scenario_of) and the run's own summary.
Routes are not re-flown (a flight's route steps and a batch run's virtual leader): their v_d is zero here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from fleet.offline.batch_replay import (
    BatchRecording,
    RecordedPose,
    params_for,
    resim_method,
    scenario_of,
)
from fleet.offline.replan import Recording, changed_params, load_inputs
from planner.errors import InputError


def flight_scenario(rec: Recording) -> Any:
    """The batch scenario of a flight's mission (module docstring)."""
    from sim_backend.scenarios import Scenario, ShapePhase

    order = sorted(rec.missions, key=lambda s: rec.extra["mission_t"][s])
    missions = [rec.missions[s] for s in order]
    flying = [m for m in missions if m.t_mission >= 0 and m.kind in ("form", "hold", "route")]
    if not flying:
        raise InputError(f"{rec.path.name}: the mission never got past its take-off; nothing to re-fly")
    t0 = flying[0].t_mission
    start_ns = rec.extra["mission_t"][order[missions.index(flying[0])]]
    row = max(0, int(np.searchsorted(rec.frame_t, start_ns, side="right")) - 1)
    p0 = rec.p[row, :, :2].copy()
    if not np.isfinite(p0).all():
        raise InputError(f"{rec.path.name}: some drone had no position when the mission started")
    end = next((m.t_mission for m in missions if m.t_mission > t0 and m.kind == "land"), flying[-1].t_mission)
    phases = []
    runs: list[list[Any]] = []
    for m in flying:
        if m.shape_id and m.shape_id in rec.shapes:
            if (
                runs
                and runs[-1][0].shape_id == m.shape_id
                and runs[-1][-1].phase_index in (m.phase_index, m.phase_index - 1)
            ):
                runs[-1].append(m)
            else:
                runs.append([m])
    for k, run in enumerate(runs):
        t = np.array([m.t_mission - t0 for m in run])
        rows = np.array([(*m.centre, m.heading, *m.region_velocity) for m in run])
        t_end = runs[k + 1][0].t_mission - t0 if k + 1 < len(runs) else end - t0
        label = rec.extra["labels"].get(run[0].shape_id, str(run[0].shape_id))
        phases.append(
            ShapePhase(label, rec.shapes[run[0].shape_id], RecordedPose(t - t[0], rows), float(t[0]), float(t_end))
        )
    setup = next(iter(rec.setups.values()))
    return Scenario(
        f"replay-{rec.path.stem}",
        0,
        p0,
        float(end - t0),
        "velocity_tracking",
        _obstacles(rec),
        None,
        tuple(phases),
        setup.preset,
        dt=1.0 / setup.rate_hz,
        mean_shift=bool(flying[0].mean_shift),
    )


def _obstacles(rec: Recording) -> Any:
    from planner.obstacles import Obstacles

    if len(rec.obstacles) > 1:
        raise InputError(f"{rec.path.name}: the mission changed its obstacles; --resim re-flies one obstacle set only")
    return next(iter(rec.obstacles.values()), Obstacles.empty())


def recorded_metrics(path: Path) -> dict[str, Any]:
    """The flight report's collisions, d_min and per-shape rates of a flight recording."""
    from fleet.hub.flight_report import frame_table, summarise
    from fleet.offline.replay import load_flight

    data = load_flight(path)
    s = summarise(data, frame_table(data, data.extra["r_cover"]))
    return {
        "collisions": s["collisions"],
        "d_min": s["d_min"],
        "shapes": [
            {
                "label": x["label"],
                "entering_rate_max": x["entering_rate_max"],
                "coverage_rate_max": x.get("coverage_rate_max"),
            }
            for x in s["shapes"]
        ],
    }


def batch_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    return {
        "collisions": summary["collisions"],
        "d_min": summary["d_min"],
        "shapes": [
            {
                "label": x["label"],
                "entering_rate_max": x["entering_rate_max"],
                "coverage_rate_max": x["coverage_rate_max"],
            }
            for x in summary["phases"]
        ],
    }


def resim(path: Path, args: argparse.Namespace) -> int:
    """Run the re-flight and print recorded | re-flown metrics; --out DIR: the batch run's outputs and resim.json."""
    from sim_backend import batch, report

    rec = load_inputs(path)
    if isinstance(rec, BatchRecording):
        scenario, params = scenario_of(rec), params_for(rec, args.preset, args.param)
        recorded, k = batch_metrics(rec.summary), int(rec.settings["k"])
    else:
        per_drone = changed_params(rec, args.preset, args.param)
        params = next(iter(per_drone.values()))
        if any(p != params for p in per_drone.values()):
            raise InputError(f"{path.name}: the planners flew different parameters; --resim uses one set")
        scenario, recorded, k = flight_scenario(rec), recorded_metrics(path), next(iter(rec.setups.values())).k
    method = resim_method(params, k)
    trace = batch.run(scenario, method)
    table = report.step_table(scenario, trace, k)
    summary = report.summarise(scenario, "grf", trace, table)
    flown = batch_metrics(summary)
    _print(path, scenario, recorded, flown, " ".join(args.param) or (f"preset {args.preset}" if args.preset else ""))
    if args.out:
        from sim_backend.outputs import write_run

        out = Path(args.out)
        write_run(out, scenario, trace, table, summary, method)
        (out / "resim.json").write_text(
            json.dumps({"source": str(path), "recorded": recorded, "resim": flown}, indent=2) + "\n"
        )
        print(f"replay --resim: the re-flight's run.rrd, plots and resim.json → {out}")
    return 0


def _print(path: Path, scenario: Any, recorded: dict[str, Any], flown: dict[str, Any], what: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"{path.name} re-flown in the batch simulator ({scenario.n} robots, {scenario.duration:.0f} s"
        f"{', ' + what if what else ', recorded parameters'})"
    )
    for col in ("metric", "recorded", "re-flown"):
        table.add_column(col, justify="left" if col == "metric" else "right")
    table.add_row("collisions", str(recorded["collisions"]), str(flown["collisions"]))
    table.add_row("d_min [m]", f"{recorded['d_min']:.3f}", f"{flown['d_min']:.3f}")
    shapes = {(i, s["label"]): s for i, s in enumerate(flown["shapes"])}
    for i, s in enumerate(recorded["shapes"]):
        f = shapes.get((i, s["label"]), {})
        for key, name in (("entering_rate_max", "entering"), ("coverage_rate_max", "coverage")):
            a, b = s.get(key), f.get(key)
            table.add_row(
                f"{s['label']} {name} (max)", "—" if a is None else f"{a:.2f}", "—" if b is None else f"{b:.2f}"
            )
    table.min_width = 72
    Console(width=110).print(table)
