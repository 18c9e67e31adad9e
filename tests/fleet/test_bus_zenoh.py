"""The zenoh bus: explicit config, a router-mode hub routing between clients, loopback only, keys in one place."""

from __future__ import annotations

import json
import time

import psutil
import pytest
import zenoh

from fleet.wire import bus
from planner.errors import InputError


def test_config_is_explicit():
    cfg = bus.zenoh_config("client", connect=["tcp/127.0.0.1:7447"], lease_ms=800)
    got = {
        k: json.loads(cfg.get_json(k))
        for k in (
            "mode",
            "listen/endpoints",
            "connect/endpoints",
            "scouting/multicast/enabled",
            "scouting/gossip/enabled",
            "transport/link/tx/lease",
            "transport/link/tx/queue/size/real_time",
        )
    }
    assert got == {
        "mode": "client",
        "listen/endpoints": [],
        "connect/endpoints": ["tcp/127.0.0.1:7447"],
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "transport/link/tx/lease": 800,
        "transport/link/tx/queue/size/real_time": 16,
    }


@pytest.mark.parametrize(
    ("kwargs", "culprit"),
    [
        (dict(mode="zenohd"), "mode 'zenohd'"),
        (dict(mode="peer", lease_ms=10_000), "lease_ms"),
        (dict(mode="peer", lease_ms=0), "lease_ms"),
        (dict(mode="client"), "connect endpoint"),
        (dict(mode="peer", listen=["127.0.0.1:7447"]), "'127.0.0.1:7447'"),
        (dict(mode="peer", connect=["tcp/127.0.0.1:0"]), "port 0"),
        (dict(mode="peer", connect=["tcp/127.0.0.1:70000"]), "port 70000"),
    ],
)
def test_config_rejects_bad_input(kwargs, culprit):
    mode = kwargs.pop("mode")
    with pytest.raises(InputError, match=culprit):
        bus.zenoh_config(mode, **kwargs)


def test_keys():
    assert bus.key_state("tello_3") == "fleet/state/tello_3"
    assert [bus.key_mode("a"), bus.key_diag("a"), bus.key_alive("a")] == [
        "fleet/mode/a",
        "fleet/diag/a",
        "fleet/alive/a",
    ]
    assert bus.key_all("state") == "fleet/state/*"
    assert len({bus.KEY_SWARM, bus.KEY_HEALTH_MOCAP, bus.KEY_WATCHDOG_MOCAP, bus.KEY_MISSION}) == 4
    for bad in ("a/b", "*", "d 1", "", "$x"):
        with pytest.raises(InputError, match="drone name"):
            bus.key_state(bad)
    with pytest.raises(InputError, match="'swarm'"):
        bus.key_all("swarm")


def _sockets() -> set:
    return set(psutil.Process().net_connections(kind="inet"))


def test_hub_routes_between_clients_on_loopback_only():
    ep = bus.free_endpoint()
    port = int(ep.rsplit(":", 1)[1])
    before = _sockets()
    hub = bus.open_hub(ep)
    a = b = None
    try:
        a, b = bus.open_client(ep), bus.open_client(ep)
        ring = b.declare_subscriber(bus.key_all("state"), zenoh.handlers.FifoChannel(16))
        time.sleep(0.1)
        for i in range(5):
            a.put(bus.key_state("d1"), bytes([i]))
        got = []
        deadline = time.monotonic() + 2.0
        while len(got) < 5 and time.monotonic() < deadline:
            s = ring.try_recv()
            got.append((str(s.key_expr), s.payload.to_bytes())) if s is not None else time.sleep(0.01)
        assert got == [("fleet/state/d1", bytes([i])) for i in range(5)]
        new = _sockets() - before  # what the hub and its two clients opened
        assert {(c.laddr.ip, c.laddr.port) for c in new if c.status == psutil.CONN_LISTEN} == {("127.0.0.1", port)}
        assert {c.laddr.ip for c in new} == {"127.0.0.1"}  # no UDP scouting socket, nothing on [::] or 0.0.0.0
        assert {c.raddr.ip for c in new if c.raddr} == {"127.0.0.1"}
    finally:
        for s in (a, b, hub):
            if s is not None:
                s.close()


def test_client_without_hub_names_the_endpoint():
    ep = bus.free_endpoint()
    t0 = time.monotonic()
    with pytest.raises(InputError, match=ep):
        bus.open_client(ep, timeout_s=0.3)
    assert 0.3 <= time.monotonic() - t0 < 2.0
