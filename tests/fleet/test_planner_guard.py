"""A planner's tick never dies on an exception: rc 0 0 0 0 goes out instead, the failure is counted in its
diagnostics and each kind is logged once. A real hub and a real PlannerNode (its zenoh client) in this process."""

from __future__ import annotations

import logging
import socket
import time

import numpy as np
import pytest
import zenoh

from fleet import bus
from fleet.messages import DroneMode, PlannerDiag, SwarmState
from fleet.modes import Mode
from fleet.planner_node import NodeConfig, PlannerNode
from planner.params import preset

pytestmark = pytest.mark.timeout(60)


def test_a_failing_plan_sends_zero_sticks_and_is_counted(caplog):
    endpoint = bus.free_endpoint()
    hub = bus.open_hub(endpoint)
    drone = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    drone.bind(("127.0.0.1", 0))
    drone.settimeout(2.0)
    diags = hub.declare_subscriber(bus.key_diag("tello1"), zenoh.handlers.FifoChannel(64))
    cfg = NodeConfig("tello1", endpoint, ("127.0.0.1", drone.getsockname()[1]), preset("real-cal"))
    try:
        with PlannerNode(cfg) as node:
            deadline = time.monotonic() + 3.0
            while node.mode != Mode.PLANNER and time.monotonic() < deadline:
                hub.put(bus.key_mode("tello1"), DroneMode(0, Mode.PLANNER, 1, time.monotonic_ns()).encode())
                node.poll_swarm_and_mode()
                time.sleep(0.02)
            assert node.mode == Mode.PLANNER and node.drone_id == 0

            def boom(*_a: object) -> None:
                raise ValueError("data must be finite, check for nan or inf values")  # what the KD-tree raised

            node.core.tick = boom  # type: ignore[method-assign]
            swarm = SwarmState(1, 0, time.monotonic_ns(), np.array([0]), np.array([[0.0, 0.0, 1.0]]),
                               np.array([[0.0, 0, 0, 1]]), np.zeros(1), np.zeros((1, 3)), np.ones(1, bool))
            node.swarm = swarm
            with caplog.at_level(logging.ERROR, logger="fleet.planner_node"):
                ticks = []
                for _ in range(3):
                    ticks.append(node.step())
                    time.sleep(0.05)  # the sender's rate limit (2 × 20 Hz)
            assert [t.rc for t in ticks] == [(0, 0, 0, 0)] * 3 and all(t.stale for t in ticks)
            sent = [drone.recv(64) for _ in range(3)]
            assert sent == [b"rc 0 0 0 0"] * 3
            assert node.errors == 3
            assert sum("plan failed" in r.getMessage() for r in caplog.records) == 1  # the kind logged once
            got = []
            deadline = time.monotonic() + 2.0
            while len(got) < 3 and time.monotonic() < deadline:
                s = diags.try_recv()
                got.append(PlannerDiag.decode(s.payload)) if s is not None else time.sleep(0.01)
            assert [d.errors for d in got] == [1, 2, 3] and all(d.rc == (0, 0, 0, 0) for d in got)
    finally:
        drone.close()
        hub.close()
