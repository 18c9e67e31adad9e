"""Live flight logging: buffer what the manager sees and send it to rerun in column batches about once a second.

Rows are appended from any thread (the swarm subscriber, planner diagnostics, the tick loop) under one lock;
`flush` (the tick loop, ≈ 1 Hz) sends the new rows with `send_columns` through fleet.hub.recording and the live
metrics (order, d_min, entering and coverage rate) of the new frames at METRICS_HZ. Entities:
world/drones (+ /velocity; labels carry the modes), world/region, world/geofence, mission/region (shape_id, x, y,
heading), mission/phase, mission/shapes/<id>, modes/<drone> (mode names), commands/<drone>/{sticks,velocity,
plan_ms}, metrics/*, events (pre-flight, failsafes, mission steps) and events/modes (every mode change).

The planners' input log (fleet.offline.replan reads it): inputs/frames (frame number, planar velocity [m/s] as float64
and tracking of every drone per frame; positions are world/drones' exactly, mocap positions being float32),
inputs/mission (every MissionState published, wire bytes), inputs/shapes/<id>, inputs/routes/<id>,
inputs/obstacles/<crc32> (each definition once, wire bytes), inputs/planners (each planner's arguments and
parameters, once) and planner/<drone> (every PlannerDiag v2 received, wire bytes).
Flight time is nanoseconds since the manager's t0 (monotonic clock).
"""

from __future__ import annotations

import json
import logging
import threading
import zlib
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleet.hub import recording
from fleet.hub.flight_report import FlightData, frame_table
from fleet.wire.messages import (
    MissionState,
    ObstacleSet,
    PlannerDiag,
    RouteDef,
    ShapeDef,
    SwarmState,
)
from fleet.wire.modes import Mode
from planner import metrics
from planner.shapes import Shape

log = logging.getLogger(__name__)

METRICS_HZ = 10.0
LEVELS = {
    logging.DEBUG: "INFO",
    logging.INFO: "INFO",
    logging.WARNING: "WARN",
    logging.ERROR: "ERROR",
    logging.CRITICAL: "CRITICAL",
}


class FlightLog:
    """Buffers of one flight and their rerun recording at `path`; `data()` is the FlightData so far."""

    def __init__(
        self, path: Path, names: tuple[str, ...], t0_ns: int, recording_id: str, *, r_cover: float, viewer: bool = False
    ) -> None:
        self.path, self.names, self.t0_ns, self.r_cover = Path(path), names, t0_ns, r_cover
        self._rec = recording.open_flight(self.path, recording_id, viewer, names)
        metrics.load_coverage_kernel()  # now, not in the first flush mid-flight
        recording.log_static_values(self._rec, "fleet", names=list(names), r_cover=float(r_cover))
        if not viewer:  # first in the file: a recording cut short by a crash is still a flight's (with a viewer
            recording.flush(self._rec)  # stream, a flush waits for it, 5 s when none comes; the batcher's tick does)
        self._lock = threading.Lock()
        n = len(names)
        self._t: list[int] = []
        self._p: list[npt.NDArray[np.float32]] = []
        self._v: list[npt.NDArray[np.float32]] = []
        self._frame: list[int] = []
        self._v64: list[npt.NDArray[np.float64]] = []  # planar velocity as the planners got it
        self.inexact_positions = 0  # frames whose positions are not float32 values (replanning needs them exact)
        self._inputs: list[tuple[int, bytes]] = []  # MissionState payloads (flight time, bytes)
        self._defs: set[str] = set()  # inputs/... entities of definitions already logged
        self._mode_now = ["—"] * n
        self._step = -2
        self._tracked: list[npt.NDArray[np.bool_]] = []
        self._mission_t: list[int] = []
        self._phase: list[int] = []
        self._region: list[tuple[float, float, float, float]] = []
        self._shapes: dict[int, Shape] = {}
        self._labels: dict[str, str] = {}
        self._modes: list[tuple[int, int, int]] = []
        self._events: list[tuple[int, str, str]] = []
        self._cmd: list[list[tuple[int, PlannerDiag]]] = [[] for _ in range(n)]
        self._sent = dict(frames=0, mission=0, modes=0, events=0)
        self._publish_ns: dict[int, int] = {}  # mocap frame -> its SwarmState's publish stamp [ns]
        self.latency_ms: list[float] = []  # SwarmState published -> the planner's rc of a plan on it (diag stamp)
        self._next_metric_ns = 0

    # --- appenders (any thread) --------------------------------------------------------------------------------
    def on_swarm(self, state: SwarmState, recv_ns: int) -> None:
        """One SwarmState received at recv_ns [ns, monotonic]: poses, velocities and tracking of every drone."""
        with self._lock:
            self._t.append(recv_ns - self.t0_ns)
            p, v = np.asarray(state.position), np.asarray(state.velocity)
            p32, v32 = p.astype(np.float32), v.astype(np.float32)
            v32[np.isnan(v32)] = 0.0  # not started: drawn as no arrow (the planners' copy below keeps the NaN)
            self._p.append(p32)
            self._v.append(v32)
            self._tracked.append(np.array(state.tracking, dtype=bool))
            self._frame.append(state.frame)
            self._v64.append(np.array(v[:, :2], dtype=np.float64))
            if not ((p32 == p) | np.isnan(p)).all():
                self.inexact_positions += 1
            self._publish_ns[state.frame] = state.publish_ns

    def on_diag(self, diag: PlannerDiag, recv_ns: int) -> None:
        """A planner's diagnostics (its command) received at recv_ns."""
        if 0 <= diag.drone_id < len(self.names):
            with self._lock:
                self._cmd[diag.drone_id].append((recv_ns - self.t0_ns, diag))
                sent = self._publish_ns.get(diag.frame)
                if diag.enabled and not diag.stale and sent is not None:
                    self.latency_ms.append((diag.stamp_ns - sent) / 1e6)

    def published(self, now_ns: int, msg: MissionState | ShapeDef | RouteDef | ObstacleSet, payload: bytes) -> None:
        """A planner input the manager published: every MissionState (and an event at each new mission step), each
        ShapeDef / RouteDef / ObstacleSet once."""
        if isinstance(msg, MissionState):
            with self._lock:
                self._inputs.append((now_ns - self.t0_ns, payload))
                if msg.phase_index != self._step:
                    self._step = msg.phase_index
                    if msg.phase_index >= 0:
                        label = self._labels.get(str(msg.shape_id), "")
                        what = f"{msg.kind} {label}".strip() if msg.shape_id else msg.kind
                        self._events.append((now_ns - self.t0_ns, "INFO", f"mission step {msg.phase_index}: {what}"))
            return
        entity = (
            f"inputs/shapes/{msg.shape_id}"
            if isinstance(msg, ShapeDef)
            else f"inputs/routes/{msg.route_id}"
            if isinstance(msg, RouteDef)
            else f"inputs/obstacles/{zlib.crc32(payload)}"
        )
        with self._lock:
            if entity in self._defs:
                return
            self._defs.add(entity)
        recording.log_payload(self._rec, entity, payload)
        if isinstance(msg, ObstacleSet):
            recording.log_obstacle_lines(self._rec, _outlines(msg), now_ns - self.t0_ns)

    def planners(self, args: dict[str, list[str]], params: dict[str, object]) -> None:
        """Each planner's command-line arguments (after --drone/--hub) and the fleet's GRF parameters, once."""
        recording.log_static_values(
            self._rec, "inputs/planners", args=json.dumps(args), params=json.dumps(params), names=list(self.names)
        )

    def mission(self, now_ns: int, phase: int, shape_id: int, centre: tuple[float, float], heading: float) -> None:
        """The mission row at now_ns: step index, region (shape_id 0: none) centre [m] and heading [rad]."""
        with self._lock:
            self._mission_t.append(now_ns - self.t0_ns)
            self._phase.append(phase)
            self._region.append((float(shape_id), float(centre[0]), float(centre[1]), float(heading)))

    def shape(self, shape_id: int, shape: Shape, label: str) -> None:
        """A region shape (logged once, static)."""
        with self._lock:
            if shape_id in self._shapes:
                return
            self._shapes[shape_id] = shape
            self._labels[str(shape_id)] = label
            recording.log_shape(self._rec, shape_id, shape.mask, shape.cell_size, label)

    def mode(self, now_ns: int, drone: int, mode: Mode) -> None:
        with self._lock:
            self._modes.append((now_ns - self.t0_ns, drone, int(mode)))

    def event(self, now_ns: int, level: int, text: str) -> None:
        """A failsafe or mission event (logging level) as a text line."""
        with self._lock:
            self._events.append((now_ns - self.t0_ns, LEVELS.get(level, "INFO"), text))

    def region_cells(self, now_ns: int, cells: npt.NDArray[np.float64], z: float) -> None:
        with self._lock:
            recording.log_region_cells(self._rec, now_ns - self.t0_ns, cells, z)

    def geofence(self, lo: tuple[float, ...], hi: tuple[float, ...]) -> None:
        recording.log_geofence(self._rec, lo, hi)
        recording.send_blueprint(self._rec, self.names, lo, hi)

    @property
    def frames_logged(self) -> int:
        with self._lock:
            return len(self._t)

    # --- output ------------------------------------------------------------------------------------------------
    def flush(self) -> None:
        """Send every row not sent yet (column batches) and the live metrics of the new frames."""
        with self._lock:
            s = self._sent
            t, p, v = self._t[s["frames"] :], self._p[s["frames"] :], self._v[s["frames"] :]
            frames, v64, tracked = self._frame[s["frames"] :], self._v64[s["frames"] :], self._tracked[s["frames"] :]
            inputs = self._inputs[:]
            self._inputs.clear()
            mt, ph, rg = self._mission_t[s["mission"] :], self._phase[s["mission"] :], self._region[s["mission"] :]
            modes, events = self._modes[s["modes"] :], self._events[s["events"] :]
            cmds = [c[:] for c in self._cmd]
            for c in self._cmd:
                c.clear()
            s.update(
                frames=len(self._t), mission=len(self._mission_t), modes=len(self._modes), events=len(self._events)
            )
        rec = self._rec
        if t:
            recording.send_frames(rec, t, np.stack(p), np.stack(v), self.names)
            recording.send_values(
                rec,
                "inputs/frames",
                t,
                frame=np.array(frames, dtype=np.int64),
                velocity=np.stack(v64).reshape(len(t), -1),
                tracking=np.stack(tracked).astype(np.uint8),
            )
        if inputs:
            recording.send_payloads(rec, "inputs/mission", [r[0] for r in inputs], [r[1] for r in inputs])
        if mt:
            recording.send_series(rec, "mission/region", mt, np.array(rg), ("shape_id", "x", "y", "heading"))
            recording.send_series(rec, "mission/phase", mt, np.array(ph, dtype=float), ("phase",))
        for t_ns, i, code in modes:
            name, old, new = self.names[i], self._mode_now[i], Mode(code).name
            self._mode_now[i] = new
            recording.log_text(rec, t_ns, "INFO", new, f"modes/{name}")
            recording.log_text(rec, t_ns, "INFO", f"{name}: {old} → {new}", "events/modes")
        if modes:
            recording.log_labels(
                rec, modes[-1][0], [f"{n} {m}" for n, m in zip(self.names, self._mode_now, strict=True)]
            )
        for t_ns, level, text in events:
            recording.log_text(rec, t_ns, level, text)
        for i, rows in enumerate(cmds):
            if rows:
                ts = [r[0] for r in rows]
                recording.send_commands(
                    rec,
                    self.names[i],
                    ts,
                    np.array([r[1].rc for r in rows], dtype=float),
                    np.array([r[1].v_cmd for r in rows]),
                    np.array([r[1].compute_us for r in rows]) / 1e3,
                    first=not self._sent.get(f"cmd{i}"),
                )
                self._sent[f"cmd{i}"] = 1
                recording.send_payloads(rec, f"planner/{self.names[i]}", ts, [r[1].encode() for r in rows])
        if t:
            self._send_metrics(np.array(t, dtype=np.int64), np.stack(p), np.stack(v))

    def _send_metrics(self, t: npt.NDArray[np.int64], p: npt.NDArray[np.float32], v: npt.NDArray[np.float32]) -> None:
        step_ns = int(1e9 / METRICS_HZ)
        keep = []
        for k, t_ns in enumerate(t):
            if t_ns >= self._next_metric_ns:
                keep.append(k)
                self._next_metric_ns = int(t_ns) + step_ns
        if not keep:
            return
        with self._lock:
            mission_t = np.array(self._mission_t, dtype=np.int64)
            phase, region, shapes = (
                np.array(self._phase, dtype=np.int64),
                np.array(self._region).reshape(-1, 4),
                dict(self._shapes),
            )
        part = FlightData(
            self.names,
            t[keep],
            p[keep],
            v[keep],
            np.ones((len(keep), len(self.names)), bool),
            mission_t,
            phase,
            region,
            shapes,
        )
        table = frame_table(part, self.r_cover)
        for name in ("order", "d_min", "entering_rate", "coverage_rate"):
            recording.send_series(
                self._rec, f"metrics/{name}", t[keep], table[name], (name,) if not self._sent.get(name) else ()
            )
            self._sent[name] = 1

    def data(self) -> FlightData:
        """Everything buffered so far as FlightData (what a replay of the recording reads back)."""
        with self._lock:
            n = len(self.names)
            return FlightData(
                self.names,
                np.array(self._t, dtype=np.int64),
                np.stack(self._p) if self._p else np.zeros((0, n, 3), np.float32),
                np.stack(self._v) if self._v else np.zeros((0, n, 3), np.float32),
                np.stack(self._tracked) if self._tracked else np.zeros((0, n), bool),
                np.array(self._mission_t, dtype=np.int64),
                np.array(self._phase, dtype=np.int64),
                np.array(self._region).reshape(-1, 4),
                dict(self._shapes),
                list(self._modes),
                list(self._events),
                {"labels": dict(self._labels), "r_cover": self.r_cover},
            )

    def close(self) -> None:
        """Flush the last rows and close the recording (writes the .rrd footer)."""
        try:
            self.flush()
            recording.log_static_values(self._rec, "inputs/status", inexact_positions=self.inexact_positions)
        finally:
            recording.close(self._rec)


def _outlines(obstacles: ObstacleSet, height: float = 2.0) -> list[npt.NDArray[np.float64]]:
    """An ObstacleSet's circles and polylines as 3-D line strips at z = 0 and z = height."""
    strips = []
    theta = np.linspace(0.0, 2 * np.pi, 33)
    rings = [np.column_stack([x + r * np.cos(theta), y + r * np.sin(theta)]) for x, y, r in obstacles.circles]
    lines = [np.vstack([v, v[:1]]) if c else v for v, c in zip(obstacles.polylines, obstacles.closed, strict=True)]
    for verts in rings + lines:
        strips += [np.column_stack([verts, np.full(len(verts), z)]) for z in (0.0, height)]
    return strips
