"""Fault injection in shortened dry runs (4 drones, one letter): each failsafe's mode sequence, the rest go on,
every drone ends on the ground, no collision."""

from __future__ import annotations

import pytest

from fleet.dryrun import DryRunFaults, mission_of, spawned_dry_run as dry_run

pytestmark = pytest.mark.timeout(150)
NORMAL = ["CONNECTED", "TAKING_OFF", "PLANNER", "LANDING", "LANDED"]
FAILSAFE = ["CONNECTED", "TAKING_OFF", "PLANNER", "HOVER", "LANDING", "LANDED"]


def _run(tmp_path, faults, hold_s=14.0, failsafe={}):
    s = dry_run(4, tmp_path, mission=mission_of("S", 4, hold_s=hold_s), faults=faults, failsafe=failsafe)
    assert s["collisions"] == 0, s["collision_pairs"]
    assert s["rrd_verified"], s["rrd_verify_output"]
    return s


def _final_heights(out, rrd):
    from fleet.replay import load_flight

    data = load_flight(out / rrd)
    return dict(zip(data.names, data.p[-1, :, 2].astype(float)))


def test_body_lost_planner_dead_planner_hung(tmp_path):
    faults = DryRunFaults(lose_body={"tello1": (5.0, 1e9)}, planner_kill={"tello2": 5.0}, planner_stop={"tello3": 5.0})
    s = _run(tmp_path, faults)
    assert s["modes"]["tello1"] == FAILSAFE
    assert s["modes"]["tello2"] == FAILSAFE
    assert s["modes"]["tello3"] == FAILSAFE
    assert s["modes"]["tello4"] == NORMAL  # the rest go on to the mission's end
    text = "\n".join(s["failsafe_events"])
    assert "tello1: PLANNER → HOVER: body untracked" in text
    assert "tello2: PLANNER → HOVER: planner dead" in text
    # a SIGSTOPped planner loses its liveliness token after ≈ 0.75 × its lease, before the dry run's
    # planner_timeout_s (1.5 s) would call it silent: either way it is the planner rule
    assert "tello3: PLANNER → HOVER: planner" in text
    heights = _final_heights(tmp_path, s["rrd"])
    # tello1's body stays untracked, so mocap holds its last airborne pose; its LANDED comes from the drone's
    # 'ok' to 'land', which the simulated Tello sends at touchdown
    assert heights.pop("tello1") > 0.5
    assert all(z < 0.05 for z in heights.values())


def test_drone_silent_battery_critical_geofence(tmp_path):
    faults = DryRunFaults(
        sim=("tello1:silent_after=16", "tello2:battery=18"), sim_params=("command_timeout=3", "drain_flying=0.4"),
        offset={"tello3": (6.0, (3.0, 0.0, 0.0))},
    )
    s = _run(tmp_path, faults, failsafe={"battery_takeoff_min": 16.0, "battery_critical": 15.0})
    assert s["modes"]["tello1"][-1] == "LOST" and "PLANNER" in s["modes"]["tello1"]
    assert s["modes"]["tello2"] == NORMAL  # battery: straight to landing
    assert s["modes"]["tello3"] == NORMAL  # geofence: stop (hover sticks) and land
    assert s["modes"]["tello4"] == NORMAL
    text = "\n".join(s["failsafe_events"])
    assert "tello1: PLANNER → LOST: silent" in text
    assert "tello2: PLANNER → LANDING: battery" in text
    assert "tello3: PLANNER → LANDING: outside the geofence" in text
    heights = _final_heights(tmp_path, s["rrd"])
    assert heights["tello1"] < 0.05  # the silent drone's own command timeout landed it; the others avoided it
    assert all(z < 0.05 for z in heights.values())


def test_mocap_stale_hovers_all_then_lands(tmp_path):
    s = _run(tmp_path, DryRunFaults(mocap_pause=(5.0, 9.0)))
    assert s["modes"] == {f"tello{k}": FAILSAFE for k in range(1, 5)}
    text = "\n".join(s["failsafe_events"])
    assert text.count(": hover") == 4 and text.count("mocap stale for") >= 8
    assert s["mocap_frames_filtered"] > 300  # ≈ 4 s × 120 Hz withheld
