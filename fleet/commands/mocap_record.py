"""`tello-fleet mocap-record --out FILE.pcapng`: record a NatNet session (Motive or fake-mocap) as pcapng.

Connects as NaturalPoint's sample clients do (NAT_CONNECT, FrameRate, AnalogSamplesPerMocapFrame, the model
definitions), then keeps every datagram it sends and receives, raw, with its wall-clock receive time, until
--duration or --frames is reached or SIGINT/SIGTERM. Wireshark and tcpdump read the file; `tello-fleet fake-mocap
--replay FILE` streams it again.
"""

from __future__ import annotations

import argparse
import signal
import struct
import sys
import threading
import time
from typing import Any

from fleet.commands._options import nonnegative_int, positive_float, positive_int
from mocap import natnet  # struct only, cheap


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "mocap-record",
        help="record a NatNet session (Motive, fake-mocap) as pcapng",
        description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", required=True, metavar="FILE.pcapng", help="capture file to write")
    p.add_argument("--server", default="127.0.0.1", help="Motive's IPv4 address")
    p.add_argument("--local-ip", default="127.0.0.1", help="local IPv4 address to receive on")
    p.add_argument(
        "--command-port", type=nonnegative_int, default=natnet.DEFAULT_COMMAND_PORT, help="NatNet command port"
    )
    p.add_argument("--data-port", type=nonnegative_int, default=natnet.DEFAULT_DATA_PORT, help="NatNet data port")
    p.add_argument(
        "--multicast",
        nargs="?",
        const=natnet.DEFAULT_MULTICAST_GROUP,
        metavar="GROUP",
        help=f"join multicast GROUP (bare: {natnet.DEFAULT_MULTICAST_GROUP}) instead of unicast",
    )
    p.add_argument("--duration", type=positive_float, help="stop after this many seconds of frames")
    p.add_argument("--frames", type=positive_int, help="stop after this many frames")
    p.add_argument("--timeout", type=positive_float, default=5.0, help="seconds to wait for the server to answer")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        return record(args)
    except TimeoutError as exc:  # a silent server: one line, as for bad input, but not exit 2
        print(
            f"tello-fleet mocap-record: error: {exc} (is Motive streaming to this address and port?)", file=sys.stderr
        )
        return 1


def record(args: argparse.Namespace) -> int:
    from mocap.capture import CaptureWriter
    from mocap.client import NatNetClient

    stop = threading.Event()
    frames = [0]

    def on_frame(frame: natnet.FrameOfData, recv_ns: int) -> None:
        frames[0] += 1
        if args.frames is not None and frames[0] >= args.frames:
            stop.set()

    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with CaptureWriter(args.out) as writer:
            client = NatNetClient(
                args.server,
                local_ip=args.local_ip,
                command_port=args.command_port,
                data_port=args.data_port,
                multicast_group=args.multicast,
                on_packet=writer.hook,
            )
            with client:
                info = client.connect(args.timeout)
                rate = client.request(natnet.REQUEST_FRAME_RATE, args.timeout)
                client.request(natnet.REQUEST_ANALOG_SAMPLES, args.timeout)
                bodies = client.model_definitions(args.timeout)
                client.start(on_frame)
                hz = f"{struct.unpack('<f', rate)[0]:g} Hz" if rate is not None and len(rate) == 4 else "? Hz"
                print(
                    f"mocap-record: {info.name} NatNet {info.version[0]}.{info.version[1]} at {hz}, "
                    f"{len(bodies)} rigid bodies → {args.out}",
                    flush=True,
                )
                end = None if args.duration is None else time.monotonic() + args.duration
                while not stop.wait(0.05) and (end is None or time.monotonic() < end):
                    pass
            stats = client.stats
        print(
            f"mocap-record: {frames[0]} frames ({stats.malformed or 'none'} malformed), {writer.count} packets "
            f"→ {args.out}",
            flush=True,
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0
