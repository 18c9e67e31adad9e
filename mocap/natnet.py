"""NatNet wire codec, pure: bytes <-> connect, server info, requests, model definitions and frames of data
(NatNet 3.0–4.2, in the layout NaturalPoint's PacketClient sample reads).

A packet is `<HH` (message id, payload byte count) followed by the payload, little-endian throughout. Encoders
return whole packets; decoders take the payload that `decode_header` split off and treat it as hostile: every
defect raises `NatNetDecodeError`, whose `kind` (one of `DECODE_ERROR_KINDS`) says what was wrong and whose
message names the packet field, and every count is checked against the bytes left before anything is allocated.

Positions are metres and quaternions (x, y, z, w) in the streaming frame (Motive's up axis, see `mocap.axes`);
clock stamps are ticks of the server's high-resolution clock, `ServerInfo.clock_frequency` ticks per second.
Every frame Motive sends ends with a 4-byte end-of-data tag after the frame params: it is read when present
(a frame without it is read too) and bytes beyond it are an extension of a newer server, counted, not refused.
A stream version this codec does not know is read with `layout_version`: the nearest known minor of its major.
"""

from __future__ import annotations

import ipaddress
import math
import struct
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from common import addresses
from mocap.errors import MocapInputError

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_DISCONNECTBYTIMEOUT = 11
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_DISCOVERY = 14
NAT_UNRECOGNIZED_REQUEST = 100

MESSAGE_NAMES: dict[int, str] = {
    value: name for name, value in globals().items() if name.startswith("NAT_") and isinstance(value, int)
}

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
MAX_PAYLOAD = 65503  # the largest IPv4 UDP datagram (65507 bytes) less the 4-byte header

Version = tuple[int, int]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
# A labeled (or asset) marker: id (model id << 16 | marker id), position [m], size [m], params bits, residual [m].
Marker = tuple[int, Vec3, float, int, float]

SUPPORTED_VERSIONS: tuple[Version, ...] = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
DECODE_ERROR_KINDS = (
    "truncated",  # the bytes end inside a field
    "bad_count",  # a count is negative
    "oversized",  # a count or byte size claims more than the bytes left
    "bad_size",  # a byte size disagrees with what it frames, or bytes are left over
    "bad_string",  # no NUL terminator, not UTF-8, or control characters
    "bad_message_id",  # a message id the protocol does not have
    "bad_version",  # a NatNet version this codec cannot decode
    "bad_value",  # a field outside its domain: non-finite pose, duplicate id, unskippable dataset
)

# Model-definition dataset types.
DATASET_MARKERSET, DATASET_RIGIDBODY, DATASET_SKELETON, DATASET_FORCEPLATE = 0, 1, 2, 3
DATASET_DEVICE, DATASET_CAMERA, DATASET_ASSET = 4, 5, 6
# NAT_REQUEST commands NaturalPoint's sample clients send at connect and that Motive answers with NAT_RESPONSE.
REQUEST_FRAME_RATE = "FrameRate"  # -> float32 frames per second
REQUEST_ANALOG_SAMPLES = "AnalogSamplesPerMocapFrame"  # -> int32
REQUEST_TEST = "TestRequest"  # -> NAT_UNRECOGNIZED_REQUEST (Motive implements no such command)

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_ID_COUNT = struct.Struct("<ii")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_RIGID_BODY = struct.Struct("<i8fh")  # id, x y z, qx qy qz qw, mean error, params: 38 bytes (3.0+)
_MARKER = struct.Struct("<i4fhf")  # id, x y z, size, params, residual: 26 bytes
_SUFFIX = struct.Struct("<IIdQQQ")  # timecode, subframe, timestamp [s], mid-exposure, data received, transmit
_PRECISION = struct.Struct("<II")  # PTP seconds, fraction (4.1+)
_PARAMS = struct.Struct("<h")
_EOD = struct.Struct("<i")  # the end-of-data tag after the frame params, 0
_SERVER_INFO = struct.Struct("<256s4B4B")  # szName, AppVersion, NatNetVersion: the sSender block (264 bytes)
_SERVER_CLOCK = struct.Struct("<QH?4s")  # HighResClockFrequency, DataPort, IsMulticast, group (3.0+)
_RB_DESC = struct.Struct("<ii3f")  # id, parent id, position offset
_ECHO_REQUEST = struct.Struct("<Q")
_ECHO_RESPONSE = struct.Struct("<QQ")
_CONNECT_SIZE = 271  # "Ping", zeros, the requested version at bytes 265..268, a trailing NUL
_CONNECT_VERSION_AT = 265


class NatNetDecodeError(MocapInputError):
    """A packet that does not parse; `kind` is one of DECODE_ERROR_KINDS and the message names the packet field."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True, slots=True)
class RigidBody:
    """One rigid body: Motive streaming id, position [m], quaternion (x, y, z, w), mean marker error [m].

    Poses are in the streaming frame as decoded, in the world frame once `mocap.axes.frame_to_world` ran (as in
    what NatNetClient hands on).
    """

    id: int
    position: Vec3
    quaternion: Quat = (0.0, 0.0, 0.0, 1.0)
    mean_error: float = 0.0
    tracking_valid: bool = True


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """One NAT_FRAMEOFDATA: its rigid bodies and clocks (timestamp [s] since Motive started; stamps in ticks)."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    timestamp: float = 0.0
    camera_mid_exposure: int = 0
    camera_data_received: int = 0
    transmit_timestamp: int = 0
    params: int = 0  # bit 0 recording, bit 1 tracked models changed
    timecode: int = 0
    timecode_sub: int = 0
    precision_timestamp: tuple[int, int] = (0, 0)  # PTP (seconds, fraction), NatNet 4.1+
    end_tag: int | None = 0  # the end-of-data tag after the params; None when the frame came without one
    extension_bytes: int = 0  # bytes after the end-of-data tag (a newer server's addition), skipped


@dataclass(frozen=True)
class FrameExtras:
    """The parts of a frame the decoder skips; the fake server and tests encode them so packets look like Motive's.

    marker_sets: (name, marker positions); skeletons: (id, bones); assets (4.1+): (id, rigid bodies, markers);
    force_plates and devices: (id, channels), each channel a tuple of samples.
    """

    marker_sets: tuple[tuple[str, tuple[Vec3, ...]], ...] = ()
    other_markers: tuple[Vec3, ...] = ()
    skeletons: tuple[tuple[int, tuple[RigidBody, ...]], ...] = ()
    assets: tuple[tuple[int, tuple[RigidBody, ...], tuple[Marker, ...]], ...] = ()
    labeled_markers: tuple[Marker, ...] = ()
    force_plates: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...] = ()
    devices: tuple[tuple[int, tuple[tuple[float, ...], ...]], ...] = ()


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO: who is streaming, which NatNet version, its clock [ticks/s] and where data goes."""

    name: str
    app_version: tuple[int, int, int, int]
    natnet_version: tuple[int, int, int, int]
    clock_frequency: int
    data_port: int = DEFAULT_DATA_PORT
    is_multicast: bool = False
    multicast_group: str = "0.0.0.0"

    @property
    def version(self) -> Version:
        """(major, minor) of the stream."""
        return self.natnet_version[0], self.natnet_version[1]


@dataclass(frozen=True)
class RigidBodyDescription:
    """A rigid body of NAT_MODELDEF: offsets [m] (rotation offset only from 4.2), marker offsets in the body frame."""

    id: int
    name: str
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    rotation_offset: Quat = (0.0, 0.0, 0.0, 1.0)
    markers: tuple[Vec3, ...] = ()


def parse_ipv4(text: str, option: str, *, multicast: bool = False) -> str:
    """`text` if it is an IPv4 address (a multicast one when asked), else MocapInputError naming the option."""
    try:
        return addresses.parse_ipv4(text, multicast=multicast)
    except addresses.AddressError as exc:
        raise MocapInputError(f"{option} must be an IPv4{' multicast' if multicast else ''} address: {exc}") from None


# ---------------------------------------------------------------- reading helpers (offsets into a bytes object)


def _need(buf: bytes, off: int, n: int, field: str) -> None:
    if n > len(buf) - off:
        raise NatNetDecodeError("truncated", f"{field}: needs {n} bytes at offset {off}, {len(buf) - off} left")


def _int(buf: bytes, off: int, field: str) -> tuple[int, int]:
    _need(buf, off, 4, field)
    return _I32.unpack_from(buf, off)[0], off + 4


def _count(buf: bytes, off: int, field: str, record_size: int) -> tuple[int, int]:
    """A non-negative int32 count whose records of at least `record_size` bytes fit in the bytes left."""
    n, off = _int(buf, off, field)
    if n < 0:
        raise NatNetDecodeError("bad_count", f"{field}: negative count {n}")
    if n * record_size > len(buf) - off:
        raise NatNetDecodeError(
            "oversized", f"{field}: {n} records of >= {record_size} bytes do not fit in {len(buf) - off} bytes"
        )
    return n, off


def _byte_size(buf: bytes, off: int, field: str, at_least: int) -> tuple[int, int]:
    """A NatNet 4.1 byte count: at least `at_least` and no more than the bytes left."""
    size, off = _int(buf, off, field)
    if size < at_least:
        raise NatNetDecodeError("bad_size", f"{field}: {size} bytes, the section needs at least {at_least}")
    if size > len(buf) - off:
        raise NatNetDecodeError("oversized", f"{field}: {size} bytes, only {len(buf) - off} left")
    return size, off


def _cstr_end(buf: bytes, off: int, field: str) -> int:
    """Offset just past the NUL that ends the string starting at `off`."""
    end = buf.find(b"\0", off)
    if end < 0:
        raise NatNetDecodeError("bad_string", f"{field}: no NUL terminator in the {len(buf) - off} bytes left")
    return end + 1


def _text(raw: bytes, field: str) -> str:
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NatNetDecodeError("bad_string", f"{field}: not UTF-8 ({exc.reason} at byte {exc.start})") from None
    if not text.isprintable():
        raise NatNetDecodeError("bad_string", f"{field}: control characters in {text!r}")
    return text


def _cstr(buf: bytes, off: int, field: str) -> tuple[str, int]:
    end = _cstr_end(buf, off, field)
    return _text(buf[off : end - 1], field), end


def _check_version(version: Version | None, what: str) -> Version:
    if version is None:
        raise NatNetDecodeError("bad_version", f"{what}: stream version unknown (no NAT_SERVERINFO yet)")
    if version[0] not in (3, 4) or version[1] < 0:
        raise NatNetDecodeError("bad_version", f"{what}: NatNet {version[0]}.{version[1]} (only 3.x and 4.x)")
    return version


def layout_version(version: Sequence[int]) -> Version:
    """The known layout a stream of `version` (major, minor, ...) is read with: itself when known, else the nearest
    known minor of its major; NatNetDecodeError (kind bad_version) naming it for a major this codec does not know."""
    major, minor = int(version[0]), int(version[1])
    minors = [b for a, b in SUPPORTED_VERSIONS if a == major]
    if not minors:
        known = ", ".join(sorted({f"{a}.x" for a, _ in SUPPORTED_VERSIONS}))
        raise NatNetDecodeError(
            "bad_version", f"NatNet {major}.{minor}: unknown major version {major} (known: {known})"
        )
    return major, min(minors, key=lambda b: (abs(b - minor), -b))


# ---------------------------------------------------------------- writing helpers


def _cstr_bytes(text: str, what: str) -> bytes:
    raw = text.encode("utf-8")
    if b"\0" in raw:
        raise MocapInputError(f"{what}: {text!r} contains a NUL")
    return raw + b"\0"


def _vectors(points: Sequence[Sequence[float]], packer: struct.Struct = _VEC3) -> bytes:
    return b"".join(packer.pack(*p) for p in points)


def _rigid_bodies(bodies: Sequence[RigidBody]) -> bytes:
    return b"".join(
        _RIGID_BODY.pack(b.id, *b.position, *b.quaternion, b.mean_error, 1 if b.tracking_valid else 0) for b in bodies
    )


def _markers(markers: Sequence[Marker]) -> bytes:
    return b"".join(_MARKER.pack(i, *p, size, params, residual) for i, p, size, params, residual in markers)


def _channels(items: Sequence[tuple[int, tuple[tuple[float, ...], ...]]]) -> bytes:
    return b"".join(
        _ID_COUNT.pack(i, len(chans)) + b"".join(_I32.pack(len(c)) + struct.pack(f"<{len(c)}f", *c) for c in chans)
        for i, chans in items
    )


def _section(count: int, body: bytes, sized: bool) -> bytes:
    """A frame section: count, then (4.1+) its byte count, then the records."""
    return _I32.pack(count) + (_I32.pack(len(body)) if sized else b"") + body


def encode_packet(message_id: int, payload: bytes = b"") -> bytes:
    """Header + payload; a message without content (keep-alive, model-def request, disconnect) is the bare header."""
    if len(payload) > MAX_PAYLOAD:
        raise MocapInputError(
            f"{MESSAGE_NAMES[message_id]}: {len(payload)} bytes exceed the {MAX_PAYLOAD}-byte payload"
        )
    return _HEADER.pack(message_id, len(payload)) + payload


def decode_header(packet: bytes) -> tuple[int, bytes]:
    """(message id, payload) of a datagram; bytes past the header's count are ignored (sample clients append a NUL)."""
    if len(packet) < _HEADER.size:
        raise NatNetDecodeError("truncated", f"header: needs 4 bytes, the datagram has {len(packet)}")
    message_id, size = _HEADER.unpack_from(packet)
    if message_id not in MESSAGE_NAMES:
        raise NatNetDecodeError("bad_message_id", f"header.messageId: unknown message id {message_id}")
    if size > len(packet) - _HEADER.size:
        raise NatNetDecodeError(
            "truncated", f"{MESSAGE_NAMES[message_id]}.nBytes: says {size}, the datagram carries {len(packet) - 4}"
        )
    return message_id, bytes(packet[_HEADER.size : _HEADER.size + size])


# ---------------------------------------------------------------- connect, server info, keep-alive, echo


def encode_connect(version: Version | None = (4, 1)) -> bytes:
    """NAT_CONNECT as the 4.x SDK sends it (requesting `version`), or the bare header when version is None."""
    if version is None:
        return encode_packet(NAT_CONNECT)
    body = bytearray(_CONNECT_SIZE)
    body[0:4] = b"Ping"
    body[_CONNECT_VERSION_AT : _CONNECT_VERSION_AT + 4] = bytes((version[0], version[1], 0, 0))
    return encode_packet(NAT_CONNECT, bytes(body))


def decode_connect(payload: bytes) -> Version | None:
    """The NatNet version a NAT_CONNECT asks for, None when it asks for none (bare header, "Ping\\0", zeros)."""
    if len(payload) < _CONNECT_VERSION_AT + 2:
        return None
    major, minor = payload[_CONNECT_VERSION_AT], payload[_CONNECT_VERSION_AT + 1]
    return (major, minor) if major else None


def encode_server_info(info: ServerInfo) -> bytes:
    """NAT_SERVERINFO in the NatNet 3.0+ layout (279 bytes)."""
    name = info.name.encode("utf-8")
    if len(name) > 255 or b"\0" in name:
        raise MocapInputError(f"ServerInfo.name: {info.name!r} must be under 256 UTF-8 bytes without NUL")
    try:
        group = ipaddress.IPv4Address(info.multicast_group).packed
        payload = _SERVER_INFO.pack(name, *info.app_version, *info.natnet_version) + _SERVER_CLOCK.pack(
            info.clock_frequency, info.data_port, info.is_multicast, group
        )
    except (ValueError, struct.error) as exc:
        raise MocapInputError(f"ServerInfo does not fit NAT_SERVERINFO: {exc}") from None
    return encode_packet(NAT_SERVERINFO, payload)


def decode_server_info(payload: bytes) -> ServerInfo:
    """NAT_SERVERINFO; servers older than NatNet 3.0 have no clock fields (clock_frequency is then 0)."""
    buf = bytes(payload)
    _need(buf, 0, _SERVER_INFO.size, "NAT_SERVERINFO.szName/AppVersion/NatNetVersion")
    raw_name, *numbers = _SERVER_INFO.unpack_from(buf)
    nul = raw_name.find(b"\0")
    if nul < 0:
        raise NatNetDecodeError("bad_string", "NAT_SERVERINFO.szName: no NUL terminator in 256 bytes")
    name = _text(raw_name[:nul], "NAT_SERVERINFO.szName")
    app, natnet = tuple(numbers[:4]), tuple(numbers[4:])
    if natnet[0] < 3:
        return ServerInfo(name, app, natnet, 0)
    _need(buf, _SERVER_INFO.size, _SERVER_CLOCK.size, "NAT_SERVERINFO.HighResClockFrequency/DataPort/Multicast")
    clock, port, multicast, group = _SERVER_CLOCK.unpack_from(buf, _SERVER_INFO.size)
    group_text = str(ipaddress.IPv4Address(group))
    return ServerInfo(name, app, natnet, clock, port, multicast, group_text)


def encode_keepalive() -> bytes:
    """NAT_KEEPALIVE: the bare header a unicast client sends so that the server keeps streaming to it."""
    return encode_packet(NAT_KEEPALIVE)


def encode_echo_request(client_ns: int) -> bytes:
    """NAT_ECHOREQUEST carrying the client's clock [ns]."""
    return encode_packet(NAT_ECHOREQUEST, _ECHO_REQUEST.pack(client_ns))


def decode_echo_request(payload: bytes) -> int:
    _need(payload, 0, _ECHO_REQUEST.size, "NAT_ECHOREQUEST.timestamp")
    return int(_ECHO_REQUEST.unpack_from(payload)[0])


def encode_echo_response(client_ns: int, server_ticks: int) -> bytes:
    """NAT_ECHORESPONSE: the client's stamp echoed, then the server's clock [ticks]."""
    return encode_packet(NAT_ECHORESPONSE, _ECHO_RESPONSE.pack(client_ns, server_ticks))


def decode_echo_response(payload: bytes) -> tuple[int, int]:
    _need(payload, 0, _ECHO_RESPONSE.size, "NAT_ECHORESPONSE.timestamps")
    echoed, ticks = _ECHO_RESPONSE.unpack_from(payload)
    return int(echoed), int(ticks)


def decode_text(payload: bytes, field: str = "text") -> str:
    """A NUL-terminated (or payload-long) ASCII command or message."""
    buf = bytes(payload)
    nul = buf.find(b"\0")
    return _text(buf if nul < 0 else buf[:nul], field)


def decode_request(payload: bytes) -> str:
    """The command of a NAT_REQUEST: its bytes up to the first NUL, whatever follows (NaturalPoint's SDK sends an
    internal request with binary after the text). Bytes that are not printable ASCII make it a command nobody
    knows (they become U+FFFD), never an error: a server answers it with NAT_UNRECOGNIZED_REQUEST."""
    buf = bytes(payload)
    nul = buf.find(b"\0")
    raw = buf if nul < 0 else buf[:nul]
    return "".join(chr(b) if 0x20 <= b < 0x7F else "\ufffd" for b in raw)


def encode_request(command: str) -> bytes:
    """NAT_REQUEST as NaturalPoint's clients send it: the ASCII command and its NUL."""
    if not command.isascii() or not command.isprintable():
        raise MocapInputError(f"NAT_REQUEST: the command must be printable ASCII, got {command!r}")
    return encode_packet(NAT_REQUEST, command.encode("ascii") + b"\0")


def encode_response(value: int | float | str) -> bytes:
    """NAT_RESPONSE: an int32 or float32 (4 bytes, as Motive answers FrameRate and AnalogSamplesPerMocapFrame) or a
    NUL-terminated string."""
    if isinstance(value, str):
        return encode_packet(NAT_RESPONSE, _cstr_bytes(value, "NAT_RESPONSE"))
    try:
        return encode_packet(NAT_RESPONSE, struct.pack("<f" if isinstance(value, float) else "<i", value))
    except (struct.error, OverflowError) as exc:
        raise MocapInputError(f"NAT_RESPONSE: {value!r} does not fit 4 bytes: {exc}") from None


def encode_unrecognized(info: ServerInfo) -> bytes:
    """NAT_UNRECOGNIZED_REQUEST as Motive sends it: the server's 264-byte sender block (name, app and NatNet
    versions), the first part of its NAT_SERVERINFO."""
    return encode_packet(NAT_UNRECOGNIZED_REQUEST, encode_server_info(info)[_HEADER.size : _HEADER.size + 264])


# ---------------------------------------------------------------- model definitions


def encode_modeldef(bodies: Sequence[RigidBodyDescription], version: Version) -> bytes:
    """NAT_MODELDEF as Motive sends it: per rigid body a marker set named after it, then the body's description."""
    _check_version(version, "encode_modeldef")
    sized = version >= (4, 1)
    datasets = []
    for b in bodies:
        what = f"RigidBodyDescription {b.id}"
        names = [_cstr_bytes(f"{b.name}_{k + 1}", what) for k in range(len(b.markers))]
        marker_set = _cstr_bytes(b.name, what) + _I32.pack(len(names)) + b"".join(names)
        body = _cstr_bytes(b.name, what) + _RB_DESC.pack(b.id, b.parent_id, *b.offset)
        if version >= (4, 2):
            body += _QUAT.pack(*b.rotation_offset)
        body += _I32.pack(len(b.markers)) + _vectors(b.markers) + b"".join(_I32.pack(0) for _ in b.markers)
        if version >= (4, 0):
            body += b"".join(names)
        for kind, content in ((DATASET_MARKERSET, marker_set), (DATASET_RIGIDBODY, body)):
            datasets.append(_I32.pack(kind) + (_I32.pack(len(content)) if sized else b"") + content)
    return encode_packet(NAT_MODELDEF, _I32.pack(len(datasets)) + b"".join(datasets))


def _rigid_body_description(buf: bytes, off: int, version: Version, field: str) -> tuple[RigidBodyDescription, int]:
    name, off = _cstr(buf, off, f"{field}.name")
    _need(buf, off, _RB_DESC.size, f"{field}.id/parentId/offset")
    rb_id, parent, *offset = _RB_DESC.unpack_from(buf, off)
    off += _RB_DESC.size
    rotation: Quat = (0.0, 0.0, 0.0, 1.0)
    if version >= (4, 2):
        _need(buf, off, _QUAT.size, f"{field}.rotationOffset")
        rotation = _QUAT.unpack_from(buf, off)
        off += _QUAT.size
    n, off = _count(buf, off, f"{field}.nMarkers", 16)
    markers = tuple(_VEC3.iter_unpack(buf[off : off + 12 * n]))
    off += 16 * n  # offsets, then active labels
    if version >= (4, 0):
        for k in range(n):
            off = _cstr_end(buf, off, f"{field}.markerName[{k}]")
    if not math.isfinite(sum(offset) + sum(rotation) + sum(map(sum, markers))):
        raise NatNetDecodeError("bad_value", f"{field} (rigid body {rb_id}): non-finite offset")
    return RigidBodyDescription(rb_id, name, parent, tuple(offset), rotation, markers), off


@dataclass(frozen=True)
class Dataset:
    """One dataset of NAT_MODELDEF as read: its type (DATASET_*), id (-1 for types without one) and name."""

    type: int
    id: int
    name: str


def _names(buf: bytes, off: int, n: int, field: str) -> int:
    for k in range(n):
        off = _cstr_end(buf, off, f"{field}[{k}]")
    return off


def _marker_set_description(buf: bytes, off: int, version: Version, field: str) -> tuple[Dataset, int]:
    name, off = _cstr(buf, off, f"{field}.name")
    n, off = _count(buf, off, f"{field}.nMarkers", 1)
    return Dataset(DATASET_MARKERSET, -1, name), _names(buf, off, n, f"{field}.markerName")


def _skeleton_description(buf: bytes, off: int, version: Version, field: str) -> tuple[Dataset, int]:
    name, off = _cstr(buf, off, f"{field}.name")
    skeleton_id, off = _int(buf, off, f"{field}.id")
    n, off = _count(buf, off, f"{field}.nRigidBodies", 1 + _RB_DESC.size + 4)
    for k in range(n):
        off = _rigid_body_description(buf, off, version, f"{field}.bone[{k}]")[1]
    return Dataset(DATASET_SKELETON, skeleton_id, name), off


_FORCE_PLATE_FIXED = 4 * (2 + 3 + 144 + 12 + 2)  # width, length, origin, 12x12 calibration, 4 corners, 2 types


def _force_plate_description(buf: bytes, off: int, version: Version, field: str) -> tuple[Dataset, int]:
    plate_id, off = _int(buf, off, f"{field}.id")
    serial, off = _cstr(buf, off, f"{field}.serialNo")
    _need(buf, off, _FORCE_PLATE_FIXED, f"{field}.dimensions/calMatrix/corners/plateType/channelDataType")
    n, off = _count(buf, off + _FORCE_PLATE_FIXED, f"{field}.nChannels", 1)
    return Dataset(DATASET_FORCEPLATE, plate_id, serial), _names(buf, off, n, f"{field}.channelName")


def _device_description(buf: bytes, off: int, version: Version, field: str) -> tuple[Dataset, int]:
    device_id, off = _int(buf, off, f"{field}.id")
    name, off = _cstr(buf, off, f"{field}.name")
    off = _cstr_end(buf, off, f"{field}.serialNo")
    _need(buf, off, 8, f"{field}.deviceType/channelDataType")
    n, off = _count(buf, off + 8, f"{field}.nChannels", 1)
    return Dataset(DATASET_DEVICE, device_id, name), _names(buf, off, n, f"{field}.channelName")


def _camera_description(buf: bytes, off: int, version: Version, field: str) -> tuple[Dataset, int]:
    name, off = _cstr(buf, off, f"{field}.name")
    _need(buf, off, 28, f"{field}.position/orientation")
    return Dataset(DATASET_CAMERA, -1, name), off + 28


def _asset_description(buf: bytes, off: int, version: Version, field: str) -> tuple[Dataset, int]:
    name, off = _cstr(buf, off, f"{field}.name")
    _need(buf, off, 8, f"{field}.assetType/id")
    asset_id = _I32.unpack_from(buf, off + 4)[0]
    n, off = _count(buf, off + 8, f"{field}.nRigidBodies", 1 + _RB_DESC.size + 4)
    for k in range(n):
        off = _rigid_body_description(buf, off, version, f"{field}.rigidBody[{k}]")[1]
    n, off = _count(buf, off, f"{field}.nMarkers", 1 + 4 + 16 + 2)
    for k in range(n):
        off = _cstr_end(buf, off, f"{field}.marker[{k}].name")
        _need(buf, off, 22, f"{field}.marker[{k}].id/position/size/params")
        off += 22
    return Dataset(DATASET_ASSET, asset_id, name), off


# The dataset types other than rigid bodies, each walked to its end.
_DESCRIPTIONS: dict[int, Callable[[bytes, int, Version, str], tuple[Dataset, int]]] = {
    DATASET_MARKERSET: _marker_set_description,
    DATASET_SKELETON: _skeleton_description,
    DATASET_FORCEPLATE: _force_plate_description,
    DATASET_DEVICE: _device_description,
    DATASET_CAMERA: _camera_description,
    DATASET_ASSET: _asset_description,
}


def _walk_modeldef(payload: bytes, version: Version | None) -> tuple[list[Dataset], list[RigidBodyDescription]]:
    """Every dataset of a NAT_MODELDEF in order, and its top-level rigid bodies.

    From 4.1 each dataset carries its byte count: a type this codec does not know is skipped by it, and bytes a
    known one leaves unread (a newer server's addition) are skipped too; before 4.1 every type must be walked.
    """
    version = _check_version(version, "NAT_MODELDEF")
    sized = version >= (4, 1)
    buf = bytes(payload)
    n, off = _count(buf, 0, "NAT_MODELDEF.nDatasets", 8 if sized else 4)
    datasets: list[Dataset] = []
    bodies: dict[int, RigidBodyDescription] = {}
    for i in range(n):
        field = f"NAT_MODELDEF.dataset[{i}]"
        kind, off = _int(buf, off, f"{field}.type")
        known = kind == DATASET_RIGIDBODY or kind in _DESCRIPTIONS
        end = len(buf)
        if sized:
            size, off = _byte_size(buf, off, f"{field}.nBytes", 0)
            end = off + size
        elif not known:
            raise NatNetDecodeError("bad_value", f"{field}.type: {kind} cannot be skipped before NatNet 4.1")
        if not known:
            datasets.append(Dataset(kind, -1, ""))
            off = end
            continue
        if kind == DATASET_RIGIDBODY:
            body, stop = _rigid_body_description(buf[:end], off, version, field)
            if body.id in bodies:
                raise NatNetDecodeError("bad_value", f"{field}.id: rigid body id {body.id} appears twice")
            bodies[body.id] = body
            dataset = Dataset(kind, body.id, body.name)
        else:
            dataset, stop = _DESCRIPTIONS[kind](buf[:end], off, version, field)
        datasets.append(dataset)
        off = end if sized else stop
    if off != len(buf):
        raise NatNetDecodeError("bad_size", f"NAT_MODELDEF: {len(buf) - off} bytes after the last dataset")
    return datasets, list(bodies.values())


def decode_modeldef(payload: bytes, version: Version | None) -> tuple[RigidBodyDescription, ...]:
    """The rigid bodies of a NAT_MODELDEF (top level); the other datasets are walked (by their byte count from 4.1)."""
    return tuple(_walk_modeldef(payload, version)[1])


def decode_modeldef_datasets(payload: bytes, version: Version | None) -> tuple[Dataset, ...]:
    """Every dataset of a NAT_MODELDEF: type, id and name (the serial number for a force plate)."""
    return tuple(_walk_modeldef(payload, version)[0])


# ---------------------------------------------------------------- frames of data


def stamp_transmit(packet: bytearray, version: Version, transmit: int) -> None:
    """Write the transmit timestamp of an encode_frame packet in place, as a server does at the moment of sending:
    the frame ends with it, then the precision timestamp (4.1+), params and the end-of-data tag."""
    end = len(packet) - _EOD.size - _PARAMS.size - (_PRECISION.size if version >= (4, 1) else 0)
    struct.pack_into("<Q", packet, end - 8, transmit)


def encode_frame(frame: FrameOfData, version: Version, extras: FrameExtras = FrameExtras()) -> bytes:
    """NAT_FRAMEOFDATA in the layout of `version` (4.1 adds byte counts, assets and the precision timestamp),
    ending with the end-of-data tag as Motive's do (`frame.end_tag`, 0 unless a test wants another)."""
    _check_version(version, "encode_frame")
    sized = version >= (4, 1)
    if extras.assets and not sized:
        raise MocapInputError(f"FrameExtras.assets: assets exist from NatNet 4.1, not {version[0]}.{version[1]}")
    e = extras
    try:
        marker_sets = b"".join(_cstr_bytes(n, "marker set") + _I32.pack(len(p)) + _vectors(p) for n, p in e.marker_sets)
        skeletons = b"".join(_ID_COUNT.pack(i, len(bones)) + _rigid_bodies(bones) for i, bones in e.skeletons)
        assets = b"".join(
            _ID_COUNT.pack(i, len(rbs)) + _rigid_bodies(rbs) + _I32.pack(len(m)) + _markers(m) for i, rbs, m in e.assets
        )
        parts = [
            _I32.pack(frame.frame_number),
            _section(len(e.marker_sets), marker_sets, sized),
            _section(len(e.other_markers), _vectors(e.other_markers), sized),
            _section(len(frame.rigid_bodies), _rigid_bodies(frame.rigid_bodies), sized),
            _section(len(e.skeletons), skeletons, sized),
            _section(len(e.assets), assets, sized) if sized else b"",
            _section(len(e.labeled_markers), _markers(e.labeled_markers), sized),
            _section(len(e.force_plates), _channels(e.force_plates), sized),
            _section(len(e.devices), _channels(e.devices), sized),
            _SUFFIX.pack(
                frame.timecode,
                frame.timecode_sub,
                frame.timestamp,
                frame.camera_mid_exposure,
                frame.camera_data_received,
                frame.transmit_timestamp,
            ),
            _PRECISION.pack(*frame.precision_timestamp) if sized else b"",
            _PARAMS.pack(frame.params),
            b"" if frame.end_tag is None else _EOD.pack(frame.end_tag),
        ]
    except struct.error as exc:
        raise MocapInputError(f"FrameOfData {frame.frame_number} does not fit NAT_FRAMEOFDATA: {exc}") from None
    return encode_packet(NAT_FRAMEOFDATA, b"".join(parts))


def _walk_marker_sets(buf: bytes, off: int, n: int, field: str) -> int:
    for i in range(n):
        off = _cstr_end(buf, off, f"{field}[{i}].name")
        markers, off = _count(buf, off, f"{field}[{i}].nMarkers", 12)
        off += 12 * markers
    return off


def _walk_skeletons(buf: bytes, off: int, n: int, field: str) -> int:
    for i in range(n):
        bones, off = _count(buf, off + 4, f"{field}[{i}].nRigidBodies", _RIGID_BODY.size)
        off += _RIGID_BODY.size * bones
    return off


def _walk_channels(buf: bytes, off: int, n: int, field: str) -> int:
    for i in range(n):
        channels, off = _count(buf, off + 4, f"{field}[{i}].nChannels", 4)
        for c in range(channels):
            samples, off = _count(buf, off, f"{field}[{i}].channel[{c}].nFrames", 4)
            off += 4 * samples
    return off


def _walk_fixed(record_size: int) -> Callable[[bytes, int, int, str], int]:
    return lambda buf, off, n, field: off + record_size * n


# Sections after the rigid bodies, with the smallest record each can hold.
_SKIPPED_AFTER_BODIES = (
    ("nSkeletons", 8, _walk_skeletons),
    ("nAssets", 12, None),  # 4.1+ only, always sized
    ("nLabeledMarkers", _MARKER.size, _walk_fixed(_MARKER.size)),
    ("nForcePlates", 8, _walk_channels),
    ("nDevices", 8, _walk_channels),
)


def _skip_section(
    buf: bytes, off: int, field: str, record_size: int, walk: Callable[[bytes, int, int, str], int] | None, sized: bool
) -> int:
    """Step over a section the client does not use: by its byte count from 4.1, else by walking its records."""
    n, off = _count(buf, off, field, record_size)
    if sized:
        size, off = _byte_size(buf, off, f"{field}.nBytes", n * record_size)
        return off + size
    assert walk is not None
    return walk(buf, off, n, field)


def _rigid_body(record: tuple) -> RigidBody:  # type: ignore[type-arg]
    return RigidBody(record[0], record[1:4], record[4:8], record[8], bool(record[9] & 1))


def decode_frame(payload: bytes, version: Version | None) -> FrameOfData:
    """The rigid bodies and clocks of a NAT_FRAMEOFDATA; marker sets, skeletons, assets, markers, plates skipped."""
    version = _check_version(version, "NAT_FRAMEOFDATA")
    sized = version >= (4, 1)
    buf = bytes(payload)
    frame_number, off = _int(buf, 0, "NAT_FRAMEOFDATA.frameNumber")
    off = _skip_section(buf, off, "NAT_FRAMEOFDATA.nMarkerSets", 5, _walk_marker_sets, sized)
    off = _skip_section(buf, off, "NAT_FRAMEOFDATA.nOtherMarkers", 12, _walk_fixed(12), sized)
    n, off = _count(buf, off, "NAT_FRAMEOFDATA.nRigidBodies", _RIGID_BODY.size)
    if sized:
        size, off = _int(buf, off, "NAT_FRAMEOFDATA.nRigidBodies.nBytes")
        if size != _RIGID_BODY.size * n:
            raise NatNetDecodeError("bad_size", f"NAT_FRAMEOFDATA.nRigidBodies.nBytes: {size} for {n} bodies")
        _need(buf, off, size, "NAT_FRAMEOFDATA.rigidBodies")
    end = off + _RIGID_BODY.size * n
    records = list(_RIGID_BODY.iter_unpack(buf[off:end]))
    for r in records:
        if not math.isfinite(sum(r[1:9])):
            raise NatNetDecodeError("bad_value", f"NAT_FRAMEOFDATA.rigidBody[id={r[0]}]: non-finite pose or error")
    off = end
    for name, record_size, walk in _SKIPPED_AFTER_BODIES:
        if walk is not None or sized:
            off = _skip_section(buf, off, f"NAT_FRAMEOFDATA.{name}", record_size, walk, sized)
    _need(buf, off, _SUFFIX.size, "NAT_FRAMEOFDATA.timecode/timestamp/cameraMidExposure/transmit")
    timecode, timecode_sub, timestamp, mid_exposure, received, transmit = _SUFFIX.unpack_from(buf, off)
    off += _SUFFIX.size
    precision = (0, 0)
    if sized:
        _need(buf, off, _PRECISION.size, "NAT_FRAMEOFDATA.precisionTimestamp")
        precision = _PRECISION.unpack_from(buf, off)
        off += _PRECISION.size
    _need(buf, off, _PARAMS.size, "NAT_FRAMEOFDATA.params")
    (params,) = _PARAMS.unpack_from(buf, off)
    end_tag, extension = _end_of_data(buf, off + _PARAMS.size)
    if not math.isfinite(timestamp):
        raise NatNetDecodeError("bad_value", f"NAT_FRAMEOFDATA.timestamp: {timestamp}")
    return FrameOfData(
        frame_number,
        tuple(map(_rigid_body, records)),
        timestamp,
        mid_exposure,
        received,
        transmit,
        params,
        timecode,
        timecode_sub,
        precision,
        end_tag,
        extension,
    )


def _end_of_data(buf: bytes, off: int) -> tuple[int | None, int]:
    """(end-of-data tag or None when the frame ends at its params, bytes beyond the tag)."""
    left = len(buf) - off
    if left == 0:
        return None, 0
    _need(buf, off, _EOD.size, "NAT_FRAMEOFDATA.eod")
    return _EOD.unpack_from(buf, off)[0], left - _EOD.size


class _Cursor:
    """Reads a payload front to back, every read checked against the bytes left (decode_frame_full)."""

    def __init__(self, buf: bytes) -> None:
        self.buf, self.off = buf, 0

    def take(self, packer: struct.Struct, field: str) -> tuple:  # type: ignore[type-arg]
        _need(self.buf, self.off, packer.size, field)
        values = packer.unpack_from(self.buf, self.off)
        self.off += packer.size
        return values

    def count(self, field: str, record_size: int) -> int:
        n, self.off = _count(self.buf, self.off, field, record_size)
        return n

    def cstr(self, field: str) -> str:
        text, self.off = _cstr(self.buf, self.off, field)
        return text

    def records(self, packer: struct.Struct, n: int, field: str) -> list[tuple]:  # type: ignore[type-arg]
        return [self.take(packer, f"{field}[{k}]") for k in range(n)]

    def section(self, field: str, record_size: int, sized: bool, read: Callable[[int], object]) -> object:
        """count, (4.1+) byte count, then `read(count)`; bytes a sized section leaves unread are skipped."""
        n = self.count(field, record_size)
        if not sized:
            return read(n)
        size, self.off = _byte_size(self.buf, self.off, f"{field}.nBytes", n * record_size)
        end, whole = self.off + size, self.buf
        self.buf = whole[:end]
        try:
            value = read(n)
        finally:
            self.buf = whole
        self.off = end
        return value


def _bodies(c: _Cursor, n: int, field: str) -> tuple[RigidBody, ...]:
    return tuple(_rigid_body(r) for r in c.records(_RIGID_BODY, n, field))


def _markers_of(c: _Cursor, n: int, field: str) -> tuple[Marker, ...]:
    return tuple((r[0], r[1:4], r[4], r[5], r[6]) for r in c.records(_MARKER, n, field))


def _channel_items(c: _Cursor, n: int, field: str) -> tuple[tuple[int, tuple[tuple[float, ...], ...]], ...]:
    items = []
    for i in range(n):
        (item_id,) = c.take(_I32, f"{field}[{i}].id")
        channels = []
        for k in range(c.count(f"{field}[{i}].nChannels", 4)):
            samples = c.count(f"{field}[{i}].channel[{k}].nFrames", 4)
            channels.append(c.take(struct.Struct(f"<{samples}f"), f"{field}[{i}].channel[{k}].frames"))
        items.append((item_id, tuple(channels)))
    return tuple(items)


def decode_frame_full(payload: bytes, version: Version | None) -> tuple[FrameOfData, FrameExtras]:
    """A NAT_FRAMEOFDATA with every section read: decode_frame's result and the sections it skips (for tools,
    captures and conformance checks; the client's hot path is decode_frame)."""
    frame = decode_frame(payload, version)
    version = _check_version(version, "NAT_FRAMEOFDATA")
    sized = version >= (4, 1)
    c = _Cursor(bytes(payload))
    c.off = 4
    f = "NAT_FRAMEOFDATA"

    def marker_sets(n: int) -> object:
        out = []
        for i in range(n):
            name = c.cstr(f"{f}.markerSet[{i}].name")
            points = c.records(_VEC3, c.count(f"{f}.markerSet[{i}].nMarkers", 12), f"{f}.markerSet[{i}].marker")
            out.append((name, tuple(points)))
        return tuple(out)

    def skeletons(n: int) -> object:
        out = []
        for i in range(n):
            (skeleton_id,) = c.take(_I32, f"{f}.skeleton[{i}].id")
            bones = c.count(f"{f}.skeleton[{i}].nRigidBodies", _RIGID_BODY.size)
            out.append((skeleton_id, _bodies(c, bones, f"{f}.skeleton[{i}].rigidBody")))
        return tuple(out)

    def assets(n: int) -> object:
        out = []
        for i in range(n):
            (asset_id,) = c.take(_I32, f"{f}.asset[{i}].id")
            bodies = _bodies(c, c.count(f"{f}.asset[{i}].nRigidBodies", _RIGID_BODY.size), f"{f}.asset[{i}].rigidBody")
            markers = _markers_of(c, c.count(f"{f}.asset[{i}].nMarkers", _MARKER.size), f"{f}.asset[{i}].marker")
            out.append((asset_id, bodies, markers))
        return tuple(out)

    sets = c.section(f"{f}.nMarkerSets", 5, sized, marker_sets)
    other = c.section(f"{f}.nOtherMarkers", 12, sized, lambda n: tuple(c.records(_VEC3, n, f"{f}.otherMarker")))
    c.section(f"{f}.nRigidBodies", _RIGID_BODY.size, sized, lambda n: _bodies(c, n, f"{f}.rigidBody"))
    skel = c.section(f"{f}.nSkeletons", 8, sized, skeletons)
    asset = c.section(f"{f}.nAssets", 12, sized, assets) if sized else ()
    labeled = c.section(f"{f}.nLabeledMarkers", _MARKER.size, sized, lambda n: _markers_of(c, n, f"{f}.labeledMarker"))
    plates = c.section(f"{f}.nForcePlates", 8, sized, lambda n: _channel_items(c, n, f"{f}.forcePlate"))
    devices = c.section(f"{f}.nDevices", 8, sized, lambda n: _channel_items(c, n, f"{f}.device"))
    extras = FrameExtras(sets, other, skel, asset, labeled, plates, devices)  # type: ignore[arg-type]
    return frame, extras


# ---------------------------------------------------------------- any packet


def _ignore(payload: bytes, version: Version | None) -> None:
    return None


_DECODERS: dict[int, Callable[[bytes, Version | None], object]] = {
    NAT_CONNECT: lambda p, v: decode_connect(p),
    NAT_SERVERINFO: lambda p, v: decode_server_info(p),
    NAT_REQUEST: lambda p, v: decode_request(p),
    NAT_RESPONSE: lambda p, v: _I32.unpack(p)[0] if len(p) == 4 else decode_text(p, "NAT_RESPONSE.text"),
    NAT_MODELDEF: decode_modeldef,
    NAT_FRAMEOFDATA: decode_frame,
    NAT_MESSAGESTRING: lambda p, v: decode_text(p, "NAT_MESSAGESTRING.text"),
    NAT_ECHOREQUEST: lambda p, v: decode_echo_request(p),
    NAT_ECHORESPONSE: lambda p, v: decode_echo_response(p),
}


def decode_payload(message_id: int, payload: bytes, version: Version | None) -> object:
    """The decoded content of one message (None for messages without content); frames and model defs need `version`.

    NAT_CONNECT -> requested Version | None, NAT_SERVERINFO -> ServerInfo, NAT_MODELDEF -> RigidBodyDescriptions,
    NAT_FRAMEOFDATA -> FrameOfData, NAT_ECHOREQUEST -> int, NAT_ECHORESPONSE -> (int, int), text messages -> str.
    """
    return _DECODERS.get(message_id, _ignore)(payload, version)


def decode_packet(packet: bytes, version: Version | None) -> tuple[int, object]:
    """(message id, decoded content) of a whole datagram."""
    message_id, payload = decode_header(packet)
    return message_id, decode_payload(message_id, payload, version)
