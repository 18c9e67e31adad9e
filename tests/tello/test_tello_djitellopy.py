"""Unmodified djitellopy against simulated Tellos: one drone, three at once, and a dead drone's error.

djitellopy binds UDP 8889/8890 on all interfaces, so the flight runs in a subprocess (tests/tello/djitellopy_flight.py)
that reports what it measured as JSON; it is skipped when another process holds those ports.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # three djitellopy flights end to end in a subprocess
SCRIPT = Path(__file__).with_name("djitellopy_flight.py")


@pytest.fixture(scope="module")
def flight() -> dict:
    proc = subprocess.run(
        [sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=120, cwd=Path(__file__).parents[2]
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if "skip" in result:
        pytest.skip(result["skip"])
    return result


def test_tello_djitellopy_single_drone_session(flight: dict) -> None:
    s = flight["single"]
    assert (
        s["state_bat"] >= 95 and s["state_h0"] == 0
    )  # after the drone link's flight (run first) and s["state_yaw"] == 0  # state fields via get_*()
    assert 75 <= s["h_after_takeoff"] <= 100  # cm, read from the state stream after takeoff()
    dx, dy, _ = s["moved"]
    assert dx > 0.6 and abs(dy) < 0.01  # facing +x, rc forward 50 for 2 s moved it along +x
    assert s["vgx_seen"] > 0
    assert 90 <= s["battery_query"] <= 100 and s["sdk"] == "20" and s["sn"] == "0TQZSIM0000001"
    assert s["h_after_land"] == 0 and s["mode_after_land"] == flight["landed"]


def test_tello_djitellopy_three_drones_through_the_drone_link(flight: dict) -> None:
    t = flight["three"]
    assert t["takeoff_all_s"] < 4.0  # in parallel: one takeoff takes ≈ 2.4 s
    assert t["modes_after_idle"] == [flight["flying"]] * 3  # the keep-alive beat the 4 s command timeout
    facing = [(1, 0), (0, 1), (-1, 0)]  # yaw 0, 90°, 180°: forward stick moves each its own way
    for (dx, dy, _), (fx, fy) in zip(t["moved"], facing, strict=True):
        assert dx * fx + dy * fy > 0.4 and abs(dx * fy - dy * fx) < 0.01
    assert all(95 <= b <= 100 for b in t["batteries"])
    assert t["status"] == {f"tello{k}": [True, True] for k in (1, 2, 3)}
    assert t["modes_after_land"] == [flight["landed"]] * 3


def test_tello_djitellopy_dead_drone_is_reported_with_name_and_address(flight: dict) -> None:
    d = flight["dead"]
    assert "drone 'ghost' at 127.0.0.250:9" in d["error"] and "over 1 s (no reply)" in d["error"]
    assert list(d["failures"]) == ["ghost"] and d["seconds"] < 3.0
