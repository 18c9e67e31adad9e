"""A short dry run end to end (3 drones, letter S; the session's `short_flight`, tests/fleet/conftest.py): real
processes and sockets on loopback, then its replay."""

from __future__ import annotations

import json

import pytest

from fleet.hub.flight_report import write_report
from fleet.hub.recording import verify_rrd
from fleet.offline.replay import load_flight

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]
NORMAL = ["CONNECTED", "TAKING_OFF", "PLANNER", "LANDING", "LANDED"]


@pytest.fixture(scope="module")
def flight(short_flight):
    assert short_flight.code == 0, short_flight.stdout[-2000:]
    return short_flight.out, short_flight.summary


def test_short_dry_run_lands_every_drone_without_collision(flight):
    out, s = flight
    assert s["exit_code"] == 0 and s["sim_exit_code"] == 0
    assert s["collisions"] == 0 and s["d_min"] > 0.2
    assert s["modes"] == {f"tello{k}": NORMAL for k in (1, 2, 3)}
    assert s["failsafe_events"] == []
    assert all(row["ok"] for row in s["preflight"]) and len(s["preflight"]) == 1 + 5 * 3
    assert 10.0 <= s["duration_s"] < 50.0
    (shape,) = s["shapes"]
    assert shape["label"] == "S" and shape["entering_rate_max"] >= 0.9 and shape["time_to_enter_s"] < 10.0
    assert json.loads((out / "summary.json").read_text())["collisions"] == 0
    assert {"trajectories.png", "metrics.png", "shapes.png"} <= {p.name for p in out.iterdir()}


def test_nothing_is_lost_end_to_end(flight):
    _, s = flight
    assert s["mocap_frames_received"] > 100 * s["duration_s"]  # 120 Hz stream
    assert s["mocap_frames_missed"] == s["mocap_frames_unsent"]  # every gap is one the server made
    # the fake server's own log: every frame it sent while the manager listened arrived (at most a frame or two
    # were in flight when the manager disconnected)
    assert (
        s["mocap_frames_sent"]
        == s["mocap_frames_received"]
        == s["states_published"]
        == s["states_received"]
        == s["states_logged"]
    )
    assert s["mocap_frames_sent_outside"] <= 3
    assert s["frames_logged"] == s["states_logged"]


def test_recording_verifies(flight):
    out, s = flight
    ok, text = verify_rrd(out / s["rrd"])
    assert ok, text


def test_replay_report_matches_the_live_summary(flight, tmp_path):
    out, live = flight
    data = load_flight(out / live["rrd"])
    again = write_report(tmp_path, data, data.extra["r_cover"])
    for key in ("drones", "names", "duration_s", "frames_logged", "collisions", "d_min", "order_max", "modes"):
        assert again[key] == live[key], key
    for a, b in zip(again["shapes"], live["shapes"], strict=True):
        for key in ("entering_rate_max", "entering_rate_final", "coverage_rate_max", "coverage_rate_final"):
            assert a[key] == pytest.approx(b[key], abs=1e-12), key
    assert (tmp_path / "summary.json").is_file() and (tmp_path / "trajectories.png").is_file()
