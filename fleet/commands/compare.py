"""`tello-fleet compare SCENARIO --seeds K`: all three methods over K seeds, side by side (mean ± std)."""

from __future__ import annotations

import argparse
import csv
import json
from typing import Any

import numpy as np

from fleet.commands._options import nonnegative_int, positive_int
from fleet.commands.sim import METHODS, add_scenario_options, build_run, simulate

ROWS = (
    ("collisions", "collisions (pairs < r_coll)"),
    ("obstacle_contacts", "obstacle contacts (robot-steps)"),
    ("d_min", "d_min over run [m]"),
    ("d_avg_mean", "mean d_avg [m]"),
    ("d_max_mean", "mean d_max [m]"),
    ("d_band_mean", "mean d_max − d_min band [m]"),
    ("obstacle_d_min", "obstacle clearance d_β^min [m]"),
    ("order_final", "order, last 10 %"),
    ("order_convergence_s", "order ≥ 0.9 for 2 s after [s]"),
    ("mean_abs_du", "mean ‖Δu‖ per step [m/s²]"),
    ("rms_jerk", "RMS jerk [m/s³]"),
    ("entering_rate_final", "entering rate, last 10 %"),
    ("coverage_rate_final", "coverage rate, last 10 %"),
    ("distance_variance_final", "distance variance, last 10 %"),
    ("plan_ms_median", "plan() median [ms]"),
    ("realtime_factor", "real-time factor"),
)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="run grf and both baselines over K seeds", description=__doc__)
    add_scenario_options(p)
    p.add_argument("--seeds", type=positive_int, default=5, help="number of seeds (0..K-1 from --first-seed)")
    p.add_argument("--first-seed", type=nonnegative_int, default=0)
    p.add_argument("--methods", default=",".join(METHODS), help="comma-separated subset of " + ", ".join(METHODS))
    p.set_defaults(run=run)


def cell(values: list[Any]) -> tuple[str, float | None, float | None, int]:
    """'mean ± std' of the non-null values, and how many were null (e.g. never converged)."""
    vals = np.array([v for v in values if v is not None], dtype=float)
    missing = len(values) - len(vals)
    if not len(vals):
        return "—", None, None, missing
    mean, std = float(vals.mean()), float(vals.std())
    text = f"{mean:.3g} ± {std:.2g}" + (f" ({missing} n/a)" if missing else "")
    return text, mean, std, missing


def run(args: argparse.Namespace) -> int:
    from planner.errors import InputError
    from sim_backend.report import write_csv
    from viz import plots

    names = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in names:
        if m not in METHODS:
            raise InputError(f"--methods: unknown method {m!r}; known: {', '.join(METHODS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    summaries: dict[str, list[dict[str, Any]]] = {m: [] for m in names}
    curves: dict[str, dict[str, list[np.ndarray]]] = {m: {} for m in names}
    t_axis = None
    for m in names:
        for seed in seeds:
            scenario, method = build_run(args, m, seed, tuned=(m == "grf"))
            trace, table, summary = simulate(scenario, method, f"{m} seed {seed}")
            run_dir = args.out / "runs" / f"{m}-seed{seed}"
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            write_csv(run_dir / "metrics.csv", table)
            summaries[m].append(summary)
            for key in (
                "order",
                "d_min",
                "d_avg",
                "d_max",
                "obstacle_d",
                "entering_rate",
                "coverage_rate",
                "region_energy",
                "mean_abs_du",
            ):
                curves[m].setdefault(key, []).append(table[key])
            t_axis = table["t"]
            print(
                f"{m:<13} seed {seed:>3}: collisions {summary['collisions']}, d_min {summary['d_min']:.3f}, "
                f"order_final {summary['order_final']:.3f}, wall {summary['wall_s']:.1f} s"
            )

    header = ["metric"] + names
    md = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    with open(args.out / "table.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["metric"] + [f"{m}_{s}" for m in names for s in ("mean", "std", "n_missing")])
        for key, label in ROWS:
            cells = [cell([s[key] for s in summaries[m]]) for m in names]
            if all(c[1] is None for c in cells):
                continue
            md.append("| " + " | ".join([label] + [c[0] for c in cells]) + " |")
            w.writerow(
                [key]
                + [
                    x
                    for c in cells
                    for x in ("" if c[1] is None else f"{c[1]:.6g}", "" if c[2] is None else f"{c[2]:.6g}", c[3])
                ]
            )
    title = f"{args.scenario}: {len(seeds)} seeds, mean ± std"
    (args.out / "table.md").write_text(f"# {title}\n\n" + "\n".join(md) + "\n")
    for key, ylabel in (
        ("order", "order"),
        ("d_min", "d_min [m]"),
        ("d_avg", "d_avg [m]"),
        ("obstacle_d", "obstacle clearance [m]"),
        ("entering_rate", "entering rate"),
        ("coverage_rate", "coverage rate"),
        ("mean_abs_du", "mean ‖Δu‖ [m/s²]"),
    ):
        stacks = {m: np.vstack(curves[m][key]) for m in names}
        if all(np.all(np.isnan(s)) for s in stacks.values()):
            continue
        bands = {m: (np.nanmean(s, axis=0), np.nanstd(s, axis=0)) for m, s in stacks.items()}
        assert t_axis is not None  # a curve is there, so a run has set the time axis
        plots.plot_bands(args.out / f"compare_{key}.png", t_axis, bands, ylabel, title)
    print("\n".join(md))
    print(f"wrote {args.out}/table.md, table.csv, compare_*.png, runs/")
    return 0
