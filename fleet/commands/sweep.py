"""`tello-fleet sweep SCENARIO --out DIR`: many batch runs over a grid (or a random sample) of GRF parameters, methods,
robot counts and seeds, on Dask (a local cluster of one process per core, or `--scheduler tcp://HOST:8786`); one
row per run in DIR/runs.parquet and DIR/runs.csv (a sweep run again skips its finished runs) and a report in
DIR/report/. `tello-fleet sweep --report DIR` redraws the report from the rows alone."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from fleet.commands._options import nonnegative_int, positive_float, positive_int

METHODS = ("grf", "olfati-saber", "vasarhelyi")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="batch runs over a parameter grid on Dask, and their report", description=__doc__)
    p.add_argument("scenario", metavar="SCENARIO", nargs="?", help="passage | butterfly | letters")
    p.add_argument("--out", type=Path, help="the sweep's directory (rows and report)")
    p.add_argument("--report", type=Path, metavar="DIR", help="only redraw DIR's report from its rows")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=a,b,c|lo:hi:n",
        help="a swept GRF parameter: listed values, or n values from lo to hi (repeatable)",
    )
    p.add_argument("--methods", default="grf", help="comma-separated subset of " + ", ".join(METHODS))
    p.add_argument("--robots", default=None, help="comma-separated robot counts (scenario default)")
    p.add_argument("--seeds", type=positive_int, default=5, help="seeds a setting (from --first-seed)")
    p.add_argument("--first-seed", type=nonnegative_int, default=0)
    p.add_argument("--duration", type=positive_float, default=None, help="simulated seconds (scenario default)")
    p.add_argument("--preset", default=None, help="GRF preset the parameters change (default: the scenario's -cal)")
    p.add_argument("--sample", type=positive_int, default=None, metavar="K", help="K random settings, not the grid")
    p.add_argument("--sample-seed", type=nonnegative_int, default=0)
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT", help="an existing Dask cluster's scheduler")
    p.add_argument("--workers", type=positive_int, default=None, help="local worker processes (default: one a core)")
    p.add_argument(
        "--objective",
        default="balanced",
        help="what the report's best setting is best at: balanced, coverage, entering, separation, smooth, fast",
    )
    p.add_argument("--yes", action="store_true", help="start a sweep of more than 10 000 runs")
    p.set_defaults(run=run)


def _list(text: str | None, option: str, kind: type = str) -> tuple:
    from planner.errors import InputError

    if text is None:
        return (None,)
    items = [item.strip() for item in text.split(",") if item.strip()]
    try:
        return tuple(kind(item) for item in items)
    except ValueError:
        raise InputError(f"{option} {text!r}: expected comma-separated {kind.__name__} values") from None


def plan_of(args: argparse.Namespace):
    """The sweep an invocation asks for (InputError on any bad value)."""
    from fleet.offline.sweep import grid
    from planner.errors import InputError

    methods = _list(args.methods, "--methods")
    for m in methods:
        if m not in METHODS:
            raise InputError(f"--methods: unknown method {m!r}; known: {', '.join(METHODS)}")
    robots = _list(args.robots, "--robots", int)
    if any(r is not None and r <= 0 for r in robots):
        raise InputError(f"--robots {args.robots!r}: robot counts must be positive")
    return grid.Plan(
        scenario=args.scenario,
        methods=methods,
        robots=robots,
        seeds=tuple(range(args.first_seed, args.first_seed + args.seeds)),
        axes=tuple(grid.parse_axis(text) for text in args.param),
        duration=args.duration,
        preset=args.preset,
        sample=args.sample,
        sample_seed=args.sample_seed,
    )


def run(args: argparse.Namespace) -> int:
    from fleet.offline.sweep import report
    from fleet.offline.sweep.study import OBJECTIVES
    from planner.errors import InputError

    if args.objective not in OBJECTIVES:
        raise InputError(f"--objective {args.objective!r}: known: {', '.join(OBJECTIVES)}")
    if args.report is not None:
        if args.scenario is not None or args.param:
            raise InputError("--report DIR redraws a report: it takes no SCENARIO or --param")
        return _print_report(report.write(args.report, args.objective))
    if args.scenario is None or args.out is None:
        raise InputError("give SCENARIO and --out DIR (or --report DIR)")
    failed = sweep(args)
    _print_report(report.write(args.out, args.objective))
    return 1 if failed else 0


def sweep(args: argparse.Namespace) -> int:
    """Run the sweep's runs not yet in its directory; the number that failed."""
    from tqdm import tqdm

    from fleet.offline.sweep import cluster, grid, task
    from fleet.offline.sweep.store import Store
    from planner.errors import InputError

    plan = plan_of(args)
    scheduler = None if args.scheduler is None else cluster.parse_scheduler(args.scheduler)
    total = plan.count()
    if total > grid.CONFIRM_RUNS and not args.yes:
        raise InputError(f"the sweep has {total:,} runs, more than {grid.CONFIRM_RUNS:,}: add --yes to start it")
    specs = grid.expand(plan, task.code_version())
    with Store(args.out) as store:
        todo = [s for s in specs if s.run_id not in store.done]
        where = scheduler or f"{args.workers or os.cpu_count()} local worker processes"
        print(f"{len(specs)} runs, {len(specs) - len(todo)} already in {args.out}, {len(todo)} to run on {where}")
        if not todo:
            return 0
        try:
            with (
                cluster.connect(scheduler, args.workers) as client,
                tqdm(total=len(todo), unit="run", file=sys.stderr, smoothing=0.05) as bar,
            ):
                outcome = cluster.execute(client, todo, store, lambda: bar.update(1))
        except KeyboardInterrupt:
            print(f"interrupted: {len(store.rows)} rows kept in {args.out}", file=sys.stderr)
            raise
    for spec, error in outcome.failed[:5]:
        print(f"run {spec.run_id} ({spec.method}, seed {spec.seed}, {dict(spec.overrides)}) failed: {error}")
    if outcome.failed:
        print(f"{len(outcome.failed)} of {len(todo)} runs failed; run the sweep again to retry them")
    return len(outcome.failed)


def _print_report(lines: list[str]) -> int:
    print("\n".join(lines))
    return 0
