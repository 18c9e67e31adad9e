"""`tello-fleet fake-mocap` as a subprocess: ready line, frames to a client, SIGINT/SIGTERM -> exit 0, bad args -> 2.

The subprocess runs fleet.cli.main with only this command registered, so it does not depend on the others.
"""

from __future__ import annotations

import re
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from fleet import cli
from fleet.commands import fake_mocap
from mocap import natnet
from mocap.client import NatNetClient
from mocap.sources import SCRIPTED_SOURCES

LAUNCH = (
    "import sys, fleet.cli as c; c.COMMANDS = {'fake-mocap': 'fleet.commands.fake_mocap'}; "
    "sys.exit(c.main(sys.argv[1:]))"
)


def launch(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-c", LAUNCH, "fake-mocap", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def ready_line(proc: subprocess.Popen[str], timeout: float = 20.0) -> str:
    readable, _, _ = select.select([proc.stdout], [], [], timeout)
    assert readable, "no ready line"
    return proc.stdout.readline()  # type: ignore[union-attr]


def test_command_is_registered_and_its_choices_match_the_library():
    assert cli.COMMANDS["fake-mocap"] == "fleet.commands.fake_mocap"
    assert set(fake_mocap.SOURCES) == set(SCRIPTED_SOURCES)
    assert fake_mocap.VERSIONS == tuple(f"{a}.{b}" for a, b in natnet.SUPPORTED_VERSIONS)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_serves_scripted_bodies_until_signalled(sig):
    proc = launch(
        "--command-port",
        "0",
        "--natnet-version",
        "3.1",
        "--source",
        "static",
        "--bodies",
        "2",
        "--radius",
        "2",
        "--height",
        "1.5",
        "--rate",
        "100",
    )
    try:
        line = ready_line(proc)
        assert "NatNet 3.1 unicast on 127.0.0.1" in line and "bodies: 1 tello1, 2 tello2" in line
        port = int(re.search(r"command_port=(\d+)", line).group(1))  # type: ignore[union-attr]
        with NatNetClient(command_port=port) as client:
            assert client.connect().version == (3, 1)
            assert client.model_definitions() == {1: "tello1", 2: "tello2"}
            client.start(lambda frame, ns: None)
            deadline = time.monotonic() + 5
            while client.latest() is None and time.monotonic() < deadline:
                time.sleep(0.01)
            frame, _ = client.latest()  # type: ignore[misc]
        p = np.array([b.position for b in frame.rigid_bodies])
        np.testing.assert_allclose(p, [[2.0, 0.0, 1.5], [-2.0, 0.0, 1.5]], atol=1e-6)  # resting on the circle, Z-up
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()  # type: ignore[union-attr]
        proc.stderr.close()  # type: ignore[union-attr]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--natnet-version", "2.0"], "--natnet-version"),
        (["--lose", "one:1:2"], "ID:T0:T1"),
        (["--pause", "3:1"], "Faults.pause"),
        (["--pause", "3"], "T0:T1"),
        (["--drop-rate", "1"], "drop_rate"),
        (["--host", "localhost"], "host must be an IPv4 address"),
        (["--noise", "-0.1"], "noise_std"),
        (["--host", "10.255.255.1", "--command-port", "0"], "cannot bind"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, message):
    done = subprocess.run(
        [sys.executable, "-c", LAUNCH, "fake-mocap", *args], capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 2
    assert message in done.stderr and len(done.stderr.strip().splitlines()) == 1
