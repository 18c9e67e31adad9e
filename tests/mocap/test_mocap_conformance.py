"""Conformance with NaturalPoint's layout, checked against `packetclient` (a builder that shares nothing with
mocap/natnet.py): frames of NatNet 3.0–4.2 with every section, NAT_SERVERINFO, NAT_MODELDEF with every dataset
type. The decoder reads each to the exact values; the encoder (what the fake server sends) writes the same bytes,
and so does the fake server on the wire."""

from __future__ import annotations

import socket
import struct

import packetclient as pc
import pytest

from mocap import natnet
from mocap.fake_server import MARKER_OFFSETS, FakeNatNetServer
from mocap.natnet import FrameExtras, FrameOfData, RigidBody, RigidBodyDescription
from mocap.sources import CircleSource

VERSIONS = [(3, 0), (3, 1), (4, 0), (4, 1), (4, 2)]
IDS = [f"{a}.{b}" for a, b in VERSIONS]

# Every value is exact in float32, so "exact" means ==.
RB_TRACKED = (7, (0.5, 1.25, -2.0), (0.5, -0.5, 0.5, 0.5), 0.0009765625, 1)
RB_LOST = (8, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0), 0.0, 0)
BONE = (65537, (0.125, 0.25, 0.375), (0.5, 0.5, 0.5, 0.5), 0.001953125, 1)
MARKER_A = ((7 << 16) | 1, (0.5, 1.5, -2.0), 0.0140380859375, 0x04 | 0x08, 0.000244140625)
MARKER_B = (42, (3.0, -1.0, 0.25), 0.0078125, 0x10 | 0x02, 0.0)  # unlabeled, point-cloud solved
ASSET_MARKER = ((3 << 16) | 2, (1.0, 2.0, 3.0), 0.015625, 0x20, 0.5)


def content(major: int, minor: int) -> dict:
    return {
        "frame": 123456,
        "marker_sets": [("tello7", [(0.5, 1.5, -2.0), (0.25, 1.0, -2.5)]), ("all", [(0.5, 1.5, -2.0)]), ("empty", [])],
        "other_markers": [(9.0, 8.0, 7.0)],
        "rigid_bodies": [RB_TRACKED, RB_LOST],
        "skeletons": [(1, [BONE, BONE]), (2, [])],
        "assets": [(3, [BONE], [ASSET_MARKER]), (4, [], [])] if (major, minor) >= (4, 1) else [],
        "labeled_markers": [MARKER_A, MARKER_B],
        "force_plates": [(1, [(1.0, 2.0, 3.0), (4.0,)]), (2, [])],
        "devices": [(5, [(0.5,), ()])],
        "timecode": 0x01020304,
        "timecode_sub": 5,
        "timestamp": 1234.5678901234,
        "mid_exposure": 2**40 + 1,
        "data_received": 2**40 + 1000,
        "transmit": 2**40 + 5000,
        "ptp": (1_700_000_000, 123_456_789),
        "params": 0x03,
    }


def _rb(t) -> RigidBody:
    return RigidBody(t[0], t[1], t[2], t[3], bool(t[4] & 1))


def _expected(c: dict, version) -> tuple[FrameOfData, FrameExtras]:
    frame = FrameOfData(
        c["frame"],
        tuple(map(_rb, c["rigid_bodies"])),
        c["timestamp"],
        c["mid_exposure"],
        c["data_received"],
        c["transmit"],
        c["params"],
        c["timecode"],
        c["timecode_sub"],
        c["ptp"] if version >= (4, 1) else (0, 0),
    )
    extras = FrameExtras(
        marker_sets=tuple((n, tuple(p)) for n, p in c["marker_sets"]),
        other_markers=tuple(c["other_markers"]),
        skeletons=tuple((i, tuple(map(_rb, bones))) for i, bones in c["skeletons"]),
        assets=tuple((i, tuple(map(_rb, rbs)), tuple(ms)) for i, rbs, ms in c["assets"]),
        labeled_markers=tuple(c["labeled_markers"]),
        force_plates=tuple((i, tuple(map(tuple, ch))) for i, ch in c["force_plates"]),
        devices=tuple((i, tuple(map(tuple, ch))) for i, ch in c["devices"]),
    )
    return frame, extras


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_decoder_reads_every_section_of_packetclients_frame_to_the_exact_values(version):
    c = content(*version)
    message_id, payload = natnet.decode_header(pc.frame(c, *version))
    assert message_id == natnet.NAT_FRAMEOFDATA
    frame, extras = natnet.decode_frame_full(payload, version)
    want_frame, want_extras = _expected(c, version)
    assert frame == want_frame  # end_tag 0, no extension
    assert frame.end_tag == 0 and frame.extension_bytes == 0
    assert frame.rigid_bodies[0].tracking_valid and not frame.rigid_bodies[1].tracking_valid
    assert extras == want_extras
    assert natnet.decode_frame(payload, version) == frame


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_encoder_writes_packetclients_bytes(version):
    c = content(*version)
    frame, extras = _expected(c, version)
    assert natnet.encode_frame(frame, version, extras) == pc.frame(c, *version)


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_frame_without_end_tag_and_with_an_extension_beyond_it(version):
    c = content(*version)
    with_tag = natnet.decode_header(pc.frame(c, *version))[1]
    without = natnet.decode_header(pc.frame(c, *version, end_tag=False))[1]
    assert len(with_tag) == len(without) + 4
    frame = natnet.decode_frame(without, version)
    assert frame.end_tag is None and frame.extension_bytes == 0
    assert frame.rigid_bodies == natnet.decode_frame(with_tag, version).rigid_bodies
    longer = natnet.decode_frame(with_tag + b"\x01\x02\x03\x04\x05\x06\x07", version)  # a newer server's addition
    assert longer.extension_bytes == 7 and longer.end_tag == 0
    assert longer.rigid_bodies == frame.rigid_bodies and longer.timestamp == c["timestamp"]


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_fake_servers_packet_on_the_wire_is_packetclients_for_its_content(version):
    """A frame the fake server sent, read back field by field and built again by packetclient: the same bytes."""
    with (
        FakeNatNetServer(CircleSource(3), command_port=0, version=version, rate_hz=200) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock,
    ):
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(2.0)
        sock.sendto(pc.packet(0, b""), ("127.0.0.1", server.command_port))
        packets = [sock.recv(65536) for _ in range(6)]
    wire = next(p for p in packets if struct.unpack_from("<H", p)[0] == 7)
    frame, extras = natnet.decode_frame_full(natnet.decode_header(wire)[1], version)
    assert len(frame.rigid_bodies) == 3 and len(extras.marker_sets) == 4 and len(extras.labeled_markers) == 12
    rb = [(b.id, b.position, b.quaternion, b.mean_error, int(b.tracking_valid)) for b in frame.rigid_bodies]
    c = {
        "frame": frame.frame_number,
        "marker_sets": extras.marker_sets,
        "other_markers": extras.other_markers,
        "rigid_bodies": rb,
        "skeletons": [],
        "assets": [],
        "labeled_markers": extras.labeled_markers,
        "force_plates": [],
        "devices": [],
        "timecode": frame.timecode,
        "timecode_sub": frame.timecode_sub,
        "timestamp": frame.timestamp,
        "mid_exposure": frame.camera_mid_exposure,
        "data_received": frame.camera_data_received,
        "transmit": frame.transmit_timestamp,
        "ptp": frame.precision_timestamp,
        "params": frame.params,
    }
    assert wire == pc.frame(c, *version)
    assert wire.endswith(b"\0\0\0\0") and frame.end_tag == 0


# ------------------------------------------------------------------ NAT_SERVERINFO


def test_server_info_is_the_279_byte_sender_server_layout():
    wire = pc.server_info("Motive", (2, 1, 0, 0), (3, 0, 0, 0), 3312787, 1511, True, (239, 255, 42, 99))
    assert len(wire) == 4 + 279
    message_id, payload = natnet.decode_header(wire)
    info = natnet.decode_server_info(payload)
    assert message_id == natnet.NAT_SERVERINFO
    assert info == natnet.ServerInfo("Motive", (2, 1, 0, 0), (3, 0, 0, 0), 3312787, 1511, True, "239.255.42.99")
    assert natnet.encode_server_info(info) == wire


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_fake_server_answers_connect_with_packetclients_server_info(version):
    with (
        FakeNatNetServer(CircleSource(1), command_port=0, version=version) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock,
    ):
        sock.settimeout(2.0)
        sock.sendto(pc.packet(0, b"Ping\0"), ("127.0.0.1", server.command_port))
        wire = sock.recv(65536)
    app = {
        (3, 0): (2, 0, 0, 0),
        (3, 1): (2, 1, 0, 0),
        (4, 0): (3, 0, 0, 0),
        (4, 1): (3, 1, 0, 0),
        (4, 2): (3, 2, 0, 0),
    }[version]
    assert wire == pc.server_info("tello-fleet fake-mocap", app, (*version, 0, 0), 10**9, 1511, False, (0, 0, 0, 0))


# ------------------------------------------------------------------ NAT_MODELDEF


def _rb_desc(rb_id: int, name: str, parent: int = -1) -> dict:
    return {
        "name": name,
        "id": rb_id,
        "parent": parent,
        "offset": (0.5, -0.25, 1.0),
        "rotation": (0.5, 0.5, -0.5, 0.5),
        "markers": [(0.0625, 0.0, 0.015625), (-0.03125, 0.046875, 0.0)],
        "labels": [0, 17],
        "marker_names": [f"{name}_1", f"{name}_2"],
    }


def every_dataset() -> list:
    return [
        (0, {"name": "tello1", "marker_names": ["tello1_1", "tello1_2"]}),
        (1, _rb_desc(1, "tello1")),
        (2, {"name": "pilot", "id": 20, "bones": [_rb_desc(65537, "Hip"), _rb_desc(65538, "Ab", 65537)]}),
        (
            3,
            {
                "id": 30,
                "serial": "FP-0042",
                "width": 0.5,
                "length": 0.75,
                "origin": (0.0, 0.0, -0.0625),
                "cal_matrix": [float(k % 13) for k in range(144)],
                "corners": [float(k) for k in range(12)],
                "plate_type": 1,
                "channel_data_type": 0,
                "channels": ["Fx", "Fy", "Fz"],
            },
        ),
        (
            4,
            {
                "id": 40,
                "name": "NI-DAQ",
                "serial": "DAQ-7",
                "device_type": 2,
                "channel_data_type": 1,
                "channels": ["ai0", "ai1"],
            },
        ),
        (5, {"name": "Prime 13 #1", "position": (1.0, 2.5, -3.0), "orientation": (0.0, 0.0, 0.0, 1.0)}),
        (
            6,
            {
                "name": "trolley",
                "asset_type": 1,
                "id": 60,
                "bodies": [_rb_desc(61, "trolley_base")],
                "markers": [{"name": "m1", "id": 1, "position": (0.25, 0.5, 0.75), "size": 0.015625, "params": 4}],
            },
        ),
        (1, _rb_desc(2, "tello2")),
    ]


def _description(d: dict, version) -> RigidBodyDescription:
    rotation = d["rotation"] if version >= (4, 2) else (0.0, 0.0, 0.0, 1.0)
    return RigidBodyDescription(d["id"], d["name"], d["parent"], d["offset"], rotation, tuple(d["markers"]))


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_modeldef_of_every_dataset_type_reads_to_the_exact_values(version):
    datasets = every_dataset()
    message_id, payload = natnet.decode_header(pc.modeldef(datasets, *version))
    assert message_id == natnet.NAT_MODELDEF
    assert natnet.decode_modeldef(payload, version) == (
        _description(datasets[1][1], version),
        _description(datasets[7][1], version),
    )
    assert natnet.decode_modeldef_datasets(payload, version) == (
        natnet.Dataset(0, -1, "tello1"),
        natnet.Dataset(1, 1, "tello1"),
        natnet.Dataset(2, 20, "pilot"),
        natnet.Dataset(3, 30, "FP-0042"),
        natnet.Dataset(4, 40, "NI-DAQ"),
        natnet.Dataset(5, -1, "Prime 13 #1"),
        natnet.Dataset(6, 60, "trolley"),
        natnet.Dataset(1, 2, "tello2"),
    )


def test_42_rotation_offset_is_read_after_the_position_offset():
    d = _rb_desc(5, "b")
    body42 = natnet.decode_header(pc.modeldef([(1, d)], 4, 2))[1]
    body41 = natnet.decode_header(pc.modeldef([(1, d)], 4, 1))[1]
    assert len(body42) == len(body41) + 16
    (got,) = natnet.decode_modeldef(body42, (4, 2))
    assert got.rotation_offset == (0.5, 0.5, -0.5, 0.5)
    assert got.markers == tuple(d["markers"]) and got.offset == d["offset"]


@pytest.mark.parametrize("version", VERSIONS, ids=IDS)
def test_fake_servers_modeldef_is_packetclients(version):
    markers = [tuple(map(float, m)) for m in MARKER_OFFSETS.tolist()]
    with (
        FakeNatNetServer(CircleSource(2), command_port=0, version=version) as server,
        socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock,
    ):
        sock.settimeout(2.0)
        sock.sendto(pc.packet(4, b""), ("127.0.0.1", server.command_port))
        wire = sock.recv(65536)
    datasets = []
    for i in (1, 2):
        name = f"tello{i}"
        names = [f"{name}_{k}" for k in range(1, 5)]
        datasets.append((0, {"name": name, "marker_names": names}))
        datasets.append(
            (
                1,
                {
                    "name": name,
                    "id": i,
                    "parent": -1,
                    "offset": (0.0, 0.0, 0.0),
                    "rotation": (0.0, 0.0, 0.0, 1.0),
                    "markers": markers,
                    "labels": [0] * 4,
                    "marker_names": names,
                },
            )
        )
    assert wire == pc.modeldef(datasets, *version)
