"""`tello-fleet sim-tellos --count N`: simulated Tellos on UDP, one per loopback address, until interrupted.

Prints `NAME HOST:PORT` per drone once all listen, then serves SDK 2.0 commands and 10 Hz state to
--host-ip:--state-port. Drone k (1-based) is named tello<k>, listens on 127.0.0.<k+1>:<base-port + k − 1>
(base port 0: ephemeral ports) and starts on the floor at (0, (k − 1)·spacing, 0) facing +x.
With --mocap-port the drones' true poses are also streamed by the fake NatNet server (unicast, 120 Hz, Motive's
default Y-up stream) on 127.0.0.1:PORT (0: a free port, printed on stderr), rigid bodies 1..N named tello<k>.
SIGINT or SIGTERM stops it with exit code 0.
"""

from __future__ import annotations

import argparse

from fleet.commands._options import nonnegative_int, positive_float, positive_int


def add_tello_param_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--param", action="append", default=[], metavar="NAME=VALUE",
        help="override a simulated-Tello value (sim_backend.tello_model.TelloParams: gain_xy, tau_xy, "
             "command_timeout, …)",
    )


def tello_params(args: argparse.Namespace):
    from sim_backend.methods import parse_assignments
    from sim_backend.tello_model import TelloParams

    return TelloParams().with_overrides(parse_assignments(args.param))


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
        "--fault", action="append", default=[], metavar="NAME:KEY=VALUE[,…]",
        help="inject a fault: loss=P (datagram loss), silent_after=S (stops answering), battery=PCT",
    )
    p.add_argument("--seed", type=nonnegative_int, default=0, help="seed of the loss fault")
    p.add_argument("--mocap-port", type=nonnegative_int, default=None,
                   help="also serve the true poses over NatNet on this command port (0: any free port)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import ipaddress
    import signal
    import sys
    import threading
    from contextlib import ExitStack

    from planner.errors import InputError
    from sim_backend.tello_sim import SimTellos, parse_fault
    from sim_backend.world import World, line_start

    try:
        if not ipaddress.ip_address(args.host_ip).is_loopback:
            raise ValueError
    except ValueError:
        raise InputError(f"--host-ip must be a loopback address, got {args.host_ip!r}") from None
    names = [f"tello{k}" for k in range(1, args.count + 1)]
    faults = dict(parse_fault(f) for f in args.fault)
    battery = [faults[n].battery if n in faults else 100.0 for n in names]
    world = World(names, line_start(args.count, args.spacing), 0.0, tello_params(args), battery, args.physics_hz)
    stop = threading.Event()
    with ExitStack() as stack:
        for sig in (signal.SIGINT, signal.SIGTERM):
            stack.callback(signal.signal, sig, signal.signal(sig, lambda *_: stop.set()))
        sim = stack.enter_context(SimTellos(world, args.base_port, (args.host_ip, args.state_port), faults,
                                            seed=args.seed))
        if args.mocap_port is not None:
            from mocap.fake_server import FakeNatNetServer

            mocap = stack.enter_context(FakeNatNetServer(world, command_port=args.mocap_port, data_port=0))
            print(f"sim-tellos: fake NatNet on {mocap.host}:{mocap.command_port}", file=sys.stderr, flush=True)
        for ep in sim.endpoints:
            print(f"{ep.name} {ep.host}:{ep.port}")
        sys.stdout.flush()
        sim.serve(stop)
    return 0
