"""The planner plans on each frame dealt to it: bench/bench_planner_latency.py's rig (a real hub, `tello-fleet
planner` as a subprocess at 20 Hz, frames every 6–12 ms dealt by fleet.hub.turns, a UDP socket for the drone) keeps
the control rate with every rc planned on a published frame (its latency targets are the benchmark's); and the
dealing itself."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from fleet.hub.turns import TurnDealer
from planner.errors import InputError

pytestmark = pytest.mark.timeout(60)


def _bench():
    """bench/bench_planner_latency.py, whose rig this test runs (the latency targets are the benchmark's)."""
    path = Path(__file__).resolve().parents[2] / "bench" / "bench_planner_latency.py"
    spec = importlib.util.spec_from_file_location("bench_planner_latency", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_rc_follows_each_fresh_state_at_the_control_rate():
    r = _bench().measure(3.0)
    assert 17.0 <= r["rate_hz"] <= 22.0, r  # the control rate is kept, not the frame rate
    assert r["matched"] >= 0.9 * r["received"] and r["matched"] >= 50, r  # each rc from a plan on a published frame
    assert r["latency_ms"]["min"] > 0.0, r  # planned on a frame published before it: causal, on one clock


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
