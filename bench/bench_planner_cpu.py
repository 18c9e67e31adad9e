"""CPU and memory of each `tello-fleet planner` process with 10 drones forming a letter, at 20 Hz.

This script is the hub and plays the manager: SwarmState of `--drones` drones at 120 Hz (a 0.5 m line jittered a
little every frame so no two plans are alike) dealt to the planners at their rate (fleet.hub.turns), a form-phase
MissionState at 10 Hz over a letter S ShapeDef, obstacles and mode PLANNER for every drone.
It starts one planner subprocess per drone (each sending rc to its own
UDP socket here), waits until every one sends rc, then reads their CPU time and RSS with psutil over `--seconds`,
and the planners' own compute time and SwarmState publish → rc send latency from their PlannerDiag.
Prints one JSON object (cpu as a fraction of one core).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import zenoh

from fleet.hub.turns import TurnDealer
from fleet.wire import bus
from fleet.wire.beacon import Beacon, new_instance_id
from fleet.wire.bus import KEY_OBSTACLES, KEY_SHAPE
from fleet.wire.messages import DroneMode, MissionState, ObstacleSet, PlannerDiag, ShapeDef, SwarmState
from fleet.wire.modes import Mode
from planner.obstacles import Obstacles
from planner.shapes import Shape


def cpu_seconds(p: psutil.Process) -> float:
    t = p.cpu_times()
    return t.user + t.system


def publish(hub: zenoh.Session, n: int, rate: float, stop: threading.Event, published: dict[int, int]) -> None:
    """The manager's side at 120 Hz (swarm; each frame's publish stamp kept) and 10 Hz (mission, shape, obstacles,
    modes)."""
    shape = ShapeDef.of(1, Shape.from_text("S", 2.0, cell_size=0.05)).encode()
    obstacles = ObstacleSet.of(Obstacles.build(circles=[(3.0, 3.0, 0.3)])).encode()
    mission = MissionState(
        0, 10.0, 1, 1, 1, (1.0, 2.25), 0.0, (0.05, 0.0), (1.0, 2.25), (0.05, 0.0), 1.0, True
    ).encode()
    rng = np.random.default_rng(0)
    base = np.column_stack([np.zeros(n), 0.5 * np.arange(n), np.ones(n)])
    period, start, frame, dealer = 1 / 120, time.monotonic(), 0, TurnDealer(n, rate)
    while not stop.is_set():
        frame += 1
        pos = base + rng.normal(0.0, 0.01, base.shape)
        vel = rng.normal(0.0, 0.05, base.shape)
        stamp = time.monotonic_ns()
        payload = SwarmState(
            frame, 0, stamp, np.arange(n), pos, np.tile([0.0, 0, 0, 1], (n, 1)), np.zeros(n), vel, np.ones(n, bool)
        ).encode()
        for i in dealer.deal(frame * period):  # dealt to the planners at their rate, as the manager does
            hub.put(bus.key_turn(f"d{i}"), payload)
        published[frame] = stamp
        if frame % 12 == 0:
            hub.put(bus.KEY_MISSION, mission)
            hub.put(KEY_SHAPE, shape)
            hub.put(KEY_OBSTACLES, obstacles)
            for i in range(n):
                hub.put(bus.key_mode(f"d{i}"), DroneMode(i, Mode.PLANNER, frame, time.monotonic_ns()).encode())
        stop.wait(max(0.0, start + frame * period - time.monotonic()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--seconds", type=float, default=10.0, help="measuring time")
    ap.add_argument("--rate", type=float, default=20.0, help="planner control rate [Hz]")
    args = ap.parse_args()

    bus.throwaway_certs([f"d{i}" for i in range(args.drones)])  # every link mutual TLS, as in a flight
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    hub_id = new_instance_id()
    beacon = Beacon(hub, hub_id)
    stop = threading.Event()
    published: dict[int, int] = {}
    feeder = threading.Thread(target=publish, args=(hub, args.drones, args.rate, stop, published), daemon=True)
    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(args.drones)]
    diags = hub.declare_subscriber(bus.key_all("diag"), zenoh.handlers.FifoChannel(1 << 16))
    procs: list[subprocess.Popen] = []
    try:
        for s in sinks:
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        feeder.start()
        for i, s in enumerate(sinks):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "fleet.cli",
                        "planner",
                        "--drone",
                        f"d{i}",
                        "--hub",
                        endpoint,
                        "--hub-id",
                        hub_id,
                        "--address",
                        f"127.0.0.1:{s.getsockname()[1]}",
                        "--rate",
                        str(args.rate),
                    ]
                )
            )

        def drain() -> list[int]:
            counts = []
            for s in sinks:
                c = 0
                for _ in range(100_000):
                    try:
                        s.recv(64)
                    except BlockingIOError:
                        break
                    c += 1
                counts.append(c)
            return counts

        ready, deadline = np.zeros(args.drones, bool), time.monotonic() + 60.0
        while not ready.all() and time.monotonic() < deadline:
            time.sleep(0.2)
            ready |= np.array(drain()) > 0
        if not ready.all():
            raise SystemExit(f"planners {np.flatnonzero(~ready).tolist()} sent no rc within 60 s")
        time.sleep(1.0)
        drain()
        while diags.try_recv() is not None:
            pass
        ps = [psutil.Process(p.pid) for p in procs]
        c0, w0 = [cpu_seconds(p) for p in ps], time.monotonic()
        rc = np.zeros(args.drones, int)
        for _ in range(math.ceil(args.seconds / 0.5)):
            time.sleep(0.5)
            rc += drain()
        wall = time.monotonic() - w0
        cpu = np.array([(cpu_seconds(p) - c) / wall for p, c in zip(ps, c0, strict=True)])
        rss = np.array([p.memory_info().rss for p in ps]) / 2**20
        msgs = [PlannerDiag.decode(s.payload) for s in iter(diags.try_recv, None)]
        compute = np.array([m.compute_us for m in msgs if not m.stale])
        to_send = np.array(
            [(m.stamp_ns - published[m.frame]) / 1e6 for m in msgs if not m.stale and m.frame in published]
        )
        stale = sum(m.stale for m in msgs)
        print(
            json.dumps(
                {
                    "bench": "planner_cpu",
                    "drones": args.drones,
                    "rate_hz": args.rate,
                    "seconds": round(wall, 2),
                    "cpu_core_fraction_each": {"mean": round(float(cpu.mean()), 4), "max": round(float(cpu.max()), 4)},
                    "cpu_core_fraction_total": round(float(cpu.sum()), 3),
                    "rss_mb_each": {"mean": round(float(rss.mean()), 1), "max": round(float(rss.max()), 1)},
                    "rc_hz_each": {"min": round(float(rc.min() / wall), 2), "mean": round(float(rc.mean() / wall), 2)},
                    "plan_compute_us": {
                        "p50": round(float(np.percentile(compute, 50)), 1),
                        "p99": round(float(np.percentile(compute, 99)), 1),
                    }
                    if compute.size
                    else None,
                    "publish_to_send_ms": {
                        "p50": round(float(np.percentile(to_send, 50)), 3),
                        "p99": round(float(np.percentile(to_send, 99)), 3),
                    }
                    if to_send.size
                    else None,
                    "diag_received": len(msgs),
                    "diag_stale": int(stale),
                }
            )
        )
    finally:
        stop.set()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        feeder.join(2.0)
        diags.undeclare()
        beacon.close()
        hub.close()
        for s in sinks:
            s.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
