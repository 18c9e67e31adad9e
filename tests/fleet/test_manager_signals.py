"""Ctrl-C in a dry run (the `tello-fleet dryrun` process): once lands every drone and still leaves a verified
.rrd; twice is an emergency (motors cut). Every wait is bounded."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import pytest

from fleet.recording import verify_rrd
from fleet.replay import load_flight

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


def test_one_interrupt_lands_every_drone_and_leaves_a_verified_recording(tmp_path):
    code, s, out = _interrupted_run(tmp_path, 1)
    assert code == 1 and s["exit_code"] == 130 and "dryrun:" in out
    assert s["modes"] == {f"tello{k}": ["CONNECTED", "TAKING_OFF", "PLANNER", "LANDING", "LANDED"] for k in (1, 2, 3)}
    assert any("interrupt: landing every drone" in e for e in s["failsafe_events"])
    assert s["duration_s"] < 25.0  # well before the mission's 30 s hold ended
    rrd = tmp_path / "out" / s["rrd"]
    ok, text = verify_rrd(rrd)
    assert ok, text
    data = load_flight(rrd)
    assert s["collisions"] == 0 and float(data.p[-1, :, 2].max()) < 0.05


def test_second_interrupt_is_an_emergency(tmp_path):
    code, s, _ = _interrupted_run(tmp_path, 2)
    assert s["exit_code"] == 130
    for k in (1, 2, 3):
        assert s["modes"][f"tello{k}"][-2:] == ["LANDING", "EMERGENCY"]
    assert any("second interrupt: emergency" in e for e in s["failsafe_events"])
    assert s["rrd_verified"] and s["collisions"] == 0
