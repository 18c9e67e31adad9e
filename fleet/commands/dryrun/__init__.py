"""`tello-fleet dryrun [--drones N] [--mission lab|LETTERS] [--hold S] [--out DIR]`: the whole fleet on loopback.

Simulated Tellos and the fake mocap (`tello-fleet sim-tellos`), this process as the fleet manager and one
planner process per drone fly the mission: `lab` is the lab's default (from a 0.5 m line: S, Y, S, U, 25 s
each), LETTERS (e.g. `S` or `SYSU`) forms those letters, holding each --hold seconds. Ends with
DIR/summary.json, DIR/flight-<time>.rrd (checked with `rerun rrd verify`) and plots. Ctrl-C lands every drone
(twice: emergency). Faults: --fault (the simulated world's, in simulator seconds), --kill-planner /
--stop-planner (in mission seconds).

The exit code (also summary.json's exit_code, with its outcome and aborts: who ended which drone's flight early
and why):
"""

from __future__ import annotations

import argparse
import math

from fleet.commands._options import positive_float, positive_int


def register(sub: argparse._SubParsersAction) -> None:
    from fleet.hub.outcome import exit_code_table

    p = sub.add_parser(
        "dryrun",
        help="fly the mission with simulated drones (all processes, loopback)",
        description=__doc__ + exit_code_table(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        metavar="LAB.toml",
        help="fly this lab config as the lab will (its drones, start positions, mission, obstacles, calibration, "
        "planner), only its addresses replaced by the simulator's; refused as `fly` refuses it",
    )
    p.add_argument("--drones", type=positive_int, default=10, help="number of drones (default 10)")
    p.add_argument("--mission", default="lab", help="'lab' (S, Y, S, U) or the letters to form (default lab)")
    p.add_argument("--hold", type=positive_float, default=25.0, help="seconds each letter is held (LETTERS only)")
    p.add_argument("--out", default="dryrun", help="output directory (default ./dryrun)")
    p.add_argument("--viewer", action="store_true", help="also stream to a spawned rerun viewer")
    p.add_argument(
        "--kernel",
        choices=("numba", "numpy"),
        default="numba",
        help="the planners' implementation: compiled (default) or the numpy reference",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="NAME:KEY=VALUE[,…]",
        help="a fault of the simulated world in simulator seconds (sim-tellos --fault), e.g. "
        "tello2:silent_after=20, tello3:drift_vx=0.8,drift_after=12, tello1:untracked_after=12,untracked_for=3, "
        "mocap:pause_after=12,pause_for=4, tello4:battery=18",
    )
    p.add_argument(
        "--link",
        action="append",
        default=[],
        metavar="[NAME:][up:|down:]SPEC",
        help="the simulated radio: typical (40 ± 20 ms, 3 %% loss), bad (80 ± 40 ms, 10 %%) or "
        "delay=MS,jitter=MS,loss=P[,burst=N] (sim-tellos --link)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated radio and loss faults")
    p.add_argument(
        "--sim-param",
        action="append",
        default=[],
        metavar="[DRONE:]NAME=VALUE",
        help="a sim-tellos --param: how the simulated drones fly, e.g. tau_xy=0.8, tello3:delay_xy=0.3",
    )
    p.add_argument(
        "--mocap-replay",
        metavar="FILE",
        help="read the mocap from this NatNet capture (pcap/pcapng, "
        "e.g. from mocap-record) replayed by fake-mocap --replay, not from the simulator",
    )
    p.add_argument(
        "--kill-planner",
        action="append",
        default=[],
        type=_planner_fault,
        metavar="NAME=SECONDS",
        help="SIGKILL drone NAME's planner at mission time SECONDS (0: take-off done), e.g. tello2=5",
    )
    p.add_argument(
        "--stop-planner",
        action="append",
        default=[],
        type=_planner_fault,
        metavar="NAME=SECONDS",
        help="SIGSTOP (hang) drone NAME's planner at mission time SECONDS",
    )
    p.set_defaults(run=run)


def _planner_fault(text: str) -> tuple[str, float]:
    name, sep, seconds = text.partition("=")
    try:
        t = float(seconds)
    except ValueError:
        t = math.nan
    if not sep or not name or not (math.isfinite(t) and t >= 0):
        raise argparse.ArgumentTypeError(f"expected NAME=SECONDS (mission time ≥ 0), got {text!r}")
    return name, t


STARTUP_S = 15.0  # connect, start the planners, pre-flight, take off; refined by the console after take-off


def summary_line(summary: dict, out: str) -> str:
    """The dry run's result for people: figures rounded (summary.json keeps them in full)."""
    shapes = " ".join(f"{s['label']} {s['entering_rate_max']:.2f}" for s in summary.get("shapes", []))
    d_min = summary.get("d_min")
    d_min_text = f"{d_min:.3f} m" if isinstance(d_min, (int, float)) else "—"
    return (
        f"dryrun: {summary.get('drones')} drones, {summary.get('duration_s', 0):.0f} s, "
        f"collisions {summary.get('collisions')}, d_min {d_min_text}, entering {shapes or '—'}, "
        f"rrd verified {summary.get('rrd_verified')} → {out}/summary.json"
    )


def outcome_line(summary: dict) -> str:
    """The outcome, exit code and aborts of summary.json in one line (fleet.hub.outcome.report_line)."""
    from fleet.hub.outcome import Abort, report_line

    aborts = [Abort(**a) for a in summary.get("aborts") or []]
    return report_line(
        str(summary.get("outcome")), int(summary.get("exit_code", -1)), aborts, summary.get("refusal", "")
    )


def run(args: argparse.Namespace) -> int:
    import logging
    from pathlib import Path

    from fleet.commands.dryrun.world import DryRunFaults, dry_run, mission_of
    from fleet.hub.console import watch
    from planner.errors import InputError

    logging.basicConfig(level=logging.WARNING, format="dryrun: %(levelname)s %(name)s: %(message)s")
    import djitellopy  # noqa: F401 - it sets its logger to INFO on import

    logging.getLogger("djitellopy").setLevel(logging.WARNING)
    if args.drones > 250:
        raise InputError(f"--drones must be at most 250, got {args.drones}")
    lab = None
    if args.config is not None:
        from fleet.hub.config import load

        lab = load(args.config)  # as `fly` loads it: a bad config is one line naming the key, exit 2
        if args.mission != "lab":
            raise InputError("--mission: the lab config's mission flies with --config; give one or the other")
    mission = None if args.mission == "lab" else mission_of(args.mission, args.drones, args.hold)
    names = list(lab.names) if lab is not None else [f"tello{k}" for k in range(1, args.drones + 1)]
    for name, _ in args.kill_planner + args.stop_planner:
        if name not in names:
            raise InputError(f"--kill-planner/--stop-planner: no drone {name!r}; drones: {', '.join(names)}")
    from fleet.commands.sim_tellos import links_of, tello_params
    from fleet.hub.landing import summary_line as not_landed_line

    links_of(args.link, names)  # a bad --link fails here, named
    tello_params(args.sim_param, names, "--sim-param")  # and a bad --sim-param
    faults = DryRunFaults(
        sim=tuple(args.fault),
        sim_params=tuple(args.sim_param),
        link=tuple(args.link),
        seed=args.seed,
        planner_kill=dict(args.kill_planner),
        planner_stop=dict(args.stop_planner),
    )
    replay = None if args.mocap_replay is None else Path(args.mocap_replay)
    summary = dry_run(
        args.drones,
        Path(args.out),
        mission=mission,
        faults=faults,
        viewer=args.viewer,
        mocap_replay=replay,
        kernel=args.kernel,
        console=lambda manager: watch(manager, expected_s=STARTUP_S + manager.cfg.mission.duration),
        lab=lab,
    )
    print(summary_line(summary, args.out))
    print(f"dryrun: {outcome_line(summary)}")
    if summary.get("not_landed"):
        print(f"dryrun: {not_landed_line(summary['not_landed'])}")
    return int(summary["exit_code"])
