"""`tello-fleet fly CONFIG [--out DIR] [--viewer]`: fly the lab's mission with the real drones.

This process is the fleet manager: the zenoh hub, the mocap → drone-state stream, the djitellopy link to
every drone, one planner process per drone, the pre-flight table (the flight starts only if every check
passes), take-off, the mission, the failsafes and the landing. It records DIR/flight-<time>.rrd (--viewer
also streams it to a spawned rerun viewer) and writes DIR/summary.json: the flight's numbers (collisions, d_min,
each letter's rates, every drone's modes and the failsafe events), its outcome, exit code and aborts (who ended
which drone's flight early, and why). Ctrl-C or SIGTERM lands every drone; a second Ctrl-C cuts the motors.

Exit codes (the last line names the outcome, and each drone not confirmed landed):
"""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    from fleet.hub.outcome import exit_code_table

    p = sub.add_parser(
        "fly",
        help="fly the lab mission (fleet manager)",
        description=__doc__ + exit_code_table(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("config", metavar="CONFIG", help="the lab config (TOML, see `tello-fleet init`)")
    p.add_argument("--out", default=".", help="directory of the flight recording and summary.json (default .)")
    p.add_argument("--viewer", action="store_true", help="also stream to a spawned rerun viewer")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import dataclasses
    import logging
    from pathlib import Path

    import djitellopy  # noqa: F401 - it sets its logger to INFO on import

    from fleet.hub.config import load
    from fleet.hub.console import watch
    from fleet.hub.flight_report import write_report
    from fleet.hub.manager import Manager, ManagerOptions
    from fleet.hub.outcome import report_line

    logging.basicConfig(level=logging.INFO, format="fly: %(levelname)s %(message)s")
    logging.getLogger("djitellopy").setLevel(logging.WARNING)
    cfg = load(args.config)
    manager = Manager(cfg, ManagerOptions(Path(args.out), viewer=args.viewer))
    with watch(manager):
        result = manager.run()
    from fleet.hub.landing import summary_line

    extra = {
        **result.outcome_fields(),
        "rrd": result.rrd.name,
        "preflight": [dataclasses.asdict(r) for r in result.preflight],
        **result.counts,
        "resources": result.resources,
        "link": result.link,
        "events": result.events,
    }
    write_report(Path(args.out), result.data, cfg.planner.params.r_a, extra, plots=False)
    left = summary_line(result.not_landed)
    line = report_line(result.outcome.label, result.code, result.aborts, result.refusal)
    print(f"fly: recording {result.rrd}, {line}")
    if left:
        print(f"fly: {left}")
    return result.code
