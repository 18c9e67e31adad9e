"""`tello-fleet replay FILE.rrd [--report DIR]`: open the viewer on a flight recording, or with --report recompute
the flight's metrics and plots from the recording alone (headless): DIR/summary.json and PNG plots."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("replay", help="view a flight recording or recompute its report", description=__doc__)
    p.add_argument("file", metavar="FILE.rrd", help="a flight-<time>.rrd written by fly or dryrun")
    p.add_argument("--report", metavar="DIR", default=None, help="write summary.json and plots to DIR (no viewer)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from fleet.flight_report import write_report
    from fleet.replay import load_flight, open_viewer

    if args.report is None:
        return open_viewer(Path(args.file))
    data = load_flight(Path(args.file))
    summary = write_report(Path(args.report), data, data.extra["r_cover"], {"source": str(args.file)})
    print(f"replay: {summary['drones']} drones, {summary['duration_s']:.0f} s, {summary['frames_logged']} frames, "
          f"collisions {summary['collisions']} → {args.report}/summary.json")
    return 0
