"""One `tello-fleet planner` process against a hub in this process and a UDP socket standing in for its drone:
the rig of the planner process's tests and latency benchmarks. Loopback only; every wait is bounded.

The caller plays the manager on `rig.hub` (states dealt on fleet/turn/<drone>, mission, mode); the rig reads
what reaches the drone and the planner's diagnostics, and answers the planner's `battery?` link probe as a
Tello does.
"""

from __future__ import annotations

import math
import socket
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from fleet.hub.supervisor import planner_command
from fleet.wire import bus
from fleet.wire.beacon import Beacon, new_instance_id
from fleet.wire.messages import MissionState, PlannerDiag, SwarmState

RC_MATCH_NS = 20_000_000  # a receipt comes from a send at most this much earlier (loopback delivers in < 1 ms)


def pair_state(frame: int, publish_ns: int, first_id: int) -> SwarmState:
    """Drone `first_id` still at (0, 0, 1) facing +x and drone first_id + 1 still at (3, 3, 1), both tracked."""
    return SwarmState(
        frame,
        0,
        publish_ns,
        np.array([first_id, first_id + 1]),
        np.array([[0.0, 0.0, 1.0], [3.0, 3.0, 1.0]]),
        np.tile([0.0, 0, 0, 1], (2, 1)),
        np.zeros(2),
        np.zeros((2, 3)),
        np.ones(2, bool),
    )


def cruise(v_d: tuple[float, float] = (0.3, 0.0), height: float = 1.0) -> MissionState:
    """A cruise step (kind 2) at v_d [m/s] and `height` [m], no shape, no route, mean shift on."""
    return MissionState(1, 5.0, 1, 2, 0, (0.0, 0.0), 0.0, (0.0, 0.0), (math.nan, math.nan), v_d, height, True)


@dataclass
class PlannerRig:
    """The hub session, the drone's socket, the planner process and its diagnostics subscriber."""

    drone_name: str
    hub: zenoh.Session
    drone: socket.socket
    proc: subprocess.Popen
    diags: Any
    beacon: Beacon

    @classmethod
    def start(
        cls,
        drone_name: str,
        *,
        proto: str = "tls",
        certs_dir: str | Path | None = None,
        args: Sequence[str] = (),
        stderr: Any = subprocess.DEVNULL,
    ) -> PlannerRig:
        """A hub on a free `proto` endpoint (tls: certificates of `certs_dir`, else $TELLO_FLEET_CERTS), its
        beacon, and the planner for `drone_name` sending to the rig's socket, with extra planner `args`."""
        endpoint = bus.free_endpoint(proto=proto)
        hub = bus.open_hub(endpoint, certs_dir=certs_dir, drones=[drone_name])
        drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        drone.bind(("127.0.0.1", 0))
        diags = hub.declare_subscriber(bus.key_diag(drone_name), zenoh.handlers.FifoChannel(100_000))
        hub_id = new_instance_id()
        beacon = Beacon(hub, hub_id)
        address = f"127.0.0.1:{drone.getsockname()[1]}"
        cmd = planner_command(drone_name, endpoint, certs_dir, ("--hub-id", hub_id, "--address", address, *args))
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stderr=stderr, text=True)
        return cls(drone_name, hub, drone, proc, diags, beacon)

    def alive(self) -> bool:
        """The planner's liveliness token is up on the hub."""
        replies = self.hub.liveliness().get(bus.key_alive(self.drone_name), timeout=1.0)
        return any(r.ok is not None for r in replies)

    def datagrams(self, seconds: float) -> list[tuple[int, bytes]]:
        """(arrival [ns, monotonic], bytes) of every datagram to the drone within `seconds`; a `battery?` probe is
        answered ('100') and not listed."""
        out = []
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.drone.settimeout(left)
            try:
                data, sender = self.drone.recvfrom(256)
            except TimeoutError:
                break
            if data == b"battery?":
                self.drone.sendto(b"100", sender)
                continue
            out.append((time.monotonic_ns(), data))
        return out

    def rc(self, seconds: float) -> list[tuple[int, tuple[int, ...]]]:
        """(arrival ns, sticks) of every rc datagram within `seconds`; ValueError for anything else."""
        out = []
        for t_ns, data in self.datagrams(seconds):
            words = data.decode().split()
            if words[0] != "rc" or len(words) != 5:
                raise ValueError(f"not an rc datagram: {data!r}")
            out.append((t_ns, tuple(int(w) for w in words[1:])))
        return out

    def sent(self) -> list[PlannerDiag]:
        """The planner's diagnostics received since the last call, in order."""
        return [PlannerDiag.decode(s.payload) for s in iter(self.diags.try_recv, None)]

    def close(self) -> None:
        """Kill the planner if it still runs, then close everything else."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(5)
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        self.beacon.close()
        self.diags.undeclare()
        self.hub.close()
        self.drone.close()


def frame_latencies(
    receipts: Sequence[tuple[int, tuple[int, ...]]], sent: Sequence[PlannerDiag], published: Mapping[int, int]
) -> list[float]:
    """Publish → receipt [ms] of each published frame's first rc. A receipt comes from the last enabled send
    before it (with the same sticks, at most RC_MATCH_NS earlier) and counts if that tick was fresh. Once frames
    stop coming, the planner ticks on the frame it holds: those rc are not a frame's latency and are left out."""
    ticks = sorted((d for d in sent if d.enabled), key=lambda d: d.stamp_ns)
    stamps = np.array([d.stamp_ns for d in ticks], dtype=np.int64)
    out, planned = [], set()
    for recv_ns, sticks in receipts:
        k = int(np.searchsorted(stamps, recv_ns, side="right")) - 1
        if k < 0:
            continue
        d = ticks[k]
        matched = d.rc == sticks and recv_ns - d.stamp_ns < RC_MATCH_NS
        if matched and not d.stale and d.frame in published and d.frame not in planned:
            planned.add(d.frame)
            out.append((recv_ns - published[d.frame]) / 1e6)
    return out
