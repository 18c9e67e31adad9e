"""FlightLog → .rrd → load_flight gives back the FlightData the live summary is computed from (no processes)."""

from __future__ import annotations

import numpy as np
import pytest

import viz.rrd
from fleet.hub.flight_log import FlightLog
from fleet.hub.flight_report import frame_table, summarise
from fleet.hub.recording import verify_rrd
from fleet.offline.replay import load_flight
from fleet.wire.messages import SwarmState
from fleet.wire.modes import Mode
from planner.errors import InputError
from planner.shapes import Shape


def _swarm(frame, p, v):
    n = len(p)
    return SwarmState(
        frame, 0, frame * 1000, np.arange(n), p, np.tile([0, 0, 0, 1.0], (n, 1)), np.zeros(n), v, np.ones(n, bool)
    )


def test_recorded_flight_reads_back_to_the_same_summary(tmp_path):
    names = ("a", "b", "c")
    shape = Shape(np.ones((20, 20), bool), 0.05)  # a 1 m square
    log = FlightLog(tmp_path / "f.rrd", names, 0, "flight-test", r_cover=0.3)
    log.shape(1, shape, "square")
    log.mode(0, 0, Mode.CONNECTED)
    log.mode(5, 0, Mode.PLANNER)
    rng = np.random.default_rng(1)
    for k in range(300):  # 2.5 s at 120 Hz; drones converge on the square centred at (1, 1)
        t_ns = int(k * 1e9 / 120)
        if k % 6 == 0:
            log.mission(t_ns, 1, 1, (1.0, 1.0), 0.0)
        p = np.array([[0.0, 0.0, 1.0], [0.0, 0.25, 1.0], [0.0, 0.5, 1.0]]) + (k / 299) * np.array([1.0, 0.75, 0.0])
        p += rng.normal(0, 0.001, p.shape)
        log.on_swarm(_swarm(k, p, np.tile([0.4, 0.2, 0.0], (3, 1))), t_ns)
        if k == 150:
            log.flush()  # two batches of columns
    log.event(10, 30, "b: something happened")
    live = log.data()
    log.close()
    assert verify_rrd(tmp_path / "f.rrd")[0]

    back = load_flight(tmp_path / "f.rrd")
    assert back.names == names and back.extra["r_cover"] == 0.3
    np.testing.assert_array_equal(back.t_ns, live.t_ns)
    np.testing.assert_array_equal(back.p, live.p)  # float32 both ways
    np.testing.assert_array_equal(back.region, live.region)
    np.testing.assert_array_equal(back.shapes[1].mask, shape.mask)
    assert back.modes == [(0, 0, int(Mode.CONNECTED)), (5, 0, int(Mode.PLANNER))]
    assert back.events == [(10, "WARN", "b: something happened")]
    a, b = summarise(live, frame_table(live, 0.3)), summarise(back, frame_table(back, 0.3))
    assert a == b
    (sh,) = a["shapes"]
    assert sh["label"] == "square" and sh["entering_rate_max"] == 1.0 and 0.0 < sh["entering_rate_final"] < 1.0
    assert 0.5 < sh["time_to_enter_s"] < 2.5  # all three inside once the lowest one crosses y = 0.5
    assert a["modes"]["a"] == ["CONNECTED", "PLANNER"] and a["collisions"] == 0
    assert a["d_min"] == pytest.approx(0.25, abs=0.01) and a["frames_logged"] == 300


def test_replay_rejects_a_missing_or_foreign_file(tmp_path):
    with pytest.raises(InputError, match="no such recording"):
        load_flight(tmp_path / "nope.rrd")
    (tmp_path / "junk.rrd").write_bytes(b"not a recording")
    with pytest.raises(InputError, match="junk.rrd"):
        load_flight(tmp_path / "junk.rrd")


def test_a_recording_cut_short_reads_up_to_the_cut(tmp_path, caplog):
    """A flight log whose writer was killed ends in part of a message: rerun's reader refuses the whole file, and
    load_flight reads the whole messages before the cut (rewritten by `rerun rrd merge`), naming the file."""
    names = ("a", "b")
    log = FlightLog(tmp_path / "f.rrd", names, 0, "flight-test", r_cover=0.3)
    for k in range(480):  # 4 s at 120 Hz, flushed once a second as in flight
        p = np.array([[0.0, 0.0, 1.0], [0.0, 0.5, 1.0]]) + [k / 480, 0.0, 0.0]
        log.on_swarm(_swarm(k, p, np.zeros((2, 3))), int(k * 1e9 / 120))
        if k % 120 == 119:
            log.flush()
    live = log.data()
    log.close()
    data = (tmp_path / "f.rrd").read_bytes()
    cut = tmp_path / "cut.rrd"
    lengths = set()
    for at in range(len(data) * 3 // 10, len(data) * 7 // 10, len(data) // 40):  # 16 cuts, some between batches
        cut.write_bytes(data[:at])
        with pytest.raises(RuntimeError):
            viz.rrd._chunks(cut, str)  # what rerun's reader makes of it
        caplog.clear()
        back = load_flight(cut)
        k = len(back.t_ns)
        lengths.add(k)
        assert back.names == names and 120 <= k <= 480 and back.p.shape == back.v.shape == (k, 2, 3), at
        np.testing.assert_array_equal(back.t_ns, live.t_ns[:k])
        np.testing.assert_array_equal(back.p, live.p[:k])
        np.testing.assert_array_equal(back.v, live.v[:k])
        assert summarise(back, frame_table(back, 0.3))["frames_logged"] == k
        assert any(str(cut) in r.getMessage() and "cut short" in r.getMessage() for r in caplog.records)
    assert len(lengths) >= 2  # the cuts fell in different batches
