"""What a what-if writes (`replay --replan --param … --out DIR`): DIR/comparison.rrd — every drone at each of its
ticks with its recorded velocity command (grey arrow) and the replanned one (orange arrow), ‖Δv‖ per drone in
m/s — DIR/divergence.png and DIR/what_if.json."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fleet.hub.recording import APP_ID, FLIGHT_TIME, close
from fleet.offline.divergence import Divergence
from fleet.offline.replan import Recording

RECORDED, REPLANNED = [150, 150, 150], [255, 140, 0]


def write_comparison(out: Path, rec: Recording, div: Divergence, summary: dict[str, Any], what: str) -> None:
    """The comparison recording, plot and JSON of one what-if (module docstring)."""
    out.mkdir(parents=True, exist_ok=True)
    bp = rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name=f"recorded (grey) and replanned (orange) v_cmd: {what}"),
            rrb.TimeSeriesView(origin="/divergence", name="‖Δv_cmd‖ [m/s]"),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )
    stream = rr.RecordingStream(APP_ID, recording_id=f"what-if-{rec.path.stem}")
    stream.save(str(out / "comparison.rrd"), default_blueprint=bp)
    stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for i, name in enumerate(rec.names):
        if not len(div.t[i]):
            continue
        rows = [rec.frame_row.get(d.frame) for d in div.ticks[i]]
        keep = np.array([r is not None for r in rows])
        if not keep.any():
            continue
        pos = rec.p[[r for r in rows if r is not None], i]
        t = np.asarray(div.t[i][keep] * 1e9, dtype="timedelta64[ns]")
        times = [rr.TimeColumn(FLIGHT_TIME, duration=t)]
        base = f"world/drones/{name}"
        stream.log(base, rr.Points3D.from_fields(radii=0.06, labels=[name]), static=True)
        stream.send_columns(base, indexes=times, columns=rr.Points3D.columns(positions=pos))
        for kind, v, colour in (
            ("recorded", div.v_rec[i][keep], RECORDED),
            ("replanned", div.v_new[i][keep], REPLANNED),
        ):
            vec = np.column_stack([v, np.zeros(len(v))])
            stream.log(f"{base}/{kind}", rr.Arrows3D.from_fields(colors=[colour]), static=True)
            stream.send_columns(f"{base}/{kind}", indexes=times, columns=rr.Arrows3D.columns(origins=pos, vectors=vec))
        stream.log(f"divergence/{name}", rr.SeriesLines(names=name), static=True)
        stream.send_columns(f"divergence/{name}", indexes=times, columns=rr.Scalars.columns(scalars=div.dv[i][keep]))
    close(stream)
    t_grid = [div.t[i] for i in range(len(rec.names)) if len(div.t[i])]
    if t_grid:
        t0 = min(float(t[0]) for t in t_grid)
        fig_series = {name: div.dv[i] for i, name in enumerate(rec.names) if len(div.t[i])}
        _plot(out / "divergence.png", div, fig_series, t0, what)
    (out / "what_if.json").write_text(json.dumps({"what": what, "source": str(rec.path), **summary}, indent=2) + "\n")


def _plot(path: Path, div: Divergence, series: dict[str, np.ndarray], t0: float, what: str) -> None:
    """‖Δv_cmd‖ per drone over flight time (each drone on its own tick times)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.6), dpi=110)
    for i, (name, dv) in enumerate(series.items()):
        ax.plot(div.t[div.names.index(name)], dv, lw=0.8, label=name, color=plt.get_cmap("tab10")(i % 10))
    ax.set_xlabel("flight time [s]")
    ax.set_ylabel("‖Δv_cmd‖ [m/s]")
    ax.set_title(f"what if {what}: replanned − recorded velocity command")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
