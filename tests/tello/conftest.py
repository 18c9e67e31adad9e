"""Fixtures of the drone-link tests."""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager

import pytest

from fleet.commands.dryrun.world import free_link_ports, sim_command

SimTellos = tuple[subprocess.Popen, int, list[tuple[str, int]]]


@contextmanager
def _running_sim_tellos(count: int, *extra: str) -> Iterator[SimTellos]:
    """`tello-fleet sim-tellos` with `count` drones and its fake mocap on ephemeral ports: (the process, the NatNet
    command port, each drone's (host, port)), after checking the startup lines (the NatNet address on stderr, the
    drones tello1…N in order on stdout); leaving the block stops it with SIGINT and asserts exit code 0, an
    error in it kills the process."""
    proc = subprocess.Popen(
        sim_command(
            count,
            "--mocap-port",
            "0",
            *(() if "--state-port" in extra else ("--state-port", str(free_link_ports()[1]))),  # not the host's 8890
            *extra,
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None and proc.stdout is not None
        line = proc.stderr.readline()
        assert line.startswith("sim-tellos: fake Motive on 127.0.0.1:"), line
        port = int(line.rsplit(":", 1)[1])
        lines = [proc.stdout.readline().split() for _ in range(count)]
        assert [name for name, _ in lines] == [f"tello{i}" for i in range(1, count + 1)]
        endpoints = [address.rsplit(":", 1) for _, address in lines]
        yield proc, port, [(host, int(p)) for host, p in endpoints]
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture
def sim_tellos() -> Callable[..., AbstractContextManager[SimTellos]]:
    """Start simulated Tellos with their mocap for one block: `with sim_tellos(2, "--fault", ...) as (proc, port,
    endpoints):`."""
    return _running_sim_tellos
