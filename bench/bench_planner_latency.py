"""Benchmark: a fresh state dealt to one planner → its rc at the drone, with a real hub in this process,
`tello-fleet planner` as a subprocess at 20 Hz, frames every 6–12 ms (random) dealt by fleet.hub.turns as the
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
import threading
import time
from typing import Any

import numpy as np
import zenoh

from fleet.hub.planner_rig import PlannerRig, cruise, frame_latencies, pair_state
from fleet.hub.turns import TurnDealer
from fleet.wire import bus
from fleet.wire.bus import KEY_OBSTACLES
from fleet.wire.messages import DroneMode, ObstacleSet
from fleet.wire.modes import Mode
from planner.obstacles import Obstacles

DRONE, ME = "lat1", 1
GAP_S = (0.006, 0.012)  # between frames: 9 ms on average, every 6th dealt to the drone at 20 Hz
TARGETS_MS = {"p50": 3.0, "p90": 6.0}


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
        mission = cruise().encode()
        obstacles = ObstacleSet.of(Obstacles.empty()).encode()
        rng, i, dealer = np.random.default_rng(5), 0, TurnDealer(1, 20.0)
        while not self._stop.wait(rng.uniform(*GAP_S)):
            i += 1
            now = time.monotonic_ns()
            if dealer.deal(now / 1e9):
                self.session.put(bus.key_turn(DRONE), pair_state(i, now, ME).encode())
                self.published[i] = now
            if i % 6 == 0:
                self.session.put(bus.KEY_MISSION, mission)
                self.session.put(KEY_OBSTACLES, obstacles)
                self.session.put(bus.key_mode(DRONE), DroneMode(ME, Mode.PLANNER, i, now).encode())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def measure(seconds: float = 3.0) -> dict[str, Any]:
    """Run the rig for `seconds` past the first plans; rates, counts and latency_ms (publish → rc at the drone)."""
    rig = PlannerRig.start(DRONE, args=("--rate", "20"))
    frames = Frames(rig.hub)
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not rig.rc(0.2):
            pass
        rig.rc(0.5)  # past the first plans
        rig.sent()
        got = rig.rc(seconds)
        sent = rig.sent()
    finally:
        frames.close()
        rig.close()
    latency = frame_latencies(got, sent, frames.published)
    lat = np.array(latency) if latency else np.array([math.nan])
    p50, p90 = float(np.median(lat)), float(np.percentile(lat, 90))
    return {
        "rate_hz": len(got) / seconds,
        "received": len(got),
        "matched": len(latency),
        "latency_ms": {"p50": p50, "p90": p90, "max": float(lat.max()), "min": float(lat.min())},
        "targets_ms": TARGETS_MS,
        "meets_targets": p50 < TARGETS_MS["p50"] and p90 < TARGETS_MS["p90"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window (default 10)")
    seconds = parser.parse_args().seconds
    bus.throwaway_certs([DRONE])  # mutual TLS, as in a flight
    print(json.dumps(measure(seconds), indent=2))


if __name__ == "__main__":
    main()
