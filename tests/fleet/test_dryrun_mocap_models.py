"""Motive's rigid bodies changed mid-flight, in a shortened dry run (4 drones, one letter): two bodies' streaming
ids exchanged, a body re-created under a new id, a body renamed — as Motive streams it (the frame params' bit
"tracked models changed", new model definitions). The affected drones hover until their identity is confirmed
again and resume, or land; no collision, every drone down. Times are simulator seconds (see
test_dryrun_failsafes: the mission starts 5–15 s after sim-tellos here)."""

from __future__ import annotations

import pytest

from fleet.commands.dryrun.world import DryRunFaults, mission_of
from fleet.commands.dryrun.world import spawned_dry_run as dry_run

pytestmark = [pytest.mark.slow, pytest.mark.timeout(170)]
SWAP_AT, RECREATE_AT, RENAME_AT = 18.0, 22.0, 26.0  # [s] simulator time
RESUMED = ["CONNECTED", "TAKING_OFF", "PLANNER", "HOVER", "PLANNER", "LANDING", "LANDED"]
LANDED_EARLY = ["CONNECTED", "TAKING_OFF", "PLANNER", "HOVER", "LANDING", "LANDED"]


def test_id_swap_recreated_body_and_rename_mid_flight(tmp_path):
    faults = DryRunFaults(
        sim=(
            f"mocap:swap_after={SWAP_AT},swap_a=1,swap_b=2,recreate_after={RECREATE_AT},recreate=3,"
            f"rename_after={RENAME_AT},rename=4",
        )
    )
    s = dry_run(4, tmp_path, mission=mission_of("S", 4, hold_s=26.0), faults=faults)
    assert s["sim_mission_start_s"] < SWAP_AT - 1.0, "the simulator's faults came before the mission started"
    assert s["collisions"] == 0, s["collision_pairs"]
    assert s["rrd_verified"], s["rrd_verify_output"]
    assert s["not_landed"] == {}
    for name in ("tello1", "tello2", "tello3"):  # renumbered: hover until confirmed, then planner control again
        assert s["modes"][name] == RESUMED, (name, s["modes"][name])
    assert s["modes"]["tello4"] == LANDED_EARLY  # its body is gone under its name: it hovers, then lands
    text = "\n".join(s["failsafe_events"])
    assert "tello1: PLANNER → HOVER: identity in doubt (rigid body 1 'tello1' → 2 'tello1')" in text
    assert "tello2: PLANNER → HOVER: identity in doubt (rigid body 2 'tello2' → 1 'tello2')" in text
    assert "tello3: PLANNER → HOVER: identity in doubt (rigid body 3 'tello3' → 107 'tello3')" in text
    assert "tello4: PLANNER → HOVER: body untracked" in text
    watch = "\n".join(s["mocap_watchdog_events"])
    for name, change in (("tello1", "1 'tello1' → 2"), ("tello2", "2 'tello2' → 1"), ("tello3", "3 'tello3' → 107")):
        assert f"IDENTITY {name} raised: rigid body {change} '{name}'" in watch
        assert f"IDENTITY {name} cleared: identity confirmed again (rigid body {change}" in watch
    assert s["mocap_frames_received"] == s["mocap_frames_sent"], "every frame the server sent was read"
    assert s["d_min"] > 0.2
