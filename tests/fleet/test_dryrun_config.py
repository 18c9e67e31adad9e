"""`tello-fleet dryrun --config LAB.toml`: the lab's own config flown against simulated drones, its addresses
replaced by the simulator's; a config that fails to load is refused as `fly` refuses it."""

from __future__ import annotations

import subprocess
import sys

import pytest

from fleet.commands.dryrun.world import spawned_dry_run
from fleet.hub.config import load


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fleet.cli", *args], capture_output=True, text=True, timeout=60)


def test_a_bad_config_is_refused_as_fly_refuses_it(tmp_path):
    lab = tmp_path / "lab.toml"
    assert _cli("init", str(lab), "--drones", "2").returncode == 0
    lab.write_text(lab.read_text().replace('up_axis = "y"', 'up_axis = "x"'))
    fly, dry = _cli("fly", str(lab), "--out", str(tmp_path / "f")), _cli("dryrun", "--config", str(lab))
    assert fly.returncode == dry.returncode == 2
    line = f"{lab}: mocap.up_axis: must be 'y' or 'z', got 'x'"
    assert fly.stderr.strip().splitlines()[-1] == f"tello-fleet fly: error: {line}"
    assert dry.stderr.strip().splitlines()[-1] == f"tello-fleet dryrun: error: {line}"


@pytest.mark.slow
@pytest.mark.timeout(200)
def test_dryrun_flies_the_config_init_writes(tmp_path):
    lab = tmp_path / "lab.toml"
    assert _cli("init", str(lab), "--drones", "3").returncode == 0  # lab addresses (192.168.1.10k): replaced
    lab.write_text(lab.read_text().replace("hold_s = 25.0", "hold_s = 6.0"))  # the lab's mission, shorter
    cfg = load(lab)
    s = spawned_dry_run(3, tmp_path / "out", lab=cfg)
    assert s["names"] == ["tello1", "tello2", "tello3"] and s["exit_code"] == 0
    assert [sh["label"] for sh in s["shapes"]] == ["S", "Y", "S", "U"]  # that config's mission
    assert s["collisions"] == 0 and s["rrd_verified"]
    assert s["mission_s"] == pytest.approx(cfg.mission.duration)
    assert s["mocap_frames_received"] == s["mocap_frames_sent"] > 0
