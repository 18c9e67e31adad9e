"""Rigid bodies renumbered and renamed mid-stream, as Motive streams it, read off the wire by a raw socket in
NaturalPoint's documented layout (no decoder of ours), and by the NatNet client, which re-reads them."""

from __future__ import annotations

import socket
import struct
import time

from mocap.client import NatNetClient
from mocap.fake_server import FakeNatNetServer, Faults, ModelChange
from mocap.sources import StaticSource


def _names_on_the_wire(payload: bytes) -> dict[int, str]:
    """NAT_MODELDEF of NatNet 4.1 as PacketClient's UnpackDescription reads it: nDatasets, then per dataset its
    type and byte count; a rigid body description begins with its name (cstr) and id (int32)."""
    (n,) = struct.unpack_from("<i", payload, 0)
    off, out = 4, {}
    for _ in range(n):
        kind, size = struct.unpack_from("<ii", payload, off)
        off += 8
        if kind == 1:
            end = payload.index(b"\0", off)
            (body_id,) = struct.unpack_from("<i", payload, end + 1)
            out[body_id] = payload[off:end].decode()
        off += size
    return out


def _ask(sock: socket.socket, server, message_id: int, want: int) -> bytes:
    sock.sendto(struct.pack("<HH", message_id, 0), server)
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        data, _ = sock.recvfrom(65536)
        if struct.unpack_from("<H", data)[0] == want:
            return data[4:]
    raise AssertionError(f"no message {want}")


def test_renumber_and_rename_on_the_wire_and_the_client_rereads():
    changes = (ModelChange(0.4, ids={1: 2, 2: 1}), ModelChange(0.8, names={1: "tello1-renamed"}))
    source = StaticSource([(1, "tello1"), (2, "tello2")], [[0, 0, 1], [1, 0, 1]])
    with FakeNatNetServer(source, command_port=0, rate_hz=100, faults=Faults(model_changes=changes)) as srv:
        server = ("127.0.0.1", srv.command_port)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        raw.bind(("127.0.0.1", 0))
        raw.settimeout(2.0)
        client = NatNetClient(command_port=srv.command_port)
        try:
            _ask(raw, server, 0, 1)  # NAT_CONNECT -> NAT_SERVERINFO: frames come to this socket
            before = _names_on_the_wire(_ask(raw, server, 4, 5))
            client.connect()
            assert client.model_definitions() == {1: "tello1", 2: "tello2"}
            client.start(lambda f, ns: None)
            bits = []  # (frame timestamp, params)
            while not bits or bits[-1][0] < 1.0:
                data, _ = raw.recvfrom(65536)
                if struct.unpack_from("<H", data)[0] == 7:
                    # the frame's tail (4.1): double timestamp, 3 uint64 stamps, 2 uint32 precision timestamp,
                    # int16 params, int32 end-of-data tag
                    params, eod = struct.unpack("<hi", data[-6:])
                    (t,) = struct.unpack_from("<d", data, len(data) - 6 - 8 - 24 - 8)
                    bits.append((round(t, 3), params))
                    assert eod == 0
            after = _names_on_the_wire(_ask(raw, server, 4, 5))
            models, pending = client.models()
            stats = client.stats
        finally:
            client.close()
            raw.close()
    assert before == {1: "tello1", 2: "tello2"}
    assert after == {2: "tello1-renamed", 1: "tello2"}  # ids exchanged at 0.4 s, then tello1 renamed
    flagged = [t for t, p in bits if p & 0x02]
    assert flagged and all(0.4 <= t <= 0.5 or 0.8 <= t <= 0.9 for t in flagged)  # within 0.1 s of a change
    assert len([t for t in flagged if t < 0.5]) >= 8 and len([t for t in flagged if t >= 0.8]) >= 8  # 0.1 s each
    assert models == {2: "tello1-renamed", 1: "tello2"} and not pending
    assert stats.model_reads >= 3 and stats.models_changed >= 16  # at connect, then once per change
