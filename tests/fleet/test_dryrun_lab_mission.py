"""The main job: the full lab mission in a dry run — 10 simulated Tellos from a 0.5 m line form S, Y, S, U
(25 s each) through every real process and socket on loopback, on this 2-core machine."""

from __future__ import annotations

import pytest

from fleet.commands.dryrun.world import spawned_dry_run
from fleet.hub.recording import verify_rrd

pytestmark = [pytest.mark.slow, pytest.mark.timeout(420)]


def test_full_lab_mission(tmp_path):
    s = spawned_dry_run(10, tmp_path)
    assert s["exit_code"] == 0 and s["sim_exit_code"] == 0
    assert s["collisions"] == 0 and s["d_min"] >= 0.2
    assert [shape["label"] for shape in s["shapes"]] == ["S", "Y", "S", "U"]
    for shape in s["shapes"]:
        assert shape["time_to_enter_s"] is not None and shape["time_to_enter_s"] < 25.0, shape
    assert s["failsafe_events"] == []
    # nor a mocap watchdog: a full collection as the drones took off once held the manager 0.23 s, and the rate
    # of the frames bunched behind it went out of its band (common.realtime.settle)
    assert s["mocap_watchdog_events"] == []
    assert all(modes[-1] == "LANDED" for modes in s["modes"].values())
    # nothing lost: every frame the fake server sent while the manager listened was received, published,
    # delivered on the bus and logged
    assert s["mocap_frames_missed"] == s["mocap_frames_unsent"]  # every gap is one the server made
    assert (
        s["mocap_frames_sent"]
        == s["mocap_frames_received"]
        == s["states_published"]
        == s["states_received"]
        == s["states_logged"]
    )
    assert s["mocap_frames_sent_outside"] <= 3  # in flight when the manager disconnected
    assert s["mocap_frames_received"] > 100 * s["duration_s"]
    ok, text = verify_rrd(tmp_path / s["rrd"])
    assert ok, text
    low = [
        (shape["label"], round(shape["entering_rate_max"], 2))
        for shape in s["shapes"]
        if shape["entering_rate_max"] < 0.9
    ]
    # the second S at 0.8 (two drones left by the Y's stem across its bottom stroke, each aiming at the occupied
    # cell between them) was a nearest-free-cell search confined to a ring narrower than r_a: fixed, no xfail
    assert not low, f"a letter's entering rate below 0.9: {low}"
