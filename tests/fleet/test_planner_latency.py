"""The planner plans on a fresh SwarmState as soon as it arrives when a tick is due: a real hub in this process,
`tello-fleet planner` as a subprocess at 20 Hz, swarm states published every 6–12 ms (random, so a tick on the
timer's phase would plan on a frame 4.5 ms old on average), and a UDP socket standing in for the drone."""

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
from fleet.messages import DroneMode, MissionState, ObstacleSet, PlannerDiag, SwarmState
from fleet.modes import Mode
from fleet.bus import KEY_OBSTACLES
from fleet.planner_node import next_due, tick_phase
from planner.obstacles import Obstacles

pytestmark = pytest.mark.timeout(60)

DRONE, ME = "lat1", 1
GAP_S = (0.006, 0.012)  # between swarm states: within a tick's FRESH_WAIT (12.5 ms)


def _swarm(frame: int, publish_ns: int) -> SwarmState:
    pos = np.array([[0.0, 0.0, 1.0], [3.0, 3.0, 1.0]])
    return SwarmState(frame, 0, publish_ns, np.array([ME, ME + 1]), pos, np.tile([0.0, 0, 0, 1], (2, 1)),
                      np.zeros(2), np.zeros((2, 3)), np.ones(2, bool))


class Frames:
    """Swarm states every GAP_S (their publish stamps kept by frame); mission, obstacles and mode every 6th."""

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
        rng, i = np.random.default_rng(5), 0
        while not self._stop.wait(rng.uniform(*GAP_S)):
            i += 1
            now = time.monotonic_ns()
            self.session.put(bus.KEY_SWARM, _swarm(i, now).encode())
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
    proc = subprocess.Popen(
        [sys.executable, "-m", "fleet.cli", "planner", "--drone", DRONE, "--hub", endpoint,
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


def test_tick_grid_keeps_the_rate_skips_late_ticks_and_spreads_drones():
    p = 0.05
    assert next_due(10.0, 10.001, p, 0.0) == pytest.approx(10.05)  # on the grid: one period later
    assert next_due(10.0, 10.032, p, 0.0) == pytest.approx(10.05)  # a slow tick still lands on the next slot
    assert next_due(10.0, 10.26, p, 0.0) == pytest.approx(10.30)  # late by 5 periods: the next slot after now
    assert next_due(10.0, 10.001, p, 0.03) == pytest.approx(10.03)  # a new phase: its first slot ≥ p/2 on
    assert next_due(10.0, 10.001, p, 0.02) == pytest.approx(10.07)
    rng = np.random.default_rng(3)
    for last, lag, phase in zip(rng.uniform(0, 1e4, 500), rng.uniform(0, 0.3, 500), rng.uniform(0, p, 500)):
        due = next_due(last, last + lag, p, phase)
        assert due > max(last + p / 2, last + lag) - 1e-9 and due <= max(last + p / 2, last + lag) + p + 1e-9
        k = (due - phase) / p
        assert abs(k - round(k)) < 1e-6
    # ten drones at 20 Hz on 120 Hz frames: a tick plans on the first frame after it is due, and whatever the
    # frames' offset no frame carries more than ⌈10·20/120⌉ = 2 of them (a golden-ratio spread put 3 on some)
    due = np.array([tick_phase(i, 10) for i in range(10)]) * p
    assert tick_phase(12, 10) == tick_phase(2, 10) and tick_phase(0, 0) == 0.0
    for offset in np.linspace(0.0, 1 / 120, 97, endpoint=False):
        frame_of = np.ceil((due - offset) * 120 - 1e-9).astype(int) % 6  # the frame each tick plans on
        assert np.bincount(frame_of, minlength=6).max() == 2, offset
