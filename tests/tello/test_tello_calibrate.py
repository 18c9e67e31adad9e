"""Calibration: step tests recover a simulated drone's gains and time constants; the TOML table writer."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import pytest

from fleet.hub.calibrate import (
    CalibrationPlan,
    calibration_values,
    fit_axes,
    fit_step,
    pose_reader,
    run_step_tests,
    step_response,
    update_calibration_text,
    write_calibration,
)
from planner.errors import InputError
from sim_backend.tello_model import TelloParams
from sim_backend.world import World, line_start
from tello.sdk import Command

TRUE = TelloParams(
    gain_xy=0.7, tau_xy=0.35, delay_xy=0.3, gain_z=0.45, tau_z=0.25, delay_z=0.2, gain_yaw=1.3, tau_yaw=0.18
)


def steps_on(world: World, plan: CalibrationPlan, seed: int = 3) -> dict:
    """The plan's step tests flown by drone 0 of `world` on its own clock, poses with 1 mm / 0.3° noise; the fits."""
    world.command(0, Command("takeoff"))
    world.step_to(4.0)
    rng = np.random.default_rng(seed)
    exact = pose_reader(world, 1, lambda: world.t)

    def noisy():
        p, yaw = exact()
        return p + rng.normal(0, 0.001, 3), yaw + rng.normal(0, math.radians(0.3))

    records = run_step_tests(
        plan,
        lambda rc: world.command(0, Command("rc", rc)),
        noisy,
        clock=lambda: world.t,
        sleep=lambda dt: world.step_to(world.t + dt),
    )
    assert [r.test.name for r in records] == [t.name for t in plan.tests()]
    return fit_axes(records)


@pytest.mark.slow
def test_tello_calibrate_recovers_gains_and_time_constants_under_mocap_noise() -> None:
    """All three axes on a simulated clock, poses through the world's PoseSource with 1 mm / 0.3° noise."""
    world = World(["tello7"], line_start(1), yaw0=2.5, params=TRUE)
    axes = steps_on(world, CalibrationPlan(duration=2.0, settle=1.0))
    # yaw's 2.9 rad/s² first rise is near its 3.14 rad/s² limit: a limited rise reads as ≈ 30 ms of dead time
    cases = (("xy", 0.7, 0.35, 0.3, 0.02), ("z", 0.45, 0.25, 0.2, 0.02), ("yaw", 1.3, 0.18, 0.0, 0.05))
    for axis, gain, tau, delay, tol in cases:
        assert axes[axis].gain == pytest.approx(gain, rel=0.10), axis
        assert axes[axis].tau == pytest.approx(tau, rel=0.10), axis
        assert axes[axis].delay == pytest.approx(delay, abs=tol), axis
    assert world.state.rc[0].tolist() == [0, 0, 0, 0]  # the plan ends with the sticks centred
    p_end = world.pose(0)[0]
    assert np.linalg.norm(p_end[:2]) < 0.1  # stepped both ways: back near the start


def test_tello_calibrate_measures_a_tellos_dead_time() -> None:
    """A Tello's reported velocity is still 0 ≈ 0.3 s after a command (DJITelloPy#96): gain 1.2, τ 0.8 s and
    dead time 0.3 s come back within 3 %, 5 % and 20 ms (the fit's model is the simulator's)."""
    world = World(["tello3"], line_start(1), yaw0=-1.0, params=TelloParams(gain_xy=1.2, tau_xy=0.8, delay_xy=0.3))
    xy = steps_on(world, CalibrationPlan(axes=("xy",)))["xy"]
    assert xy.gain == pytest.approx(1.2, rel=0.03) and xy.tau == pytest.approx(0.8, rel=0.05)
    assert xy.delay == pytest.approx(0.3, abs=0.02)
    assert all(f.delay == pytest.approx(0.3, abs=0.03) for f in xy.fits)  # each step on its own too
    values = calibration_values({"xy": xy}, WHEN)
    assert values["delay_xy"] == pytest.approx(0.3, abs=0.02)


def test_tello_calibrate_refuses_a_fit_at_its_bounds() -> None:
    """A drone that hardly moves in the step (a τ longer than any Tello's) is no calibration to write."""
    t = np.arange(0, 2.0, 0.01)
    x = step_response(t, 0.0, 0.0, 0.4, 40.0, 0.0)
    with pytest.raises(InputError, match="at the fit's bound"):
        fit_step(t, x + np.random.default_rng(1).normal(0, 0.0005, t.size), rc=40)


def test_tello_calibrate_fit_step_finds_delay_and_initial_velocity() -> None:
    t = np.arange(0, 2.0, 0.01)
    x = step_response(t, 0.1, 0.05, -0.3, 0.4, 0.08)  # rc −60 on a 0.5 m/s drone, 80 ms dead time
    fit = fit_step(t, x + np.random.default_rng(0).normal(0, 0.0005, t.size), rc=-60)
    assert fit.gain == pytest.approx(0.5, rel=0.03) and fit.tau == pytest.approx(0.4, rel=0.05)
    assert fit.delay == pytest.approx(0.08, abs=0.02) and fit.rmse < 0.001
    with pytest.raises(InputError, match="≥ 20 samples"):
        fit_step(t[:5], x[:5], rc=40)


def test_tello_calibrate_plan_rejects_bad_values() -> None:
    with pytest.raises(InputError, match="axes"):
        CalibrationPlan(axes=("roll",))
    with pytest.raises(InputError, match="amplitude"):
        CalibrationPlan(amplitude=150)


CONFIG = """# lab config
[fleet]
drones = ["tello1", "tello2"]   # keep this comment

[calibration.tello1]
gain_xy = 1.0
old_key = "gone after the rewrite"

[calibration.tello1.notes]
text = "sub-tables stay"

[calibration.tello2]
gain_xy = 0.9
"""
WHEN = datetime(2026, 5, 1, 12, 0, 0, tzinfo=UTC)


def test_tello_calibrate_toml_replaces_only_its_table() -> None:
    values = {"gain_xy": 0.81, "tau_xy": 0.42, "calibrated_at": WHEN}
    new = update_calibration_text(CONFIG, "tello1", values)
    doc = tomllib.loads(new)
    assert doc["calibration"]["tello1"] == {**values, "notes": {"text": "sub-tables stay"}}
    assert doc["calibration"]["tello2"] == {"gain_xy": 0.9} and doc["fleet"]["drones"] == ["tello1", "tello2"]
    head = CONFIG[: CONFIG.index("[calibration.tello1]")]
    tail = CONFIG[CONFIG.index("[calibration.tello1.notes]") :]
    assert new.startswith(head) and new.endswith(tail)  # the rest byte for byte, comments included


def test_tello_calibrate_toml_appends_a_new_table_and_writes_files(tmp_path: Path) -> None:
    path = tmp_path / "lab.toml"
    write_calibration(path, "tello3", {"gain_xy": 0.75, "calibrated_at": WHEN})  # no file yet
    assert tomllib.loads(path.read_text())["calibration"]["tello3"]["gain_xy"] == 0.75
    path.write_text(CONFIG)
    write_calibration(path, "tello3", {"gain_xy": 0.7})
    text = path.read_text()
    assert text.startswith(CONFIG) and tomllib.loads(text)["calibration"]["tello3"] == {"gain_xy": 0.7}
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize(
    ("text", "drone", "culprit"),
    [
        ("[fleet\n", "tello1", "lab.toml: not valid TOML"),
        ("calibration = 3\n", "tello1", "cannot add"),
        ("calibration.tello1.gain_xy = 1\n", "tello1", "cannot"),
        ("", "tello 1", "bare TOML key"),
    ],
)
def test_tello_calibrate_toml_refuses_what_it_cannot_rewrite(text: str, drone: str, culprit: str) -> None:
    with pytest.raises(InputError, match=culprit):
        update_calibration_text(text, drone, {"gain_xy": 1.0}, source="lab.toml")


def test_tello_calibrate_values_cover_the_axes_run() -> None:
    records = []
    t = np.arange(0, 2.0, 0.01)
    from fleet.hub.calibrate import AXES, StepRecord

    for test in AXES["xy"]:
        rc = 40 * test.sign
        records.append(StepRecord(test, rc, t, step_response(t, 0.0, 0.0, 0.8 * rc / 100, 0.3, 0.0)))
    values = calibration_values(fit_axes(records), WHEN)
    assert set(values) == {"gain_xy", "tau_xy", "delay_xy", "calibrated_at"}
    assert values["gain_xy"] == pytest.approx(0.8, rel=1e-3) and values["tau_xy"] == pytest.approx(0.3, rel=1e-3)


@pytest.mark.slow
def test_tello_calibrate_cli_against_a_simulated_drone(tmp_path: Path) -> None:
    """`tello-fleet calibrate --sim`: djitellopy link, rc socket, UDP simulator, fit, TOML (xy axis only)."""
    config = tmp_path / "lab.toml"
    config.write_text(CONFIG)
    cmd = [
        sys.executable,
        "-m",
        "fleet.cli",
        "calibrate",
        "tello2",
        "--sim",
        "--config",
        str(config),
        "--param",
        "gain_xy=1.2",
        "--param",
        "tau_xy=0.8",
        "--param",
        "tello2:delay_xy=0.3",
        "--axes",
        "xy",
        "--duration",
        "2.5",
        "--settle",
        "1.5",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    if proc.returncode == 1 and "8889" in proc.stderr:
        pytest.skip("djitellopy's UDP 8889 is taken by another process")
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "tello2 xy: gain" in proc.stdout
    doc = tomllib.loads(config.read_text())
    cal = doc["calibration"]["tello2"]
    assert cal["gain_xy"] == pytest.approx(1.2, rel=0.05) and cal["tau_xy"] == pytest.approx(0.8, rel=0.10)
    # on the wire: the rc socket, the simulator's physics period and the mocap's frame add a few ms at most
    assert cal["delay_xy"] == pytest.approx(0.3, abs=0.04)
    assert doc["calibration"]["tello1"]["gain_xy"] == 1.0 and doc["fleet"]["drones"] == ["tello1", "tello2"]
