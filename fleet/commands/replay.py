"""`tello-fleet replay FILE.rrd`: look at a flight recording, or ask it questions.

  (no option)              open it in the rerun viewer (needs a display and a free viewer port 9876)
  --web [--port P] [--data-port G] [--bind ADDR]
                           serve the recording to a browser: the URL printed opens the flight (viewer on HTTP P,
                           default 9090, its data on gRPC G, default any free port; 0: any free port) on ADDR
                           (default 127.0.0.1, this machine only; 0.0.0.0: the lab network). SIGTERM, SIGHUP or
                           Ctrl-C stop it and everything it started
  --report DIR             recompute the flight's metrics and plots from the recording alone: DIR/summary.json, PNGs
  --replan                 re-decide every planner tick offline: identical rc in every tick, or the first that differs
  --replan --param K=V … / --preset NAME
                           what if: re-decide with other parameters; per drone how far the commands move, and when
  --resim [--param … --preset]
                           re-fly the mission in the batch simulator from the recorded start poses; its metrics
                           beside the recorded ones
  --out DIR                with --replan: a comparison recording (recorded and replanned commands as arrows on the
                           same drones), plots and what_if.json
  --drone D --at T         that tick's inputs, every candidate's energy terms and Q (T: flight time [s], as in the
                           viewer's flight_time)
Bad input (not a recording, no planner ticks, unknown drone or parameter, a time outside the flight): one line, exit 2.
"""

from __future__ import annotations

import argparse
import json


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="view a flight recording, replan or re-fly it, explain a tick",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("file", metavar="FILE.rrd", help="a flight-<time>.rrd written by fly or dryrun (or a batch run.rrd)")
    p.add_argument("--report", metavar="DIR", default=None, help="write summary.json and plots to DIR (no viewer)")
    p.add_argument("--replan", action="store_true", help="re-decide every planner tick offline")
    p.add_argument("--resim", action="store_true", help="re-fly the mission in the batch simulator")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="a GRF parameter for a what-if")
    p.add_argument("--preset", default=None, help="a GRF preset for a what-if (default: each planner's own)")
    p.add_argument(
        "--out", metavar="DIR", default=None, help="comparison recording, plots and JSON of --replan/--resim"
    )
    p.add_argument("--drone", default=None, help="with --at: the drone whose tick to explain")
    p.add_argument("--at", type=float, default=None, metavar="T", help="with --drone: flight time [s] of the tick")
    p.add_argument("--web", action="store_true", help="serve the web viewer instead of opening a window")
    p.add_argument("--port", type=int, help="with --web: the viewer's HTTP port (default 9090; 0: any free)")
    p.add_argument("--data-port", type=int, metavar="G", help="with --web: the data's gRPC port (default: any free)")
    p.add_argument(
        "--bind",
        metavar="ADDR",
        help="with --web: the address to listen on (default 127.0.0.1; 0.0.0.0: every interface, the lab network)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from planner.errors import InputError

    path = Path(args.file)
    if (args.drone is None) != (args.at is None):
        raise InputError("--drone and --at go together (a drone's tick at a flight time)")
    if (args.param or args.preset) and not (args.replan or args.resim or args.drone):
        raise InputError("--param and --preset apply to --replan, --resim or --drone/--at")
    if args.out and not (args.replan or args.resim):
        raise InputError("--out applies to --replan or --resim (use --report DIR for the flight's own report)")
    web = {"port": args.port, "data_port": args.data_port, "bind": args.bind}
    if not args.web and any(v is not None for v in web.values()):
        raise InputError("--port, --data-port and --bind apply to --web")
    if args.drone is not None:
        return _explain(path, args)
    if args.replan:
        return _replan(path, args)
    if args.resim:
        return _resim(path, args)
    if args.report is not None:
        return _report(path, Path(args.report))
    from fleet.offline.replay import open_viewer, serve_web

    return serve_web(path, **{k: v for k, v in web.items() if v is not None}) if args.web else open_viewer(path)


def _report(path, out) -> int:
    from fleet.hub.flight_report import write_report
    from fleet.offline.replay import load_flight

    data = load_flight(path)
    summary = write_report(out, data, data.extra["r_cover"], {"source": str(path)})
    print(
        f"replay: {summary['drones']} drones, {summary['duration_s']:.0f} s, {summary['frames_logged']} frames, "
        f"collisions {summary['collisions']} → {out}/summary.json"
    )
    return 0


def _replan(path, args: argparse.Namespace) -> int:
    import sys

    from fleet.offline import replan
    from fleet.offline.batch_replay import BatchRecording

    rec = replan.load_inputs(path)
    if isinstance(rec, BatchRecording):
        return _replan_batch(rec, args)
    if not (args.param or args.preset):
        v = replan.verify(rec)
        if v.first_difference is not None:
            print(
                f"replay --replan: {path.name}: {v.ticks - v.identical} of {v.ticks} ticks differ; first: "
                f"{v.first_difference}",
                file=sys.stderr,
            )
            return 1
        print(
            f"replay --replan: {v.ticks} ticks of {len(rec.names)} drones replanned, identical rc in "
            f"{v.identical} ({100 * v.identical / max(v.ticks, 1):.1f} %), {v.stale} of them stale; {v.seconds:.1f} s"
        )
        return 0
    params = replan.changed_params(rec, args.preset, args.param)
    div = replan.what_if(rec, params)
    summary = div.summary()
    _print_what_if(args, summary)
    if args.out:
        from pathlib import Path

        from fleet.offline.replan_view import write_comparison

        write_comparison(Path(args.out), rec, div, summary, " ".join(args.param) or f"preset {args.preset}")
        print(f"replay --replan: comparison recording, plots and what_if.json → {args.out}")
    return 0


def _replan_batch(rec, args: argparse.Namespace) -> int:
    import sys

    from fleet.offline import batch_replay

    if not (args.param or args.preset):
        v = batch_replay.verify(rec)
        total = v.steps * v.robots
        if v.first_difference is not None:
            print(
                f"replay --replan: {rec.path.name}: {total - v.identical} of {total} robot-steps differ; first: "
                f"{v.first_difference}",
                file=sys.stderr,
            )
            return 1
        print(
            f"replay --replan: {v.steps} steps of {v.robots} robots replanned, identical decisions in {v.identical} "
            f"robot-steps ({100 * v.identical / max(total, 1):.1f} %); {v.seconds:.1f} s"
        )
        return 0
    div = batch_replay.what_if(rec, batch_replay.params_for(rec, args.preset, args.param))
    summary = div.summary()
    _print_what_if(args, summary)
    if args.out:
        from pathlib import Path

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "what_if.json").write_text(json.dumps({"source": str(rec.path), **summary}, indent=2) + "\n")
        print(f"replay --replan: what_if.json → {args.out}")
    return 0


def _print_what_if(args: argparse.Namespace, summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    what = ", ".join(args.param + ([f"preset {args.preset}"] if args.preset else []))
    table = Table(title=f"what if {what}: replanned against recorded velocity commands")
    for col in ("drone", "ticks", "mean ‖Δv‖ [m/s]", "max ‖Δv‖ [m/s]", "at [s]", "rc changed [%]", "max |Δrc|"):
        table.add_column(col, justify="right" if col != "drone" else "left")
    for name, d in summary["drones"].items():
        table.add_row(
            name,
            str(d["ticks"]),
            f"{d['mean_dv']:.3f}",
            f"{d['max_dv']:.3f}",
            f"{d['at_s']:.2f}",
            f"{d['changed_rc_pct']:.1f}",
            str(d["max_drc"]),
        )
    console = Console(width=120)
    console.print(table)
    console.print(
        "largest divergence: "
        + "; ".join(
            f"{r['drone']} tick {r['tick']} at {r['t_s']:.2f} s ({r['dv']:.3f} m/s)" for r in summary["largest"]
        )
    )


def _explain(path, args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from fleet.offline import replan

    rec = replan.load_inputs(path)
    if not isinstance(rec, replan.Recording):
        from planner.errors import InputError

        raise InputError(f"{path.name}: a batch simulator run; --drone/--at explains a flight's planner ticks")
    _, d = replan.tick_at(rec, args.drone, args.at)
    params = None
    if args.param or args.preset:
        params = replan.changed_params(rec, args.preset, args.param)[args.drone]
    ex = replan.explain_tick(rec, d, params)
    console = Console(width=140)
    r = ex["recorded"]
    console.print(
        f"{ex['drone']} tick {ex['tick']} on mocap frame {ex['frame']} (state {ex['state_age_ms']:.1f} ms old, "
        f"mission {ex['mission_age_s'] * 1e3:.0f} ms old){' STALE' if ex['stale'] else ''}"
        f"{'' if ex['enabled'] else ' (gate closed: not in PLANNER)'}"
    )
    if "mission" in ex:
        m = ex["mission"]
        console.print(
            f"mission step {m['step']} ({m['kind']}), t_mission {m['t_mission']:.2f} s, shape {m['shape_id']} "
            f"at ({m['centre'][0]:.2f}, {m['centre'][1]:.2f}) heading {m['heading']:.2f} rad, "
            f"v_d ({m['v_d'][0]:.2f}, {m['v_d'][1]:.2f}) m/s"
        )
    if "own" in ex:
        o = ex["own"]
        console.print(
            f"own p ({o['p'][0]:.3f}, {o['p'][1]:.3f}) z {o['z']:.2f} m, v ({o['v'][0]:.3f}, {o['v'][1]:.3f}) m/s, "
            f"v_d ({o['v_d'][0]:.2f}, {o['v_d'][1]:.2f}) m/s, u_last ({ex['u_last'][0]:.3f}, {ex['u_last'][1]:.3f}) "
            f"m/s², yaw {ex['yaw']:.3f} rad, w_o {ex['w_o']:.2f}"
        )
        for nb in ex["neighbours"]:
            console.print(
                f"  neighbour {nb['drone']}: {nb['distance']:.3f} m at ({nb['p'][0]:.3f}, {nb['p'][1]:.3f}), "
                f"v ({nb['v'][0]:.3f}, {nb['v'][1]:.3f}) m/s{'' if nb['tracked'] else ' (untracked)'}"
            )
    console.print(
        f"recorded: candidate {r['choice']}, u* ({r['u_star'][0]:.3f}, {r['u_star'][1]:.3f}) m/s², "
        f"v_cmd ({r['v_cmd'][0]:.3f}, {r['v_cmd'][1]:.3f}) m/s, rc {tuple(r['rc'])}, {r['sweeps']} sweeps, "
        f"Q peak {r['q_peak']:.3f}"
    )
    p = ex["replanned"]
    if "choice" in p:
        console.print(
            f"replanned{' (what if)' if params else ''}: candidate {p['choice']}, v_cmd ({p['v_cmd'][0]:.3f}, "
            f"{p['v_cmd'][1]:.3f}) m/s, rc {tuple(p['rc'])}, {p['sweeps']} sweeps, Q peak {p['q_peak']:.3f}"
        )
    if "candidates" in ex:
        names = ("repulsion", "alignment", "obstacle", "acc", "vel", "region_out", "region_in", "total")
        table = Table(title="every candidate: energy terms (pairwise ones over the neighbours' final Q) and Q_i")
        for col in ("#", "u_x", "u_y", *names, "Q"):
            table.add_column(col, justify="right")
        chosen = p.get("choice", r["choice"])
        for c in ex["candidates"]:
            mark = "bold green" if c["index"] == chosen else None
            table.add_row(
                str(c["index"]),
                f"{c['u'][0]:+.3f}",
                f"{c['u'][1]:+.3f}",
                *(f"{c[n]:.4g}" for n in names),
                f"{c['q']:.4f}",
                style=mark,
            )
        console.print(table)
    return 0


def _resim(path, args: argparse.Namespace) -> int:
    from fleet.offline.resim import resim

    return resim(path, args)
