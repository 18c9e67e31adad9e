"""`fly` refuses a bad set-up with one line naming the culprit and exit code 2, before any take-off: a drone
that never answers, Motive unreachable, an output directory that cannot be written or is (nearly) full, a
failsafe threshold that would switch its failsafe off."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(120)


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    return subprocess.run(
        [sys.executable, "-m", "fleet.cli", *args], capture_output=True, text=True, env=env, timeout=timeout
    )


@pytest.fixture()
def lab(tmp_path: Path) -> Path:
    path = tmp_path / "lab.toml"
    assert _cli("init", "--sim", "--drones", "1", str(path)).returncode == 0
    return path


def _one_line(proc: subprocess.CompletedProcess, pattern: str) -> None:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("tello-fleet fly: error:")]
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr[-800:]
    assert "Traceback" not in proc.stderr and re.search(pattern, lines[0]), lines


def test_motive_unreachable(lab: Path, tmp_path: Path) -> None:
    _one_line(
        _cli("fly", str(lab), "--out", str(tmp_path / "out")), r"mocap: Motive at 127\.0\.0\.1:1510 did not answer"
    )


def test_output_directory_not_writable_or_full(lab: Path, tmp_path: Path) -> None:
    _one_line(
        _cli("fly", str(lab), "--out", "/proc/tello-fleet-out"),
        r"output directory '/proc/tello-fleet-out' is not writable",
    )
    full = tmp_path / "full.toml"
    full.write_text(lab.read_text().replace("out_min_free_mb = 200.0", "out_min_free_mb = 1000000.0"))
    _one_line(
        _cli("fly", str(full), "--out", str(tmp_path)),
        rf"output directory '{tmp_path}' has \d+ MB free, below failsafe.out_min_free_mb = 1e\+06 MB",
    )


def test_failsafe_threshold_beyond_its_bound(lab: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(lab.read_text().replace("link_timeout_s = 1.5", "link_timeout_s = 1e6"))
    _one_line(
        _cli("fly", str(bad), "--out", str(tmp_path)),
        r"bad\.toml: failsafe\.link_timeout_s: must be at most 5 s .*got 1000000\.0",
    )


def test_drone_that_never_answers(lab: Path, tmp_path: Path) -> None:
    """sim-tellos serves the mocap, its drone never answers (silent from the start)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "fleet.cli",
            "sim-tellos",
            "--count",
            "1",
            "--base-port",
            "12001",
            "--mocap-port",
            "1510",
            "--fault",
            "tello1:silent_after=0",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        time.sleep(3.0)
        assert sim.poll() is None
        t0 = time.monotonic()
        proc = _cli("fly", str(lab), "--out", str(tmp_path / "out"))
        _one_line(proc, r"connect: drone 'tello1' at 127\.0\.0\.2:12001: no 'ok' to 'command' in \d+ tries over 5 s")
        assert time.monotonic() - t0 < 30
    finally:
        sim.terminate()
        sim.wait(10)
