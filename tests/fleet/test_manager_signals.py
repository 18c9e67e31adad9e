"""Two SIGINTs to a dry run (the `tello-fleet dryrun` process) are an emergency (motors cut), and the recording is
still verified. One Ctrl-C, typed at a terminal, is tests/fleet/test_console.py's. Every wait is bounded."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


def _interrupted_run(tmp_path, signals: int):
    err = tmp_path / "stderr.txt"
    with open(err, "wb") as fh:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "fleet.cli",
                "dryrun",
                "--drones",
                "3",
                "--mission",
                "S",
                "--hold",
                "30",
                "--out",
                str(tmp_path / "out"),
            ],
            stdout=subprocess.PIPE,
            stderr=fh,
        )
    try:
        deadline = time.monotonic() + 60
        while "pre-flight PASS" not in err.read_text() and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
        assert "pre-flight PASS" in err.read_text(), err.read_text()[-2000:]
        time.sleep(7.0)  # take-off (≈ 3 s) and a few seconds of the mission
        for _ in range(signals):
            proc.send_signal(signal.SIGINT)
            time.sleep(0.3)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    return proc.returncode, summary, out.decode()


def test_second_interrupt_is_an_emergency(tmp_path):
    code, s, _ = _interrupted_run(tmp_path, 2)
    assert s["exit_code"] == 130
    for k in (1, 2, 3):
        assert s["modes"][f"tello{k}"][-2:] == ["LANDING", "EMERGENCY"]
    assert any("second interrupt: emergency" in e for e in s["failsafe_events"])
    assert s["rrd_verified"] and s["collisions"] == 0
