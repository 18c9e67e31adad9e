"""The planner plans on each frame dealt to it as soon as it arrives: a real hub in this process, `tello-fleet
planner` as a subprocess at 20 Hz, frames every 6–12 ms (random) dealt to the drone by fleet.turns as the manager
does, and a UDP socket standing in for the drone; and the dealing itself."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh

from fleet import bus
from fleet.hub_beacon import Beacon, new_instance_id
from fleet.messages import DroneMode, MissionState, ObstacleSet, PlannerDiag, SwarmState
from fleet.modes import Mode
from fleet.bus import KEY_OBSTACLES
from fleet.turns import TurnDealer
from planner.errors import InputError
from planner.obstacles import Obstacles

pytestmark = pytest.mark.timeout(60)

DRONE, ME = "lat1", 1
GAP_S = (0.006, 0.012)  # between frames: 9 ms on average, every 6th dealt to the drone at 20 Hz


def _swarm(frame: int, publish_ns: int) -> SwarmState:
    pos = np.array([[0.0, 0.0, 1.0], [3.0, 3.0, 1.0]])
    return SwarmState(frame, 0, publish_ns, np.array([ME, ME + 1]), pos, np.tile([0.0, 0, 0, 1], (2, 1)),
                      np.zeros(2), np.zeros((2, 3)), np.ones(2, bool))


class Frames:
    """Frames every GAP_S dealt to the drone (their publish stamps kept by frame); mission, obstacles and mode
    every 6th."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session
        self.published: dict[int, int] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        mission = MissionState(1, 5.0, 1, 2, 0, (0.0, 0.0), 0.0, (0.0, 0.0), (math.nan, math.nan), (0.3, 0.0),
                               1.0, True).encode()
        obstacles = ObstacleSet.of(Obstacles.empty()).encode()
        rng, i, dealer = np.random.default_rng(5), 0, TurnDealer(1, 20.0)
        while not self._stop.wait(rng.uniform(*GAP_S)):
            i += 1
            now = time.monotonic_ns()
            if dealer.deal(now / 1e9):
                self.session.put(bus.key_turn(DRONE), _swarm(i, now).encode())
                self.published[i] = now
            if i % 6 == 0:
                self.session.put(bus.KEY_MISSION, mission)
                self.session.put(KEY_OBSTACLES, obstacles)
                self.session.put(bus.key_mode(DRONE), DroneMode(ME, Mode.PLANNER, i, now).encode())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


def _receipts(sock: socket.socket, seconds: float) -> list[tuple[int, tuple[int, ...]]]:
    """(arrival ns, sticks) of every rc datagram within `seconds`."""
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            data = sock.recv(256)
        except TimeoutError:
            break
        now = time.monotonic_ns()
        words = data.decode().split()
        assert words[0] == "rc" and len(words) == 5, data
        out.append((now, tuple(int(w) for w in words[1:])))
    return out


def test_rc_follows_a_fresh_state_within_a_few_ms_at_the_control_rate():
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    drone.bind(("127.0.0.1", 0))
    diags = hub.declare_subscriber(bus.key_diag(DRONE), zenoh.handlers.FifoChannel(4096))
    frames = Frames(hub)
    hub_id = new_instance_id()
    beacon = Beacon(hub, hub_id)
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "planner", "--drone", DRONE, "--hub", endpoint, "--hub-id", hub_id,
         "--address", f"127.0.0.1:{drone.getsockname()[1]}", "--rate", "20"],
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not _receipts(drone, 0.2):
            pass
        _receipts(drone, 0.5)  # past the first plans
        got = _receipts(drone, 3.0)
        sent = [d for d in (PlannerDiag.decode(s.payload) for s in iter(diags.try_recv, None))
                if d.enabled and not d.stale]
    finally:
        proc.kill()
        proc.wait(5)
        frames.close()
        beacon.close()
        diags.undeclare()
        hub.close()
        drone.close()
    rate = len(got) / 3.0
    assert 17.0 <= rate <= 22.0, rate  # the control rate is kept, not the frame rate
    stamps = np.array([d.stamp_ns for d in sent])
    latency, matched = [], 0
    for recv_ns, rc in got:  # each receipt comes from the last rc sent before it (ticks are ≥ 37 ms apart)
        k = int(np.searchsorted(stamps, recv_ns, side="right")) - 1
        if k >= 0 and sent[k].rc == rc and recv_ns - sent[k].stamp_ns < 20e6 and sent[k].frame in frames.published:
            matched += 1
            latency.append((recv_ns - frames.published[sent[k].frame]) / 1e6)
    assert matched >= 0.9 * len(got) and matched >= 50, (matched, len(got))
    lat = np.array(latency)
    # publish → plan → rc at the drone; a tick on the timer's phase would add the wait for its tick
    assert np.median(lat) < 3.0 and np.percentile(lat, 90) < 6.0, np.percentile(lat, [50, 90, 100])
    assert lat.min() > 0.0


def test_frames_are_dealt_at_the_control_rate_spread_over_the_drones():
    dealer = TurnDealer(10, 20.0)
    dealt = [dealer.deal(k / 120) for k in range(1200)]  # 10 s of 120 Hz frames
    assert dealer.frames_per_turn == 6 and dealer.interval_s == pytest.approx(1 / 120)
    steady = dealt[60:]
    per_drone = np.bincount([i for d in steady for i in d], minlength=10)
    assert per_drone.min() == per_drone.max() == len(steady) // 6  # each drone every 6th frame: 20 Hz
    assert max(len(d) for d in steady) == 2 and min(len(d) for d in steady) == 1  # ⌈10/6⌉ a frame, none empty
    frames_of = {i: [k for k, d in enumerate(steady) if i in d] for i in range(10)}
    assert all(set(np.diff(f)) == {6} for f in frames_of.values())
    # a 240 Hz mocap keeps the control rate (every 12th), a dropped frame or a pause does not change it
    fast = TurnDealer(3, 20.0)
    times = [k / 240 for k in range(480) if k != 100] + [10.0 + k / 240 for k in range(240)]
    got = [fast.deal(t) for t in times]
    assert fast.frames_per_turn == 12
    assert np.bincount([i for d in got[-240:] for i in d], minlength=3).tolist() == [20, 20, 20]
    # a frame dropped now and then (its interval doubled: the running mean 9.2 ms for a while, 5.45 frames a turn)
    # does not reshuffle the turns; a stream at 100 Hz does (S = 5)
    gappy = TurnDealer(10, 20.0)
    per_turn = set()
    for k in (k for k in range(2400) if k % 50 != 25):
        gappy.deal(k / 120)
        if k > 60:
            per_turn.add(gappy.frames_per_turn)
    assert per_turn == {6}
    for k in range(300):
        gappy.deal(30.0 + k / 100)
    assert gappy.frames_per_turn == 5
    # before an interval is known every drone plans on the frame; fewer drones than frames: one a frame at most
    first = TurnDealer(4, 20.0)
    assert first.deal(0.0) == (0, 1, 2, 3)
    with pytest.raises(InputError, match="control rate"):
        TurnDealer(2, 0.0)
