"""Replanning a flight recording offline (`tello-fleet replay FILE --replan`): time to read the planner input log
and re-decide every tick, and what the input log adds to the recording's size. Prints one JSON object.

    python bench/bench_replan.py [FILE.rrd]    (without FILE: flies the 110 s, 10-drone lab mission as a dry run
                                                first)
The dry run is given lenient failsafe timeouts so that a loaded machine still flies the whole mission: the
bench measures replanning, not the flight. total_s is wall time (one process); cpu_s its CPU time, which is
what a loaded machine does not inflate.
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

LENIENT = {"link_timeout_s": 10.0, "planner_timeout_s": 5.0, "pose_stale_s": 1.0, "mocap_stale_s": 1.0}


def input_log_share(path: Path) -> dict[str, float]:
    """Sizes [MB] of the recording and of the same recording without the planner input log (/inputs, /planner)."""
    from rerun.chunk import RrdReader

    with tempfile.TemporaryDirectory() as tmp:
        view = Path(tmp) / "view.rrd"
        stream = RrdReader(str(path)).store().stream().drop(content=["/inputs/**", "/planner/**"])
        stream.write_rrd(str(view), application_id="tello_fleet", recording_id="bench")
        base = view.stat().st_size
    total = path.stat().st_size
    return {"rrd_mb": total / 1e6, "without_input_log_mb": base / 1e6, "size_ratio": total / base}


def main() -> None:
    from fleet.offline import replan

    if len(sys.argv) > 1:
        path, flight = Path(sys.argv[1]), {}
    else:
        from fleet.commands.dryrun.world import spawned_dry_run

        s: dict = {}
        for attempt in range(3):  # a loaded machine can lose a simulated take-off reply: fly again
            out = Path(tempfile.mkdtemp(prefix="bench-replan-"))
            try:
                s = spawned_dry_run(10, out, failsafe=LENIENT)
            except Exception as exc:  # noqa: BLE001 - e.g. a drone that did not answer 'command' in time
                print(f"bench_replan: dry run {attempt + 1} failed: {exc}", file=sys.stderr)
                continue
            if all("PLANNER" in modes for modes in s.get("modes", {}).values()):
                break
        if "rrd" not in s:
            raise SystemExit("bench_replan: no dry run got as far as a recording in 3 attempts")
        path = out / s["rrd"]
        flight = {
            "attempts": attempt + 1,
            "flew_under_planner": all("PLANNER" in m for m in s["modes"].values()),
            "drones": s.get("drones"),
            "duration_s": s.get("duration_s"),
            "mission_s": s.get("mission_s"),
            "shapes": [x["label"] for x in s.get("shapes", [])],
            "collisions": s.get("collisions"),
        }
    t0, c0 = time.perf_counter(), time.process_time()
    rec = replan.load_inputs(path)
    t_load = time.perf_counter() - t0
    verdict = replan.verify(rec)
    cpu = time.process_time() - c0
    result = {
        "bench": "replan",
        "file": str(path),
        **flight,
        "drones_recorded": len(rec.names),
        "ticks": verdict.ticks,
        "identical": verdict.identical,
        "stale": verdict.stale,
        "gate_open": sum(d.enabled for ticks in rec.ticks for _, d in ticks),
        "identical_pct": 100 * verdict.identical / max(verdict.ticks, 1),
        "first_difference": verdict.first_difference,
        "load_s": t_load,
        "replan_s": verdict.seconds,
        "total_s": t_load + verdict.seconds,
        "cpu_s": cpu,
        "target_s": 30.0,
        **input_log_share(path),
    }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
