"""What the sweep tests share: the 20-run sweep they all run, the CLI in a subprocess, a Dask cluster of real
`dask scheduler` / `dask worker` processes, and rows compared without their timings."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from fleet.offline.sweep.store import read_rows
from fleet.offline.sweep.task import TIMING

ROOT = Path(__file__).resolve().parents[2]
# 2 × 2 settings × 5 seeds of a 3 s, 50-robot butterfly: 20 runs of ≈ 0.2 s
SWEEP = ["sweep", "butterfly", "--duration", "3", "--seeds", "5", "--param", "k_a=20,30", "--param", "t_eval=0.3,0.5"]
ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MPLBACKEND": "Agg"}


def cli(args: Sequence[str], *, prefix: Sequence[str] = (), timeout: float = 240) -> subprocess.CompletedProcess[str]:
    """`tello-fleet ARGS` in a fresh interpreter (after `prefix`, e.g. `ip netns exec NS`)."""
    return subprocess.run(
        [*prefix, sys.executable, "-m", "fleet.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )


def rows(directory: Path) -> dict[str, str]:
    """run_id → the row without its timings, as JSON text (NaN compares equal as text)."""
    return {
        r["run_id"]: json.dumps({k: v for k, v in r.items() if k not in TIMING}, sort_keys=True)
        for r in read_rows(directory)
    }


def dask(*args: str, prefix: Sequence[str] = ()) -> subprocess.Popen[bytes]:
    """A `dask ...` command (the scheduler or a worker) in its own session, so it and its children die together."""
    return subprocess.Popen(
        [*prefix, sys.executable, "-m", "dask", *args],
        cwd=ROOT,
        env={**os.environ, **ONE_THREAD},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )


def kill(proc: subprocess.Popen[bytes]) -> None:
    """SIGKILL the process and its session (a worker's nanny and the worker it spawned)."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)


def wait_for_workers(address: str, count: int, timeout: float = 120) -> None:
    from distributed import Client

    with Client(address, timeout=timeout) as client:
        client.wait_for_workers(count, timeout=timeout)


@contextlib.contextmanager
def loopback_cluster(tmp: Path, workers: int = 2) -> Iterator[str]:
    """`dask scheduler` and `workers` × `dask worker --nthreads 1` on 127.0.0.1; the scheduler's address."""
    info = tmp / "scheduler.json"
    procs = [dask("scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file", str(info))]
    try:
        deadline = time.monotonic() + 60
        while not info.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        procs += [dask("worker", address, "--nthreads", "1", "--no-dashboard") for _ in range(workers)]
        wait_for_workers(address, workers)
        yield address
    finally:
        for proc in procs:
            kill(proc)


def wait_rows(path: Path, count: int, proc: subprocess.Popen[Any], timeout: float = 120) -> int:
    """Wait until the CSV at `path` holds `count` rows (or the process ended); the rows it holds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        lines = path.read_text().count("\n") - 1 if path.exists() else 0
        if lines >= count or proc.poll() is not None:
            return lines
        time.sleep(0.02)
    return -1
