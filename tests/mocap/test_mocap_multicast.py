"""Multicast, only inside a network namespace this test creates (lo up, 224.0.0.0/4 routed on lo), never on the host.

Server and client run together in one subprocess inside the namespace (`ip netns exec`), for every NatNet
version, and report JSON; the namespace is always deleted. Skipped with the reason where namespaces are not
permitted.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

pytestmark = pytest.mark.netns

SCRIPT = r"""
import json, time
import numpy as np
from mocap import natnet
from mocap.client import NatNetClient
from mocap.fake_server import FakeNatNetServer
from mocap.sources import CircleSource

group = "239.255.42.99"
results = []
for version in natnet.SUPPORTED_VERSIONS:
    source = CircleSource(3)
    with FakeNatNetServer(source, version=version, rate_hz=200, multicast_group=group) as server:
        with NatNetClient(command_port=server.command_port, data_port=server.data_port,
                          multicast_group=group) as client:
            info = client.connect()
            names = client.model_definitions()
            frames = []
            client.start(lambda f, ns: frames.append(f))
            deadline = time.monotonic() + 3.0
            while len(frames) < 20 and time.monotonic() < deadline:
                time.sleep(0.01)
            error = 0.0
            for f in list(frames):
                p = source.sample(f.timestamp)[1]
                error = max(error, float(np.abs(np.array([b.position for b in f.rigid_bodies]) - p).max()))
            results.append({"version": list(info.version), "multicast": info.is_multicast,
                            "group": info.multicast_group, "names": {str(k): v for k, v in names.items()},
                            "frames": len(frames), "error": error, "malformed": client.stats.malformed,
                            "unicast_clients": len(server.clients)})
print(json.dumps(results))
"""


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def namespace():
    if shutil.which("ip") is None:
        pytest.skip("the `ip` tool is not installed")
    name = f"tfmocap{os.getpid()}"
    made = _ip("netns", "add", name)
    if made.returncode != 0:
        pytest.skip(f"cannot create a network namespace: {made.stderr.strip()}")
    try:
        for step in (["link", "set", "lo", "up"], ["route", "add", "224.0.0.0/4", "dev", "lo"]):
            done = _ip("netns", "exec", name, "ip", *step)
            if done.returncode != 0:
                pytest.skip(f"cannot set up the namespace ({' '.join(step)}): {done.stderr.strip()}")
        yield name
    finally:
        _ip("netns", "delete", name)
        assert name not in _ip("netns", "list").stdout


def test_multicast_round_trip_each_version_inside_a_namespace(namespace):
    done = subprocess.run(
        ["ip", "netns", "exec", namespace, sys.executable, "-c", SCRIPT],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
    )
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout)
    assert [r["version"] for r in results] == [[3, 0], [3, 1], [4, 0], [4, 1], [4, 2]]
    for r in results:
        assert r["multicast"] and r["group"] == "239.255.42.99"
        assert r["names"] == {"1": "tello1", "2": "tello2", "3": "tello3"}
        assert r["frames"] >= 20 and r["error"] <= 2.0**-24
        assert r["malformed"] == {} and r["unicast_clients"] == 0


RECORD_REPLAY = r"""
import json, sys, time
from mocap.capture import CaptureWriter, read_capture
from mocap.client import NatNetClient
from mocap.fake_server import FakeNatNetServer
from mocap.replay import ReplayNatNetServer
from mocap.sources import CircleSource

group, path = "239.255.42.99", sys.argv[1]
recorded = []
with FakeNatNetServer(CircleSource(2), rate_hz=120, multicast_group=group, command_port=0, data_port=1511) as fake:
    with CaptureWriter(path) as writer, NatNetClient(command_port=fake.command_port, data_port=1511,
                                                     multicast_group=group, on_packet=writer.hook) as client:
        client.connect()
        client.model_definitions()
        client.start(lambda f, ns: recorded.append(f.frame_number))
        time.sleep(1.0)
capture = read_capture(path)
replayed = []
with ReplayNatNetServer(capture, multicast_group=group, command_port=0, data_port=1511, lead_s=0.3) as replay:
    with NatNetClient(command_port=replay.command_port, data_port=1511, multicast_group=group) as client:
        info = client.connect()
        names = client.model_definitions()
        client.start(lambda f, ns: replayed.append(f.frame_number))
        deadline = time.monotonic() + 5
        while not replay.finished and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.1)
from mocap import natnet
captured = [natnet.decode_frame(natnet.decode_header(f.data)[1], (4, 1)).frame_number for f in capture.frames]
print(json.dumps({"recorded": recorded, "captured": captured, "replayed": replayed,
                  "multicast": info.is_multicast, "names": {str(k): v for k, v in names.items()}}))
"""


def test_multicast_session_recorded_and_replayed_inside_a_namespace(namespace, tmp_path):
    done = subprocess.run(
        ["ip", "netns", "exec", namespace, sys.executable, "-c", RECORD_REPLAY, str(tmp_path / "mc.pcapng")],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
    )
    assert done.returncode == 0, done.stderr
    r = json.loads(done.stdout)
    assert len(r["recorded"]) >= 80 and set(r["recorded"]) <= set(r["captured"])
    assert r["replayed"] == r["captured"], "the replay streams every captured multicast frame, in order"
    assert r["multicast"] and r["names"] == {"1": "tello1", "2": "tello2"}
