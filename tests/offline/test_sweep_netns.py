"""A sweep on a Dask cluster spread over three network namespaces this test creates, joined by veth pairs on a
bridge: the scheduler and the sweep's client in one, a `dask worker` in each of the two others (198.18.0.0/24, the
benchmarking range, exists only inside them). The cluster's rows are the local run's; one worker killed mid-sweep
still leaves all 20 rows. Skipped with the reason where namespaces are not permitted; the namespaces are always
deleted."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import time

import pytest
import sweeping

from fleet.offline.sweep.store import CSV, read_rows

pytestmark = [pytest.mark.netns, pytest.mark.slow]
HUB = "198.18.0.1"


def _ip(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def namespaces():
    """(hub, worker a, worker b) namespaces: a bridge in the hub's, a veth pair from it to each worker's."""
    if shutil.which("ip") is None:
        pytest.skip("the `ip` tool is not installed")
    tag = f"tfsw{os.getpid() % 100000}"
    names = (f"{tag}h", f"{tag}a", f"{tag}b")
    made = []
    try:
        for name in names:
            done = _ip("netns", "add", name)
            if done.returncode != 0:
                pytest.skip(f"cannot create a network namespace: {done.stderr.strip()}")
            made.append(name)
        hub = names[0]
        steps = [(hub, "link", "set", "lo", "up"), (hub, "link", "add", "br0", "type", "bridge")]
        steps += [(hub, "addr", "add", f"{HUB}/24", "dev", "br0"), (hub, "link", "set", "br0", "up")]
        for k, ns in enumerate(names[1:], start=2):
            host_end, ns_end = f"{tag}{k}h", f"{tag}{k}w"
            link = _ip("link", "add", host_end, "netns", hub, "type", "veth", "peer", "name", ns_end, "netns", ns)
            if link.returncode != 0:
                pytest.skip(f"cannot create a veth pair: {link.stderr.strip()}")
            steps += [(hub, "link", "set", host_end, "master", "br0"), (hub, "link", "set", host_end, "up")]
            steps += [(ns, "link", "set", "lo", "up"), (ns, "addr", "add", f"198.18.0.{k}/24", "dev", ns_end)]
            steps += [(ns, "link", "set", ns_end, "up")]
        for ns, *step in steps:
            done = _ip("-n", ns, *step)
            if done.returncode != 0:
                pytest.skip(f"cannot set up namespace {ns} ({' '.join(step)}): {done.stderr.strip()}")
        yield names
    finally:
        for name in made:
            _ip("netns", "delete", name)
        assert not set(made) & set(_ip("netns", "list").stdout.split())


def _in(ns: str) -> list[str]:
    return ["ip", "netns", "exec", ns]


def test_a_sweep_over_namespaces_survives_a_killed_worker(namespaces, local_sweep, tmp_path):
    hub, a, b = namespaces
    address = f"tcp://{HUB}:8786"
    procs = [sweeping.dask("scheduler", "--host", HUB, "--port", "8786", "--no-dashboard", prefix=_in(hub))]
    try:
        for k, ns in enumerate((a, b), start=2):
            worker = ("worker", address, "--host", f"198.18.0.{k}", "--nthreads", "1", "--no-dashboard")
            procs.append(sweeping.dask(*worker, "--name", f"w{k}", prefix=_in(ns)))
        ready = subprocess.run(
            [*_in(hub), sys.executable, "-c", f"import sweeping; sweeping.wait_for_workers({address!r}, 2, 120)"],
            cwd=os.path.dirname(__file__),
            timeout=150,
        )
        assert ready.returncode == 0
        out = tmp_path / "netns"
        client = subprocess.Popen(
            [*_in(hub), sys.executable, "-m", "fleet.cli", *sweeping.SWEEP, "--out", str(out), "--scheduler", address],
            cwd=sweeping.ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        with contextlib.ExitStack() as stack:
            stack.callback(lambda: client.poll() is None and client.kill())
            at_kill = sweeping.wait_rows(out / CSV, 5, client)
            sweeping.kill(procs[2])  # worker b, nanny and all, mid-sweep
            killed_at = time.monotonic()
            stdout, stderr = client.communicate(timeout=180)
        assert 5 <= at_kill < 20, f"the sweep was not under way when the worker was killed ({at_kill} rows)"
        assert client.returncode == 0, stderr
        assert "20 runs, 0 already in" in stdout and f"20 to run on {address}" in stdout
        rows = read_rows(out)
        assert len(rows) == 20 and sweeping.rows(out) == local_sweep.rows
        assert len({r["worker"] for r in rows}) == 2  # both workers ran runs ...
        assert len({r["worker"] for r in rows[at_kill + 1 :]}) == 1  # ... and one (a result in flight aside) after
        assert time.monotonic() - killed_at < 180
    finally:
        for proc in procs:
            sweeping.kill(proc)
