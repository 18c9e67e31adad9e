"""Every bus message type: round trip from one table, and the decoder's rejections name the field."""

from __future__ import annotations

import dataclasses
import struct

import numpy as np
import pytest

from fleet.wire.messages import (
    DroneState,
    MocapHealth,
    SwarmState,
    WatchdogEvent,
    WatchdogKind,
    decode,
    message_types,
)
from planner.errors import InputError


def _swarm(n: int) -> SwarmState:
    rng = np.random.default_rng(n)
    q = rng.normal(size=(n, 4))
    return SwarmState(
        frame=4_000_000_000,
        capture_ns=-5,
        publish_ns=2**62,
        drone_id=np.arange(n) * 7,
        position=rng.normal(size=(n, 3)),
        quaternion=q / np.linalg.norm(q, axis=1, keepdims=True),
        yaw=rng.uniform(-np.pi, np.pi, n),
        velocity=np.where(np.arange(n)[:, None] == 0, np.nan, rng.normal(size=(n, 3))),
        tracking=np.arange(n) % 2 == 0,
    )


CASES = [
    pytest.param(
        DroneState(
            255,
            2**32 - 1,
            123_456_789_012,
            (1.5, -2.25, 0.75),
            (0.0, 0.0, 0.6, 0.8),
            1.287,
            (0.1, -0.2, 0.3),
            True,
            2**63 - 1,
        ),
        113,
        id="DroneState",
    ),
    pytest.param(WatchdogEvent(WatchdogKind.RATE, True, -1, 61.5, 80.0, 42), 32, id="WatchdogEvent"),
    pytest.param(
        WatchdogEvent(WatchdogKind.UNKNOWN_BODY, False, 2**31 - 1, 0.0, 0.0, -1), 32, id="WatchdogEvent-unknown"
    ),
    pytest.param(MocapHealth(119.8, 0.0031, float("inf"), 7200, 7199, 1, 3, 2, 10**15), 70, id="MocapHealth"),
    pytest.param(_swarm(0), 24, id="SwarmState-0"),
    pytest.param(_swarm(1), 24 + 91, id="SwarmState-1"),
    pytest.param(_swarm(10), 24 + 910, id="SwarmState-10"),
]


def _same(a: object, b: object) -> bool:
    if type(a) is not type(b):
        return False
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=np.asarray(x).dtype.kind == "f"):
                return False
        elif x != y and not (x != x and y != y):
            return False
    return True


# manager <-> planner messages, round-tripped in test_messages_fleet.py
FLEET_TYPES = {"DroneMode", "MissionState", "ShapeDef", "ObstacleSet", "RouteDef", "PlannerDiag"}


def test_every_registered_type_is_tested():
    tested = {type(p.values[0]).__name__ for p in CASES} | FLEET_TYPES
    assert tested == {t.__name__ for t in message_types().values()}


@pytest.mark.parametrize(("msg", "size"), CASES)
def test_round_trip(msg, size):
    wire = msg.encode()
    assert len(wire) == size == msg.size
    assert wire[0] == msg.TYPE_ID and wire[1] == msg.VERSION
    assert _same(decode(wire), msg)
    assert _same(type(msg).decode(bytearray(wire)), msg)


class _ZBytesLike:
    def __init__(self, b: bytes) -> None:
        self._b = b

    def to_bytes(self) -> bytes:
        return self._b


def test_decode_accepts_zbytes_like_payload():
    msg = CASES[0].values[0]
    assert decode(_ZBytesLike(msg.encode())) == msg


@pytest.mark.parametrize(("msg", "size"), CASES)
def test_decoder_rejects_wrong_size_version_and_type(msg, size):
    wire = msg.encode()
    cls = type(msg)
    with pytest.raises(InputError, match="'size'"):
        cls.decode(wire[:-1] if size > 24 or cls is not SwarmState else wire + b"\0")
    with pytest.raises(InputError, match="'size'"):
        cls.decode(wire + b"\0" * 3)
    with pytest.raises(InputError, match="'version' is 9"):
        cls.decode(wire[:1] + b"\x09" + wire[2:])
    other = next(t for t in message_types() if t != cls.TYPE_ID)
    with pytest.raises(InputError, match=f"'type' is {other}"):
        cls.decode(bytes([other]) + wire[1:])


def test_decode_rejects_unknown_type_and_short_buffers():
    with pytest.raises(InputError, match="'type' is 200"):
        decode(b"\xc8\x01" + b"\0" * 40)
    for short in (b"", b"\x01"):
        with pytest.raises(InputError, match="'size'"):
            decode(short)


def test_swarm_size_must_match_its_count():
    wire = bytearray(_swarm(3).encode())
    struct.pack_into("<H", wire, 22, 4)  # claim 4 drones, carry 3
    with pytest.raises(InputError, match="expected 388 for n=4"):
        SwarmState.decode(bytes(wire))


def test_swarm_record_is_the_drone_state():
    sw = _swarm(4)
    d = SwarmState.decode(sw.encode()).drone(2)
    assert d.drone_id == 14 and d.frame == sw.frame and d.publish_ns == sw.publish_ns and d.tracking is True
    assert d.position == tuple(sw.position[2]) and d.velocity == tuple(sw.velocity[2]) and d.yaw == sw.yaw[2]


def test_drone_payloads_are_each_records_drone_state_bytes():
    sw = _swarm(4)
    velocity = sw.velocity.copy()
    velocity[1] = np.nan  # a drone whose velocity filter has not started
    sw = SwarmState(
        sw.frame,
        sw.capture_ns,
        sw.publish_ns,
        sw.drone_id,
        sw.position,
        sw.quaternion,
        sw.yaw,
        velocity,
        np.array([True, False, True, True]),
    )
    payloads = sw.drone_payloads()
    assert payloads[0] == sw.drone(0).encode() and payloads[2:] == [sw.drone(2).encode(), sw.drone(3).encode()]
    lost = DroneState.decode(payloads[1])
    assert lost.tracking is False and np.isnan(lost.velocity).all() and lost.position == tuple(sw.position[1])


def test_bad_fields_are_named():
    with pytest.raises(InputError, match=r"DroneState\.position must be 3 x float"):
        DroneState(0, 0, 0, (1.0, 2.0), (0, 0, 0, 1), 0.0, (0, 0, 0), True, 0)
    with pytest.raises(InputError, match=r"DroneState\.frame"):
        DroneState(0, "x", 0, (1, 2, 3), (0, 0, 0, 1), 0.0, (0, 0, 0), True, 0)
    with pytest.raises(InputError, match="'kind' is 9"):
        WatchdogEvent(9, True, 0, 0.0, 0.0, 0)
    with pytest.raises(InputError, match="does not fit"):
        DroneState(70000, 0, 0, (1, 2, 3), (0, 0, 0, 1), 0.0, (0, 0, 0), True, 0).encode()
    with pytest.raises(InputError, match=r"SwarmState\.velocity must have shape \(2, 3\)"):
        SwarmState(
            0, 0, 0, np.arange(2), np.zeros((2, 3)), np.zeros((2, 4)), np.zeros(2), np.zeros((3, 3)), np.ones(2, bool)
        )
    wire = bytearray(WatchdogEvent(WatchdogKind.RATE, True, -1, 0.0, 0.0, 0).encode())
    wire[2] = 77
    with pytest.raises(InputError, match="'kind' is 77"):
        decode(bytes(wire))
