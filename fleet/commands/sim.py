"""`tello-fleet sim SCENARIO`: one batch-simulated run with summary.json, metrics.csv, plots and run.rrd."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from fleet.commands._options import nonnegative_int, positive_float, positive_int

METHODS = ("grf", "olfati-saber", "vasarhelyi")


def add_scenario_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", metavar="SCENARIO", help="passage | butterfly | letters")
    p.add_argument("--robots", type=positive_int, default=None, help="number of robots (scenario default)")
    p.add_argument("--duration", type=positive_float, default=None, help="simulated seconds (scenario default)")
    p.add_argument("--shape", default=None, help="text to render, or a path to a PNG/JPEG bitmap")
    p.add_argument("--no-mean-shift", action="store_true", help="ablation: no mean-shift exploration energy")
    p.add_argument(
        "--preset",
        default=None,
        help="parameter preset of the method (grf: sim1, sim2, real = Table I; sim1-cal, sim2-cal, real-cal = "
        "calibrated; default: the scenario's -cal)",
    )
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="override one parameter")
    p.add_argument(
        "--kernel",
        choices=("numba", "numpy"),
        default="numba",
        help="GRF planner implementation: compiled (default) or the numpy reference",
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run one scenario in the batch simulator", description=__doc__)
    add_scenario_options(p)
    p.add_argument("--method", choices=METHODS, default="grf")
    p.add_argument("--seed", type=nonnegative_int, default=0)
    p.set_defaults(run=run)


def build_run(args: argparse.Namespace, method_name: str, seed: int, tuned: bool = True):
    """The scenario and method an invocation asks for (InputError on any bad value).

    `tuned`: --preset and --param apply to this method (in `compare` they apply to grf only).
    """
    from dataclasses import replace

    from sim_backend import methods, scenarios

    scenario = scenarios.build(args.scenario, robots=args.robots, seed=seed, duration=args.duration, shape=args.shape)
    if args.no_mean_shift:
        scenario = replace(scenario, mean_shift=False)
    overrides = methods.parse_assignments(args.param) if tuned else {}
    preset = args.preset if tuned else None
    return scenario, methods.for_scenario(method_name, scenario, preset, overrides, kernel=args.kernel)


def simulate(scenario, method, desc: str, quiet: bool = False):
    """Fly the run and measure it: (trace, step table, summary)."""
    trace = fly(scenario, method, desc, quiet)
    table, summary = measure(scenario, method, trace)
    return trace, table, summary


def fly(scenario, method, desc: str, quiet: bool = False):
    """The batch simulator's trace, with a progress bar on stderr unless quiet."""
    from tqdm import tqdm

    from sim_backend import batch

    steps = int(round(scenario.duration / scenario.dt))
    with tqdm(total=steps, desc=desc, unit="step", disable=quiet, file=sys.stderr, leave=False) as bar:
        return batch.run(scenario, method, progress=lambda done: bar.update(done - bar.n))


def measure(scenario, method, trace):
    """The run's step table (metrics.csv) and summary (summary.json)."""
    from sim_backend import report

    table = report.step_table(scenario, trace, method.k)
    return table, report.summarise(scenario, method.name, trace, table)


def print_summary(summary: dict) -> None:
    keys = (
        "collisions",
        "d_min",
        "obstacle_d_min",
        "order_final",
        "order_convergence_s",
        "entering_rate_final",
        "coverage_rate_final",
        "mean_abs_du",
        "wall_s",
        "realtime_factor",
    )
    print(
        f"{summary['scenario']} · {summary['method']} · seed {summary['seed']} · {summary['robots']} robots · "
        f"{summary['duration_s']:.0f} s"
    )
    for k in keys:
        v = summary[k]
        print(f"  {k:<22} {'—' if v is None else (f'{v:.3f}' if isinstance(v, float) else v)}")
    for ph in summary["phases"]:
        tte = ph["time_to_enter_s"]
        print(
            f"  shape {ph['label']!r:<8} entering max {ph['entering_rate_max']:.2f}  "
            f"coverage max {ph['coverage_rate_max']:.2f}"
            f"  entered (≥0.9) after {'never' if tte is None else f'{tte:.1f} s'}"
        )


def run(args: argparse.Namespace) -> int:
    from sim_backend import outputs

    writer = outputs.Writer()  # imports matplotlib and rerun in another process while this one simulates
    try:
        scenario, method = build_run(args, args.method, args.seed)
        trace = fly(scenario, method, f"{scenario.name}/{method.name}")
        outputs.write_maps(args.out, scenario, trace, method.name, writer)  # drawn while the metrics are computed
        table, summary = measure(scenario, method, trace)
        outputs.write_results(args.out, scenario, trace, table, summary, method, writer)
    except BaseException:
        writer.abort()
        raise
    writer.close()
    print_summary(summary)
    print(f"  wrote {args.out}/summary.json, metrics.csv, *.png, run.rrd")
    return 0
