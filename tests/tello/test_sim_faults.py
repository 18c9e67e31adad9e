"""Faults of the simulated world: a drone's drift (model and World), the --fault specs, and `tello-fleet sim-tellos`
putting body loss, a stream pause and drift on the wire in simulator time."""

from __future__ import annotations

import math
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from planner.errors import InputError
from sim_backend.tello_model import Await, Mode
from sim_backend.tello_sim import MOCAP, Faults, StreamFaults, parse_fault
from sim_backend.world import World, line_start
from tello.sdk import Command


def test_sim_faults_drift_moves_a_drone_off_the_floor_from_its_time_until_it_lands() -> None:
    world = World(["calm", "windy"], line_start(2), drift=[[0.0, 0.0, 0.0], [0.5, -0.2, 0.0]], drift_after=[0.0, 3.0])
    world.step_to(2.0)  # on the floor: no drift
    assert world.pose(1)[0].tolist() == [0.0, 0.5, 0.0]
    for i in (0, 1):
        assert world.command(i, Command("takeoff")) is Await.TAKEOFF
    world.step_to(2.995)  # airborne, before drift_after
    assert world.pose(1)[0][:2].tolist() == [0.0, 0.5]
    world.step_to(5.0)  # 401 steps of 5 ms from t = 3.0 on
    assert world.pose(1)[0][:2] == pytest.approx([0.5 * 2.005, 0.5 - 0.2 * 2.005], abs=1e-9)
    assert world.pose(0)[0][:2].tolist() == [0.0, 0.0]
    report = world.report(1)
    assert (report.vgx, report.vgy) == (0, 0) and np.all(world.state.v[1, :2] == 0.0)  # the drone does not know
    world.command(1, Command("land"))
    while Mode(world.state.mode[1]) is not Mode.LANDED:
        world.step_to(world.t + 0.005)
    landed = world.pose(1)[0]
    assert landed[0] > 0.5 * 2.005 + 0.5 * 1.0  # drifted on while descending from ≈ 0.9 m at 0.4 m/s
    world.step_to(world.t + 2.0)
    assert world.pose(1)[0].tolist() == landed.tolist()


def test_sim_faults_specs_and_their_refusals() -> None:
    name, f = parse_fault("tello1:untracked_after=12,untracked_for=4,drift_vx=0.8")
    assert (name, f) == ("tello1", Faults(untracked_after=12.0, untracked_for=4.0, drift_vx=0.8))
    assert f.untracked == (12.0, 16.0) and Faults().untracked is None
    assert parse_fault("tello2:untracked_after=3")[1].untracked == (3.0, math.inf)
    name, s = parse_fault(f"{MOCAP}:pause_after=12,pause_for=4")
    assert (name, s.pause) == ("mocap", (12.0, 16.0)) and StreamFaults().pause is None
    with pytest.raises(InputError, match="not key=value"):
        parse_fault("mocap:loss=0.5")  # a drone's key, not the stream's
    with pytest.raises(InputError, match="not key=value"):
        parse_fault("tello1:pause_after=1")
    with pytest.raises(InputError, match="untracked_after must be ≥ 0 s and untracked_for > 0 s"):
        parse_fault("tello1:untracked_after=2,untracked_for=0")
    with pytest.raises(InputError, match="pause_after"):
        parse_fault("mocap:pause_after=-1")
    with pytest.raises(InputError, match="drift"):
        parse_fault("tello1:drift_vy=inf")
    with pytest.raises(InputError, match="drift"):
        World(["a"], line_start(1), drift=[[0.0, 0.0]])


def _sim(*extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "sim-tellos", *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_sim_faults_sim_tellos_needs_the_mocap_for_mocap_faults() -> None:
    for fault in ("tello1:untracked_after=1", "mocap:pause_after=1"):
        proc = _sim("--count", "1", "--base-port", "0", "--fault", fault)
        _, err = proc.communicate(timeout=20)
        assert proc.returncode == 2 and "need --mocap-port" in err


def test_sim_faults_sim_tellos_streams_body_loss_pause_and_drift_in_simulator_time(sim_tellos) -> None:
    """tello1's body untracked over [1.0, 1.5) s, no frames over [2.0, 2.5) s, tello2 drifting +0.5 m/s in y from
    1.0 s on: seen by a NatNet client, on the frames' timestamps (simulator time)."""
    from mocap.client import NatNetClient

    t_launch = time.monotonic()
    frames: list = []
    lock = threading.Lock()
    drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        with sim_tellos(
            2,
            "--param",
            "takeoff_height=0.3",
            "--param",
            "climb_speed=0.6",
            "--param",
            "land_speed=0.6",
            "--fault",
            "tello1:untracked_after=1.0,untracked_for=0.5",
            "--fault",
            "mocap:pause_after=2,pause_for=0.5",
            "--fault",
            "tello2:drift_vy=0.5,drift_after=1.0",
        ) as (proc, port, endpoints):
            t0 = float(
                re.fullmatch(r"sim-tellos: simulator time 0 at monotonic ([\d.]+) s\n", proc.stderr.readline())[1]
            )
            assert t_launch < t0 < time.monotonic()  # the simulator's clock origin, on this host's monotonic clock
            tello2 = endpoints[1]
            drone.settimeout(3.0)
            with NatNetClient("127.0.0.1", command_port=port, up_axis="y") as client:
                client.connect()

                def collect(frame, _recv_ns) -> None:
                    with lock:
                        frames.append(frame)

                client.start(collect)
                for word in (b"command", b"takeoff"):
                    drone.sendto(word, tello2)
                    assert drone.recvfrom(64)[0] == b"ok"
                while time.monotonic() - t0 < 2.8:
                    time.sleep(0.02)
                drone.sendto(b"land", tello2)
                assert drone.recvfrom(64)[0] == b"ok"
                time.sleep(0.5)
    finally:
        drone.close()
    with lock:
        got = list(frames)
    t = np.array([f.timestamp for f in got])
    assert t[0] < 0.9 and t[-1] > 3.0  # the client listened before the first fault and after landing
    tracked = np.array([[b.tracking_valid for b in f.rigid_bodies] for f in got])
    lost = (t >= 1.0) & (t < 1.5)
    assert lost.sum() == 60 and not tracked[lost, 0].any() and tracked[~lost, 0].all() and tracked[:, 1].all()
    assert not ((t >= 2.0) & (t < 2.5)).any()  # the pause: 60 frame numbers never sent
    numbers = [f.frame_number for f in got]
    assert numbers[-1] - numbers[0] + 1 - len(numbers) == 60
    y = np.array([f.rigid_bodies[1].position[1] for f in got])
    assert np.all(y[t < 0.9] == 0.5)  # airborne (from ≈ 0.2 s) but not drifting yet (a late frame samples later)
    flying = (t >= 1.1) & (t < 1.9)
    assert np.polyfit(t[flying], y[flying], 1)[0] == pytest.approx(0.5, abs=0.01)
    assert np.ptp(y[t > t[-1] - 0.3]) == 0.0  # landed: the drift stopped
    assert y[-1] > 0.5 + 0.5 * 1.8  # drifted until touchdown, ≥ 1.8 s after drift_after
