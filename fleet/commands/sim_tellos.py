"""`tello-fleet sim-tellos --count N`: simulated Tellos on UDP, one per loopback address, until interrupted.

Prints `NAME HOST:PORT` per drone once all listen, then serves SDK 2.0 commands and 10 Hz state to
--host-ip:--state-port. Drone k (1-based) is named tello<k>, listens on 127.0.0.<k+1>:<base-port + k − 1>
(base port 0: ephemeral ports) and starts on the floor at (0, (k − 1)·spacing, 0) facing +x.
With --mocap-port the drones' true poses are also streamed by the fake Motive server (unicast, 120 Hz, Motive's
default Y-up stream) on 127.0.0.1:PORT (0: a free port, printed on stderr), rigid bodies 1..N named tello<k>.
--param [NAME:]KEY=VALUE sets how the drones fly (sim_backend.tello_model.TelloParams), each drone's gains, τ and
dead times on their own with NAME: (`--param tello3:delay_xy=0.3 --param tau_xy=0.8`; later items win).
--fault NAME:KEY=VALUE[,…] injects faults, times in simulator seconds (0 = when the drones started; printed on
stderr on the monotonic clock): a drone's datagram loss, silence, battery, drift (sim_backend.tello_sim.Faults)
and loss of its mocap body; `mocap:pause_after=S,pause_for=D` pauses the stream, `mocap:swap_after=S`,
`recreate_after=S`, `rename_after=S` renumber, re-create or rename rigid bodies as a Motive user does mid-stream
(StreamFaults).
--link [NAME:][up:|down:]SPEC impairs the radio (sim_backend.radio): SPEC is typical, bad or
delay=MS,jitter=MS,loss=P[,burst=N]; without NAME every drone, without up/down both directions (up: to the drone).
--rc-log FILE writes one JSON line {"drone", "recv_ns", "rc"} per rc datagram a drone accepts (receipt stamped
with time.monotonic_ns()), --frame-log FILE one {"frame", "transmit_ns"} per mocap frame sent; each stops at
LOG_MAX_LINES lines. SIGINT or SIGTERM stops it with exit code 0, and so does the end of the process that
started it, ORPHAN_GRACE_S later.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from fleet.commands._options import nonnegative_int, positive_float, positive_int

ORPHAN_GRACE_S = 30.0  # the simulated world flies on this long after the process that started us is gone
LOG_MAX_LINES = 500_000  # per --rc-log / --frame-log file (≈ 30 MB; 40 min of 10 drones at 20 Hz)


class JsonLines:
    """A JSON-lines file of at most `max_lines` lines; rows past that or failing to write (disk full) are counted
    in `skipped`, never raised into the simulator. One writer thread."""

    def __init__(self, path: Path, max_lines: int = LOG_MAX_LINES) -> None:
        self.max_lines, self.lines, self.skipped = max_lines, 0, 0
        self._file = open(path, "w", encoding="ascii")  # closed by close()

    def write(self, row: dict) -> None:
        if self.lines >= self.max_lines:
            self.skipped += 1
            return
        try:
            self._file.write(json.dumps(row, separators=(",", ":")) + "\n")
        except OSError:
            self.skipped += 1
            return
        self.lines += 1

    def close(self) -> None:
        self._file.close()


def add_tello_param_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="[DRONE:]NAME=VALUE",
        help="override a simulated-Tello value (sim_backend.tello_model.TelloParams: gain_xy, tau_xy, delay_xy, "
        "command_timeout, …) for every drone, or with DRONE: a gain, tau or delay for that one (tello3:delay_xy=0.3)",
    )


def tello_params(items: list[str], names: list[str], option: str = "--param") -> list:
    """--param items, in order, → one TelloParams per drone: NAME=VALUE for all, DRONE:NAME=VALUE for one (its
    response: tello.response.KEYS). A bad item is an InputError naming it (and `option`)."""
    from planner.errors import InputError
    from sim_backend.methods import parse_assignments
    from sim_backend.tello_model import TelloParams
    from tello import response

    each = dict.fromkeys(names, TelloParams())
    for item in items:
        key = item.partition("=")[0]
        drone, sep, name = key.rpartition(":")
        if sep and drone not in each:
            raise InputError(f"{option} {item}: no drone named {drone!r} (have {', '.join(names)})")
        if sep and name not in response.KEYS:
            raise InputError(f"{option} {item}: per drone only {', '.join(response.KEYS)}")
        targets = [drone] if sep else names
        try:
            change = parse_assignments([item.removeprefix(f"{drone}:") if sep else item])
            for target in targets:
                each[target] = each[target].with_overrides(change)
        except InputError as exc:
            raise InputError(f"{option} {item}: {exc}") from None
    return [each[name] for name in names]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim-tellos", help="simulated Tellos answering on UDP", description=__doc__)
    p.add_argument("--count", type=positive_int, default=1, help="number of drones (default 1)")
    p.add_argument("--base-port", type=nonnegative_int, default=12001, help="port of the first drone (0: ephemeral)")
    p.add_argument("--state-port", type=positive_int, default=8890, help="host port the state goes to")
    p.add_argument("--host-ip", default="127.0.0.1", help="host address the state goes to (loopback)")
    p.add_argument("--spacing", type=positive_float, default=0.5, help="start line spacing along +y [m]")
    p.add_argument("--physics-hz", type=positive_float, default=200.0, help="physics rate [Hz]")
    add_tello_param_option(p)
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="NAME:KEY=VALUE[,…]",
        help="inject a fault: loss=P (datagram loss), silent_after=S[,silent_for=D] (stops answering), "
        "garbage=P (a reply replaced by non-ASCII bytes), hostile=RATE (hostile datagrams/s from the drone), "
        "battery=PCT, "
        "drift_vx=V,drift_vy=V[,drift_after=S] (drifts while airborne [m/s]), untracked_after=S[,untracked_for=D] "
        "(mocap loses its body); NAME mocap: pause_after=S[,pause_for=D] (no frames), "
        "swap_after=S[,swap_a=K,swap_b=K] (two bodies' streaming ids exchanged), recreate_after=S[,recreate=K] "
        "(a body re-created under a new id), rename_after=S[,rename=K,rename_for=D] (a body renamed)",
    )
    p.add_argument(
        "--link",
        action="append",
        default=[],
        metavar="[NAME:][up:|down:]SPEC",
        help="radio impairment: SPEC = typical | bad | delay=MS,jitter=MS,loss=P[,burst=N]",
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the loss fault and the radio")
    p.add_argument(
        "--mocap-port",
        type=nonnegative_int,
        default=None,
        help="also serve the true poses as Motive does on this command port (0: any free port)",
    )
    p.add_argument(
        "--layout",
        type=Path,
        metavar="FILE",
        help='JSON {"version": 1, "drones": [{"name", "start": [x, y], "body": name or id}]}: the drones of a '
        "lab config (overrides --count and --spacing)",
    )
    p.add_argument("--rc-log", type=Path, metavar="FILE", help="JSON lines: every rc datagram received, stamped")
    p.add_argument(
        "--frame-log",
        type=Path,
        metavar="FILE",
        help="JSON lines: every mocap frame sent and its transmit stamp (needs --mocap-port)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import os
    import signal
    import sys
    import threading
    import time
    from contextlib import ExitStack

    from common import realtime
    from common.addresses import AddressError, parse_ip
    from planner.errors import InputError
    from sim_backend.tello_sim import Faults, SimTellos, StreamFaults, parse_fault
    from sim_backend.world import World, line_start

    try:
        parse_ip(args.host_ip, loopback=True)
    except AddressError as exc:
        raise InputError(f"--host-ip must be a loopback address: {exc}") from None
    if args.frame_log is not None and args.mocap_port is None:
        raise InputError("--frame-log needs --mocap-port (the frames are the fake mocap's)")
    names, starts, bodies = [f"tello{k}" for k in range(1, args.count + 1)], None, None
    if args.layout is not None:
        names, starts, bodies = read_layout(args.layout)
    faults: dict[str, Faults] = {}
    stream = StreamFaults()
    for name, parsed in (parse_fault(text) for text in args.fault):
        if isinstance(parsed, StreamFaults):  # the one for name MOCAP
            stream = parsed
        else:
            faults[name] = parsed
    each = [faults.get(n, Faults()) for n in names]
    world = World(
        names,
        line_start(len(names), args.spacing) if starts is None else starts,
        0.0,
        tello_params(args.param, names),
        [f.battery for f in each],
        args.physics_hz,
        [(f.drift_vx, f.drift_vy, 0.0) for f in each],
        [f.drift_after for f in each],
        bodies=bodies,
    )
    lost = {i: f.untracked for (i, _), f in zip(world.bodies(), each, strict=True) if f.untracked}
    changes = stream.model_changes(world.bodies())
    if args.mocap_port is None and (lost or stream.pause or changes):
        raise InputError("mocap faults (untracked_after, mocap:pause_after, swap, recreate, rename) need --mocap-port")
    stop = threading.Event()
    threading.Thread(target=_stop_when_orphaned, args=(stop, os.getppid()), name="orphan-watch", daemon=True).start()
    with ExitStack() as stack:
        for sig in (signal.SIGINT, signal.SIGTERM):
            stack.callback(signal.signal, sig, signal.signal(sig, lambda *_: stop.set()))
        on_rc = on_frame = None
        if args.rc_log is not None:
            rc_log = _open_log(stack, args.rc_log, "--rc-log")
            on_rc = lambda i, ns, rc: rc_log.write({"drone": names[i], "recv_ns": ns, "rc": rc})  # noqa: E731
        if args.frame_log is not None:
            frame_log = _open_log(stack, args.frame_log, "--frame-log")
            on_frame = lambda k, ns: frame_log.write({"frame": k, "transmit_ns": ns})  # noqa: E731
        sim = stack.enter_context(
            SimTellos(
                world,
                args.base_port,
                (args.host_ip, args.state_port),
                faults,
                seed=args.seed,
                on_rc=on_rc,
                links=links_of(args.link, names),
            )
        )
        if args.mocap_port is not None:  # on the simulator's clock: frame timestamps are simulator time
            from mocap.fake_server import FakeNatNetServer, ModelChange
            from mocap.fake_server import Faults as MocapFaults

            mocap = stack.enter_context(
                FakeNatNetServer(
                    world,
                    command_port=args.mocap_port,
                    data_port=0,
                    faults=MocapFaults(
                        lose_tracking=lost,
                        pause=stream.pause,
                        model_changes=tuple(ModelChange(t, ids, names) for t, ids, names in changes),
                    ),
                    clock=sim.now,
                    t0=0.0,
                    on_frame=on_frame,
                )
            )
            print(f"sim-tellos: fake Motive on {mocap.host}:{mocap.command_port}", file=sys.stderr, flush=True)
        print(
            f"sim-tellos: simulator time 0 at monotonic {time.monotonic() - sim.now():.6f} s",
            file=sys.stderr,
            flush=True,
        )
        for ep in sim.endpoints:
            print(f"{ep.name} {ep.host}:{ep.port}")
        sys.stdout.flush()
        realtime.settle()
        sim.serve(stop)
    return 0


LAYOUT_VERSION = 1


def read_layout(path: Path):
    """--layout FILE -> (names, start positions (n, 3) on the floor, mocap bodies); InputError naming the file."""
    import numpy as np

    from planner.errors import InputError
    from sim_backend.world import lab_bodies

    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("version") != LAYOUT_VERSION:
            raise ValueError(f"version must be {LAYOUT_VERSION}, got {doc.get('version')!r}")
        drones = doc["drones"]
        names = [str(d["name"]) for d in drones]
        starts = np.array([[float(d["start"][0]), float(d["start"][1]), 0.0] for d in drones])
        refs = [d["body"] if isinstance(d["body"], int) else str(d["body"]) for d in drones]
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise InputError(f"--layout {path}: {exc}") from None
    return names, starts, lab_bodies(refs)


def write_layout(path: Path, drones) -> None:
    """The --layout file of a lab config's drones (fleet.hub.config.DroneConfig)."""
    rows = [{"name": d.name, "start": list(d.start), "body": d.body} for d in drones]
    path.write_text(json.dumps({"version": LAYOUT_VERSION, "drones": rows}, indent=1) + "\n", encoding="utf-8")


def _stop_when_orphaned(stop, parent: int) -> None:
    """Set `stop` ORPHAN_GRACE_S after the process that started us is gone (we were re-parented): a dry run
    killed outright leaves no simulator behind, though it runs in a session of its own — once its planners had
    the time to land the drones, as they do when their manager dies."""
    import os

    while not stop.wait(0.5):
        if os.getppid() != parent:
            stop.wait(ORPHAN_GRACE_S)
            stop.set()


def _open_log(stack, path: Path, option: str) -> JsonLines:
    """A JsonLines at `path`, closed by `stack` (a warning on stderr if it hit its bound); InputError naming
    the option when the file cannot be created."""
    import sys

    from planner.errors import InputError

    try:
        log = JsonLines(path)
    except OSError as exc:
        raise InputError(f"{option} {path}: cannot write: {exc}") from None

    def close() -> None:
        log.close()
        if log.skipped:
            print(
                f"sim-tellos: {option} {path} stopped at {log.lines} lines ({log.skipped} not written)",
                file=sys.stderr,
                flush=True,
            )

    stack.callback(close)
    return log


def links_of(specs: list[str], names: list[str]) -> dict:
    """--link items → {drone or '*': (up, down)}, later items overriding earlier ones per direction."""
    from planner.errors import InputError
    from sim_backend.radio import LinkSpec, parse_link

    out: dict = {}
    for text in specs:
        name, direction, spec = parse_link(text)
        if name is not None and name not in names:
            raise InputError(f"--link {text!r}: no drone named {name!r} (have {', '.join(names)})")
        targets = ["*", *names] if name is None else [name]
        for target in targets:
            up, down = out.get(target, out.get("*", (LinkSpec(), LinkSpec())))
            out[target] = (spec if direction != "down" else up, spec if direction != "up" else down)
    return out
