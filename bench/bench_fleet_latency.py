"""Benchmark: mocap frame → rc datagram at the simulated drone, in a dry run (10 drones, 10 planners, one letter
held --hold seconds) on this machine. Target (issue 5): p50 ≤ 3 ms, p99 ≤ 10 ms.

The dry run runs in a spawned process (as its manager); this process listens on its hub for every planner's
diagnostics — the mocap frame each rc was planned on, stamped when the rc went out. The simulator logs each
frame's transmit stamp (taken as the fake server hands the encoded frame to its socket) and each rc it
accepted, stamped on receipt (fleet.commands.dryrun.world RC_RECEIPTS, MOCAP_FRAMES; one host, one monotonic clock).
Per drone, an rc receipt comes from the planner's last send before it (sends are ≥ 23 ms apart, loopback
delivers in well under 1 ms), which must carry the same sticks; sends without a receipt count as dropped.
(Matching a receipt to the earliest unmatched send with the same sticks instead paired a receipt with the send
one period before its own whenever the sticks repeated: a false 50 ms tail.)
Latency = receipt − transmit of the frame planned on, over sends on fresh states, each frame's first rc per drone
(a planner dealt no frame for 2 periods ticks again on the one it holds: counted as `held`, not as latency).

Prints JSON: frame_to_rc_ms (p50, p99, max, n) and its parts (frame transmit → the manager's SwarmState publish,
publish → the planner's rc send, the planner's plan time within that, send → receipt), the rc counts (sent,
received, matched, dropped, unmatched receipts), the manager's own state_to_rc_ms (publish → send), manager CPU
[% of a core] and RSS [MB], each planner's CPU, collisions, frame counts and the host's load average before
the run (the numbers are only as good as the machine is quiet).
Usage: python3 bench/bench_fleet_latency.py [--drones N] [--hold S]
"""

from __future__ import annotations

import argparse
import json
import logging
import multiprocessing
import os
import tempfile
import time
from collections import defaultdict
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

TARGETS_MS = {"p50": 3.0, "p99": 10.0}


def listen(hub: str, run: Future, cert_dir: Path) -> tuple[list[dict[str, Any]], dict[int, int]]:
    """While `run` is not done: every PlannerDiag on `hub` as a dict (drone id, frame, stamp_ns, rc, stale,
    enabled, compute_us) and every SwarmState's publish stamp by mocap frame."""
    import zenoh

    from fleet.wire import bus
    from fleet.wire.messages import PlannerDiag, SwarmState
    from planner.errors import InputError

    session = None
    while session is None and not run.done():
        try:
            session = bus.open_client(hub, timeout_s=1.0, certs_dir=cert_dir, identity="observer")
        except InputError:  # the dry run's hub is not up yet
            pass
    if session is None:
        return [], {}
    out: list[dict[str, Any]] = []
    published: dict[int, int] = {}
    try:
        sub = session.declare_subscriber(bus.key_all("diag"), zenoh.handlers.FifoChannel(100_000))
        swarm = session.declare_subscriber(bus.KEY_SWARM, zenoh.handlers.FifoChannel(100_000))
        while not run.done():
            time.sleep(0.2)
            for sample in iter(swarm.try_recv, None):
                state = SwarmState.decode(sample.payload)
                published[state.frame] = state.publish_ns
            for sample in iter(sub.try_recv, None):
                d = PlannerDiag.decode(sample.payload)
                out.append(
                    {
                        "drone": d.drone_id,
                        "frame": d.frame,
                        "stamp_ns": d.stamp_ns,
                        "rc": list(d.rc),
                        "stale": d.stale,
                        "enabled": d.enabled,
                        "compute_us": d.compute_us,
                    }
                )
    finally:
        session.close()
    return out, published


def _jsonl(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def match(
    sends: list[dict[str, Any]], receipts: list[dict[str, Any]], transmit: dict[int, int], published: dict[int, int]
) -> dict[str, Any]:
    """Latencies [ms] of rc receipts matched to the planners' sends (module doc), their parts and the counts.

    sends: diagnostics of enabled ticks, keyed by drone *name*; receipts: the simulator's rc log rows;
    transmit, published: mocap frame -> the fake server's transmit / the manager's SwarmState publish [ns]."""
    by_drone: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in receipts:
        by_drone[r["drone"]].append(r)
    total, to_publish, to_send, to_rc, plan = [], [], [], [], []
    counts = dict(sent=len(sends), received=len(receipts), matched=0, dropped=0, unmatched_receipts=0, held=0)
    sends_by: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for s in sends:
        sends_by[s["drone"]].append(s)
    for name in set(sends_by) | set(by_drone):
        out = sorted(sends_by[name], key=lambda s: s["stamp_ns"])
        stamps = np.array([s["stamp_ns"] for s in out], dtype=np.int64)
        used: set[int] = set()
        frames: set[int] = set()
        for r in by_drone[name]:
            k = int(np.searchsorted(stamps, r["recv_ns"], side="right")) - 1
            if k < 0 or out[k]["rc"] != r["rc"] or k in used:
                counts["unmatched_receipts"] += 1  # not a planner's (e.g. the gate's closing zero)
                continue
            used.add(k)
            counts["matched"] += 1
            s = out[k]
            sent_ns, pub_ns = transmit.get(s["frame"]), published.get(s["frame"])
            if s["frame"] in frames:  # a tick on the frame it held (none dealt for 2 periods): not a frame's rc
                counts["held"] += 1
                continue
            frames.add(s["frame"])
            if not s["stale"] and sent_ns is not None:
                total.append((r["recv_ns"] - sent_ns) / 1e6)
                to_rc.append((r["recv_ns"] - s["stamp_ns"]) / 1e6)
                plan.append(s["compute_us"] / 1e3)
                if pub_ns is not None:
                    to_publish.append((pub_ns - sent_ns) / 1e6)
                    to_send.append((s["stamp_ns"] - pub_ns) / 1e6)
        counts["dropped"] += len(out) - len(used)
    return {
        "frame_to_rc_ms": _stats(total),
        "parts_ms": {
            "frame_to_publish": _stats(to_publish),
            "publish_to_send": _stats(to_send),
            "plan": _stats(plan),
            "send_to_rc": _stats(to_rc),
        },
        "rc": counts,
    }


def _stats(values: list[float]) -> dict[str, float] | None:
    if not values:
        return None
    a = np.asarray(values)
    return {
        "p50": round(float(np.percentile(a, 50)), 3),
        "p99": round(float(np.percentile(a, 99)), 3),
        "max": round(float(a.max()), 3),
        "n": int(a.size),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--drones", type=int, default=10)
    ap.add_argument("--hold", type=float, default=20.0)
    args = ap.parse_args()
    logging.basicConfig(level=logging.ERROR)
    from fleet.commands.dryrun.world import MOCAP_FRAMES, RC_RECEIPTS, dry_run, mission_of
    from fleet.wire import bus, certs

    hub = bus.free_endpoint()
    load = os.getloadavg()[0]
    with (
        tempfile.TemporaryDirectory() as tmp,
        ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool,
    ):
        cert_dir = Path(tmp) / "certs"  # the dry run's lab certificates; this listener is the observer
        certs.create(cert_dir, [f"tello{k}" for k in range(1, args.drones + 1)])
        run = pool.submit(
            dry_run,
            args.drones,
            Path(tmp),
            mission=mission_of("S", args.drones, args.hold),
            hub=hub,
            certs_dir=cert_dir,
        )
        diags, published = listen(hub, run, cert_dir)
        s = run.result()
        transmit = {f["frame"]: f["transmit_ns"] for f in _jsonl(Path(tmp) / MOCAP_FRAMES)}
        receipts = _jsonl(Path(tmp) / RC_RECEIPTS)
    names = [f"tello{k}" for k in range(1, args.drones + 1)]  # fleet.hub.config.dryrun_config's drone map
    sends = [{**d, "drone": names[d["drone"]]} for d in diags if d["enabled"] and 0 <= d["drone"] < len(names)]
    res = s.get("resources", {})
    planners = {k: (round(v, 1) if v is not None else None) for k, v in res.get("planner_cpu_pct", {}).items()}
    print(
        json.dumps(
            {
                "bench": "fleet_latency",
                "drones": args.drones,
                "load_avg_1min": round(load, 2),
                "duration_s": round(s.get("duration_s", 0.0), 1),
                **match(sends, receipts, transmit, published),
                "targets_ms": TARGETS_MS,
                "mocap_frames_logged": len(transmit),
                "state_to_rc_ms": res.get("state_to_rc_ms"),
                "manager_cpu_pct": round(res.get("manager_cpu_pct", float("nan")), 1),
                "manager_rss_mb": round(res.get("manager_rss_mb", float("nan")), 1),
                "planner_cpu_pct": planners,
                "collisions": s.get("collisions"),
                "mocap_frames_missed": s.get("mocap_frames_missed"),
                "states_published": s.get("states_published"),
                "states_logged": s.get("states_logged"),
            }
        )
    )


if __name__ == "__main__":
    main()
