"""Fault injection in shortened dry runs (4 drones, one letter): each failsafe's mode sequence, the rest go on,
every drone ends on the ground, no collision. Faults of the simulated world are in simulator time: the mission
starts 5–15 s after sim-tellos here (2 cores; the planners' start-up with TLS and the compiled kernel is most of
it) and must start ≥ 1 s before FAULT_AT (asserted), leaving ≥ 6 s of the 22 s letter after it."""

from __future__ import annotations

import pytest

from fleet.commands.dryrun.world import DryRunFaults, mission_of
from fleet.commands.dryrun.world import spawned_dry_run as dry_run

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]
FAULT_AT = 18.0  # [s] simulator time
NORMAL = ["CONNECTED", "TAKING_OFF", "PLANNER", "LANDING", "LANDED"]
FAILSAFE = ["CONNECTED", "TAKING_OFF", "PLANNER", "HOVER", "LANDING", "LANDED"]


def _run(tmp_path, faults, hold_s=22.0, failsafe=None):
    s = dry_run(4, tmp_path, mission=mission_of("S", 4, hold_s=hold_s), faults=faults, failsafe=failsafe or {})
    assert s["sim_mission_start_s"] < FAULT_AT - 1.0, "the simulator's faults came before the mission started"
    assert s["collisions"] == 0, s["collision_pairs"]
    assert s["rrd_verified"], s["rrd_verify_output"]
    return s


def _final_heights_and_max_x(out, rrd):
    from fleet.offline.replay import load_flight

    data = load_flight(out / rrd)
    return (
        dict(zip(data.names, data.p[-1, :, 2].astype(float), strict=True)),
        dict(zip(data.names, data.p[:, :, 0].max(axis=0).astype(float), strict=True)),
    )


def test_body_lost_planner_dead_planner_hung(tmp_path):
    faults = DryRunFaults(
        sim=(f"tello1:untracked_after={FAULT_AT}",), planner_kill={"tello2": 5.0}, planner_stop={"tello3": 5.0}
    )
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
    # the mission was cut short for three drones: aborted (exit 5), each named with the rule that ended its flight
    assert s["outcome"] == "aborted" and s["exit_code"] == 5
    aborts = {a["drone"]: a for a in s["aborts"]}
    assert sorted(aborts) == ["tello1", "tello2", "tello3"] and {a["by"] for a in aborts.values()} == {"failsafe"}
    assert "body untracked" in aborts["tello1"]["why"] and "planner dead" in aborts["tello2"]["why"]
    heights, _ = _final_heights_and_max_x(tmp_path, s["rrd"])
    # tello1's body stays untracked, so mocap holds its last airborne pose; its LANDED comes from the drone's
    # 'ok' to 'land', which the simulated Tello sends at touchdown
    assert heights.pop("tello1") > 0.5
    assert all(z < 0.05 for z in heights.values())


def test_drone_silent_battery_critical_geofence(tmp_path):
    faults = DryRunFaults(
        sim=("tello1:silent_after=22", "tello2:battery=18", f"tello3:drift_vx=0.8,drift_after={FAULT_AT}"),
        sim_params=("command_timeout=3", "drain_flying=0.4"),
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
    heights, x = _final_heights_and_max_x(tmp_path, s["rrd"])
    assert heights["tello1"] < 0.05  # the silent drone's own command timeout landed it; the others avoided it
    assert all(z < 0.05 for z in heights.values())  # the drifting one too, on the manager's land
    assert x.pop("tello3") > 3.7  # the geofence's x max: a real breach in the mocap data
    assert all(v < 3.0 for v in x.values())


def test_mocap_stale_hovers_all_then_lands(tmp_path):
    s = _run(tmp_path, DryRunFaults(sim=(f"mocap:pause_after={FAULT_AT},pause_for=4",)))
    assert s["modes"] == {f"tello{k}": FAILSAFE for k in range(1, 5)}
    text = "\n".join(s["failsafe_events"])
    assert text.count(": hover") == 4 and text.count("mocap stale for") >= 8
    assert s["mocap_frames_missed"] == s["mocap_frames_unsent"] == 480  # 4 s × 120 Hz never sent
    # the recording holds the mocap watchdog's view of the pause: each body's age and the rate, raised then cleared
    mocap = [e.split(":")[0] for e in s["mocap_watchdog_events"]]
    for subject in ["RATE", *(f"BODY_AGE tello{k}" for k in range(1, 5))]:
        raised, cleared = f"mocap watchdog {subject} raised", f"mocap watchdog {subject} cleared"
        assert mocap.count(raised) == mocap.count(cleared) == 1 and mocap.index(raised) < mocap.index(cleared), mocap
    assert s["mocap_frames_sent"] == s["mocap_frames_received"]
