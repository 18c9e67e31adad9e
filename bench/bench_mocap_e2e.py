"""End to end on loopback: fake NatNet server -> NatNetClient -> StatePublisher -> zenoh hub -> subscriber.

Three processes, as in the lab: the fake server (Motive's stand-in) and the subscriber (a planner's stand-in)
are subprocesses of this one, which runs the hub, the NatNet client and the state publisher. It counts mocap
frames lost anywhere on the way (frame-number gaps at the client + published frames the subscriber never got)
and the latency from the server's transmit stamp to the subscriber's receipt (one host, one CLOCK_MONOTONIC:
the fake server stamps frames with time.monotonic_ns()). Prints one JSON object.

    python3 bench/bench_mocap_e2e.py --seconds 60 [--bodies 10] [--rate 120]
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import select
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fleet.commands._options import positive_float, positive_int
from fleet.wire import bus

READY_TIMEOUT_S = 15.0


def serve(args: argparse.Namespace) -> int:
    """Role 'server': stream a circle of `bodies` at `rate` Hz on 127.0.0.1:`port` until stdin closes."""
    from mocap.fake_server import FakeNatNetServer
    from mocap.sources import CircleSource

    with FakeNatNetServer(
        CircleSource(args.bodies, radius=2.0, speed=0.5), host="127.0.0.1", command_port=args.port, rate_hz=args.rate
    ) as server:
        print("ready", flush=True)
        sys.stdin.read()
        print(json.dumps({"frames_sent": server.frames_sent}), flush=True)
    return 0


def subscribe(args: argparse.Namespace) -> int:
    """Role 'subscriber': record (frame, publish_ns, receipt ns) of every SwarmState until stdin closes."""
    from fleet.wire.messages import SwarmState

    rows: list[tuple[int, int, int]] = []
    session = bus.open_client(args.endpoint, timeout_s=READY_TIMEOUT_S)
    try:

        def on_sample(sample) -> None:  # zenoh's callback thread
            now = time.monotonic_ns()
            m = SwarmState.decode(sample.payload)
            rows.append((m.frame, m.publish_ns, now))

        sub = session.declare_subscriber(bus.KEY_SWARM, on_sample)
        print("ready", flush=True)
        sys.stdin.read()
        sub.undeclare()
    finally:
        session.close()
    np.save(args.out, np.array(rows, dtype=np.int64).reshape(-1, 3))
    return 0


def _start(role: str, *extra: str) -> subprocess.Popen[str]:
    cmd = [sys.executable, __file__, "--role", role, *extra]
    return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)


def _wait_ready(proc: subprocess.Popen[str], name: str) -> None:
    ready, _, _ = select.select([proc.stdout], [], [], READY_TIMEOUT_S)
    line = proc.stdout.readline() if ready else ""  # type: ignore[union-attr]
    if line.strip() != "ready":
        raise RuntimeError(f"{name} did not start (exit code {proc.poll()}, said {line!r})")


def _finish(proc: subprocess.Popen[str]) -> str:
    """Close the child's stdin (its stop signal) and collect its stdout; kill it if it hangs."""
    try:
        out, _ = proc.communicate("", timeout=15.0)
        return out
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
        return ""


def _free_udp_port() -> int:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _pct(x_ns: np.ndarray) -> dict[str, float]:
    if len(x_ns) == 0:
        return {"p50_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    p50, p99 = np.percentile(x_ns, [50, 99]) * 1e-6
    return {
        "p50_ms": round(float(p50), 3),
        "p99_ms": round(float(p99), 3),
        "max_ms": round(float(x_ns.max()) * 1e-6, 3),
    }


def run(args: argparse.Namespace) -> dict[str, object]:
    """Role 'main': the measured pipeline; returns the JSON report."""
    import psutil

    from fleet.hub.state_publisher import DroneMap, StatePublisher
    from mocap.frame_source import SourceSpec
    from mocap.natnet_source import NatNetSource

    endpoint, port = bus.free_endpoint(), _free_udp_port()
    out = Path(tempfile.mkdtemp(prefix="bench_mocap_e2e_")) / "sub.npy"
    # Both children start before this process opens zenoh (never fork after zenoh.open).
    server = _start("server", "--port", str(port), "--bodies", str(args.bodies), "--rate", str(args.rate))
    subscriber = _start("subscriber", "--endpoint", endpoint, "--out", str(out))
    hub = pub_session = client = sp = None
    sent: list[tuple[int, int, int]] = []  # frame, server transmit ns, client receipt ns
    events: list[str] = []
    try:
        _wait_ready(server, "fake server")
        hub = bus.open_hub(endpoint)
        pub_session = bus.open_client(endpoint)
        _wait_ready(subscriber, "subscriber")
        source = NatNetSource(SourceSpec(command_port=port))
        client = source.client
        source.connect(timeout=5.0)
        names = source.bodies()
        drone_map = DroneMap.from_pairs([(f"d{i}", name) for i, name in enumerate(sorted(names.values()))])
        sp = StatePublisher(pub_session, drone_map, malformed=lambda: source.stats.malformed)
        time.sleep(0.3)  # let the subscriber's declaration reach the publisher's session
        running = threading.Event()
        running.set()

        def on_frame(frame, recv_ns: int) -> None:
            if running.is_set():
                sp.on_frame(source.frame(frame), recv_ns)
                sent.append((frame.frame_number, frame.transmit_timestamp, recv_ns))

        cpu0, t0 = psutil.Process().cpu_times(), time.monotonic()
        client.start(on_frame)
        missing = sp.preflight(2.0)
        if missing:
            raise RuntimeError(f"pre-flight: bodies never seen: {', '.join(missing)}")
        while time.monotonic() - t0 < args.seconds:
            events += [f"{e.kind.name}:{'raised' if e.active else 'cleared'}" for e in sp.check()]
            time.sleep(0.1)
        running.clear()
        cpu1, elapsed = psutil.Process().cpu_times(), time.monotonic() - t0
        time.sleep(0.3)  # in-flight samples reach the subscriber
        stats, cstats = sp.stats, client.stats
    finally:
        _, server_out = _finish(subscriber), _finish(server)  # the subscriber's output is not reported
        for closable in (sp, client, pub_session, hub):
            if closable is not None:
                closable.close()
    rows = np.load(out)
    os.unlink(out)
    os.rmdir(out.parent)
    sent_a = np.array(sent, dtype=np.int64).reshape(-1, 3)
    got_frames = set(rows[:, 0].tolist())
    pub_frames = set(sent_a[:, 0].tolist())
    transmit = dict(zip(sent_a[:, 0].tolist(), sent_a[:, 1].tolist(), strict=True))
    client_recv = dict(zip(sent_a[:, 0].tolist(), sent_a[:, 2].tolist(), strict=True))
    matched = np.array([f in transmit for f in rows[:, 0]], dtype=bool)
    r = rows[matched]
    tx = np.array([transmit[f] for f in r[:, 0].tolist()], dtype=np.int64)
    crx = np.array([client_recv[f] for f in r[:, 0].tolist()], dtype=np.int64)
    cpu = (cpu1.user - cpu0.user + cpu1.system - cpu0.system) / elapsed
    return {
        "bench": "mocap_e2e",
        "seconds": round(elapsed, 2),
        "bodies": args.bodies,
        "rate_hz": args.rate,
        "frames_published": stats.frames_published,
        "frames_received_by_subscriber": len(got_frames & pub_frames),
        "frames_lost": len(pub_frames - got_frames) + cstats.missed_frames,
        "lost_mocap_to_client": cstats.missed_frames,
        "lost_publisher_to_subscriber": len(pub_frames - got_frames),
        "duplicates_at_subscriber": int(len(rows) - len(set(rows[:, 0].tolist()))),
        "malformed": sum(cstats.malformed.values()),
        "unknown_bodies": len(stats.unknown_bodies),
        "latency_transmit_to_subscriber": _pct(r[:, 2] - tx),
        "latency_transmit_to_client": _pct(crx - tx),
        "latency_client_to_publish": _pct(r[:, 1] - crx),
        "latency_publish_to_subscriber": _pct(r[:, 2] - r[:, 1]),
        "publisher_process_cpu_percent_of_one_core": round(100 * cpu, 1),
        "watchdog_events": events,
        "server": json.loads(server_out.strip().splitlines()[-1]) if server_out.strip() else {},
        "subscriber_exit": subscriber.returncode,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seconds", type=positive_float, default=60.0, help="measured duration [s]")
    parser.add_argument("--bodies", type=positive_int, default=10, help="rigid bodies (drones) streamed")
    parser.add_argument("--rate", type=positive_float, default=120.0, help="mocap frame rate [Hz]")
    parser.add_argument("--role", choices=("main", "server", "subscriber"), default="main", help=argparse.SUPPRESS)
    parser.add_argument("--port", type=positive_int, help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--out", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, stream=sys.stderr)
    bus.throwaway_certs([])  # every link mutual TLS, as in a flight (the children inherit the directory)
    if args.role == "server":
        return serve(args)
    if args.role == "subscriber":
        return subscribe(args)
    print(json.dumps(run(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
