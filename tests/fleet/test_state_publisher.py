"""StatePublisher on a real loopback zenoh hub, fed synthetic mocap frames: mapping, filter, unknowns, preflight."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest
import zenoh

from fleet.hub.state_publisher import DroneMap, StatePublisher
from fleet.wire import bus
from fleet.wire.messages import DroneState, MocapHealth, SwarmState, WatchdogKind, decode
from mocap.frame_source import Body, Frame
from planner.errors import InputError

HZ = 120.0


def test_drone_map_checks_and_resolves():
    dm = DroneMap.from_pairs([("t0", "cf_a"), ("t1", 12), ("t2", "ghost")])
    assert dm.drones == ("t0", "t1", "t2") and len(dm) == 3
    assert dm.index() == ({"cf_a": 0, "ghost": 2}, {12: 1})
    for pairs, culprit in [
        ([], "empty"),
        ([("t0", "a"), ("t0", "b")], "'t0' appears twice"),
        ([("t0", "a"), ("t1", "a")], "mapped to both 't0' and 't1'"),
        ([("t/0", "a")], "drone name 't/0'"),
        ([("t0", 1.5)], "drone 't0': rigid body"),
        ([("t0", True)], "drone 't0': rigid body"),
    ]:
        with pytest.raises(InputError, match=culprit):
            DroneMap.from_pairs(pairs)


@pytest.fixture()
def sessions():
    ep = bus.free_endpoint()
    hub = bus.open_hub(ep)
    pub, sub = bus.open_client(ep), bus.open_client(ep)
    yield pub, sub
    for s in (sub, pub, hub):
        s.close()


def frame(k: int, bodies, names=None, latency_s=0.0) -> Frame:
    names = names or {}
    return Frame(k, tuple(Body(i, names.get(i, ""), p, q, v) for i, p, q, v in bodies), k / HZ, latency_s=latency_s)


def drain(ch, want: int, timeout: float = 3.0) -> list:
    out, deadline = [], time.monotonic() + timeout
    while len(out) < want and time.monotonic() < deadline:
        s = ch.try_recv()
        out.append(decode(s.payload)) if s is not None else time.sleep(0.005)
    return out


def test_publishes_mapped_filtered_states(sessions, caplog):
    pub_s, sub_s = sessions
    swarm = sub_s.declare_subscriber(bus.KEY_SWARM, zenoh.handlers.FifoChannel(1024))
    one = sub_s.declare_subscriber(bus.key_state("b"), zenoh.handlers.FifoChannel(1024))
    events = sub_s.declare_subscriber(bus.KEY_WATCHDOG_MOCAP, zenoh.handlers.FifoChannel(64))
    health = sub_s.declare_subscriber(bus.KEY_HEALTH_MOCAP, zenoh.handlers.FifoChannel(64))
    time.sleep(0.1)
    dm = DroneMap.from_pairs([("a", "body_a"), ("b", 7), ("never", "ghost")])
    names = {3: "body_a", 7: "b7", 99: "stranger"}
    sp = StatePublisher(pub_s, dm)
    yaw_b = 0.7
    q_b = (0.0, 0.0, np.sin(yaw_b / 2), np.cos(yaw_b / 2))
    caplog.set_level(logging.INFO, logger="fleet.hub.state_publisher")
    sent_ns = []
    for k in range(240):
        fn = k + 5 * (k >= 100)  # five mocap frames lost upstream
        t = fn / HZ
        b_tracked = not 150 <= k < 160
        sent_ns.append(time.monotonic_ns())
        sp.on_frame(
            frame(
                fn,
                [
                    (3, (0.5 * t, 0.0, 1.0), (0, 0, 0, 1), True),
                    (7, (1.0, -0.25 * t, 1.5) if b_tracked else (0.0, 0.0, 0.0), q_b, b_tracked),
                    (99, (9.0, 9.0, 9.0), (0, 0, 0, 1), True),
                ],
                names,
                latency_s=0.004,
            ),
            sent_ns[-1],
        )
        time.sleep(0.001)  # 1 kHz, 8x the mocap rate; an unpaced burst can overrun zenoh's DROP queue (by design)
    got = drain(swarm, 240)
    assert len(got) == 240 and all(isinstance(m, SwarmState) for m in got)
    assert [m.frame for m in got] == [k + 5 * (k >= 100) for k in range(240)][: len(got)]
    last = got[-1]
    np.testing.assert_array_equal(last.drone_id, [0, 1, 2])
    np.testing.assert_allclose(last.position[:2], [[0.5 * 244 / HZ, 0, 1], [1, -0.25 * 244 / HZ, 1.5]])
    np.testing.assert_allclose(last.velocity[:2], [[0.5, 0, 0], [0, -0.25, 0]], atol=0.01)
    assert np.isnan(last.position[2]).all() and np.isnan(last.velocity[2]).all()
    np.testing.assert_array_equal(last.tracking, [True, True, False])
    assert last.yaw[1] == pytest.approx(yaw_b) and last.yaw[0] == 0.0
    assert last.capture_ns == sent_ns[-1] - 4_000_000 and last.publish_ns >= sent_ns[-1]
    lost = got[152]  # b untracked: position held at its last tracked value (frame 154)
    assert not lost.tracking[1] and lost.position[1, 1] == pytest.approx(-0.25 * 154 / HZ)

    per_drone = drain(one, 240)
    assert len(per_drone) == 240 and all(isinstance(m, DroneState) and m.drone_id == 1 for m in per_drone)
    assert per_drone[-1] == last.drone(1)

    st = sp.stats
    assert (st.frames_received, st.frames_published, st.frames_lost, st.unknown_bodies) == (240, 240, 5, (99,))
    unknown_logs = [r for r in caplog.records if "not in the drone map" in r.getMessage()]
    assert len(unknown_logs) == 1 and "stranger" in unknown_logs[0].getMessage()

    assert sp.preflight(0.05) == ["ghost"]
    evs = sp.check(sent_ns[-1] + 50_000_000)
    assert [(e.kind, e.subject) for e in evs] == [(WatchdogKind.BODY_AGE, 2)]  # 'never': age since stream start
    published_events = drain(events, 2)
    assert [(e.kind, e.subject, e.active) for e in published_events] == [
        (WatchdogKind.UNKNOWN_BODY, 99, True),
        (WatchdogKind.BODY_AGE, 2, True),
    ]
    h = drain(health, 1)[0]
    assert isinstance(h, MocapHealth)
    assert (h.frames_received, h.frames_published, h.frames_lost, h.unknown_bodies) == (240, 240, 5, 1)
    assert h.latency_s == pytest.approx(0.004) and np.isnan(h.rate_hz)  # fed faster than real time: < 1 window
    assert h.max_age_s == pytest.approx(evs[0].value) and evs[0].value > 0.05
    sp.close()


def test_preflight_waits_for_every_body(sessions):
    pub_s, _ = sessions
    dm = DroneMap.from_pairs([("a", 1), ("b", 2)])
    with StatePublisher(pub_s, dm) as sp:
        sp.on_frame(frame(0, [(1, (0, 0, 1), (0, 0, 0, 1), True), (2, (0, 0, 0), (0, 0, 0, 1), False)]), 1)
        t0 = time.monotonic()
        assert sp.preflight(0.2) == ["2"]  # an untracked body does not count as seen
        assert time.monotonic() - t0 >= 0.2
        sp.on_frame(frame(1, [(1, (0, 0, 1), (0, 0, 0, 1), True), (2, (1, 0, 1), (0, 0, 0, 0), True)]), 2)
        assert sp.preflight(0.01) == ["2"]  # a zero quaternion is not a pose
        sp.on_frame(frame(2, [(2, (1, 0, 1), (0, 0, 0, 1), True)]), 3)
        t0 = time.monotonic()
        assert sp.preflight(5.0) == []
        assert time.monotonic() - t0 < 0.1


def test_frames_are_dealt_to_each_planner_at_its_rate(sessions):
    pub_s, sub_s = sessions
    swarm = sub_s.declare_subscriber(bus.KEY_SWARM, zenoh.handlers.FifoChannel(1024))
    turns = sub_s.declare_subscriber(bus.key_all("turn"), zenoh.handlers.FifoChannel(1024))
    time.sleep(0.1)
    names = ("a", "b", "c", "d")
    sp = StatePublisher(pub_s, DroneMap.from_pairs((n, i) for i, n in enumerate(names)), turn_hz=20.0)
    for k in range(240):  # 2 s at 120 Hz
        sp.on_frame(frame(k, [(i, (float(i), 0.0, 1.0), (0, 0, 0, 1), True) for i in range(4)]), time.monotonic_ns())
        time.sleep(0.001)
    frames = {m.frame: m for m in drain(swarm, 240)}
    dealt: dict[str, list[int]] = {n: [] for n in names}
    deadline = time.monotonic() + 3.0
    while sum(map(len, dealt.values())) < 4 + 4 * 39 and time.monotonic() < deadline:
        s = turns.try_recv()
        if s is None:
            time.sleep(0.005)
            continue
        m = decode(s.payload)
        assert isinstance(m, SwarmState) and s.payload.to_bytes() == frames[m.frame].encode()
        dealt[str(s.key_expr).rsplit("/", 1)[1]].append(m.frame)
    sp.close()
    assert len(frames) == 240
    for n in names:  # the first frame to all (no frame interval yet), then every 6th: 20 Hz of 120
        assert dealt[n][0] == 0 and set(np.diff(dealt[n][1:])) == {6} and 39 <= len(dealt[n]) - 1 <= 40, dealt[n]
    assert len({dealt[n][1] for n in names}) == 4  # four drones on four different frames of the six


def test_libmotioncapture_mock_drives_the_frame_path(sessions):
    """libmotioncapture's mock backend (its worker process) -> StatePublisher -> SwarmState on zenoh."""
    pytest.importorskip("motioncapture")
    from mocap.frame_source import SourceSpec
    from mocap.kinds import open_source

    pub_s, sub_s = sessions
    swarm = sub_s.declare_subscriber(bus.KEY_SWARM, zenoh.handlers.FifoChannel(1024))
    time.sleep(0.1)
    spec = SourceSpec(
        kind="libmotioncapture",
        system="mock",
        up_axis="z",
        options={"rigid_bodies": "tello2(1,2,1,0.9238795,0,0,0.3826834);tello1(0.5,0,1.2,1,0,0,0)", "frequency": "100"},
    )
    source = open_source(spec)
    source.connect(5.0)
    sp = StatePublisher(pub_s, DroneMap.from_pairs([("tello1", "tello1"), ("tello2", "tello2"), ("g", "ghost")]))
    try:
        source.start(sp.on_frame)
        assert sp.preflight(5.0) == ["ghost"]
        time.sleep(0.5)
    finally:
        source.close()
        sp.close()
    got = drain(swarm, sp.stats.frames_published)
    assert len(got) == sp.stats.frames_published >= 40 and sp.stats.frames_lost == 0
    last = got[-1]
    np.testing.assert_allclose(last.position[:2], [[0.5, 0.0, 1.2], [1.0, 2.0, 1.0]], atol=1e-6)
    np.testing.assert_array_equal(last.tracking, [True, True, False])
    assert last.yaw[1] == pytest.approx(np.pi / 4, abs=1e-6) and last.yaw[0] == pytest.approx(0.0)
    np.testing.assert_allclose(last.velocity[:2], 0.0, atol=1e-3)  # static bodies
    assert [m.frame for m in got] == sorted(m.frame for m in got)
