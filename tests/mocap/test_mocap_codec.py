"""NatNet codec: every message round-trips for every version; byte layouts match the spec; each defect has its kind."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mocap import natnet
from mocap.errors import MocapInputError
from mocap.natnet import (
    FrameExtras,
    FrameOfData,
    NatNetDecodeError,
    RigidBody,
    RigidBodyDescription,
)

VERSIONS = natnet.SUPPORTED_VERSIONS

# Values float32 holds exactly, so that round trips can be compared by equality.
BODIES = (
    RigidBody(1, (0.25, 1.5, -2.0), (0.5, 0.5, 0.5, 0.5), 2.0**-10, True),
    RigidBody(7, (-3.125, 0.0, 4.75), (0.0, 0.0, 0.0, 1.0), 0.0, False),
    RigidBody(300, (10.0, -0.5, 0.125), (0.0, -1.0, 0.0, 0.0), 2.0**-8, True),
)
FRAME = FrameOfData(
    frame_number=123456,
    rigid_bodies=BODIES,
    timestamp=98.765,
    camera_mid_exposure=10_000_000_001,
    camera_data_received=10_000_400_000,
    transmit_timestamp=10_000_500_000,
    params=2,
    timecode=0x12345678,
    timecode_sub=9,
)
EXTRAS = FrameExtras(
    marker_sets=(("tello1", ((1.0, 2.0, 3.0), (0.5, 0.25, 0.125))), ("all", ()), ("", ((0.0, 0.0, 1.0),))),
    other_markers=((9.0, 8.0, 7.0),),
    skeletons=((5, BODIES[:2]), (6, ())),
    labeled_markers=(((1 << 16) | 2, (1.0, 2.0, 3.0), 0.014, 0x04, 0.001), (3, (0.0, 0.0, 0.0), 0.01, 0x11, 0.0)),
    force_plates=((1, ((1.0, 2.0), (), (3.0,))),),
    devices=((2, ((4.0,),)), (3, ())),
)
EXTRAS_41 = FrameExtras(**{**EXTRAS.__dict__, "assets": ((11, BODIES[:1], EXTRAS.labeled_markers),)})
DESCRIPTIONS = (
    RigidBodyDescription(1, "tello1", -1, (0.0, 0.5, 0.0), markers=((0.0625, 0.0, 0.0), (-0.03125, 0.5, 0.25))),
    RigidBodyDescription(2, "tello2"),
    RigidBodyDescription(42, "Rigid Body 42 (ü)", 1, (1.0, 2.0, 3.0), markers=((0.0, 0.0, 1.0),)),
)


def payload(packet: bytes, expect_id: int) -> bytes:
    message_id, body = natnet.decode_header(packet)
    assert message_id == expect_id
    return body


def frame_payload(version: natnet.Version, extras: FrameExtras = FrameExtras(), frame: FrameOfData = FRAME) -> bytes:  # noqa: B008 - frozen
    return payload(natnet.encode_frame(frame, version, extras), natnet.NAT_FRAMEOFDATA)


def expected_frame(version: natnet.Version, frame: FrameOfData = FRAME) -> FrameOfData:
    """What decoding must give: the precision timestamp only exists from 4.1."""
    if version >= (4, 1):
        return frame
    return FrameOfData(**{**{f: getattr(frame, f) for f in frame.__slots__}, "precision_timestamp": (0, 0)})


# ---------------------------------------------------------------- round trips from one table


ROUND_TRIPS = [
    *[pytest.param(v, FrameExtras(), id=f"bare-{v[0]}.{v[1]}") for v in VERSIONS],
    *[pytest.param(v, EXTRAS_41 if v >= (4, 1) else EXTRAS, id=f"extras-{v[0]}.{v[1]}") for v in VERSIONS],
]


@pytest.mark.parametrize(("version", "extras"), ROUND_TRIPS)
def test_frame_round_trip_skips_everything_but_rigid_bodies(version, extras):
    frame = FrameOfData(**{**{f: getattr(FRAME, f) for f in FRAME.__slots__}, "precision_timestamp": (17, 2**31)})
    decoded = natnet.decode_frame(frame_payload(version, extras, frame), version)
    assert decoded == expected_frame(version, frame)
    assert [b.tracking_valid for b in decoded.rigid_bodies] == [True, False, True]


@pytest.mark.parametrize(("version", "extras"), ROUND_TRIPS)
def test_stamp_transmit_rewrites_only_the_transmit_timestamp(version, extras):
    frame = FrameOfData(**{**{f: getattr(FRAME, f) for f in FRAME.__slots__}, "precision_timestamp": (17, 2**31)})
    packet = bytearray(natnet.encode_frame(frame, version, extras))
    natnet.stamp_transmit(packet, version, 123_456_789_012)
    _, payload = natnet.decode_header(bytes(packet))
    want = FrameOfData(
        **{
            **{f: getattr(expected_frame(version, frame), f) for f in FRAME.__slots__},
            "transmit_timestamp": 123_456_789_012,
        }
    )
    assert natnet.decode_frame(payload, version) == want


@pytest.mark.parametrize("version", VERSIONS)
def test_empty_frame_round_trip(version):
    frame = FrameOfData(0)
    assert natnet.decode_frame(frame_payload(version, frame=frame), version) == frame


@pytest.mark.parametrize("version", [*VERSIONS, (4, 2)])
def test_modeldef_round_trip(version):
    descriptions = DESCRIPTIONS + (RigidBodyDescription(9, "r", rotation_offset=(0.0, 0.0, 0.5, 0.5)),)
    if version < (4, 2):  # the rotation offset is only on the wire from 4.2
        descriptions = descriptions[:-1] + (RigidBodyDescription(9, "r"),)
    packet = natnet.encode_modeldef(descriptions, version)
    decoded = natnet.decode_modeldef(payload(packet, natnet.NAT_MODELDEF), version)
    assert decoded == descriptions


def test_server_info_round_trip_and_size():
    info = natnet.ServerInfo("Motive", (3, 1, 0, 0), (4, 1, 0, 0), 3_579_545, 1511, True, "239.255.42.99")
    body = payload(natnet.encode_server_info(info), natnet.NAT_SERVERINFO)
    assert len(body) == 279  # 256 + 4 + 4 + 8 + 2 + 1 + 4
    assert natnet.decode_server_info(body) == info
    assert natnet.decode_server_info(body + b"later fields").version == (4, 1)  # a minimum length, as Motive grows
    old = natnet.decode_server_info(body[:264].replace(bytes((4, 1, 0, 0)), bytes((2, 10, 0, 0))))
    assert (old.version, old.clock_frequency) == ((2, 10), 0)


def test_connect_forms():
    full = natnet.encode_connect((4, 1))
    assert len(full) == 4 + 271 and full[4:8] == b"Ping" and full[4 + 265 : 4 + 269] == bytes((4, 1, 0, 0))
    assert natnet.decode_connect(payload(full, natnet.NAT_CONNECT)) == (4, 1)
    assert natnet.encode_connect(None) == b"\x00\x00\x00\x00"
    assert natnet.decode_connect(b"") is None
    assert natnet.decode_connect(b"Ping\0") is None


def test_echo_keepalive_and_text():
    assert natnet.decode_packet(natnet.encode_echo_request(2**63 + 5), None) == (natnet.NAT_ECHOREQUEST, 2**63 + 5)
    assert natnet.decode_packet(natnet.encode_echo_response(11, 2**64 - 1), None) == (
        natnet.NAT_ECHORESPONSE,
        (11, 2**64 - 1),
    )
    assert natnet.encode_keepalive() == struct.pack("<HH", 10, 0)
    # The sample clients send empty requests with a NUL after the header: the header's count rules.
    assert natnet.decode_packet(struct.pack("<HH", 4, 0) + b"\0", None) == (natnet.NAT_REQUEST_MODELDEF, None)
    assert natnet.decode_packet(natnet.encode_packet(natnet.NAT_REQUEST, b"Bitstream,4.1\0"), None) == (
        natnet.NAT_REQUEST,
        "Bitstream,4.1",
    )
    assert natnet.decode_packet(natnet.encode_packet(natnet.NAT_RESPONSE, struct.pack("<i", -3)), None) == (3, -3)


# ---------------------------------------------------------------- byte layouts, checked by hand


@pytest.mark.parametrize(
    ("version", "size"), [((3, 0), 458), ((3, 1), 458), ((4, 0), 458), ((4, 1), 502), ((4, 2), 502)]
)
def test_ten_body_frame_size(version, size):
    """4 frame number + 7 counts + 10 x 38 + 40 suffix + 2 params + 4 end-of-data tag; 4.1 adds 7 byte counts,
    assets (8), PTP (8)."""
    frame = FrameOfData(1, tuple(RigidBody(i, (0.0, 0.0, 0.0)) for i in range(10)))
    assert len(frame_payload(version, frame=frame)) == size


def test_rigid_body_record_layout():
    body = frame_payload((3, 0))
    assert struct.unpack_from("<iiii", body, 0) == (123456, 0, 0, 3)  # frame, marker sets, others, bodies
    assert struct.unpack_from("<i8fh", body, 16) == (1, 0.25, 1.5, -2.0, 0.5, 0.5, 0.5, 0.5, 2.0**-10, 1)
    body41 = frame_payload((4, 1))
    assert struct.unpack_from("<iiiiiiii", body41, 0)[:8] == (123456, 0, 0, 0, 0, 3, 3 * 38, 1)


# ---------------------------------------------------------------- float32 precision, any values


finite32 = st.floats(width=32, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(
    version=st.sampled_from(VERSIONS),
    bodies=st.lists(
        st.tuples(
            st.integers(-(2**31), 2**31 - 1),
            st.tuples(*[finite32] * 3),
            st.tuples(*[finite32] * 4),
            finite32,
            st.booleans(),
        ),
        max_size=12,
    ),
    number=st.integers(-(2**31), 2**31 - 1),
    timestamp=st.floats(allow_nan=False, allow_infinity=False),
)
def test_any_float32_frame_round_trips_exactly(version, bodies, number, timestamp):
    frame = FrameOfData(number, tuple(RigidBody(*b) for b in bodies), timestamp)
    assert natnet.decode_frame(frame_payload(version, frame=frame), version) == frame


def test_float64_poses_come_back_within_float32_precision():
    rng = np.random.default_rng(3)
    p = rng.uniform(-20, 20, (50, 3))
    frame = FrameOfData(1, tuple(RigidBody(i, tuple(p[i])) for i in range(50)))
    decoded = natnet.decode_frame(frame_payload((4, 1), frame=frame), (4, 1))
    got = np.array([b.position for b in decoded.rigid_bodies])
    np.testing.assert_array_equal(got, p.astype(np.float32))
    assert np.abs(got - p).max() <= 20 * 2.0**-24


# ---------------------------------------------------------------- hostile packets: one kind each


def with_int(body: bytes, offset: int, value: int) -> bytes:
    return body[:offset] + struct.pack("<i", value) + body[offset + 4 :]


RB_COUNT_30, RB_COUNT_41 = 12, 20  # offsets of nRigidBodies (3.x: after 3 ints; 4.1: after 5)


def modeldef_41() -> bytes:
    return payload(natnet.encode_modeldef(DESCRIPTIONS, (4, 1)), natnet.NAT_MODELDEF)


DEFECTS = [
    ("header too short", lambda: natnet.decode_header(b"\x07\x00"), "truncated", "header"),
    ("unknown id", lambda: natnet.decode_header(struct.pack("<HH", 77, 0)), "bad_message_id", "messageId"),
    (
        "count beyond datagram",
        lambda: natnet.decode_header(struct.pack("<HH", 7, 9) + b"1234"),
        "truncated",
        "NAT_FRAMEOFDATA.nBytes",
    ),
    ("cut end tag", lambda: natnet.decode_frame(frame_payload((3, 0))[:-1], (3, 0)), "truncated", "eod"),
    ("cut frame", lambda: natnet.decode_frame(frame_payload((3, 0))[:-5], (3, 0)), "truncated", "params"),
    ("cut in suffix", lambda: natnet.decode_frame(frame_payload((4, 0))[:-20], (4, 0)), "truncated", "timestamp"),
    (
        "negative bodies",
        lambda: natnet.decode_frame(with_int(frame_payload((3, 0)), RB_COUNT_30, -1), (3, 0)),
        "bad_count",
        "nRigidBodies",
    ),
    (
        "huge bodies",
        lambda: natnet.decode_frame(with_int(frame_payload((3, 1)), RB_COUNT_30, 2**31 - 1), (3, 1)),
        "oversized",
        "nRigidBodies",
    ),
    (
        "huge marker sets",
        lambda: natnet.decode_frame(with_int(frame_payload((4, 0), EXTRAS), 4, 10**6), (4, 0)),
        "oversized",
        "nMarkerSets",
    ),
    (
        "marker count",
        lambda: natnet.decode_frame(
            frame_payload((3, 0), EXTRAS).replace(
                b"tello1\0" + struct.pack("<i", 2), b"tello1\0" + struct.pack("<i", -2)
            ),
            (3, 0),
        ),
        "bad_count",
        "nMarkerSets[0].nMarkers",
    ),
    (
        "negative byte count",
        lambda: natnet.decode_frame(with_int(frame_payload((4, 1)), 8, -5), (4, 1)),
        "bad_size",
        "nMarkerSets.nBytes",
    ),
    (
        "byte count beyond end",
        lambda: natnet.decode_frame(with_int(frame_payload((4, 1)), 8, 10**6), (4, 1)),
        "oversized",
        "nMarkerSets.nBytes",
    ),
    (
        "body byte count",
        lambda: natnet.decode_frame(with_int(frame_payload((4, 1)), RB_COUNT_41 + 4, 37), (4, 1)),
        "bad_size",
        "nRigidBodies.nBytes",
    ),
    (
        "unterminated name",
        lambda: natnet.decode_frame(
            frame_payload((3, 0), FrameExtras(marker_sets=(("x" * 40, ()),)))[:12] + b"x" * 60, (3, 0)
        ),
        "bad_string",
        "nMarkerSets[0].name",
    ),
    ("half an end tag", lambda: natnet.decode_frame(frame_payload((4, 1))[:-4] + b"\0\0", (4, 1)), "truncated", "eod"),
    (
        "nan position",
        lambda: natnet.decode_frame(
            frame_payload((3, 0))[:20] + struct.pack("<f", float("nan")) + frame_payload((3, 0))[24:], (3, 0)
        ),
        "bad_value",
        "rigidBody[id=1]",
    ),
    ("old version", lambda: natnet.decode_frame(frame_payload((3, 0)), (2, 9)), "bad_version", "2.9"),
    ("no version yet", lambda: natnet.decode_modeldef(modeldef_41(), None), "bad_version", "NAT_MODELDEF"),
    (
        "garbage name",
        lambda: natnet.decode_modeldef(modeldef_41().replace(b"tello2\0", b"te\xffllo\0"), (4, 1)),
        "bad_string",
        "name",
    ),
    (
        "control chars",
        lambda: natnet.decode_modeldef(modeldef_41().replace(b"tello2\0", b"te\x1bllo\0"), (4, 1)),
        "bad_string",
        "name",
    ),
    (
        "duplicate id",
        lambda: natnet.decode_modeldef(
            payload(natnet.encode_modeldef([DESCRIPTIONS[0], DESCRIPTIONS[0]], (4, 0)), natnet.NAT_MODELDEF), (4, 0)
        ),
        "bad_value",
        "appears twice",
    ),
    (
        "dataset size",
        lambda: natnet.decode_modeldef(with_int(modeldef_41(), 8, -1), (4, 1)),
        "bad_size",
        "dataset[0].nBytes",
    ),
    (
        "dataset count",
        lambda: natnet.decode_modeldef(with_int(modeldef_41(), 0, 99999), (4, 1)),
        "oversized",
        "nDatasets",
    ),
    (
        "unknown dataset before 4.1",
        lambda: natnet.decode_modeldef(struct.pack("<ii", 1, 7) + b"\0" * 64, (3, 1)),
        "bad_value",
        "type: 7",
    ),
    ("server name", lambda: natnet.decode_server_info(b"x" * 279), "bad_string", "szName"),
    (
        "short server info",
        lambda: natnet.decode_server_info(
            payload(natnet.encode_server_info(natnet.ServerInfo("m", (1, 0, 0, 0), (3, 0, 0, 0), 1)), 1)[:270]
        ),
        "truncated",
        "HighResClockFrequency",
    ),
    ("short echo", lambda: natnet.decode_echo_response(b"1234567"), "truncated", "NAT_ECHORESPONSE"),
]


@pytest.mark.parametrize(("call", "kind", "names"), [pytest.param(c, k, n, id=i) for i, c, k, n in DEFECTS])
def test_each_defect_raises_its_kind_and_names_the_field(call, kind, names):
    with pytest.raises(NatNetDecodeError) as info:
        call()
    assert info.value.kind == kind
    assert kind in natnet.DECODE_ERROR_KINDS
    assert names in str(info.value)
    assert isinstance(info.value, MocapInputError)


def test_modeldef_skips_other_datasets_before_41():
    """Marker set, skeleton (with a bone) and camera descriptions are walked through in the 3.x layout."""
    rb = payload(natnet.encode_modeldef([DESCRIPTIONS[1]], (3, 0)), natnet.NAT_MODELDEF)[4:]  # marker set + body
    bone = b"bone\0" + struct.pack("<ii3fi", 5, -1, 0.0, 0.0, 0.0, 1) + struct.pack("<3fi", 0.0, 0.0, 0.0, 0)
    skeleton = struct.pack("<i", 2) + b"skel\0" + struct.pack("<ii", 9, 1) + bone
    camera = struct.pack("<i", 5) + b"cam\0" + struct.pack("<7f", *range(7))
    body = struct.pack("<i", 4) + skeleton + camera + rb
    assert natnet.decode_modeldef(body, (3, 0)) == (DESCRIPTIONS[1],)


def test_modeldef_skips_unknown_datasets_by_byte_count_in_41():
    force_plate = struct.pack("<ii", 9, 10) + b"\xff" * 10  # a type this codec does not know: never looked at
    body = modeldef_41()
    (n,) = struct.unpack_from("<i", body)
    assert natnet.decode_modeldef(struct.pack("<i", n + 1) + force_plate + body[4:], (4, 1)) == DESCRIPTIONS


def test_encoders_reject_what_does_not_fit():
    with pytest.raises(MocapInputError, match="assets"):
        natnet.encode_frame(FRAME, (4, 0), EXTRAS_41)
    with pytest.raises(MocapInputError, match="does not fit"):
        natnet.encode_frame(FrameOfData(2**31, ()), (4, 1))
    with pytest.raises(MocapInputError, match="exceed"):
        natnet.encode_frame(FrameOfData(1, tuple(RigidBody(i, (0.0, 0.0, 0.0)) for i in range(2000))), (4, 1))
    with pytest.raises(MocapInputError, match="name"):
        natnet.encode_server_info(natnet.ServerInfo("x" * 300, (0,) * 4, (4, 1, 0, 0), 1))
