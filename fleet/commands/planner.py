"""`tello-fleet planner --drone NAME --hub ENDPOINT --address HOST[:PORT]`: one drone's planner process.

Started by the manager (one per drone), or by hand on another lab machine: it needs only the hub's zenoh
endpoint, its drone's address and the lab's certificate directory (--certs: its planner-NAME certificate;
every zenoh link is mutual TLS, and the hub lets it publish only its own diagnostics and liveliness token).
Subscribes to the frames dealt to its drone, the mission, shapes, obstacles, routes and its drone's mode;
plans at --rate for its own drone among its --k nearest others and sends rc while the mode is PLANNER;
publishes PlannerDiag on fleet/diag/NAME and holds the liveliness token fleet/alive/NAME.
--hub-id is the hub instance this planner serves (the manager passes it; fleet.wire.beacon): without a fresh
beat of that instance no rc goes out, and once it is gone for 0.8 s the planner lands its drone and exits 3.
SIGINT or SIGTERM: rc 0 0 0 0, token undeclared, session closed, exit code 0.
"""

from __future__ import annotations

import argparse

from fleet.commands._options import nonnegative_int, positive_float


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("planner", help="one drone's planner process", description=__doc__)
    p.add_argument("--drone", required=True, help="the drone's name (as in the lab config)")
    p.add_argument("--hub", default="tls/127.0.0.1:7447", help="the hub's zenoh endpoint")
    p.add_argument(
        "--certs", default=None, metavar="DIR", help="the lab's certificate directory (default: $TELLO_FLEET_CERTS)"
    )
    p.add_argument("--hub-id", required=True, help="the hub instance served (the manager passes it)")
    p.add_argument("--address", required=True, metavar="HOST[:PORT]", help="the drone's rc address (port 8889)")
    p.add_argument("--rate", type=positive_float, default=20.0, help="control rate [Hz] (default 20)")
    p.add_argument("--preset", default="real-cal", help="GRF parameter preset (default real-cal)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="override a GRF parameter")
    p.add_argument("--k", type=nonnegative_int, default=3, help="neighbours perceived (default 3)")
    p.add_argument(
        "--kernel",
        choices=("numba", "numpy"),
        default="numba",
        help="planner implementation: compiled (default) or the numpy reference",
    )
    p.add_argument("--stale-ms", type=positive_float, default=200.0, help="swarm state age limit [ms]")
    p.add_argument(
        "--gains",
        action="append",
        default=[],
        metavar="NAME=VALUE[,…]",
        help="rc gains k_v, k_z, k_yaw, rc_max (fleet.node.rc.RcGains)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import logging
    import signal
    import threading

    from fleet.commands._options import parse_address
    from fleet.node.process import NodeConfig, PlannerNode
    from fleet.node.rc import parse_gains
    from fleet.wire import bus
    from fleet.wire.beacon import check_instance_id
    from planner.params import parse_overrides, preset
    from planner.plan import set_default_kernel

    logging.basicConfig(level=logging.WARNING, format=f"planner {args.drone}: %(levelname)s %(message)s")
    cfg = NodeConfig(
        drone=bus.key_segment(args.drone),
        hub=bus.check_endpoint(args.hub),
        address=parse_address(args.address),
        params=preset(args.preset).with_overrides(parse_overrides(args.param)),
        rate_hz=args.rate,
        k=args.k,
        stale_ms=args.stale_ms,
        gains=parse_gains(args.gains),
        certs_dir=args.certs,
        hub_id=check_instance_id(args.hub_id),
    )
    set_default_kernel(args.kernel)
    if args.kernel == "numba":
        from planner.warm import warm

        warm()  # load the compiled kernel (from its disk cache) before the first tick
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with PlannerNode(cfg) as node:
            node.run(stop)
            lost = node.hub_lost
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 3 if lost else 0
