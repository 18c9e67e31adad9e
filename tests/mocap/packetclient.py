"""A deliberately naive NatNet byte builder, written field by field in the order NaturalPoint's PacketClient
sample reads the packets (UnpackFrameData, UnpackDescription, the sSender / sSender_Server structs).

It shares nothing with mocap/natnet.py — no import, no constant, no struct format — so a test that compares the
two compares two readings of NaturalPoint's layout. Version gates are PacketClient's own: byte counts of frame
sections, assets and the precision timestamp from 4.1 (`major == 4 and minor > 0 or major > 4`), a byte count
per dataset description from 4.1, marker names of a rigid-body description from 4.0, its rotation offset from
4.2. Values are plain Python: vectors are tuples, a rigid body is (id, (x, y, z), (qx, qy, qz, qw), error, params).
"""

from __future__ import annotations

import struct


def i16(v: int) -> bytes:
    return struct.pack("<h", v)


def u16(v: int) -> bytes:
    return struct.pack("<H", v)


def i32(v: int) -> bytes:
    return struct.pack("<i", v)


def u32(v: int) -> bytes:
    return struct.pack("<I", v)


def u64(v: int) -> bytes:
    return struct.pack("<Q", v)


def f32(v: float) -> bytes:
    return struct.pack("<f", v)


def f64(v: float) -> bytes:
    return struct.pack("<d", v)


def cstr(text: str) -> bytes:
    return text.encode("ascii") + b"\x00"


def floats(values) -> bytes:
    out = b""
    for v in values:
        out += f32(v)
    return out


def packet(message_id: int, payload: bytes) -> bytes:
    """sPacket: iMessage (uint16), nDataBytes (uint16), the payload."""
    return u16(message_id) + u16(len(payload)) + payload


def sized_from_41(major: int, minor: int) -> bool:
    return (major == 4 and minor > 0) or major > 4


# ------------------------------------------------------------------ NAT_FRAMEOFDATA (message 7)


def rigid_body(rb) -> bytes:
    """UnpackRigidBodyData, NatNet 3.0+: ID, x y z, qx qy qz qw, fError, params (no marker lists since 3.0)."""
    rb_id, (x, y, z), (qx, qy, qz, qw), error, params = rb
    return i32(rb_id) + f32(x) + f32(y) + f32(z) + f32(qx) + f32(qy) + f32(qz) + f32(qw) + f32(error) + i16(params)


def marker(m) -> bytes:
    """A labeled or asset marker: ID, x y z, size, params (int16), residual."""
    m_id, (x, y, z), size, params, residual = m
    return i32(m_id) + f32(x) + f32(y) + f32(z) + f32(size) + i16(params) + f32(residual)


def section(count: int, body: bytes, major: int, minor: int) -> bytes:
    """A frame section: its count, from 4.1 its size in bytes (UnpackDataSize), then its records."""
    out = i32(count)
    if sized_from_41(major, minor):
        out += i32(len(body))
    return out + body


def frame(content: dict, major: int, minor: int, end_tag: bool = True) -> bytes:
    """NAT_FRAMEOFDATA of `content` (keys as below) in PacketClient's reading order."""
    body = i32(content["frame"])  # UnpackFramePrefixData

    sets = b""
    for name, points in content["marker_sets"]:  # UnpackMarkersetData
        sets += cstr(name) + i32(len(points))
        for p in points:
            sets += floats(p)
    body += section(len(content["marker_sets"]), sets, major, minor)

    other = b""
    for p in content["other_markers"]:  # UnpackLegacyOtherMarkers
        other += floats(p)
    body += section(len(content["other_markers"]), other, major, minor)

    bodies = b""
    for rb in content["rigid_bodies"]:  # UnpackRigidBodyData
        bodies += rigid_body(rb)
    body += section(len(content["rigid_bodies"]), bodies, major, minor)

    skeletons = b""
    for skeleton_id, bones in content["skeletons"]:  # UnpackSkeletonData
        skeletons += i32(skeleton_id) + i32(len(bones))
        for rb in bones:
            skeletons += rigid_body(rb)
    body += section(len(content["skeletons"]), skeletons, major, minor)

    if sized_from_41(major, minor):  # UnpackAssetData: Motive 3.1 / NatNet 4.1 and later
        assets = b""
        for asset_id, rbs, markers in content["assets"]:
            assets += i32(asset_id) + i32(len(rbs))
            for rb in rbs:
                assets += rigid_body(rb)  # UnpackAssetRigidBodyData: the same 38 bytes
            assets += i32(len(markers))
            for m in markers:
                assets += marker(m)  # UnpackAssetMarkerData
        body += section(len(content["assets"]), assets, major, minor)

    labeled = b""
    for m in content["labeled_markers"]:  # UnpackLabeledMarkerData (3.0+: params, residual)
        labeled += marker(m)
    body += section(len(content["labeled_markers"]), labeled, major, minor)

    for key in ("force_plates", "devices"):  # UnpackForcePlateData, UnpackDeviceData
        items = b""
        for item_id, channels in content[key]:
            items += i32(item_id) + i32(len(channels))
            for samples in channels:
                items += i32(len(samples)) + floats(samples)
        body += section(len(content[key]), items, major, minor)

    # UnpackFrameSuffixData
    body += u32(content["timecode"]) + u32(content["timecode_sub"])
    body += f64(content["timestamp"])  # double since 2.7
    body += u64(content["mid_exposure"]) + u64(content["data_received"]) + u64(content["transmit"])  # 3.0+
    if sized_from_41(major, minor):
        body += u32(content["ptp"][0]) + u32(content["ptp"][1])
    body += i16(content["params"])
    if end_tag:
        body += i32(0)  # the end-of-data tag: `int eod = 0; memcpy(&eod, ptr, 4); ptr += 4;`
    return packet(7, body)


# ------------------------------------------------------------------ NAT_SERVERINFO (message 1)


def sender(name: str, app: tuple, natnet_version: tuple) -> bytes:
    """sSender: szName[256] (NUL padded), Version[4], NatNetVersion[4] — 264 bytes."""
    raw = name.encode("ascii")
    return raw + b"\x00" * (256 - len(raw)) + bytes(app) + bytes(natnet_version)


def server_info(
    name: str, app: tuple, natnet_version: tuple, clock: int, data_port: int, multicast: bool, group: tuple
) -> bytes:
    """sSender_Server: the sender, then HighResClockFrequency (uint64), DataPort (uint16), IsMulticast (bool),
    MulticastGroupAddress[4] — 279 bytes of payload."""
    body = sender(name, app, natnet_version) + u64(clock) + u16(data_port) + bytes([1 if multicast else 0])
    return packet(1, body + bytes(group))


# ------------------------------------------------------------------ NAT_MODELDEF (message 5)


def rigid_body_description(d: dict, major: int, minor: int) -> bytes:
    """UnpackRigidBodyDescription: name, ID, parentID, x y z offset, (4.2) rotation offset, nMarkers, the marker
    positions, their active labels, (4.0+) their names."""
    out = cstr(d["name"]) + i32(d["id"]) + i32(d["parent"]) + floats(d["offset"])
    if (major == 4 and minor >= 2) or major > 4:
        out += floats(d["rotation"])
    out += i32(len(d["markers"]))
    for p in d["markers"]:
        out += floats(p)
    for label in d["labels"]:
        out += i32(label)
    if major >= 4:
        for name in d["marker_names"]:
            out += cstr(name)
    return out


def description(kind: int, d: dict, major: int, minor: int) -> bytes:
    if kind == 0:  # UnpackMarkersetDescription
        out = cstr(d["name"]) + i32(len(d["marker_names"]))
        for name in d["marker_names"]:
            out += cstr(name)
        return out
    if kind == 1:
        return rigid_body_description(d, major, minor)
    if kind == 2:  # UnpackSkeletonDescription
        out = cstr(d["name"]) + i32(d["id"]) + i32(len(d["bones"]))
        for bone in d["bones"]:
            out += rigid_body_description(bone, major, minor)
        return out
    if kind == 3:  # UnpackForcePlateDescription
        out = i32(d["id"]) + cstr(d["serial"]) + f32(d["width"]) + f32(d["length"]) + floats(d["origin"])
        out += floats(d["cal_matrix"]) + floats(d["corners"])  # 12 x 12, then 4 x 3
        out += i32(d["plate_type"]) + i32(d["channel_data_type"]) + i32(len(d["channels"]))
        for name in d["channels"]:
            out += cstr(name)
        return out
    if kind == 4:  # UnpackDeviceDescription
        out = i32(d["id"]) + cstr(d["name"]) + cstr(d["serial"]) + i32(d["device_type"])
        out += i32(d["channel_data_type"]) + i32(len(d["channels"]))
        for name in d["channels"]:
            out += cstr(name)
        return out
    if kind == 5:  # UnpackCameraDescription
        return cstr(d["name"]) + floats(d["position"]) + floats(d["orientation"])
    if kind == 6:  # UnpackAssetDescription, markers as UnpackMarkerDescription
        out = cstr(d["name"]) + i32(d["asset_type"]) + i32(d["id"]) + i32(len(d["bodies"]))
        for rb in d["bodies"]:
            out += rigid_body_description(rb, major, minor)
        out += i32(len(d["markers"]))
        for m in d["markers"]:
            out += cstr(m["name"]) + i32(m["id"]) + floats(m["position"]) + f32(m["size"]) + i16(m["params"])
        return out
    raise ValueError(kind)


def modeldef(datasets: list, major: int, minor: int) -> bytes:
    """UnpackDescription: nDatasets, then per dataset its type, (4.1+) its size in bytes, its description."""
    body = i32(len(datasets))
    for kind, d in datasets:
        one = description(kind, d, major, minor)
        body += i32(kind)
        if (major == 4 and minor >= 1) or major > 4:
            body += i32(len(one))
        body += one
    return packet(5, body)


# ------------------------------------------------------------------ requests (message 2) and their answers


def request(command: str, tail: bytes = b"") -> bytes:
    """SendCommand: the command, its NUL (nDataBytes = strlen + 1), and whatever a client appends after it."""
    return packet(2, cstr(command) + tail)
