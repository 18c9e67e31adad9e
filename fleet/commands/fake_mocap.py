"""`tello-fleet fake-mocap`: a Motive stand-in streaming scripted rigid bodies over NatNet until SIGINT/SIGTERM,
or (--replay FILE) a pcap/pcapng capture of a NatNet session at its recorded timing (--loop: over and over)."""

from __future__ import annotations

import argparse
import signal
import threading
from typing import Any

from fleet.commands._options import nonnegative_int, positive_float, positive_int
from mocap import natnet  # struct only, cheap

SOURCES = ("circle", "static")  # keys of mocap.sources.SCRIPTED_SOURCES (kept here so --help needs no numpy)
VERSIONS = tuple(f"{major}.{minor}" for major, minor in natnet.SUPPORTED_VERSIONS)


def _window(text: str) -> tuple[float, float]:
    """T0:T1 [s]; Faults checks that T0 < T1."""
    try:
        t0, t1 = (float(x) for x in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T0:T1 in seconds, got {text!r}") from None
    return t0, t1


def _loss(text: str) -> tuple[int, tuple[float, float]]:
    body, _, window = text.partition(":")
    try:
        return int(body), _window(window)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ID:T0:T1, got {text!r}") from None


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "fake-mocap",
        help="stream scripted rigid bodies over NatNet, like Motive",
        description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--source", choices=SOURCES, default="circle", help="scripted pose source")
    p.add_argument("--bodies", type=positive_int, default=3, help="number of rigid bodies (ids 1..N, tello<id>)")
    p.add_argument("--radius", type=positive_float, default=1.0, help="circle radius [m]")
    p.add_argument("--speed", type=float, default=0.5, help="speed along the circle [m/s]")
    p.add_argument("--height", type=float, default=1.0, help="height [m]")
    p.add_argument("--host", default="127.0.0.1", help="local IPv4 address to serve from")
    p.add_argument(
        "--command-port",
        type=nonnegative_int,
        default=natnet.DEFAULT_COMMAND_PORT,
        help="NatNet command port (0 = any free port)",
    )
    p.add_argument(
        "--data-port",
        type=nonnegative_int,
        default=natnet.DEFAULT_DATA_PORT,
        help="NatNet data port (multicast destination)",
    )
    p.add_argument("--rate", type=positive_float, default=120.0, help="frame rate [Hz]")
    p.add_argument(
        "--natnet-version",
        choices=VERSIONS,
        default=None,
        help="NatNet stream version (default 4.1; with --replay only for a capture without NAT_SERVERINFO)",
    )
    p.add_argument("--replay", metavar="FILE", help="stream this pcap/pcapng capture instead of scripted bodies")
    p.add_argument("--loop", action="store_true", help="with --replay: start over after the last frame")
    p.add_argument(
        "--multicast",
        nargs="?",
        const=natnet.DEFAULT_MULTICAST_GROUP,
        metavar="GROUP",
        help=f"multicast to GROUP (bare: {natnet.DEFAULT_MULTICAST_GROUP}) instead of unicast",
    )
    p.add_argument("--up-axis", choices=("y", "z"), default="y", help="streamed up axis (Motive's default is y)")
    p.add_argument("--noise", type=float, default=0.0, help="Gaussian position noise, std [m]")
    p.add_argument("--drop-rate", type=float, default=0.0, help="probability a frame is dropped")
    p.add_argument(
        "--lose",
        type=_loss,
        action="append",
        default=[],
        metavar="ID:T0:T1",
        help="body ID loses tracking from T0 to T1 [s] (repeatable)",
    )
    p.add_argument("--pause", type=_window, metavar="T0:T1", help="no frames from T0 to T1 [s]")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and drops")
    p.set_defaults(run=run)


def _version(text: str | None) -> tuple[int, int] | None:
    return None if text is None else tuple(int(x) for x in text.split("."))  # type: ignore[return-value]


def _serve(server: Any, stop: threading.Event, finished: Any = lambda: False) -> None:
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while not stop.wait(0.2) and server.error is None and not finished():
            pass
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def replay(args: argparse.Namespace) -> int:
    from mocap.capture import read_capture
    from mocap.replay import ReplayNatNetServer

    capture = read_capture(args.replay)
    server = ReplayNatNetServer(
        capture,
        host=args.host,
        command_port=args.command_port,
        data_port=args.data_port,
        multicast_group=args.multicast,
        loop=args.loop,
        version=_version(args.natnet_version),
    )
    with server:
        info = server.info
        mode = f"multicast {args.multicast}:{server.data_port}" if args.multicast else "unicast"
        print(
            f"fake-mocap: replaying {args.replay} ({server.frames} frames at {1 / server.interval_s:.4g} Hz, "
            f"{info.name} NatNet {info.version[0]}.{info.version[1]}) {mode} on {server.host} "
            f"command_port={server.command_port} data_port={server.data_port}",
            flush=True,
        )
        _serve(server, threading.Event(), lambda: server.finished)
    if server.finished:
        print(f"fake-mocap: replay done, {server.frames_sent} frames sent", flush=True)
    return 1 if server.error is not None else 0


def run(args: argparse.Namespace) -> int:
    if args.replay is not None:
        return replay(args)
    from mocap.fake_server import FakeNatNetServer, Faults
    from mocap.sources import SCRIPTED_SOURCES

    source = SCRIPTED_SOURCES[args.source](args.bodies, args.radius, args.speed, args.height)
    faults = Faults(args.noise, args.drop_rate, dict(args.lose), args.pause, args.seed)
    args.natnet_version = args.natnet_version or "4.1"
    major, minor = _version(args.natnet_version)  # type: ignore[misc]
    server = FakeNatNetServer(
        source,
        host=args.host,
        command_port=args.command_port,
        data_port=args.data_port,
        rate_hz=args.rate,
        version=(major, minor),
        multicast_group=args.multicast,
        up_axis=args.up_axis,
        faults=faults,
    )
    with server:
        mode = f"multicast {args.multicast}:{server.data_port}" if args.multicast else "unicast"
        bodies = ", ".join(f"{i} {name}" for i, name in source.bodies())
        print(
            f"fake-mocap: NatNet {args.natnet_version} {mode} on {server.host} command_port={server.command_port}"
            f" data_port={server.data_port} rate={args.rate:g}Hz up_axis={args.up_axis} bodies: {bodies}",
            flush=True,
        )
        _serve(server, threading.Event())
    return 1 if server.error is not None else 0
