"""Hostile payloads for every bus message decoder: 100 000+ mutations of valid messages raise nothing but the
project's InputError, in bounded time, and what is accepted holds the decoder's promises (finite, in the box)."""

from __future__ import annotations

import gc
import math
import time

import numpy as np
import pytest

from fleet.wire import messages as m
from fleet.wire.modes import Mode
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.shapes import Shape
from planner.trajectory import Route

N_MUTATIONS = 110_000
SPECIAL_F64 = [np.float64(v).tobytes() for v in (math.nan, math.inf, -math.inf, 1e300, -1e300, 5e-324, 0.0, 101.0)]
SPECIAL_U16 = [v.to_bytes(2, "little") for v in (0, 1, 255, 256, 0x7FFF, 0xFFFF)]


def _seeds() -> list[bytes]:
    n = 10
    pos = np.column_stack([np.zeros(n), 0.5 * np.arange(n), np.ones(n)])
    pos[3] = np.nan  # a drone never seen
    track = np.ones(n, bool)
    track[3] = False
    q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    q[3] = np.nan
    yaw = np.zeros(n)
    yaw[3] = np.nan
    vel = np.full((n, 3), 0.1)
    vel[5] = np.nan  # its filter not started
    swarm = m.SwarmState(42, 1_000, 2_000, np.arange(n), pos, q, yaw, vel, track)
    obstacles = Obstacles.build(
        [(1.0, 1.0, 0.2)], [np.array([[2.0, 0.0], [3.0, 0.0], [2.5, 1.0]])], [np.array([[0.0, 4.0], [1.0, 4.0]])]
    )
    seeds = [
        swarm.encode(),
        swarm.drone(0).encode(),
        m.WatchdogEvent(m.WatchdogKind.BODY_AGE, True, 2, 0.7, 0.5, 99).encode(),
        m.MocapHealth(119.8, 0.003, 0.02, 100, 99, 1, 0, 0, 5).encode(),
        m.DroneMode(2, Mode.PLANNER, 7, 1234).encode(),
        m.MissionState(
            3, 12.5, 2, 1, 1, (1.8, 2.2), 0.3, (0.1, 0.0), (math.nan, math.nan), (0.1, 0.0), 1.0, True, 0, 0.0
        ).encode(),
        m.ShapeDef.of(1, Shape(np.eye(12, dtype=bool) | np.eye(12, dtype=bool)[::-1], 0.1)).encode(),
        m.ObstacleSet.of(obstacles).encode(),
        m.RouteDef.of(2, Route(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0]]), 0.3)).encode(),
        m.PlannerDiag(
            1,
            5,
            6,
            7,
            1.5,
            800.0,
            3,
            2,
            (0.1, 0.2),
            (0.3, 0.1),
            (10, -10, 0, 5),
            tuple(0.5 for _ in m.PlannerDiag.TERMS),
            False,
            True,
            0,
            0,
        ).encode(),
    ]
    assert {s[0] for s in seeds} == set(m.message_types()), "a registered message type has no seed"
    return seeds


def _mutate(rng: np.random.Generator, seed: bytes, seeds: list[bytes]) -> bytes:
    buf = bytearray(seed)
    for _ in range(int(rng.integers(1, 4))):
        op = int(rng.integers(0, 9))
        at = int(rng.integers(0, max(1, len(buf))))
        if op == 0 and buf:  # flip a bit
            buf[at] ^= 1 << int(rng.integers(0, 8))
        elif op == 1 and buf:  # a random byte
            buf[at] = int(rng.integers(0, 256))
        elif op == 2:  # a special double anywhere (NaN, inf, huge, tiny, just outside the world box)
            buf[at : at + 8] = SPECIAL_F64[int(rng.integers(0, len(SPECIAL_F64)))]
        elif op == 3:  # a special count anywhere (the u16 counts and sizes of the variable layouts)
            buf[at : at + 2] = SPECIAL_U16[int(rng.integers(0, len(SPECIAL_U16)))]
        elif op == 4:  # truncate
            del buf[at:]
        elif op == 5:  # extend with random bytes
            buf += rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8).tobytes()
        elif op == 6 and buf:  # drop a span
            del buf[at : at + int(rng.integers(1, 16))]
        elif op == 7:  # another type's header on this body, or this header on another's body
            other = seeds[int(rng.integers(0, len(seeds)))]
            buf[:2] = other[:2]
        else:  # a random version byte
            if len(buf) > 1:
                buf[1] = int(rng.integers(0, 4))
    return bytes(buf)


def _check_accepted(msg: object) -> None:
    """What a decoder accepts is what it promises (and what a planner may apply without failing)."""
    if isinstance(msg, m.SwarmState):
        tracked = msg.tracking
        assert np.isfinite(msg.position[tracked]).all() and (np.abs(msg.position[tracked]) <= m.WORLD_M).all()
        assert len(np.unique(msg.drone_id)) == len(msg) <= m.MAX_DRONES and (msg.drone_id < m.MAX_DRONES).all()
        assert not np.isinf(msg.velocity).any()
    elif isinstance(msg, m.MissionState):
        assert all(math.isfinite(v) for v in (*msg.centre, *msg.v_d, msg.height, msg.heading, msg.t_route))
    elif isinstance(msg, m.ShapeDef):
        assert msg.mask.size <= m.MAX_SHAPE_CELLS and 0 < msg.cell_size <= 10.0
        try:
            msg.shape()
        except InputError:
            pass
    elif isinstance(msg, m.ObstacleSet):
        assert np.isfinite(msg.circles).all()
        try:
            msg.obstacles()
        except InputError:
            pass
    elif isinstance(msg, m.RouteDef):
        assert np.isfinite(msg.waypoints).all() and 0 < msg.speed <= m.MAX_SPEED
    elif isinstance(msg, (m.DroneMode, m.DroneState, m.PlannerDiag)):
        assert 0 <= msg.drone_id < m.MAX_DRONES


@pytest.mark.timeout(120)
def test_every_decoder_survives_mutated_payloads():
    seeds = _seeds()
    rng = np.random.default_rng(12)
    accepted = dict.fromkeys(range(len(seeds)), 0)
    rejected = 0
    worst = spent = 0.0
    gc.disable()  # a full collection of a worker that loaded numba takes 0.3-0.4 s: collected between decodes
    try:
        for i in range(N_MUTATIONS):
            k = i % len(seeds)
            payload = _mutate(rng, seeds[k], seeds)
            if i % 5000 == 0:
                gc.collect()
            t = time.thread_time()  # this thread's CPU: the decode's own work, not what the scheduler took away
            try:
                msg = m.decode(payload)
            except InputError:
                rejected += 1
            else:  # anything else (ValueError, struct.error, IndexError, MemoryError…) fails the test here
                accepted[k] += 1
                _check_accepted(msg)
            dt = time.thread_time() - t
            worst, spent = max(worst, dt), spent + dt
    finally:
        gc.enable()
    assert rejected + sum(accepted.values()) == N_MUTATIONS
    # both outcomes happen for every type: the mutations reach past the header checks
    assert rejected > N_MUTATIONS // 4 and all(a > 100 for a in accepted.values()), (rejected, accepted)
    # bounded: tens of µs each (≤ 0.6 ms seen), a few seconds in all (≈ 5 s on a loaded shared 2-core machine, the
    # decode and the checks of what was accepted), never a hang or a huge allocation on a forged count
    assert worst < 0.25 and spent < 30.0, (worst, spent)


@pytest.mark.parametrize(
    ("payload", "culprit"),
    [
        # the forgery that crashed a planner: a tracked drone at NaN
        (lambda s: _with_position(s, 1, (math.nan, 0.0, 1.0)), r"position\[1\]"),
        (lambda s: _with_position(s, 1, (0.0, math.inf, 1.0)), r"position\[1\]"),
        (lambda s: _with_position(s, 1, (0.0, 1e6, 1.0)), r"position\[1\]"),
        (lambda s: _with_position(s, 3, (0.0, math.nan, 1.0)), r"position\[3\]"),  # untracked: NaN throughout or finite
    ],
)
def test_swarm_positions_must_be_finite_in_the_world_box(payload, culprit):
    with pytest.raises(InputError, match=culprit):
        m.SwarmState.decode(payload(_seeds()[0]))


def _with_position(wire: bytes, row: int, xyz: tuple[float, float, float]) -> bytes:
    s = m.SwarmState.decode(wire)
    pos = s.position.copy()
    pos[row] = xyz
    return m.SwarmState(
        s.frame, s.capture_ns, s.publish_ns, s.drone_id, pos, s.quaternion, s.yaw, s.velocity, s.tracking
    ).encode()


def test_swarm_ids_are_known_and_unique():
    s = m.SwarmState.decode(_seeds()[0])
    for ids, culprit in ((np.r_[0, 0, np.arange(2, 10)], "repeats"), (np.r_[np.arange(9), 300], "not a drone id")):
        wire = m.SwarmState(s.frame, 0, 0, ids, s.position, s.quaternion, s.yaw, s.velocity, s.tracking).encode()
        with pytest.raises(InputError, match=culprit):
            m.SwarmState.decode(wire)
