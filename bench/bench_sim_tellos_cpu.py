"""CPU cost of `tello-fleet sim-tellos` for 10 drones at its physics rate: landed, then all flying under rc.

Runs the command as a subprocess and reads its CPU time with psutil over `--seconds` in each phase; while
flying, this script plays 10 planners sending rc at 20 Hz each (their cost is not counted). The budget: on
2 cores the simulator must leave room for 10 planners, so it should stay well under a quarter of one core.
Prints one JSON object.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import time

import psutil

from fleet.commands.dryrun.world import sim_command


def cpu_seconds(p: psutil.Process) -> float:
    t = p.cpu_times()
    return t.user + t.system


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--physics-hz", type=float, default=200.0)
    ap.add_argument("--seconds", type=float, default=5.0, help="measuring time of each phase")
    ap.add_argument("--rc-hz", type=float, default=20.0)
    args = ap.parse_args()

    state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    state.bind(("127.0.0.1", 0))
    client.bind(("127.0.0.1", 0))
    client.settimeout(10.0)
    cmd = sim_command(
        args.drones,
        "--state-port",
        str(state.getsockname()[1]),
        "--physics-hz",
        str(args.physics_hz),
        "--param",
        "takeoff_height=0.3",
    )
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        drones = []
        for _ in range(args.drones):
            host, port = proc.stdout.readline().split()[1].split(":")
            drones.append((host, int(port)))
        ps = psutil.Process(proc.pid)
        for d in drones:  # SDK mode: the state stream runs in both phases
            client.sendto(b"command", d)
            client.recvfrom(64)
        time.sleep(0.5)
        c0, w0 = cpu_seconds(ps), time.monotonic()
        time.sleep(args.seconds)
        landed = (cpu_seconds(ps) - c0) / (time.monotonic() - w0)

        for d in drones:
            client.sendto(b"takeoff", d)
        for _ in drones:
            client.recvfrom(64)
        c0, w0, k = cpu_seconds(ps), time.monotonic(), 0
        while time.monotonic() - w0 < args.seconds:
            for i, d in enumerate(drones):
                client.sendto(f"rc 0 {20 + (k + i) % 30} 0 {(k % 20) - 10}".encode(), d)
            k += 1
            time.sleep(max(0.0, w0 + k / args.rc_hz - time.monotonic()))
        flying = (cpu_seconds(ps) - c0) / (time.monotonic() - w0)
    finally:
        proc.terminate()
        proc.wait(timeout=5)
        state.close()
        client.close()
    print(
        json.dumps(
            {
                "bench": "sim_tellos_cpu",
                "drones": args.drones,
                "physics_hz": args.physics_hz,
                "rc_hz": args.rc_hz,
                "cpu_core_fraction_landed": round(landed, 4),
                "cpu_core_fraction_flying": round(flying, 4),
                "share_of_2_cores_flying": round(flying / 2, 4),
                "within_budget": flying < 0.25,
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
