"""The short flight several modules read: `tello-fleet dryrun --drones 3 --mission S --hold 10` run once per
session in a pipe (tests/fleet/test_dryrun_flight.py checks the flight, test_replan.py replays its recording,
test_console.py its plain console lines)."""

from __future__ import annotations

import fcntl
import json
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

SHORT_FLIGHT = ["dryrun", "--drones", "3", "--mission", "S", "--hold", "10"]


@dataclass(frozen=True)
class Flight:
    out: Path  # the dry run's output directory
    summary: dict[str, Any]  # its summary.json
    stdout: str  # what it printed in the pipe
    code: int  # its exit code

    @property
    def rrd(self) -> Path:
        return self.out / self.summary["rrd"]


@pytest.fixture(scope="session")
def short_flight(tmp_path_factory, turn_lock) -> Flight:
    """A flight in which every drone flew the mission under its planner. On a loaded machine a simulated Tello's
    take-off reply can be lost (djitellopy then reads another command's reply); that flight is flown again, once."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    with turn_lock("cpu.lock", fcntl.LOCK_SH):  # a dry run's share of the CPU (tests/conftest.py)
        return _fly(tmp_path_factory, env)


def _fly(tmp_path_factory, env: dict[str, str]) -> Flight:
    for _ in range(2):
        out = tmp_path_factory.mktemp("short-flight")
        proc = subprocess.run(
            [sys.executable, "-m", "fleet.cli", *SHORT_FLIGHT, "--out", str(out)],
            capture_output=True,
            text=True,
            env=env,
            timeout=170,
        )
        assert (out / "summary.json").is_file(), proc.stderr[-3000:]
        flight = Flight(out, json.loads((out / "summary.json").read_text()), proc.stdout, proc.returncode)
        if all("PLANNER" in modes for modes in flight.summary["modes"].values()):
            break
    return flight
