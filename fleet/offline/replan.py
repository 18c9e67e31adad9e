"""Re-decide a recorded flight's planner ticks offline: the input log of a recording (fleet.hub.flight_log) fed to
fleet.node.core.PlannerCore — the planners' own code through planner.plan.plan — tick by tick.

`load_inputs(path)` reads what every tick started from: the mocap frame (world/drones positions, float32 as
the mocap sends them, and inputs/frames' float64 velocities and tracking), the MissionState by seq, the shape,
route and obstacle definitions, each planner's arguments, and the PlannerDiag v2 of every tick.
`verify(rec)` replans each tick with the recorded parameters and filter state and reports the first tick whose
rc, staleness or chosen candidate differs; `what_if(rec, params)` replans with other parameters, chaining each
planner's own filter state, and measures how far the commands move; `explain_tick` answers "why did it go
left": the tick's inputs, every candidate's terms and its Q.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, overload

import numpy as np
import numpy.typing as npt

from fleet.node.core import PlannerCore, Tick, planned_observation, scene
from fleet.node.rc import parse_gains
from fleet.offline.divergence import Divergence
from fleet.wire.messages import (
    MissionState,
    ObstacleSet,
    PlannerDiag,
    RouteDef,
    ShapeDef,
    SwarmState,
)
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.params import GRFParams, parse_overrides, preset
from planner.shapes import Shape
from planner.trajectory import Route

Array = npt.NDArray[np.float64]
NO_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class PlannerSetup:
    """One planner's settings as its process parsed them (`tello-fleet planner` arguments)."""

    params: GRFParams
    preset: str
    overrides: tuple[str, ...]
    k: int
    stale_ms: float
    gains: Any
    rate_hz: float


@dataclass
class Recording:
    """A flight's planner input log (module docstring); ticks[i] are drone i's (flight time [ns], PlannerDiag)."""

    path: Path
    names: tuple[str, ...]
    setups: dict[str, PlannerSetup]
    frame_t: npt.NDArray[np.int64]
    frame_row: dict[int, int]
    p: Array  # (F, N, 3)
    v: Array  # (F, N, 2)
    tracking: npt.NDArray[np.bool_]
    missions: dict[int, MissionState]
    shapes: dict[int, Shape]
    routes: dict[int, Route]
    obstacles: dict[int, Obstacles]
    ticks: list[list[tuple[int, PlannerDiag]]]
    extra: dict[str, Any] = field(default_factory=dict)

    def drone(self, name: str) -> int:
        """The index of drone `name`; InputError naming it and the recorded ones."""
        if name not in self.names:
            raise InputError(f"{self.path.name}: no drone {name!r} in this recording (drones: {', '.join(self.names)})")
        return self.names.index(name)

    def __post_init__(self) -> None:
        n = len(self.names)
        self.ids, self.quats = np.arange(n), np.tile(NO_QUAT, (n, 1))  # the records' ids; quaternions (unused)

    @property
    def tick_count(self) -> int:
        return sum(len(t) for t in self.ticks)


def parse_planner_args(argv: list[str]) -> PlannerSetup:
    """A planner's recorded arguments (after --drone/--hub) → its settings, parsed as `tello-fleet planner` does."""
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--address")
    p.add_argument("--rate", type=float, default=20.0)
    p.add_argument("--preset", default="real-cal")
    p.add_argument("--param", action="append", default=[])
    p.add_argument("--k", type=int, default=3)
    p.add_argument("--stale-ms", type=float, default=200.0)
    p.add_argument("--gains", action="append", default=[])
    a, _ = p.parse_known_args(argv)
    params = preset(a.preset).with_overrides(parse_overrides(a.param))
    return PlannerSetup(params, a.preset, tuple(a.param), a.k, a.stale_ms, parse_gains(a.gains), a.rate)


# --- reading -----------------------------------------------------------------------------------------------------
def _chunks(path: Path) -> dict[str, list[Any]]:
    """Arrow record batches of every chunk, by entity path (a file cut short: up to the cut)."""
    return _read(path)[0]


def _read(path: Path) -> tuple[dict[str, list[Any]], bool]:
    """_chunks, and whether the file was cut short."""
    from viz.rrd import read_chunks

    return read_chunks(path, lambda chunk: chunk.to_record_batch())


@overload
def _column(batches: list[Any], name: str, width: None = None) -> tuple[npt.NDArray[np.int64], list[bytes]]: ...
@overload
def _column(batches: list[Any], name: str, width: int) -> tuple[npt.NDArray[np.int64], np.ndarray]: ...
def _column(
    batches: list[Any], name: str, width: int | None = None
) -> tuple[npt.NDArray[np.int64], list[bytes] | np.ndarray]:
    """(flight times [ns], values) of a list column over the timed batches, sorted by time; width: fixed row size
    (values (T, width)); without it each row's bytes (a list)."""
    ts, vals = [], []
    for b in batches:
        if "flight_time" not in b.schema.names or name not in b.schema.names:
            continue
        ts.append(b.column("flight_time").cast("int64").to_numpy())
        col = b.column(name)
        if width is None:
            offsets, flat = col.offsets.to_numpy(), col.values.to_numpy(zero_copy_only=False).astype(np.uint8).tobytes()
            vals += [flat[offsets[k] : offsets[k + 1]] for k in range(len(col))]
        else:
            flat = col.flatten()
            while hasattr(flat, "flatten"):  # list<fixed_size_list<f32, 3>> (positions) flattens twice
                flat = flat.flatten()
            vals.append(flat.to_numpy(zero_copy_only=False).reshape(len(col), width))
    if not ts:
        return np.zeros(0, np.int64), [] if width is None else np.zeros((0, width))
    t = np.concatenate(ts)
    order = np.argsort(t, kind="stable")
    if width is None:
        return t[order], [vals[i] for i in order]
    return t[order], np.concatenate(vals)[order]


def _static(batches: list[Any], name: str) -> Any:
    for b in batches:
        if name in b.schema.names and "flight_time" not in b.schema.names:
            return b.column(name).to_pylist()[0]
    return None


def load_inputs(path: Path) -> Recording:
    """The planner input log of a flight recording (or a batch run's, fleet.offline.batch_replay.BatchRecording);
    InputError (one line naming the file) if it has none."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such recording")
    try:
        ent, cut = _read(path)
    except Exception as exc:  # noqa: BLE001 - rerun raises several kinds for a bad file
        raise InputError(f"{path}: cannot read it as a rerun recording ({str(exc).splitlines()[0][:120]})") from None
    if "/inputs/batch" in ent:
        from fleet.offline.batch_replay import from_chunks

        return from_chunks(path, ent)  # type: ignore[return-value]
    planners = ent.get("/inputs/planners")
    ticks_present = any(k.startswith("/planner/") for k in ent)
    if planners is None or not ticks_present or "/inputs/frames" not in ent:
        what = (
            "a batch simulator run written before its inputs were logged"
            if "/world/robots" in ent
            else "a flight recording written before planner ticks were logged"
            if "/fleet" in ent
            else "not a tello-fleet recording"
        )
        raise InputError(f"{path}: no planner ticks to replan ({what}; record with fly or dryrun of this version)")
    names = tuple(_static(planners, "names"))
    n = len(names)
    args = json.loads(_static(planners, "args")[0])
    setups = {name: parse_planner_args(args[name]) for name in names}
    status = ent.get("/inputs/status")
    if status and (_static(status, "inexact_positions") or [0])[0]:
        raise InputError(
            f"{path}: {int(_static(status, 'inexact_positions')[0])} frames' positions were not float32 "
            "values; their recorded copies cannot replay the planners exactly"
        )
    t_p, pos = _column(ent.get("/world/drones", []), "Points3D:positions", 3 * n)
    t_f, frame = _column(ent["/inputs/frames"], "frame", 1)
    _, vel = _column(ent["/inputs/frames"], "velocity", 2 * n)
    _, trk = _column(ent["/inputs/frames"], "tracking", n)
    if cut:  # the columns were written in separate batches: they end at different frames
        common = min(len(t_p), len(t_f))
        t_p, pos, t_f, frame, vel, trk = (a[:common] for a in (t_p, pos, t_f, frame, vel, trk))
    if not np.array_equal(t_p, t_f):
        raise InputError(
            f"{path}: world/drones and inputs/frames do not hold the same frames ({len(t_p)} and {len(t_f)})"
        )
    frames = frame[:, 0].astype(np.int64)
    rows = {int(f): i for i, f in enumerate(frames)}
    missions, mission_t = {}, {}
    for t_ns, payload in zip(*_column(ent.get("/inputs/mission", []), "payload"), strict=True):
        m = MissionState.decode(payload)
        missions[m.seq], mission_t[m.seq] = m, int(t_ns)
    labels = {
        int(k.rsplit("/", 1)[-1]): (_static(b, "label") or ["?"])[0]
        for k, b in ent.items()
        if k.startswith("/mission/shapes/")
    }
    shapes, routes, obstacles = {}, {}, {}
    for key, batches in ent.items():
        payload = _static(batches, "payload")
        if payload is None:
            continue
        raw = bytes(np.asarray(payload, dtype=np.uint8))
        if key.startswith("/inputs/shapes/"):
            d = ShapeDef.decode(raw)
            shapes[d.shape_id] = d.shape()
        elif key.startswith("/inputs/routes/"):
            r = RouteDef.decode(raw)
            routes[r.route_id] = r.route
        elif key.startswith("/inputs/obstacles/"):
            obstacles[int(key.rsplit("/", 1)[-1])] = ObstacleSet.decode(raw).obstacles()
    ticks: list[list[tuple[int, PlannerDiag]]] = []
    for name in names:
        t, payloads = _column(ent.get(f"/planner/{name}", []), "payload")
        ticks.append(list(zip(t.tolist(), _diags(path, name, payloads), strict=True)))
    if cut:  # and the ticks after the last whole frame, mission or obstacle set
        for i, drone in enumerate(ticks):
            ticks[i] = [
                (t, d)
                for t, d in drone
                if (not d.frame or d.frame in rows)
                and (not d.mission_seq or d.mission_seq in missions)
                and (not d.obstacles_crc or d.obstacles_crc in obstacles)
            ]
    if not any(ticks):
        raise InputError(f"{path}: no planner ticks to replan (the planners never reported)")
    params = json.loads(_static(planners, "params")[0])
    return Recording(
        path,
        names,
        setups,
        t_f,
        rows,
        pos.reshape(-1, n, 3).astype(float),
        vel.reshape(-1, n, 2),
        trk.astype(bool),
        missions,
        shapes,
        routes,
        obstacles,
        ticks,
        {"fleet_params": params, "mission_t": mission_t, "labels": labels},
    )


def _diags(path: Path, name: str, payloads: list[bytes]) -> list[PlannerDiag]:
    """The recorded PlannerDiags of one drone: each payload's type, version and size checked, the fields taken as
    the manager validated them when they arrived (PlannerDiag.decode per payload would take seconds per flight)."""
    head = (PlannerDiag.TYPE_ID, PlannerDiag.VERSION)
    size = PlannerDiag._STRUCT.size
    out = []
    for k, buf in enumerate(payloads):
        if len(buf) != size or tuple(buf[:2]) != head:
            raise InputError(
                f"{path.name}: planner/{name} row {k} is not a PlannerDiag v{PlannerDiag.VERSION} "
                f"({len(buf)} bytes, type {buf[0] if buf else None}, version {buf[1] if len(buf) > 1 else None})"
            )
        flat = PlannerDiag._STRUCT.unpack(buf)[2:]
        d = object.__new__(PlannerDiag)
        i = 0
        for field_name, n, _, _ in PlannerDiag._COUNTS:
            object.__setattr__(d, field_name, flat[i] if n == 1 else flat[i : i + n])
            i += n
        out.append(d)
    return out


# --- one tick ----------------------------------------------------------------------------------------------------
def swarm_at(rec: Recording, frame: int, me: int, yaw: float) -> SwarmState | None:
    """The SwarmState of mocap frame `frame` as the planner of drone `me` read it (its own yaw; None: not logged)."""
    row = rec.frame_row.get(int(frame))
    if row is None:
        return None
    n = len(rec.names)
    yaws = np.zeros(n)
    yaws[me] = yaw
    vel = np.zeros((n, 3))
    vel[:, :2] = rec.v[row]
    return SwarmState(int(frame), 0, 0, rec.ids, rec.p[row], rec.quats, yaws, vel, rec.tracking[row])


def _core(rec: Recording, setup: PlannerSetup, params: GRFParams | None = None) -> PlannerCore:
    return PlannerCore(params or setup.params, setup.k, setup.gains, setup.stale_ms)


def _prepare(core: PlannerCore, rec: Recording, d: PlannerDiag) -> tuple[SwarmState | None, MissionState | None]:
    """Put `core` in the state the recorded tick `d` started from; its swarm state and mission."""
    mission = rec.missions.get(d.mission_seq) if d.mission_seq else None
    if d.mission_seq and mission is None:
        raise InputError(
            f"{rec.path.name}: {rec.names[d.drone_id]} tick {d.seq} used MissionState {d.mission_seq}, "
            "which is not in the recording"
        )
    core.shapes = {}
    core.routes = {}
    if mission is not None:
        if d.have & 1 and mission.shape_id in rec.shapes:
            core.shapes = {mission.shape_id: rec.shapes[mission.shape_id]}
        if d.have & 2 and mission.route_id in rec.routes:
            core.routes = {mission.route_id: rec.routes[mission.route_id]}
    core.obstacles = _EMPTY
    if d.obstacles_crc:
        if d.obstacles_crc not in rec.obstacles:
            raise InputError(
                f"{rec.path.name}: {rec.names[d.drone_id]} tick {d.seq} used an ObstacleSet (crc32 "
                f"{d.obstacles_crc}) that is not in the recording"
            )
        core.obstacles = rec.obstacles[d.obstacles_crc]
    core.yaw_ref = None if math.isnan(d.yaw_ref) else d.yaw_ref
    swarm = swarm_at(rec, d.frame, d.drone_id, d.yaw) if d.frame else None
    if d.frame and swarm is None and not d.stale:
        raise InputError(
            f"{rec.path.name}: {rec.names[d.drone_id]} tick {d.seq} planned on mocap frame {d.frame}, "
            "which is not in the recording"
        )
    return swarm, mission


_EMPTY = Obstacles.empty()


def replan_tick(core: PlannerCore, rec: Recording, d: PlannerDiag, u_last: Array | None = None) -> Tick:
    """Re-decide recorded tick `d` with `core`'s parameters; u_last: the filter state (default: the recorded one)."""
    swarm, mission = _prepare(core, rec, d)
    core.u_last = np.array(d.u_last if u_last is None else u_last, dtype=float)
    return core.tick(d.drone_id, swarm, d.ages[0], mission, d.ages[1], d.link_delay_s)


# --- the check ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Verdict:
    """What --replan found: ticks replanned, identical, and the first that differs (None: all identical)."""

    ticks: int
    identical: int
    stale: int
    first_difference: str | None
    seconds: float


def _same(tick: Tick, d: PlannerDiag) -> str | None:
    """'' when the replanned tick decides as recorded, else what differs."""
    if tick.stale != d.stale:
        return f"stale {tick.stale} (recorded {d.stale})"
    if tuple(tick.rc) != tuple(d.rc):
        return f"rc {tuple(tick.rc)} (recorded {tuple(d.rc)})"
    if tick.result is not None and int(tick.result.choice[0]) != d.choice:
        return f"candidate {int(tick.result.choice[0])} (recorded {d.choice})"
    return None


def verify(rec: Recording, batch: bool = True) -> Verdict:
    """Replan every tick (recorded parameters and filter state); the first difference, in flight-time order.

    With `batch` the ticks that share a scene (a MissionState, shape and obstacle set: the drones' ticks between
    two mission updates) are planned in one plan() call, and a tick that does not match is planned again alone
    exactly as its planner did (M = 1), which is the verdict; without, every tick is planned alone.
    """
    import time

    t0 = time.perf_counter()
    first: tuple[int, str] | None = None
    same = stale = total = 0
    alone = _batched(rec) if batch else None
    for i, name in enumerate(rec.names):
        core = _core(rec, rec.setups[name])
        for k, (t_ns, d) in enumerate(rec.ticks[i]):
            total += 1
            stale += d.stale
            if alone is not None and (i, k) not in alone:
                same += 1
                continue
            why = _same(replan_tick(core, rec, d), d)
            if why is None:
                same += 1
            elif first is None or t_ns < first[0]:
                first = (t_ns, f"{name} tick {d.seq} (frame {d.frame}, t = {t_ns / 1e9:.3f} s): replanned {why}")
    return Verdict(total, same, stale, None if first is None else first[1], time.perf_counter() - t0)


def _batched(rec: Recording) -> set[tuple[int, int]]:
    """Plan the non-stale ticks in groups sharing a scene; the (drone, tick index) pairs that did not decide as
    recorded in their group (and every stale one): those to be planned alone."""
    from fleet.node.rc import rc_command
    from planner.plan import plan

    alone: set[tuple[int, int]] = set()
    groups: dict[tuple[Any, ...], list[tuple[Any, ...]]] = {}
    for i, name in enumerate(rec.names):
        setup = rec.setups[name]
        core = _core(rec, setup)
        for k, (_, d) in enumerate(rec.ticks[i]):
            swarm, mission = _prepare(core, rec, d)
            me, shape, route, stale = core.judge(d.drone_id, swarm, d.ages[0], mission, d.ages[1])
            if stale or d.stale:
                alone.add((i, k))
                continue
            assert swarm is not None and mission is not None and me is not None
            obs = planned_observation(
                swarm,
                me,
                mission,
                setup.k,
                np.asarray(d.u_last, dtype=float),
                setup.params.v_max,
                route,
                d.ages[0],
                d.link_delay_s,
            )
            yaw = float(swarm.yaw[me])
            key = (
                setup.params,
                setup.gains,
                setup.k,
                mission.seq,
                mission.shape_id if shape is not None else 0,
                d.obstacles_crc,
            )
            if key not in groups:
                groups[key] = [(mission, shape, core.obstacles)]
            groups[key].append(
                (i, k, d, obs, float(swarm.position[me, 2]), yaw, yaw if math.isnan(d.yaw_ref) else d.yaw_ref)
            )
    for (params, gains, *_), (head, *items) in groups.items():
        mission, shape, obstacles = head
        obs = _stack([it[3] for it in items])
        res = plan(obs, scene(mission, shape, obstacles), params)
        rc = rc_command(
            res.v_cmd,
            np.array([it[4] for it in items]),
            np.array([it[5] for it in items]),
            mission.height,
            np.array([it[6] for it in items]),
            gains,
        )
        for r, (i, k, d, *_rest) in enumerate(items):
            if tuple(int(x) for x in rc[r]) != tuple(d.rc) or int(res.choice[r]) != d.choice:
                alone.add((i, k))
    return alone


def _stack(observations: list[Any]) -> Any:
    """One Observation of M robots from M observations of one."""
    from planner.types import Observation

    names = ("p", "v", "u_last", "v_d", "goal", "nbr_p", "nbr_v", "nbr_u", "nbr_valid")
    return Observation(**{n: np.concatenate([getattr(o, n) for o in observations]) for n in names})


# --- what if -----------------------------------------------------------------------------------------------------
def what_if(rec: Recording, params_of: dict[str, GRFParams]) -> Divergence:
    """Replan every tick with other parameters; each planner's filter state u_last follows its own new decisions
    (reset where the recorded one was: a stale tick or a closed gate)."""
    t_all, dv_all, drc_all, vr_all, vn_all, d_all = [], [], [], [], [], []
    for i, name in enumerate(rec.names):
        core = _core(rec, rec.setups[name], params_of[name])
        u = None
        ts, dv, drc, vr, vn, ds = [], [], [], [], [], []
        for t_ns, d in rec.ticks[i]:
            tick = replan_tick(core, rec, d, u)
            u = core.u_last.copy() if d.enabled else np.zeros(2)
            v_new = np.zeros(2) if tick.result is None else tick.result.v_cmd[0]
            v_rec = np.asarray(d.v_cmd, dtype=float)
            ts.append(t_ns / 1e9)
            dv.append(float(np.hypot(*(v_new - v_rec))))
            drc.append(int(np.abs(np.subtract(tick.rc, d.rc)).max()))
            vr.append(v_rec)
            vn.append(np.asarray(v_new, float))
            ds.append(d)
        t_all.append(np.array(ts))
        dv_all.append(np.array(dv))
        drc_all.append(np.array(drc, dtype=np.int64))
        vr_all.append(np.array(vr).reshape(-1, 2))
        vn_all.append(np.array(vn).reshape(-1, 2))
        d_all.append(ds)
    return Divergence(rec.names, t_all, dv_all, drc_all, vr_all, vn_all, d_all)


def changed_params(rec: Recording, preset_name: str | None, items: list[str]) -> dict[str, GRFParams]:
    """Each planner's parameters for a what-if: its own preset (or `preset_name`), its recorded overrides, then
    `items` (NAME=VALUE; InputError naming an unknown parameter or preset)."""
    extra = parse_overrides(items)
    out = {}
    for name, s in rec.setups.items():
        base = preset(preset_name) if preset_name else preset(s.preset).with_overrides(parse_overrides(s.overrides))
        out[name] = base.with_overrides(extra)
    return out


# --- why -----------------------------------------------------------------------------------------------------------
def tick_at(rec: Recording, drone: str, t_s: float) -> tuple[int, PlannerDiag]:
    """Drone `drone`'s last tick at or before flight time t_s [s]; InputError when t_s is outside its ticks."""
    i = rec.drone(drone)
    ticks = rec.ticks[i]
    if not ticks:
        raise InputError(f"{rec.path.name}: {drone} has no planner ticks")
    t = np.array([a for a, _ in ticks]) / 1e9
    if not t[0] <= t_s <= t[-1] + 0.5:
        raise InputError(f"{rec.path.name}: --at {t_s:g} s is outside {drone}'s flight ({t[0]:.2f}..{t[-1]:.2f} s)")
    return ticks[int(np.searchsorted(t, t_s, side="right")) - 1]


def explain_tick(rec: Recording, d: PlannerDiag, params: GRFParams | None = None) -> dict[str, Any]:
    """A recorded tick's inputs, its recorded and replanned decision, and every candidate's terms and Q_i."""
    from planner.explain import explain

    name = rec.names[d.drone_id]
    setup = rec.setups[name]
    core = _core(rec, setup, params)
    tick = replan_tick(core, rec, d)
    out: dict[str, Any] = {
        "drone": name,
        "tick": d.seq,
        "frame": d.frame,
        "stale": d.stale,
        "enabled": d.enabled,
        "state_age_ms": d.ages[0],
        "mission_age_s": d.ages[1],
        "u_last": list(d.u_last),
        "yaw": d.yaw,
        "recorded": {
            "rc": list(d.rc),
            "choice": d.choice,
            "u_star": list(d.u_star),
            "v_cmd": list(d.v_cmd),
            "sweeps": d.sweeps,
            "q_peak": d.q_peak,
            "terms": dict(zip(PlannerDiag.TERMS, d.terms, strict=True)),
        },
        "replanned": {"rc": list(tick.rc), "stale": tick.stale},
    }
    swarm, mission = _prepare(core, rec, d)
    if mission is not None:
        out["mission"] = {
            "seq": mission.seq,
            "t_mission": mission.t_mission,
            "step": mission.phase_index,
            "kind": mission.kind,
            "shape_id": mission.shape_id,
            "centre": list(mission.centre),
            "heading": mission.heading,
            "v_d": list(mission.v_d),
            "route_id": mission.route_id,
        }
    if tick.stale or swarm is None or mission is None:
        return out
    result = tick.result
    assert result is not None and result.q_peak is not None  # a fresh tick with its inputs was planned (GRF)
    me = d.drone_id
    route = core.routes.get(mission.route_id)
    obs = planned_observation(
        swarm, me, mission, setup.k, np.asarray(d.u_last), core.params.v_max, route, d.ages[0], d.link_delay_s
    )
    scn = scene(mission, core.shapes.get(mission.shape_id), core.obstacles)
    ex = explain(obs, scn, core.params)
    p_all = swarm.position[:, :2]
    dist = np.hypot(*(p_all - p_all[me]).T)
    order = [int(j) for j in np.argsort(np.where(np.arange(len(dist)) == me, np.inf, dist))[: setup.k]]
    out["own"] = {
        "p": obs.p[0].tolist(),
        "z": float(swarm.position[me, 2]),
        "v": obs.v[0].tolist(),
        "v_d": obs.v_d[0].tolist(),
    }
    out["neighbours"] = [
        {
            "drone": rec.names[j],
            "p": p_all[j].tolist(),
            "v": obs.nbr_v[0, n].tolist(),
            "distance": float(dist[j]),
            "tracked": bool(swarm.tracking[j]),
        }
        for n, j in enumerate(order)
        if obs.nbr_valid[0, n]
    ]
    out["replanned"].update(
        choice=int(result.choice[0]),
        sweeps=int(result.sweeps[0]),
        v_cmd=result.v_cmd[0].tolist(),
        q_peak=float(result.q_peak[0]),
    )
    out["w_o"] = float(ex.w_o[0])
    out["candidates"] = [
        {"index": a, "u": ex.u[a].tolist(), **{n: float(ex.terms[n][a, 0]) for n in ex.terms}, "q": float(ex.q[a, 0])}
        for a in range(len(ex.u))
    ]
    return out
