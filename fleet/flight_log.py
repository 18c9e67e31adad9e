"""Live flight logging: buffer what the manager sees and send it to rerun in column batches about once a second.

Rows are appended from any thread (the swarm subscriber, planner diagnostics, the tick loop) under one lock;
`flush` (the tick loop, ≈ 1 Hz) sends the new rows with `send_columns` through fleet.recording and the live
metrics (order, d_min, entering and coverage rate) of the new frames at METRICS_HZ. Entities:
world/drones (+ /velocity), world/region, world/geofence, mission/region (shape_id, x, y, heading),
mission/phase, mission/shapes/<id>, modes/<drone>, commands/<drone>/{rc,v_cmd,compute_us}, metrics/*, events.
Flight time is nanoseconds since the manager's t0 (monotonic clock).
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path

import numpy as np
import numpy.typing as npt

from fleet import recording
from fleet.flight_report import FlightData, frame_table
from fleet.messages import PlannerDiag, SwarmState
from fleet.modes import Mode
from planner.shapes import Shape

log = logging.getLogger(__name__)

METRICS_HZ = 10.0
LEVELS = {logging.DEBUG: "INFO", logging.INFO: "INFO", logging.WARNING: "WARN", logging.ERROR: "ERROR",
          logging.CRITICAL: "CRITICAL"}


class FlightLog:
    """Buffers of one flight and their rerun recording at `path`; `data()` is the FlightData so far."""

    def __init__(self, path: Path, names: tuple[str, ...], t0_ns: int, recording_id: str, *, r_cover: float,
                 viewer: bool = False) -> None:
        self.path, self.names, self.t0_ns, self.r_cover = Path(path), names, t0_ns, r_cover
        self._rec = recording.open_flight(self.path, recording_id, viewer)
        recording.log_static_values(self._rec, "fleet", names=list(names), r_cover=float(r_cover))
        self._lock = threading.Lock()
        n = len(names)
        self._t: list[int] = []
        self._p: list[npt.NDArray[np.float32]] = []
        self._v: list[npt.NDArray[np.float32]] = []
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
            self._p.append(np.asarray(state.position, dtype=np.float32))
            self._v.append(np.nan_to_num(np.asarray(state.velocity, dtype=np.float32)))
            self._tracked.append(np.array(state.tracking, dtype=bool))
            self._publish_ns[state.frame] = state.publish_ns

    def on_diag(self, diag: PlannerDiag, recv_ns: int) -> None:
        """A planner's diagnostics (its command) received at recv_ns."""
        if 0 <= diag.drone_id < len(self.names):
            with self._lock:
                self._cmd[diag.drone_id].append((recv_ns - self.t0_ns, diag))
                sent = self._publish_ns.get(diag.frame)
                if diag.enabled and not diag.stale and sent is not None:
                    self.latency_ms.append((diag.stamp_ns - sent) / 1e6)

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

    @property
    def frames_logged(self) -> int:
        with self._lock:
            return len(self._t)

    # --- output ------------------------------------------------------------------------------------------------
    def flush(self) -> None:
        """Send every row not sent yet (column batches) and the live metrics of the new frames."""
        with self._lock:
            s = self._sent
            t, p, v = self._t[s["frames"]:], self._p[s["frames"]:], self._v[s["frames"]:]
            mt, ph, rg = self._mission_t[s["mission"]:], self._phase[s["mission"]:], self._region[s["mission"]:]
            modes, events = self._modes[s["modes"]:], self._events[s["events"]:]
            cmds = [c[:] for c in self._cmd]
            for c in self._cmd:
                c.clear()
            s.update(frames=len(self._t), mission=len(self._mission_t), modes=len(self._modes), events=len(self._events))
        rec = self._rec
        if t:
            recording.send_frames(rec, t, np.stack(p), np.stack(v), self.names)
        if mt:
            recording.send_series(rec, "mission/region", mt, np.array(rg), ("shape_id", "x", "y", "heading"))
            recording.send_series(rec, "mission/phase", mt, np.array(ph, dtype=float), ("phase",))
        for t_ns, i, code in modes:
            recording.send_series(rec, f"modes/{self.names[i]}", [t_ns], [float(code)])
        for t_ns, level, text in events:
            recording.log_text(rec, t_ns, level, text)
        for i, rows in enumerate(cmds):
            if rows:
                ts = [r[0] for r in rows]
                base = f"commands/{self.names[i]}"
                recording.send_series(rec, f"{base}/rc", ts, [r[1].rc for r in rows])
                recording.send_series(rec, f"{base}/v_cmd", ts, [r[1].v_cmd for r in rows])
                recording.send_series(rec, f"{base}/compute_us", ts, [r[1].compute_us for r in rows])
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
            phase, region, shapes = np.array(self._phase, dtype=np.int64), np.array(self._region).reshape(-1, 4), dict(self._shapes)
        part = FlightData(self.names, t[keep], p[keep], v[keep], np.ones((len(keep), len(self.names)), bool),
                          mission_t, phase, region, shapes)
        table = frame_table(part, self.r_cover)
        for name in ("order", "d_min", "entering_rate", "coverage_rate"):
            recording.send_series(self._rec, f"metrics/{name}", t[keep], table[name], (name,) if not self._sent.get(name) else ())
            self._sent[name] = 1

    def data(self) -> FlightData:
        """Everything buffered so far as FlightData (what a replay of the recording reads back)."""
        with self._lock:
            n = len(self.names)
            return FlightData(
                self.names, np.array(self._t, dtype=np.int64),
                np.stack(self._p) if self._p else np.zeros((0, n, 3), np.float32),
                np.stack(self._v) if self._v else np.zeros((0, n, 3), np.float32),
                np.stack(self._tracked) if self._tracked else np.zeros((0, n), bool),
                np.array(self._mission_t, dtype=np.int64), np.array(self._phase, dtype=np.int64),
                np.array(self._region).reshape(-1, 4), dict(self._shapes), list(self._modes), list(self._events),
                {"labels": dict(self._labels), "r_cover": self.r_cover},
            )

    def close(self) -> None:
        """Flush the last rows and close the recording (writes the .rrd footer)."""
        try:
            self.flush()
        finally:
            recording.close(self._rec)
