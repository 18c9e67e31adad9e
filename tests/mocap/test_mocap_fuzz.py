"""Fuzz: 100 000 mutated NatNet packets (10 seeded batches) -> no crash, no hang, every rejection a counted kind.

Seeded from the encoder's packets and from the conformance fixtures that `packetclient` builds in NaturalPoint's
reading order (every frame section, every dataset type, the SDK's requests), each decoded in full."""

from __future__ import annotations

import random
import struct
import time
from collections import Counter

import packetclient as pc
import pytest
from test_mocap_conformance import VERSIONS, content, every_dataset

from mocap import natnet
from mocap.natnet import FrameExtras, FrameOfData, RigidBody, RigidBodyDescription

BATCHES, PER_BATCH = 10, 10_000
HOSTILE_INTS = (-1, -2, -(2**31), 2**31 - 1, 0x7FFF, 0xFFFF, 65_535, 1_000_000, 0, 1, 38, 255)


def _corpus() -> list[tuple[bytes, natnet.Version]]:
    """Valid packets of every message and version, frames with and without Motive's extra sections."""
    rng = random.Random(0)
    packets: list[tuple[bytes, natnet.Version]] = []
    for version in natnet.SUPPORTED_VERSIONS:
        for n in (0, 1, 3, 10):
            bodies = tuple(
                RigidBody(i, tuple(rng.uniform(-5, 5) for _ in range(3)), (0.0, 0.0, 0.6, 0.8), 0.001, i % 2 == 0)
                for i in range(n)
            )
            frame = FrameOfData(rng.randrange(2**31), bodies, rng.uniform(0, 1e4), 10, 20, 30)
            extras = FrameExtras(
                marker_sets=tuple((f"tello{b.id}", (b.position,) * 3) for b in bodies) + (("all", ()),),
                skeletons=((1, bodies[:2]),),
                assets=((4, bodies[:1], ((1, (0.0, 0.0, 0.0), 0.01, 4, 0.0),)),) if version >= (4, 1) else (),
                labeled_markers=tuple((b.id << 16, b.position, 0.014, 4, 0.0) for b in bodies),
                force_plates=((1, ((1.0, 2.0),)),),
                devices=((2, ((3.0,), ())),),
            )
            packets += [
                (natnet.encode_frame(frame, version), version),
                (natnet.encode_frame(frame, version, extras), version),
            ]
        descriptions = [RigidBodyDescription(i, f"tello{i}", markers=((0.1, 0.0, 0.0),) * 3) for i in range(1, 5)]
        packets.append((natnet.encode_modeldef(descriptions, version), version))
    info = natnet.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), 10**9, 1511, False, "239.255.42.99")
    packets += [
        (natnet.encode_server_info(info), (4, 1)),
        (natnet.encode_connect((4, 1)), (4, 1)),
        (natnet.encode_echo_request(123), (4, 1)),
        (natnet.encode_echo_response(1, 2), (4, 1)),
        (natnet.encode_packet(natnet.NAT_REQUEST, b"Bitstream,4.1\0"), (4, 1)),
        (natnet.encode_keepalive(), (4, 1)),
    ]
    for version in VERSIONS:  # the conformance fixtures
        c = content(*version)
        packets += [
            (pc.frame(c, *version), version),
            (pc.frame(c, *version, end_tag=False), version),
            (pc.packet(7, pc.frame(c, *version)[4:] + b"extension"), version),
            (pc.modeldef(every_dataset(), *version), version),
        ]
    packets += [
        (pc.server_info("Motive", (2, 1, 0, 0), (3, 0, 0, 0), 3312787, 1511, True, (239, 255, 42, 99)), (3, 0)),
        (pc.packet(2, b"service20,-1,\x00\x8f\xfe\x01\x00\xc3\x28\x07\x00"), (3, 0)),
        (pc.request("FrameRate"), (3, 0)),
        (pc.packet(3, pc.f32(120.0)), (3, 0)),
        (pc.packet(100, pc.sender("Motive", (2, 1, 0, 0), (3, 0, 0, 0))), (3, 0)),
    ]
    return packets


CORPUS = _corpus()


def _decode(packet: bytes, version: natnet.Version) -> tuple[int, object]:
    """decode_packet, and for frames and model definitions the full readers too (what tools and captures use)."""
    message_id, content = natnet.decode_packet(packet, version)
    payload = natnet.decode_header(packet)[1]
    if message_id == natnet.NAT_FRAMEOFDATA:
        natnet.decode_frame_full(payload, version)
    elif message_id == natnet.NAT_MODELDEF:
        natnet.decode_modeldef_datasets(payload, version)
    return message_id, content


def _mutate(rng: random.Random, packet: bytes) -> bytes:
    data = bytearray(packet)
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(7)
        if op == 0 and data:  # flip bits
            for _ in range(rng.randint(1, 4)):
                data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
        elif op == 1 and len(data) >= 8:  # a hostile int32 where a count or size might be
            at = rng.randrange(4, len(data) - 3)
            data[at : at + 4] = struct.pack("<i", rng.choice(HOSTILE_INTS))
        elif op == 2:  # truncate
            del data[rng.randrange(len(data) + 1) :]
        elif op == 3:  # insert garbage
            at = rng.randrange(len(data) + 1)
            data[at:at] = rng.randbytes(rng.randint(1, 16))
        elif op == 4 and len(data) > 4:  # delete a run
            at = rng.randrange(4, len(data))
            del data[at : at + rng.randint(1, 16)]
        elif op == 5:  # garbage bytes where a string or id might be
            at = rng.randrange(len(data) + 1)
            data[at : at + 4] = rng.choice([b"\xff\xfe\xfd\xfc", b"\x1b[2J", b"abcd", b"\0\0\0\0"])
        else:  # another message id
            data[0:2] = struct.pack("<H", rng.choice([0, 1, 3, 5, 7, 12, 13, 15, 99, 100, 65535]))
    if len(data) >= 4 and rng.random() < 0.8:  # mostly keep the header's count consistent, to reach the payload
        data[2:4] = struct.pack("<H", min(len(data) - 4, 65535))
    return bytes(data)


@pytest.mark.parametrize("seed", range(BATCHES))
def test_mutated_packets_never_crash_or_hang(seed):
    rng = random.Random(1000 + seed)
    rejected: Counter[str] = Counter()
    accepted = 0
    slowest = 0.0
    for _ in range(PER_BATCH):
        original, version = rng.choice(CORPUS)
        packet = _mutate(rng, original)
        start = time.perf_counter()
        try:
            message_id, content = _decode(packet, version)
        except natnet.NatNetDecodeError as exc:
            assert exc.kind in natnet.DECODE_ERROR_KINDS, str(exc)
            assert str(exc), "a rejection must say which field"
            rejected[exc.kind] += 1
        except Exception as exc:  # noqa: BLE001  # pragma: no cover - any other exception is the bug sought
            pytest.fail(f"{type(exc).__name__}: {exc} decoding {packet.hex()} (version {version})")
        else:
            accepted += 1
            if isinstance(content, FrameOfData):  # nothing bigger than the packet can hold
                assert len(content.rigid_bodies) * 38 <= len(packet)
        slowest = max(slowest, time.perf_counter() - start)
    assert accepted + sum(rejected.values()) == PER_BATCH
    assert sum(rejected.values()) > PER_BATCH // 2, "the mutator must mostly produce broken packets"
    for kind in ("truncated", "bad_count", "oversized", "bad_size", "bad_string", "bad_message_id", "bad_value"):
        assert rejected[kind] > 0, f"no {kind} in batch {seed}: {dict(rejected)}"
    # a hang guard, not a speed target (bench/bench_natnet_decode.py measures speed): a decode that loops on a
    # hostile count would take seconds; a preempted one on a loaded 2-core host takes well under 2 s
    assert slowest < 2.0, f"one decode took {slowest * 1e3:.1f} ms"
