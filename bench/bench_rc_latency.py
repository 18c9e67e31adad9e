"""Latency of an rc datagram from the planner's `RcSender.send` to the simulated drone applying it, p50/p99.

The simulator (10 drones, 200 Hz physics) runs in its own process, as in a dry run; it stamps each rc it
applies with CLOCK_MONOTONIC, which the two processes share. Drone 1 flies and receives rc at `--rate` Hz.
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import socket
import threading
import time

import numpy as np


def serve(conn, n: int, physics_hz: float) -> None:
    """Child process: serve n simulated drones; send the endpoints, later the rc receipt times of drone 0."""
    from sim_backend.tello_model import TelloParams
    from sim_backend.tello_sim import SimTellos
    from sim_backend.world import World, line_start

    receipts: list[float] = []

    class Stamping(SimTellos):
        def _handle(self, sock, i, data, addr):  # the bench's probe on the receive path
            super()._handle(sock, i, data, addr)
            if i == 0 and data.startswith(b"rc "):
                receipts.append(time.monotonic())

    world = World(
        [f"tello{k + 1}" for k in range(n)],
        line_start(n),
        params=TelloParams(takeoff_height=0.3),
        physics_hz=physics_hz,
    )
    stop = threading.Event()
    with Stamping(world) as sim:
        conn.send([(e.host, e.port) for e in sim.endpoints])
        thread = threading.Thread(target=sim.serve, args=(stop,), daemon=True)
        thread.start()
        conn.recv()  # the parent is done
        stop.set()
        thread.join()
    conn.send(receipts)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--count", type=int, default=500, help="rc datagrams to time")
    ap.add_argument("--rate", type=float, default=50.0, help="send rate [Hz]")
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--physics-hz", type=float, default=200.0)
    args = ap.parse_args()

    from fleet.node.rc_sender import RcSender

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=serve, args=(child, args.drones, args.physics_hz), daemon=True)
    proc.start()
    try:
        endpoints = parent.recv()
        drone = tuple(endpoints[0])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            s.settimeout(10.0)
            for cmd in (b"command", b"takeoff"):
                s.sendto(cmd, drone)
                assert s.recvfrom(64)[0] == b"ok"
        sends = []
        with RcSender(drone, max_rate_hz=args.rate * 2) as sender:
            sender.set_enabled(True)
            t0 = time.monotonic()
            for k in range(args.count):
                time.sleep(max(0.0, t0 + k / args.rate - time.monotonic()))
                t = time.monotonic()
                if sender.send((0, 10 + k % 20, 0, 0)):
                    sends.append(t)
            time.sleep(0.1)
            sender.set_enabled(False)
        parent.send("done")
        receipts = parent.recv()[: len(sends)]
    finally:
        proc.join(timeout=5)
        if proc.is_alive():
            proc.terminate()
    lat_ms = (np.array(receipts) - np.array(sends[: len(receipts)])) * 1e3
    print(
        json.dumps(
            {
                "bench": "rc_latency",
                "drones": args.drones,
                "physics_hz": args.physics_hz,
                "rate_hz": args.rate,
                "sent": len(sends),
                "received": len(receipts),
                "p50_ms": round(float(np.percentile(lat_ms, 50)), 3),
                "p99_ms": round(float(np.percentile(lat_ms, 99)), 3),
                "max_ms": round(float(lat_ms.max()), 3),
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
