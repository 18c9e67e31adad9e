"""Flight recordings (written by fleet.hub.flight_log, read back by fleet.offline.replay and fleet.offline.replan):
the view a lab reads — arena in 3-D and top-down, geofence lines, drones labelled with their modes, commands in
panels by unit per drone, the flight's events — and the planners' complete input log (entities under /inputs and
/planner, in no view). Generic rerun helpers (closing, reading back, `rrd verify`) live in viz.rrd.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
import rerun.blueprint as rrb

from viz import rrd
from viz.rrd import APP_ID, close, flush, read_entities, rerun_cli, verify_rrd  # noqa: F401 - the flight API re-exports them

Array = npt.NDArray[np.float64]
FLIGHT_TIME = "flight_time"  # timeline of flights: seconds since the manager started [duration]
STICKS = ("roll a", "pitch b", "throttle c", "yaw d")  # rc a b c d (the Tello SDK's order)
VELOCITY = ("vx", "vy")
# one unit per series entity under /commands/<drone>/ and /metrics/ (the views never mix them)
UNITS = {
    "sticks": "rc units (±100)",
    "velocity": "m/s",
    "plan_ms": "ms",
    "order": "1",
    "entering_rate": "1",
    "coverage_rate": "1",
    "d_min": "m",
}
RATES = ("order", "entering_rate", "coverage_rate")


def flight_blueprint(
    names: Sequence[str] = (), lo: Sequence[float] = (-1, -1, 0), hi: Sequence[float] = (5, 5, 2.5)
) -> rrb.Blueprint:
    """3-D arena over a top-down one | rates, distances, one drone's commands (a tab per drone), events."""
    lo3 = np.array([c if np.isfinite(c) else 0.0 for c in lo], dtype=float)
    hi3 = np.asarray(hi, dtype=float)
    centre, span = (lo3 + hi3) / 2, float(max(hi3[0] - lo3[0], hi3[1] - lo3[1], 1.0))
    low_angle = rrb.EyeControls3D(
        position=(float(lo3[0]) - 0.6 * span, float(centre[1]) - 0.9 * span, 0.8 * span),
        look_target=tuple(map(float, centre)),
        eye_up=(0.0, 0.0, 1.0),
    )
    from_above = rrb.EyeControls3D(
        position=(float(centre[0]), float(centre[1]), 1.6 * span),
        look_target=(float(centre[0]), float(centre[1]), 0.0),
        eye_up=(1.0, 0.0, 0.0),
    )
    drones = [
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"/commands/{n}/sticks", name=f"{n} sticks [rc]"),
            rrb.TimeSeriesView(origin=f"/commands/{n}/velocity", name=f"{n} velocity command [m/s]"),
            rrb.TimeSeriesView(origin=f"/commands/{n}/plan_ms", name=f"{n} plan time [ms]"),
            name=n,
        )
        for n in names
    ]
    right: list[rrb.Container | rrb.View] = [
        rrb.TimeSeriesView(origin="/metrics", contents=[f"/metrics/{m}" for m in RATES], name="rates [0..1]"),
        rrb.TimeSeriesView(origin="/metrics", contents=["/metrics/d_min"], name="nearest distance [m]"),
        *([rrb.Tabs(*drones, name="commands")] if drones else []),
        rrb.TextLogView(origin="/events", name="events"),
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(origin="/world", name="arena", eye_controls=low_angle),
                rrb.Spatial3DView(origin="/world", name="arena from above", eye_controls=from_above),
                row_shares=[1, 1],
            ),
            rrb.Vertical(*right, row_shares=[1, 1, 3, 2][: len(right)] if drones else [1, 1, 2]),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


def open_flight(path, recording_id: str, viewer: bool = False, names: Sequence[str] = ()) -> rr.RecordingStream:
    """A flight recording saving to `path` with the flight blueprint.

    `viewer` also spawns a viewer and streams to it.
    """
    rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
    if viewer:
        rr.spawn(connect=False, recording=rec)
        rec.set_sinks(rr.FileSink(str(path)), rr.GrpcSink(), default_blueprint=flight_blueprint(names))
    else:
        rec.save(str(path), default_blueprint=flight_blueprint(names))
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    return rec


def _times(t_ns: npt.ArrayLike) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(FLIGHT_TIME, duration=np.asarray(t_ns, dtype="timedelta64[ns]"))]


def _at(rec: rr.RecordingStream, t_ns: int) -> None:
    rec.set_time(FLIGHT_TIME, duration=np.timedelta64(int(t_ns), "ns"))


def send_frames(rec: rr.RecordingStream, t_ns: npt.ArrayLike, p: Array, v: Array, labels: Sequence[str]) -> None:
    """Drone positions p and velocity arrows v (F, N, 3) at flight times t_ns (F,) [ns], two column batches."""
    f, n = p.shape[:2]
    if f == 0:
        return
    rec.log("world/drones", rr.Points3D.from_fields(radii=0.08), static=True)
    flat_p = p.reshape(-1, 3)
    rec.send_columns(
        "world/drones", indexes=_times(t_ns), columns=rr.Points3D.columns(positions=flat_p).partition([n] * f)
    )
    rec.send_columns(
        "world/drones/velocity",
        indexes=_times(t_ns),
        columns=rr.Arrows3D.columns(origins=flat_p, vectors=v.reshape(-1, 3)).partition([n] * f),
    )


def log_labels(rec: rr.RecordingStream, t_ns: int, labels: Sequence[str]) -> None:
    """The drones' labels ('tello3 PLANNER') from flight time t_ns on."""
    _at(rec, t_ns)
    rec.log("world/drones", rr.Points3D.from_fields(labels=list(labels)))


def send_series(
    rec: rr.RecordingStream, entity: str, t_ns: npt.ArrayLike, values: npt.ArrayLike, names: Sequence[str] = ()
) -> None:
    """Scalar rows (T,) or (T, K) at flight times t_ns (T,) [ns] as one column batch.

    `names` label the K series once.
    """
    data = np.asarray(values, dtype=float)
    if len(data) == 0:
        return
    if names:
        rec.log(entity, rr.SeriesLines(names=list(names)), static=True)
    rec.send_columns(entity, indexes=_times(t_ns), columns=rr.Scalars.columns(scalars=data))


def send_values(rec: rr.RecordingStream, entity: str, t_ns: npt.ArrayLike, **columns: npt.ArrayLike) -> None:
    """Untyped columns (each (T,) or (T, K)) at flight times t_ns as one batch (the planners' input log)."""
    if len(np.asarray(t_ns)):
        rrd.send_values(rec, entity, _times(t_ns), **columns)


def send_payloads(rec: rr.RecordingStream, entity: str, t_ns: Sequence[int], payloads: Sequence[bytes]) -> None:
    """Wire messages (fleet.wire.messages bytes) at flight times, one row each, as one batch."""
    if payloads:
        flat = np.frombuffer(b"".join(payloads), dtype=np.uint8)
        rec.send_columns(
            entity, indexes=_times(t_ns), columns=rrd.any_rows("payload", flat, [len(p) for p in payloads])
        )


def log_payload(rec: rr.RecordingStream, entity: str, payload: bytes) -> None:
    """One wire message, static (a ShapeDef, RouteDef or ObstacleSet is logged once under its own entity)."""
    rec.log(entity, rr.AnyValues(payload=np.frombuffer(payload, dtype=np.uint8)), static=True)


def log_text(rec: rr.RecordingStream, t_ns: int, level: str, text: str, entity: str = "events") -> None:
    """One text line at flight time t_ns [ns]; level 'INFO', 'WARN', 'ERROR' or 'CRITICAL'."""
    _at(rec, t_ns)
    rec.log(entity, rr.TextLog(text, level=getattr(rr.TextLogLevel, level)))


def log_region_cells(rec: rr.RecordingStream, t_ns: int, cells: Array, z: float) -> None:
    """The region's world cells (n, 2) at flight time t_ns [ns] (at most 4000 points shown)."""
    pts = cells[:: max(1, len(cells) // 4000)]
    _at(rec, t_ns)
    rec.log(
        "world/region", rr.Points3D(np.column_stack([pts, np.full(len(pts), z)]), radii=0.015, colors=[160, 80, 200])
    )


def log_shape(
    rec: rr.RecordingStream, shape_id: int, mask: npt.NDArray[np.bool_], cell_size: float, label: str
) -> None:
    """A region shape, static, under mission/shapes/<id>: packed mask bits, H, W, cell size [m], label."""
    h, w = mask.shape
    rec.log(
        f"mission/shapes/{shape_id}",
        rr.AnyValues(mask=np.packbits(mask, axis=None), height=h, width=w, cell_size=float(cell_size), label=label),
        static=True,
    )


def log_static_values(rec: rr.RecordingStream, entity: str, **values: Any) -> None:
    """Static AnyValues (names, counters, settings) under `entity`."""
    rec.log(entity, rr.AnyValues(**values), static=True)


def box_edges(lo: Sequence[float], hi: Sequence[float]) -> list[Array]:
    """The 12 edges of the box lo..hi as line strips (an infinite floor is drawn at z = 0)."""
    lo3 = np.array([c if np.isfinite(c) else 0.0 for c in lo], dtype=float)
    hi3 = np.asarray(hi, dtype=float)

    def corner(i: int, j: int, k: int) -> np.ndarray:
        return np.array([(lo3, hi3)[i][0], (lo3, hi3)[j][1], (lo3, hi3)[k][2]])

    bottom = [corner(0, 0, 0), corner(1, 0, 0), corner(1, 1, 0), corner(0, 1, 0), corner(0, 0, 0)]
    top = [c + np.array([0.0, 0.0, hi3[2] - lo3[2]]) for c in bottom]
    posts = [np.array([b, t]) for b, t in zip(bottom[:4], top[:4], strict=True)]
    return [np.array(bottom), np.array(top), *posts]


def log_geofence(rec: rr.RecordingStream, lo: Sequence[float], hi: Sequence[float]) -> None:
    """The geofence box lo..hi [m] as its edges (lines, no fill)."""
    rec.log("world/geofence", rr.LineStrips3D(box_edges(lo, hi), colors=[200, 60, 60], radii=0.008), static=True)


def send_blueprint(rec: rr.RecordingStream, names: Sequence[str], lo: Sequence[float], hi: Sequence[float]) -> None:
    """The flight blueprint framed on the geofence, as the recording's default."""
    rec.send_blueprint(flight_blueprint(names, lo, hi), make_active=True, make_default=True)


def log_obstacle_lines(rec: rr.RecordingStream, strips: Sequence[Array], t_ns: int) -> None:
    """Obstacle outlines (line strips, 3-D) from flight time t_ns on."""
    _at(rec, t_ns)
    rec.log("world/obstacles", rr.LineStrips3D(list(strips), colors=[90, 90, 90]))


def send_commands(
    rec: rr.RecordingStream, drone: str, t_ns: npt.ArrayLike, rc: Array, v_cmd: Array, plan_ms: Array, first: bool
) -> None:
    """One drone's commands in three unit panels: sticks by name, velocity command [m/s], plan time [ms]."""
    base = f"commands/{drone}"
    send_series(rec, f"{base}/sticks", t_ns, rc, STICKS if first else ())
    send_series(rec, f"{base}/velocity", t_ns, v_cmd, VELOCITY if first else ())
    send_series(rec, f"{base}/plan_ms", t_ns, plan_ms, ("plan time",) if first else ())


def mapping_text(values: Mapping[str, object]) -> str:
    """'a=1, b=2' of a mapping (events and reports)."""
    return ", ".join(f"{k}={v}" for k, v in values.items())
