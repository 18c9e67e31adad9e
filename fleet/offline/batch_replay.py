"""Replanning and re-flying a batch simulator run (`tello-fleet sim … --out DIR`, DIR/run.rrd) from its input log
(sim_backend.outputs.log_inputs): every control step's states, v_d, goal and region pose, the method's
parameters and the scenario's settings.

`verify` re-decides every step with the recorded parameters (one plan() call for all robots, as the simulator
does) and compares the decision (candidate and acceleration, exactly); `what_if` re-decides with other
parameters; `scenario_of` rebuilds the scenario (recorded start poses, shapes with their recorded poses) for
`--resim`.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from planner.neighbours import observe
from planner.params import GRFParams, parse_overrides, preset
from planner.shapes import RegionView, Shape
from planner.types import Scene
from viz.rrd import obstacles_from_values

if TYPE_CHECKING:
    from fleet.wire.messages import PlannerDiag

Array = npt.NDArray[np.float64]


@dataclass
class BatchRecording:
    """A batch run's input log; steps: column -> (T, ...) arrays (t, p, v, u_last, v_d, goal, region, u, v_cmd,
    choice); phases: (label, shape, t_start, t_end)."""

    path: Path
    settings: dict[str, Any]
    params: dict[str, Any]
    summary: dict[str, Any]
    p0: Array
    v0: Array
    obstacles: Any
    phases: list[tuple[str, Shape, float, float]]
    steps: dict[str, np.ndarray]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f"r{i}" for i in range(self.settings["n"]))

    def grf(self) -> GRFParams:
        if self.settings["method"] != "grf":
            raise InputError(f"{self.path.name}: a {self.settings['method']} run; only GRF runs replan")
        return GRFParams(**self.params)


def _row(batches: list[Any]) -> dict[str, list]:
    return {n: b.column(n).to_pylist()[0] for b in batches for n in b.schema.names if n != "rerun.controls.RowId"}


def from_chunks(path: Path, ent: dict[str, list[Any]]) -> BatchRecording:
    """The BatchRecording of a run.rrd's chunks (fleet.offline.replan._chunks)."""
    head = _row(ent["/inputs/batch"])
    settings, params, summary = (json.loads(head[k][0]) for k in ("settings", "params", "summary"))
    n = settings["n"]
    start = _row(ent["/inputs/start"])
    phases = []
    for key in sorted((k for k in ent if k.startswith("/inputs/phases/")), key=lambda k: int(k.rsplit("/", 1)[-1])):
        c = _row(ent[key])
        h, w = c["height"][0], c["width"][0]
        mask = np.unpackbits(np.array(c["mask"], dtype=np.uint8), count=h * w).reshape(h, w).astype(bool)
        phases.append((c["label"][0], Shape(mask, c["cell_size"][0]), c["t_start"][0], c["t_end"][0]))
    steps: dict[str, list[np.ndarray]] = {}
    order: list[np.ndarray] = []
    for b in ent["/inputs/steps"]:
        order.append(b.column("step").to_numpy())
        for name in b.schema.names:
            if name in ("rerun.controls.RowId", "step"):
                continue
            col = b.column(name)
            flat = col.flatten().to_numpy(zero_copy_only=False) if hasattr(col, "flatten") else col.to_numpy()
            steps.setdefault(name, []).append(flat.reshape(len(col), -1))
    idx = np.argsort(np.concatenate(order), kind="stable")
    arrays = {k: np.concatenate(v)[idx] for k, v in steps.items()}
    for k in ("p", "v", "u_last", "v_d", "goal", "u", "v_cmd"):
        arrays[k] = arrays[k].reshape(-1, n, 2)
    arrays["choice"] = arrays["choice"].astype(np.int64)
    arrays["t"] = arrays["t"].reshape(-1)
    return BatchRecording(
        Path(path),
        settings,
        params,
        summary,
        np.asarray(start["p0"], float).reshape(n, 2),
        np.asarray(start["v0"], float).reshape(n, 2),
        obstacles_from_values(_row(ent["/inputs/obstacles"])),
        phases,
        arrays,
    )


def _scene(rec: BatchRecording, s: int) -> Scene:
    """Step s's scene: the obstacles and the region at its recorded pose."""
    pose = rec.steps["region"][s]
    region = None
    if pose[0] >= 0:
        region = RegionView(rec.phases[int(pose[0])][1], pose[1:3].copy(), float(pose[3]), pose[4:6].copy())
    return Scene(rec.obstacles, region, bool(rec.settings["mean_shift"]))


def _plan_step(rec: BatchRecording, s: int, params: GRFParams, u_last: Array) -> Any:
    from planner.plan import plan

    st = rec.steps
    obs = observe(st["p"][s], st["v"][s], u_last, st["v_d"][s], st["goal"][s], int(rec.settings["k"]))
    return plan(obs, _scene(rec, s), params)


@dataclass(frozen=True)
class BatchVerdict:
    steps: int
    robots: int
    identical: int  # robot-steps deciding as recorded
    first_difference: str | None
    seconds: float


def verify(rec: BatchRecording) -> BatchVerdict:
    """Re-decide every step with the recorded parameters and states; the first robot-step that differs."""
    t0 = time.perf_counter()
    params = rec.grf()
    st = rec.steps
    same, first = 0, None
    for s in range(len(st["t"])):
        res = _plan_step(rec, s, params, st["u_last"][s])
        ok = (res.choice == st["choice"][s]) & (res.u == st["u"][s]).all(axis=1)
        same += int(ok.sum())
        if first is None and not ok.all():
            r = int(np.flatnonzero(~ok)[0])
            first = (
                f"robot r{r} step {s} (t = {st['t'][s]:.2f} s): replanned candidate {int(res.choice[r])}, "
                f"u {tuple(np.round(res.u[r], 4))} "
                f"(recorded {int(st['choice'][s, r])}, {tuple(np.round(st['u'][s, r], 4))})"
            )
    return BatchVerdict(len(st["t"]), rec.settings["n"], same, first, time.perf_counter() - t0)


def what_if(rec: BatchRecording, params: GRFParams) -> Any:
    """Re-decide every step with `params` (the robots' u_last following the new decisions);
    fleet.offline.divergence.Divergence of the velocity commands per robot."""
    from fleet.offline.divergence import Divergence

    st = rec.steps
    n = rec.settings["n"]
    u = st["u_last"][0].copy()
    v_new = np.empty_like(st["v_cmd"])
    for s in range(len(st["t"])):
        res = _plan_step(rec, s, params, u)
        u = res.u
        v_new[s] = res.v_cmd
    dv = np.hypot(*(v_new - st["v_cmd"]).transpose(2, 0, 1))
    t = st["t"]
    return Divergence(
        rec.names,
        [t] * n,
        [dv[:, i] for i in range(n)],
        [np.zeros(len(t), np.int64)] * n,
        [st["v_cmd"][:, i] for i in range(n)],
        [v_new[:, i] for i in range(n)],
        # _StepTick stands in for PlannerDiag: Divergence reads only its `seq` (typing that field with a
        # protocol in fleet/offline/replan.py would make this cast unnecessary)
        cast("list[list[PlannerDiag]]", [[_StepTick(s) for s in range(len(t))]] * n),
    )


@dataclass(frozen=True)
class _StepTick:
    """A control step in the place of a planner tick (Divergence's tick list)."""

    seq: int
    frame: int = 0


def params_for(rec: BatchRecording, preset_name: str | None, items: list[str]) -> GRFParams:
    base = preset(preset_name) if preset_name else rec.grf()
    return base.with_overrides(parse_overrides(items))


class RecordedPose:
    """A region's pose over time from recorded rows (t, centre, heading, velocity), held between rows."""

    def __init__(self, t: Array, rows: Array) -> None:
        self.t, self.rows = np.asarray(t, float), np.asarray(rows, float)

    def pose(self, t: float) -> tuple[Array, float, Array]:
        k = max(0, int(np.searchsorted(self.t, t, side="right")) - 1)
        r = self.rows[k]
        return r[0:2].copy(), float(r[2]), r[3:5].copy()


def scenario_of(rec: BatchRecording) -> Any:
    """The run's scenario rebuilt from the recording: start poses, obstacles, shapes at their recorded poses."""
    from sim_backend.scenarios import Scenario, ShapePhase

    st, s = rec.steps, rec.settings
    phases = []
    for i, (label, shape, t0, t1) in enumerate(rec.phases):
        sel = st["region"][:, 0] == i
        phases.append(ShapePhase(label, shape, RecordedPose(st["t"][sel] - t0, st["region"][sel, 1:6]), t0, t1))
    return Scenario(
        f"replay-{s['scenario']}",
        s["seed"],
        rec.p0.copy(),
        s["duration"],
        s["model"],
        rec.obstacles,
        None,
        tuple(phases),
        s.get("grf_preset", "real"),
        dt=s["dt"],
        substeps=s["substeps"],
        r_coll=s["r_coll"],
        r_body=s["r_body"],
        v0=rec.v0.copy(),
        mean_shift=s["mean_shift"],
    )


def resim_method(params: GRFParams, k: int) -> Any:
    from planner.plan import plan
    from sim_backend.methods import Method

    return Method("grf", params, k, lambda obs, scene: plan(obs, scene, params))
