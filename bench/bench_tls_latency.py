"""What mutual TLS costs on the latency path: mocap frame published on the hub → rc datagram at the drone, with
the hub and one `tello-fleet planner` on mutual TLS (tls/, access control on) and on plain TCP, in the same run.

This script is the hub and plays the manager: a SwarmState dealt to the drone every 1/--rate s (each is planned
on at once: the receiving thread ticks), a MissionState, obstacles and mode PLANNER at 10 Hz; a UDP socket here
stands in for the drone. Each rc is matched to the frame it was planned on through the planner's diagnostics.
The transports alternate over --rounds rounds (a fresh hub and planner each) so that a change of load on a shared
machine hits both alike. Prints one JSON object: p50/p90/p99 per transport, the TLS − TCP differences [ms] and
the CPU time per frame of the planner and of the hub (this process, feeder included) [ms].
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from fleet.hub.planner_rig import PlannerRig, cruise, frame_latencies, pair_state
from fleet.wire import bus, certs
from fleet.wire.messages import DroneMode, ObstacleSet
from fleet.wire.modes import Mode
from planner.obstacles import Obstacles

DRONE, ME = "tello1", 0
TARGET_TLS_COST_MS = 0.3  # at p50 (issue 12)


def one_round(proto: str, cert_dir: Path, rate: float, frames: int) -> tuple[list[float], float, float]:
    """Latencies [ms] frame publish → rc receipt of `frames` frames over `proto` (tls or tcp), and the CPU time
    [ms per frame] of the planner process and of this process (the hub and the feeder)."""
    rig = PlannerRig.start(DRONE, proto=proto, certs_dir=cert_dir, args=("--rate", f"{rate:g}"))
    published: dict[int, int] = {}
    receipts: list[tuple[int, tuple[int, ...]]] = []
    stop = threading.Event()

    def receive() -> None:
        while not stop.is_set():
            receipts.extend(rig.rc(0.2))

    rx = threading.Thread(target=receive, daemon=True)
    rx.start()
    mission = cruise().encode()
    obstacles = ObstacleSet.of(Obstacles.empty()).encode()
    period, warm = 1.0 / rate, int(2.0 * rate)
    me, planner = psutil.Process(), psutil.Process(rig.proc.pid)
    cpu0 = None
    hub = rig.hub
    try:
        deadline = time.monotonic() + 20.0
        i, next_at = 0, time.monotonic()
        while time.monotonic() < deadline and len(published) < frames:
            i += 1
            if i % max(1, int(rate / 10)) == 1:
                hub.put(bus.KEY_MISSION, mission)
                hub.put(bus.KEY_OBSTACLES, obstacles)
                hub.put(bus.key_mode(DRONE), DroneMode(ME, Mode.PLANNER, i, time.monotonic_ns()).encode())
            now = time.monotonic_ns()
            hub.put(bus.key_turn(DRONE), pair_state(i, now, ME).encode())
            if receipts and i > warm:  # the planner is up and past its first plans
                if cpu0 is None:
                    cpu0 = (sum(planner.cpu_times()[:2]), sum(me.cpu_times()[:2]))
                published[i] = now
            else:
                deadline = time.monotonic() + 20.0
            next_at += period
            time.sleep(max(0.0, next_at - time.monotonic()))
        cpu1 = (sum(planner.cpu_times()[:2]), sum(me.cpu_times()[:2]))
        time.sleep(0.2)
    finally:
        stop.set()
        rx.join(1.0)
        rig.proc.terminate()
        rig.proc.wait(5)
        sent = rig.sent()
        rig.close()
    per_frame = 1e3 / max(1, len(published))
    return frame_latencies(receipts, sent, published), (cpu1[0] - cpu0[0]) * per_frame, (cpu1[1] - cpu0[1]) * per_frame


def _stats(values: list[float]) -> dict[str, float | int]:
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 3),
        "p90": round(float(np.percentile(a, 90)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "n": int(a.size),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=300, help="frames measured per round and transport")
    ap.add_argument("--rate", type=float, default=50.0, help="frames dealt to the drone per second [Hz]")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    lat: dict[str, list[float]] = {"tls": [], "tcp": []}
    cpu: dict[str, list[tuple[float, float]]] = {"tls": [], "tcp": []}
    per_round: list[dict[str, float]] = []
    with tempfile.TemporaryDirectory() as tmp:
        cert_dir = Path(tmp) / "certs"
        certs.create(cert_dir, [DRONE])
        for r in range(args.rounds):
            row = {}
            for proto in ("tls", "tcp") if r % 2 == 0 else ("tcp", "tls"):
                got, planner_ms, hub_ms = one_round(proto, cert_dir, args.rate, args.frames)
                lat[proto] += got
                cpu[proto].append((planner_ms, hub_ms))
                row[proto] = round(float(np.median(got)), 3) if got else float("nan")
            per_round.append(row)
    tls, tcp = _stats(lat["tls"]), _stats(lat["tcp"])
    print(
        json.dumps(
            {
                "bench": "tls_latency",
                "what": "frame publish on the hub -> rc datagram at the drone [ms]",
                "rate_hz": args.rate,
                "rounds": args.rounds,
                "load_avg_1min": round(load, 2),
                "tls": tls,
                "tcp": tcp,
                "tls_cost_ms": {k: round(tls[k] - tcp[k], 3) for k in ("p50", "p90", "p99")},
                "p50_per_round": per_round,
                "target_tls_cost_p50_ms": TARGET_TLS_COST_MS,
                "cpu_ms_per_frame": {
                    p: {
                        "planner": round(float(np.median([c[0] for c in v])), 3),
                        "hub": round(float(np.median([c[1] for c in v])), 3),
                    }
                    for p, v in cpu.items()
                },
            }
        )
    )


if __name__ == "__main__":
    main()
