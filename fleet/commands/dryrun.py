"""`tello-fleet dryrun [--drones N] [--mission lab|LETTERS] [--hold S] [--out DIR]`: the whole fleet on loopback.

Simulated Tellos and the fake mocap (`tello-fleet sim-tellos`), this process as the fleet manager and one
planner process per drone fly the mission: `lab` is the lab's default (from a 0.5 m line: S, Y, S, U, 25 s
each), LETTERS (e.g. `S` or `SYSU`) forms those letters, holding each --hold seconds. Ends with
DIR/summary.json, DIR/flight-<time>.rrd (checked with `rerun rrd verify`) and plots; exit code 0 when the
flight landed without a collision, 1 otherwise. Ctrl-C lands every drone (twice: emergency).
"""

from __future__ import annotations

import argparse

from fleet.commands._options import positive_float, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dryrun", help="fly the mission with simulated drones (all processes, loopback)", description=__doc__)
    p.add_argument("--drones", type=positive_int, default=10, help="number of drones (default 10)")
    p.add_argument("--mission", default="lab", help="'lab' (S, Y, S, U) or the letters to form (default lab)")
    p.add_argument("--hold", type=positive_float, default=25.0, help="seconds each letter is held (LETTERS only)")
    p.add_argument("--out", default="dryrun", help="output directory (default ./dryrun)")
    p.add_argument("--viewer", action="store_true", help="also stream to a spawned rerun viewer")
    p.add_argument("--kernel", choices=("numba", "numpy"), default="numba",
                   help="the planners' implementation: compiled (default) or the numpy reference")
    p.add_argument("--fault", action="append", default=[], metavar="NAME:KEY=VALUE[,…]", help="a fault of the simulated world in simulator seconds (sim-tellos --fault), e.g. "
                   "tello2:silent_after=20, tello3:drift_vx=0.8,drift_after=12, tello1:untracked_after=12,untracked_for=3, "
                   "mocap:pause_after=12,pause_for=4, tello4:battery=18")
    p.add_argument("--sim-param", action="append", default=[], metavar="NAME=VALUE", help="a sim-tellos --param")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from fleet.dryrun import DryRunFaults, dry_run, mission_of

    logging.basicConfig(level=logging.WARNING, format="dryrun: %(levelname)s %(name)s: %(message)s")
    import djitellopy  # noqa: F401 - it sets its logger to INFO on import

    logging.getLogger("djitellopy").setLevel(logging.WARNING)
    if args.drones > 250:
        from planner.errors import InputError

        raise InputError(f"--drones must be at most 250, got {args.drones}")
    mission = None if args.mission == "lab" else mission_of(args.mission, args.drones, args.hold)
    faults = DryRunFaults(sim=tuple(args.fault), sim_params=tuple(args.sim_param))
    summary = dry_run(args.drones, Path(args.out), mission=mission, faults=faults, viewer=args.viewer,
                      kernel=args.kernel)
    shapes = ", ".join(f"{s['label']} {s['entering_rate_max']:.2f}" for s in summary.get("shapes", []))
    print(f"dryrun: {summary.get('drones')} drones, {summary.get('duration_s', 0):.0f} s, "
          f"collisions {summary.get('collisions')}, d_min {summary.get('d_min')}, entering {shapes}, "
          f"rrd verified {summary.get('rrd_verified')} → {args.out}/summary.json")
    return 0 if summary.get("exit_code") == 0 and summary.get("collisions") == 0 else 1
