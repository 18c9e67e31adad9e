"""Benchmark: the whole fleet in a dry run (10 drones, 10 planners, one letter by default) on this machine.

Prints JSON: state_to_rc_ms (p50, p99) — from the manager publishing a mocap frame's SwarmState to the planner's
rc of a plan on that frame (its diagnostics stamp; the planner ticks at 20 Hz on the newest state, so this
includes the wait for the tick) — manager CPU [% of a core] and RSS [MB], each planner's CPU, and the flight's
collisions and frame counts. Usage: python3 bench/bench_fleet_latency.py [--drones N] [--hold S]
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--hold", type=float, default=20.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    from fleet.dryrun import dry_run, mission_of

    with tempfile.TemporaryDirectory() as tmp:
        s = dry_run(args.drones, Path(tmp), mission=mission_of("S", args.drones, args.hold))
    res = s.get("resources", {})
    planners = [v for v in res.get("planner_cpu_pct", {}).values() if v is not None]
    print(json.dumps({
        "bench": "fleet_latency", "drones": args.drones, "duration_s": round(s.get("duration_s", 0.0), 1),
        "state_to_rc_ms": res.get("state_to_rc_ms"), "targets_ms": {"p50": 3.0, "p99": 10.0},
        "manager_cpu_pct": round(res.get("manager_cpu_pct", float("nan")), 1),
        "manager_rss_mb": round(res.get("manager_rss_mb", float("nan")), 1),
        "planner_cpu_pct_mean": round(sum(planners) / len(planners), 1) if planners else None,
        "planner_cpu_pct_max": round(max(planners), 1) if planners else None,
        "collisions": s.get("collisions"), "mocap_frames_missed": s.get("mocap_frames_missed"),
        "states_published": s.get("states_published"), "states_logged": s.get("states_logged"),
    }))


if __name__ == "__main__":
    main()
