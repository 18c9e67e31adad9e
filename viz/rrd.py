"""Rerun recordings of batch runs (sim_backend.outputs) and what every recording needs: closing a stream,
reading a file back column by column, and the rerun CLI (`rrd verify`). Flights build on it in fleet.hub.recording.

Time series are sent as whole columns (`send_columns`), static things (obstacles, styling) once.
"""

from __future__ import annotations

import logging
import os
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from planner.obstacles import Obstacles

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]
APP_ID = "tello_fleet"
T = TypeVar("T")


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="world"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/metrics", name="metrics"), rrb.TextLogView(origin="/events", name="events")
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def open_recording(path: Path, recording_id: str) -> rr.RecordingStream:
    """A recording stream saving to `path` (never spawns a viewer), with the blueprint and Z-up world."""
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    rec.save(str(path), default_blueprint=blueprint())
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def log_obstacles(rec: rr.RecordingStream, obstacles: Obstacles, height: float = 1.0) -> None:
    """Circles as vertical cylinders' outlines and polygons/walls as line strips at z = 0 and z = height."""
    strips = []
    theta = np.linspace(0.0, 2 * np.pi, 33)
    for (x, y), r in zip(obstacles.centres, obstacles.radii, strict=True):
        ring = np.column_stack([x + r * np.cos(theta), y + r * np.sin(theta)])
        strips += [np.column_stack([ring, np.full(len(ring), z)]) for z in (0.0, height)]
    n_c = len(obstacles.radii)
    for j in range(len(obstacles.closed)):
        segs = obstacles.segments[obstacles.owner == n_c + j]
        verts = np.vstack([segs[:, 0], segs[-1:, 1]])
        strips += [np.column_stack([verts, np.full(len(verts), z)]) for z in (0.0, height)]
    if strips:
        rec.log("world/obstacles", rr.LineStrips3D(strips, colors=[90, 90, 90]), static=True)


def send_swarm(rec: rr.RecordingStream, t: Array, p: Array, v: Array, z: float = 0.0, radius: float = 0.1) -> None:
    """Robot positions and velocity arrows over time as two column batches: p, v (T, N, 2 or 3)."""
    steps, n = p.shape[:2]
    pos = p if p.shape[-1] == 3 else np.concatenate([p, np.full((steps, n, 1), z)], axis=-1)
    vel = v if v.shape[-1] == 3 else np.concatenate([v, np.zeros((steps, n, 1))], axis=-1)
    times = [rr.TimeColumn("sim_time", duration=t)]
    labels = [f"r{i}" for i in range(n)]
    rec.log("world/robots", rr.Points3D.from_fields(radii=radius, labels=labels), static=True)
    rec.send_columns(
        "world/robots", indexes=times, columns=rr.Points3D.columns(positions=pos.reshape(-1, 3)).partition([n] * steps)
    )
    rec.send_columns(
        "world/robots/velocity",
        indexes=times,
        columns=rr.Arrows3D.columns(origins=pos.reshape(-1, 3), vectors=vel.reshape(-1, 3)).partition([n] * steps),
    )


def log_region(rec: rr.RecordingStream, t: float, cells: Array, label: str, z: float = 0.0) -> None:
    """The shape's cells (n, 2) at time t (subsampled to at most 4000 points for the viewer)."""
    step = max(1, len(cells) // 4000)
    pts = cells[::step]
    rec.set_time("sim_time", duration=t)
    rec.log(
        "world/region", rr.Points3D(np.column_stack([pts, np.full(len(pts), z)]), radii=0.01, colors=[160, 80, 200])
    )
    rec.log("events", rr.TextLog(f"shape {label}", level=rr.TextLogLevel.INFO))


def send_metrics(rec: rr.RecordingStream, t: Array, columns: Mapping[str, Array]) -> None:
    """Each metric column (T,) as its own scalar series under /metrics."""
    times = [rr.TimeColumn("sim_time", duration=t)]
    for name, values in columns.items():
        data = np.asarray(values, dtype=float)
        rec.log(f"metrics/{name}", rr.SeriesLines(names=name), static=True)
        rec.send_columns(f"metrics/{name}", indexes=times, columns=rr.Scalars.columns(scalars=data))


def log_events(rec: rr.RecordingStream, events: Sequence[tuple[float, str, str]]) -> None:
    """(t, level, text) events as a text log; level is one of 'INFO', 'WARN', 'ERROR'."""
    for t, level, text in events:
        rec.set_time("sim_time", duration=t)
        rec.log("events", rr.TextLog(text, level=getattr(rr.TextLogLevel, level)))


def flush(rec: rr.RecordingStream, timeout_s: float = 5.0) -> None:
    """Write what was logged so far to the sinks now (rerun's batcher would hold it up to its next tick); a viewer
    stream that cannot take it within timeout_s is logged and its data dropped, the file gets it all the same."""
    try:
        rec.flush(timeout_sec=timeout_s)
    except RuntimeError as exc:
        log.warning("rerun: a sink could not be flushed, its data is dropped (the file is kept): %s", exc)


def close(rec: rr.RecordingStream) -> None:
    """Flush and close every sink; a viewer stream that cannot deliver (the viewer closed or never started, e.g.
    `--viewer` without a display) is logged and dropped, and the file sink still gets its end."""
    try:
        flush(rec, timeout_s=10.0)
    finally:
        rec.disconnect()


def read_chunks(path: Path, convert: Callable[[Any], T]) -> tuple[dict[str, list[T]], bool]:
    """Every chunk of a recording, each `convert`ed (e.g. to an Arrow record batch), grouped by entity path; and
    whether the file was cut short.

    A file cut short (the process that wrote it was killed, the disk filled up) ends in part of a message, and
    rerun's reader refuses all of it: then `rerun rrd merge` rewrites the whole messages before the cut into a
    temporary file, which is read instead (logged as a warning). Its entities may end at different times."""
    try:
        return _chunks(path, convert), False
    except RuntimeError as exc:
        with tempfile.TemporaryDirectory(prefix="tello-fleet-rrd-") as tmp:
            whole = Path(tmp) / "whole.rrd"
            if not rewrite_whole(path, whole):
                raise exc from None
            out = _chunks(whole, convert)
        log.warning("%s is cut short (%s): read the whole messages before the cut", path, exc)
        return out, True


def rewrite_whole(path: Path, whole: Path) -> bool:
    """`rerun rrd merge PATH -o WHOLE`: the whole messages of a file cut short, in a new file; whether it worked."""
    cmd = [rerun_cli(), "rrd", "merge", str(path), "-o", str(whole)]
    merged = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    return merged.returncode == 0 and whole.is_file()


def _chunks(path: Path, convert: Callable[[Any], T]) -> dict[str, list[T]]:
    from rerun.chunk import RrdReader

    with warnings.catch_warnings():  # a file without its footer (cut between two messages) reads all the same
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        chunks = RrdReader(str(path)).store().stream().to_chunks()
    out: dict[str, list[T]] = {}
    for chunk in chunks:
        out.setdefault(str(chunk.entity_path), []).append(convert(chunk))
    return out


def read_entities(path: Path) -> dict[str, list[dict[str, list]]]:
    """Every chunk of a recording as python lists per column, grouped by entity path (e.g. '/world/drones')."""
    return read_chunks(path, _columns)[0]


def _columns(chunk: Any) -> dict[str, list]:
    batch = chunk.to_record_batch()
    cols = {}
    for name in batch.schema.names:
        col = batch.column(name)
        if str(col.type).startswith(("duration", "timestamp")):
            col = col.cast("int64")
        cols[name] = col.to_pylist()
    return cols


def rerun_cli() -> str:
    """The native rerun binary (not the Python wrapper, which does not pass signals on)."""
    import rerun_cli

    return os.path.join(os.path.dirname(rerun_cli.__file__), "rerun")


def verify_rrd(path: Path) -> tuple[bool, str]:
    """`rerun rrd verify FILE`: (passed, its output)."""
    res = subprocess.run([rerun_cli(), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    return res.returncode == 0, (res.stdout + res.stderr).strip()


def send_values(rec: rr.RecordingStream, entity: str, indexes: list[rr.TimeColumn], **columns: npt.ArrayLike) -> None:
    """Untyped columns (each (T,) or (T, ...), any numeric dtype) at the rows of `indexes` as one batch: data for
    programs (input logs), in no view."""
    cols = []
    for name, values in columns.items():
        a = np.asarray(values)
        cols += any_rows(name, a.reshape(-1), [int(np.prod(a.shape[1:]))] * len(a))
    if cols:
        rec.send_columns(entity, indexes=indexes, columns=cols)


def any_rows(name: str, flat: npt.ArrayLike, lengths: Sequence[int]) -> list[rr.ComponentColumn]:
    """An untyped column whose rows are consecutive runs of `flat` of the given lengths.

    Built as one Arrow list array: rerun's own partition of a numpy column wraps every element in a Python list
    (0.5 ms for 900 bytes, in the manager's frame thread's way).
    """
    offsets = np.zeros(len(lengths) + 1, dtype=np.int32)
    np.cumsum(lengths, out=offsets[1:])
    rows = pa.ListArray.from_arrays(pa.array(offsets), pa.array(np.asarray(flat)))
    return list(rr.AnyValues.columns(drop_untyped_nones=True, **{name: rows}))


def log_obstacle_arrays(rec: rr.RecordingStream, entity: str, obstacles: Obstacles) -> None:
    """An Obstacles' arrays, static, exactly (read back with obstacles_from_values)."""
    rec.log(
        entity,
        rr.AnyValues(
            centres=obstacles.centres.reshape(-1),
            radii=obstacles.radii,
            segments=obstacles.segments.reshape(-1),
            owner=obstacles.owner,
            closed=obstacles.closed.astype(np.uint8),
            count=len(obstacles.segments),
        ),
        static=True,
    )


def obstacles_from_values(values: Mapping[str, Sequence]) -> Obstacles:
    """The Obstacles logged by log_obstacle_arrays (values: column -> its row's list; empty ones are not stored)."""

    def get(name: str, dtype: npt.DTypeLike) -> np.ndarray:
        return np.asarray(values.get(name) or [], dtype)

    return Obstacles(
        get("centres", float).reshape(-1, 2),
        get("radii", float),
        get("segments", float).reshape(-1, 2, 2),
        get("owner", np.int64),
        get("closed", bool),
    )
