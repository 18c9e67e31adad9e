"""Benchmark: a fresh state dealt to one planner → its rc at the drone, with a real hub in this process,
`tello-fleet planner` as a subprocess at 20 Hz, frames every 6–12 ms (random) dealt by fleet.turns as the
manager does, and a UDP socket standing in for the drone. Target: p50 < 3 ms, p90 < 6 ms.

tests/fleet/test_planner_latency.py runs the same rig (measure()) for what is not a timing: the control rate
is kept and every rc comes from a plan on a published frame.
Prints JSON: rate_hz, received, matched, latency_ms (p50, p90, max, min), targets_ms, meets_targets.
Usage: python3 bench/bench_planner_latency.py [--seconds S]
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
from typing import Any

import numpy as np
import zenoh

from fleet import bus
from fleet.bus import KEY_OBSTACLES
from fleet.hub_beacon import Beacon, new_instance_id
from fleet.messages import DroneMode, MissionState, ObstacleSet, PlannerDiag, SwarmState
from fleet.modes import Mode
from fleet.turns import TurnDealer
from planner.obstacles import Obstacles

DRONE, ME = "lat1", 1
GAP_S = (0.006, 0.012)  # between frames: 9 ms on average, every 6th dealt to the drone at 20 Hz
TARGETS_MS = {"p50": 3.0, "p90": 6.0}


def _swarm(frame: int, publish_ns: int) -> SwarmState:
    pos = np.array([[0.0, 0.0, 1.0], [3.0, 3.0, 1.0]])
    return SwarmState(
        frame,
        0,
        publish_ns,
        np.array([ME, ME + 1]),
        pos,
        np.tile([0.0, 0, 0, 1], (2, 1)),
        np.zeros(2),
        np.zeros((2, 3)),
        np.ones(2, bool),
    )


class Frames:
    """Frames every GAP_S dealt to the drone (their publish stamps kept by frame); mission, obstacles and mode
    every 6th."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.published: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        mission = MissionState(
            1, 5.0, 1, 2, 0, (0.0, 0.0), 0.0, (0.0, 0.0), (math.nan, math.nan), (0.3, 0.0), 1.0, True
        ).encode()
        obstacles = ObstacleSet.of(Obstacles.empty()).encode()
        rng, i, dealer = np.random.default_rng(5), 0, TurnDealer(1, 20.0)
        while not self._stop.wait(rng.uniform(*GAP_S)):
            i += 1
            now = time.monotonic_ns()
            if dealer.deal(now / 1e9):
                self.session.put(bus.key_turn(DRONE), _swarm(i, now).encode())
                self.published[i] = now
            if i % 6 == 0:
                self.session.put(bus.KEY_MISSION, mission)
                self.session.put(KEY_OBSTACLES, obstacles)
                self.session.put(bus.key_mode(DRONE), DroneMode(ME, Mode.PLANNER, i, now).encode())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def _receipts(sock: socket.socket, seconds: float) -> list[tuple[int, tuple[int, ...]]]:
    """(arrival ns, sticks) of every rc datagram within `seconds`; a `battery?` probe is answered, not counted."""
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            data, sender = sock.recvfrom(256)
        except TimeoutError:
            break
        now = time.monotonic_ns()
        if data == b"battery?":  # the planner's link probe (fleet.rc_sender): answered as a Tello does
            sock.sendto(b"100", sender)
            continue
        words = data.decode().split()
        if words[0] != "rc" or len(words) != 5:
            raise ValueError(f"not an rc datagram: {data!r}")
        out.append((now, tuple(int(w) for w in words[1:])))
    return out


def measure(seconds: float = 3.0) -> dict[str, Any]:
    """Run the rig for `seconds` past the first plans; rates, counts and latency_ms (publish → rc at the drone)."""
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    drone.bind(("127.0.0.1", 0))
    diags = hub.declare_subscriber(bus.key_diag(DRONE), zenoh.handlers.FifoChannel(4096))
    frames = Frames(hub)
    hub_id = new_instance_id()
    beacon = Beacon(hub, hub_id)
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleet.cli",
            "planner",
            "--drone",
            DRONE,
            "--hub",
            endpoint,
            "--hub-id",
            hub_id,
            "--address",
            f"127.0.0.1:{drone.getsockname()[1]}",
            "--rate",
            "20",
        ],
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not _receipts(drone, 0.2):
            pass
        _receipts(drone, 0.5)  # past the first plans
        got = _receipts(drone, seconds)
        sent = [
            d for d in (PlannerDiag.decode(s.payload) for s in iter(diags.try_recv, None)) if d.enabled and not d.stale
        ]
    finally:
        proc.kill()
        proc.wait(5)
        frames.close()
        beacon.close()
        diags.undeclare()
        hub.close()
        drone.close()
    stamps = np.array([d.stamp_ns for d in sent])
    latency, matched = [], 0
    for recv_ns, rc in got:  # each receipt comes from the last rc sent before it (ticks are ≥ 37 ms apart)
        k = int(np.searchsorted(stamps, recv_ns, side="right")) - 1
        if k >= 0 and sent[k].rc == rc and recv_ns - sent[k].stamp_ns < 20e6 and sent[k].frame in frames.published:
            matched += 1
            latency.append((recv_ns - frames.published[sent[k].frame]) / 1e6)
    lat = np.array(latency) if latency else np.array([math.nan])
    p50, p90 = float(np.median(lat)), float(np.percentile(lat, 90))
    return {
        "rate_hz": len(got) / seconds,
        "received": len(got),
        "matched": matched,
        "latency_ms": {"p50": p50, "p90": p90, "max": float(lat.max()), "min": float(lat.min())},
        "targets_ms": TARGETS_MS,
        "meets_targets": p50 < TARGETS_MS["p50"] and p90 < TARGETS_MS["p90"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window (default 10)")
    print(json.dumps(measure(parser.parse_args().seconds), indent=2))


if __name__ == "__main__":
    main()
