"""Replay a flight recording: open it in the viewer, or rebuild its FlightData from the .rrd alone and report.

`load_flight(path)` reads what fleet.hub.flight_log wrote (drone poses and velocities per frame, mission region
rows and shapes, modes, events) with rerun's RrdReader, so `fleet.hub.flight_report` recomputes the metrics and
plots of the live summary from the file.
"""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

import numpy as np

from fleet.hub.flight_report import FlightData
from fleet.wire.modes import Mode
from planner.errors import InputError
from planner.shapes import Shape


def _rows(entities: dict[str, list[dict[str, list]]], path: str, column: str) -> tuple[np.ndarray, list[Any]]:
    """(times [ns], values) of one component column of an entity, sorted by time."""
    t: list[int] = []
    v: list[Any] = []
    for chunk in entities.get(path, []):
        if "flight_time" in chunk and column in chunk:
            t += chunk["flight_time"]
            v += chunk[column]
    order = np.argsort(np.array(t, dtype=np.int64), kind="stable")
    return np.array(t, dtype=np.int64)[order], [v[i] for i in order]


def load_flight(path: Path) -> FlightData:
    """The FlightData of a flight-<time>.rrd; InputError naming the file if it is not a flight recording."""
    from fleet.hub import recording

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such recording")
    try:
        ent = recording.read_entities(path)
    except Exception as exc:  # noqa: BLE001 - rerun raises several kinds for a bad file
        raise InputError(f"{path}: cannot read it as a rerun recording ({exc})") from None
    fleet = ent.get("/fleet")
    if not fleet or "names" not in fleet[0]:
        raise InputError(
            f"{path}: not a flight recording (no /fleet names; was it written by tello-fleet fly or dryrun?)"
        )
    names = tuple(fleet[0]["names"][0])
    r_cover = float(fleet[0]["r_cover"][0][0]) if "r_cover" in fleet[0] else math.nan
    n = len(names)
    t_ns, pos = _rows(ent, "/world/drones", "Points3D:positions")
    _, vel = _rows(ent, "/world/drones/velocity", "Arrows3D:vectors")
    p = np.array(pos, dtype=np.float32).reshape(-1, n, 3)
    v = np.array(vel, dtype=np.float32).reshape(-1, n, 3) if vel else np.zeros_like(p)
    if len(v) < len(p):  # a recording cut short between a batch's positions and its velocities
        t_ns, p = t_ns[: len(v)], p[: len(v)]
    m_ns, region = _rows(ent, "/mission/region", "Scalars:scalars")
    _, phase = _rows(ent, "/mission/phase", "Scalars:scalars")
    shapes, labels = {}, {}
    for key, chunks in ent.items():
        if key.startswith("/mission/shapes/"):
            c = chunks[0]
            h, w = c["height"][0][0], c["width"][0][0]
            mask = np.unpackbits(np.array(c["mask"][0], dtype=np.uint8), count=h * w).reshape(h, w).astype(bool)
            shape_id = int(key.rsplit("/", 1)[-1])
            shapes[shape_id] = Shape(mask, c["cell_size"][0][0])
            labels[str(shape_id)] = c["label"][0][0] if "label" in c else str(shape_id)
    modes = []
    for i, name in enumerate(names):
        mt, texts = _rows(ent, f"/modes/{name}", "TextLog:text")
        modes += [(int(a), i, int(Mode[c[0]])) for a, c in zip(mt, texts, strict=True) if c[0] in Mode.__members__]
        if not len(mt):  # recordings before modes were named: the mode's code as a scalar
            mt, codes = _rows(ent, f"/modes/{name}", "Scalars:scalars")
            modes += [(int(a), i, int(c[0])) for a, c in zip(mt, codes, strict=True)]
    modes.sort()
    events = []
    for chunk in ent.get("/events", []):
        for k, text in enumerate(chunk.get("TextLog:text", [])):
            t = chunk["flight_time"][k] if "flight_time" in chunk else 0
            events.append((int(t), str(chunk["TextLog:level"][k][0]), str(text[0])))
    events.sort(key=lambda e: e[0])
    return FlightData(
        names,
        t_ns,
        p,
        v,
        np.ones(p.shape[:2], bool),
        m_ns,
        np.array([int(x[0]) for x in phase], dtype=np.int64),
        np.array(region, dtype=float).reshape(-1, 4),
        shapes,
        modes,
        events,
        {"labels": labels, "r_cover": r_cover},
    )


VIEWER_PORT = 9876  # the native viewer's gRPC port (rerun's default)


def _port_busy(port: int) -> bool:
    """Something already listens on TCP `port` (the viewer binds every interface)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("0.0.0.0", port))
        except OSError:
            return True
    return False


def _check_file(path: Path) -> None:
    if not Path(path).is_file():
        raise InputError(f"{path}: no such recording")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic not in (b"RRF2", b"RRF1", b"RRIS"):
        raise InputError(f"{path}: not a rerun recording (it starts with {magic!r}, not RRF2)")


def open_viewer(path: Path) -> int:
    """Open the rerun viewer on a recording (blocks until it closes). No display, a busy viewer port or a viewer
    that fails: InputError, one line naming it and pointing at --report and --web."""
    import os

    _check_file(path)
    hint = "use --report DIR for the numbers and plots, or --web to view it in a browser"
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError(f"no display to open the viewer on (neither DISPLAY nor WAYLAND_DISPLAY is set): {hint}")
    if _port_busy(VIEWER_PORT):
        raise InputError(f"port {VIEWER_PORT} is busy (another rerun viewer is running?): close it, or {hint}")
    from fleet.hub.recording import rerun_cli

    print(f"replay: opening {path} in the rerun viewer", flush=True)
    res = subprocess.run(
        [rerun_cli(), "--port", str(VIEWER_PORT), str(path)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    if res.returncode != 0:
        last = next((ln for ln in reversed(res.stderr.splitlines()) if ln.strip()), "no message")
        raise InputError(f"the rerun viewer exited with {res.returncode} ({last.strip()[:160]}): {hint}")
    return 0


def serve_web(path: Path, port: int = 9090, data_port: int = 0, bind: str = "127.0.0.1") -> int:
    """Serve the recording to browsers (fleet.offline.web_view) at `bind`: the viewer on HTTP `port`, its data on
    gRPC `data_port` (0: any free port); blocks until SIGTERM, SIGHUP or Ctrl-C, and leaves nothing running."""
    from fleet.offline import web_view

    _check_file(path)
    return web_view.serve(path, web_view.choose(bind, port, data_port))
