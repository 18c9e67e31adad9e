"""StatePublisher fed by the NatNet frame source from the real fake server (noise, a tracking loss, an extra body)."""

from __future__ import annotations

import time

import numpy as np
import zenoh

from fleet.hub.state_publisher import DroneMap, StatePublisher
from fleet.hub.velocity import CVState, VelocityFilterParams, cv_step
from fleet.wire import bus
from fleet.wire.messages import MocapHealth, WatchdogKind, decode
from mocap.fake_server import FakeNatNetServer, Faults
from mocap.frame_source import SourceSpec
from mocap.natnet_source import NatNetSource
from mocap.sources import CircleSource

SPEED, RADIUS, HEIGHT = 0.5, 1.0, 1.0
LOSS = (0.7, 1.0)  # tello2 untracked over this server-time window [s]


def test_live_mocap_to_zenoh():
    # the compiled velocity filter loaded first (0.3 s in a fresh process): the loss window is in server time, and
    # a publisher started inside it never saw tello2 tracked, so no age of it could be raised
    cv_step(CVState.empty(1), 0.0, np.zeros((1, 3)), np.zeros(1, bool), VelocityFilterParams())
    ep = bus.free_endpoint()
    faults = Faults(noise_std=0.0005, lose_tracking={2: LOSS}, seed=3)
    with FakeNatNetServer(
        CircleSource(3, RADIUS, SPEED, HEIGHT), host="127.0.0.1", command_port=0, faults=faults
    ) as srv:
        t_start = time.monotonic()
        hub = bus.open_hub(ep)
        pub_s, sub_s = bus.open_client(ep), bus.open_client(ep)
        client = NatNetSource(SourceSpec(command_port=srv.command_port))
        try:
            swarm = sub_s.declare_subscriber(bus.KEY_SWARM, zenoh.handlers.FifoChannel(4096))
            health = sub_s.declare_subscriber(bus.KEY_HEALTH_MOCAP, zenoh.handlers.RingChannel(1))
            on_bus = sub_s.declare_subscriber(bus.KEY_WATCHDOG_MOCAP, zenoh.handlers.FifoChannel(64))
            client.connect(timeout=2.0)
            assert client.bodies() == {1: "tello1", 2: "tello2", 3: "tello3"}
            dm = DroneMap.from_pairs([("a", "tello1"), ("b", "tello2"), ("g", "ghost")])
            sp = StatePublisher(pub_s, dm, malformed=lambda: client.stats.malformed)
            client.start(sp.on_frame)
            assert time.monotonic() - t_start < LOSS[0], "set-up ran into the loss window: nothing to test"
            assert sp.preflight(0.3) == ["ghost"]  # named in the config, never streamed
            events = []
            while time.monotonic() - t_start < LOSS[1] + 1.0:  # and a full 1 s rate window after the first frame
                events += sp.check()
                time.sleep(0.02)
            client.close()  # joins the receive thread: no frame is published after this
            stats = sp.stats
            states = []
            deadline = time.monotonic() + 2.0  # zenoh delivers the last publications asynchronously
            while len(states) < stats.frames_published and time.monotonic() < deadline:
                if (s := swarm.try_recv()) is None:
                    time.sleep(0.01)
                else:
                    states.append(decode(s.payload))
            while (s := swarm.try_recv()) is not None:  # and none beyond them
                states.append(decode(s.payload))
            h = decode(health.try_recv().payload)
            published = []
            while (s := on_bus.try_recv()) is not None:
                published.append(decode(s.payload))
            sp.close()
        finally:
            client.close()
            for s in (sub_s, pub_s, hub):
                s.close()

    assert stats.unknown_bodies == (3,) and stats.frames_lost == 0
    b_age = [(e.active, e.value) for e in events if e.kind is WatchdogKind.BODY_AGE and e.subject == 1]
    assert [a for a, _ in b_age] == [True, False]  # raised once during the loss, cleared on reacquire
    assert 0.1 < b_age[0][1] < 0.3
    assert [e.active for e in events if e.kind is WatchdogKind.BODY_AGE and e.subject == 2] == [True]  # ghost
    unknown = [e for e in published if e.kind is WatchdogKind.UNKNOWN_BODY]
    assert [(e.subject, e.active) for e in unknown] == [(3, True)]  # reported once, on zenoh
    assert [e for e in published if e.kind is not WatchdogKind.UNKNOWN_BODY] == events

    assert len(states) == stats.frames_published and [m.frame for m in states] == sorted({m.frame for m in states})
    untracked = [m for m in states if not m.tracking[1]]
    assert 0.8 * 0.3 * 120 < len(untracked) < 1.2 * 0.3 * 120
    assert len({tuple(m.position[1]) for m in untracked}) == 1  # held while lost

    last = states[-1]
    p, v = last.position[:2], last.velocity[:2]
    np.testing.assert_allclose(np.linalg.norm(p[:, :2], axis=1), RADIUS, atol=0.003)
    np.testing.assert_allclose(p[:, 2], HEIGHT, atol=0.003)
    np.testing.assert_allclose(np.linalg.norm(v[:, :2], axis=1), SPEED, atol=0.05)
    assert np.all(np.abs(np.sum(p[:, :2] * v[:, :2], axis=1)) < 0.05)  # tangent to the circle
    heading = np.arctan2(v[:, 1], v[:, 0])
    assert np.all(np.abs(np.angle(np.exp(1j * (last.yaw[:2] - heading)))) < 0.1)  # bodies face their travel
    assert np.isnan(last.position[2]).all() and not last.tracking[2]

    assert isinstance(h, MocapHealth) and h.frames_lost == 0 and h.malformed == 0 and h.unknown_bodies == 1
    assert 90 < h.rate_hz < 150 and 0 < h.latency_s < 0.01
    assert (
        h.frames_published == h.frames_received
        and stats.frames_published - 10 < h.frames_published <= stats.frames_published
    )
    assert h.max_age_s > 1.0  # the ghost, unseen since the stream started
