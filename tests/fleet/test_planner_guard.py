"""A planner's tick never dies on an exception: rc 0 0 0 0 goes out instead, the failure is counted in its
diagnostics and each kind is logged once. A real hub and a real PlannerNode (its zenoh client) in this process."""

from __future__ import annotations

import logging
import math
import socket
import time

import numpy as np
import pytest
import zenoh

from fleet.node.process import NodeConfig, PlannerNode
from fleet.wire import bus
from fleet.wire.messages import DroneMode, MissionState, PlannerDiag, ShapeDef, SwarmState
from fleet.wire.modes import Mode
from planner.params import preset

pytestmark = pytest.mark.timeout(60)


def test_a_failing_plan_sends_zero_sticks_and_is_counted(caplog, monkeypatch):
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

            # the crash: its own tracked record at NaN while forming a shape made the KD-tree raise
            # ValueError in the tick (the decoder now refuses such a state; this one is put in past it)
            mask = np.zeros((20, 20), bool)
            mask[5:15, 5:15] = True
            node.core.add_shape(ShapeDef(1, 0.1, mask))
            node.mission = MissionState(
                1, 5.0, 1, 1, 1, (0.0, 0.0), 0.0, (0.0, 0.0), (math.nan, math.nan), (0.1, 0.0), 1.0, True
            )
            pos = np.array([[math.nan, 0.0, 1.0], [0.5, 0.0, 1.0], [1.0, 0.0, 1.0]])

            def poison() -> None:
                now = time.monotonic_ns()
                node.swarm = SwarmState(
                    1,
                    0,
                    now,
                    np.arange(3),
                    pos,
                    np.tile([0.0, 0, 0, 1], (3, 1)),
                    np.zeros(3),
                    np.zeros((3, 3)),
                    np.ones(3, bool),
                )
                node.clock.update(now, now)
                node.mission_at = now / 1e9

            # a tracked record at NaN is no pose: stale, zero sticks, and no plan runs on it
            ticks = []
            for _ in range(2):
                poison()
                ticks.append(node.step())
                time.sleep(0.05)  # the sender's rate limit (2 × 20 Hz)
            assert [t.rc for t in ticks] == [(0, 0, 0, 0)] * 2 and all(t.stale for t in ticks) and node.errors == 0
            [drone.recv(64) for _ in range(2)]
            # a plan that raises (as the KD-tree did on that NaN before the core judged it stale)
            pos[0, 0] = 0.0

            def boom(*_args, **_kwargs):
                raise ValueError("v_cmd must be finite")

            monkeypatch.setattr("fleet.node.core.plan", boom)
            with caplog.at_level(logging.ERROR, logger="fleet.node.process"):
                ticks = []
                for _ in range(3):
                    poison()
                    ticks.append(node.step())
                    time.sleep(0.05)
            assert [t.rc for t in ticks] == [(0, 0, 0, 0)] * 3 and all(t.stale for t in ticks)
            sent = [drone.recv(64) for _ in range(3)]
            assert sent == [b"rc 0 0 0 0"] * 3
            assert node.errors == 3
            assert sum("plan failed" in r.getMessage() for r in caplog.records) == 1  # the kind logged once
            assert "must be finite" in caplog.text
            got = []
            deadline = time.monotonic() + 2.0
            while len(got) < 5 and time.monotonic() < deadline:  # 2 stale ticks, then the 3 that failed
                s = diags.try_recv()
                got.append(PlannerDiag.decode(s.payload)) if s is not None else time.sleep(0.01)
            assert [d.errors for d in got] == [0, 0, 1, 2, 3] and all(d.rc == (0, 0, 0, 0) for d in got)
    finally:
        drone.close()
        hub.close()
