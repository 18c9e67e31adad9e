"""`tello-fleet fly CONFIG [--out DIR] [--viewer]`: fly the lab's mission with the real drones.

This process is the fleet manager: the zenoh hub, the mocap → drone-state stream, the djitellopy link to
every drone, one planner process per drone, the pre-flight table (the flight starts only if every check
passes), take-off, the mission, the failsafes and the landing. It records DIR/flight-<time>.rrd (--viewer
also streams it to a spawned rerun viewer). Ctrl-C or SIGTERM lands every drone; a second Ctrl-C cuts the
motors. Exit code 0 when flown and landed, 3 when the pre-flight failed, 4 when a drone is not confirmed landed
(the last line names each), 130 when interrupted.
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="fly the lab mission (fleet manager)", description=__doc__)
    p.add_argument("config", metavar="CONFIG", help="the lab config (TOML, see `tello-fleet init`)")
    p.add_argument("--out", default=".", help="directory of the flight recording (default .)")
    p.add_argument("--viewer", action="store_true", help="also stream to a spawned rerun viewer")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    import djitellopy  # noqa: F401 - it sets its logger to INFO on import

    from fleet.hub.config import load
    from fleet.hub.console import watch
    from fleet.hub.manager import Manager, ManagerOptions

    logging.basicConfig(level=logging.INFO, format="fly: %(levelname)s %(message)s")
    logging.getLogger("djitellopy").setLevel(logging.WARNING)
    cfg = load(args.config)
    manager = Manager(cfg, ManagerOptions(Path(args.out), viewer=args.viewer))
    with watch(manager):
        result = manager.run()
    from fleet.hub.landing import summary_line

    left = summary_line(result.not_landed)
    print(f"fly: exit {result.code}, recording {result.rrd}" + (f"; {left}" if left else ""))
    return result.code
