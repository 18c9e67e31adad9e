"""Bus message types: small frozen dataclasses, one fixed-layout little-endian codec each, and a type registry.

Every message starts with two bytes, type id then layout version. `decode(payload)` dispatches on the type id;
`Cls.decode(payload)` insists on its own type. A wrong type, version or size raises InputError naming the field.
To add a message type: a frozen dataclass subclassing `FixedMessage` with a `LAYOUT` of (field, struct code)
pairs, decorated with `@register(type_id)`; bump `VERSION` whenever the layout changes.

Frames and units everywhere: world frame Z-up (x forward, y left), metres, m/s, radians; `*_ns` stamps are
CLOCK_MONOTONIC nanoseconds of the host that wrote them (all fleet processes share one host clock).
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass, fields
from typing import Any, ClassVar, TypeVar

import numpy as np
import numpy.typing as npt

from planner.errors import InputError

HEADER = struct.Struct("<BB")  # type id, layout version

_REGISTRY: dict[int, type[Any]] = {}
M = TypeVar("M")


def register(type_id: int):
    """Class decorator: give a message class its type id and (for FixedMessage) build its struct."""

    def wrap(cls: type[M]) -> type[M]:
        if not 0 < type_id < 256 or type_id in _REGISTRY:
            raise ValueError(f"message type id {type_id} for {cls.__name__} is out of range or already taken")
        cls.TYPE_ID = type_id  # type: ignore[attr-defined]
        if issubclass(cls, FixedMessage):
            cls._build()
        _REGISTRY[type_id] = cls
        return cls

    return wrap


def _as_bytes(payload: Any) -> bytes:
    """bytes from bytes / bytearray / memoryview / zenoh.ZBytes (anything with .to_bytes())."""
    if hasattr(payload, "to_bytes") and not isinstance(payload, (bytes, bytearray, memoryview)):
        payload = payload.to_bytes()
    return bytes(payload)


def _check_header(buf: bytes, cls: type[Any]) -> None:
    if len(buf) < HEADER.size:
        raise InputError(f"{cls.__name__}: message of {len(buf)} bytes is shorter than its header (field 'size')")
    type_id, version = HEADER.unpack_from(buf)
    if type_id != cls.TYPE_ID:
        raise InputError(f"{cls.__name__}: field 'type' is {type_id}, expected {cls.TYPE_ID}")
    if version != cls.VERSION:
        raise InputError(f"{cls.__name__}: field 'version' is {version}, expected {cls.VERSION}")


def decode(payload: Any) -> Any:
    """Decode any registered message from its bytes (or a zenoh ZBytes), dispatching on the type byte."""
    buf = _as_bytes(payload)
    if len(buf) < HEADER.size:
        raise InputError(f"message of {len(buf)} bytes is shorter than its header (field 'size')")
    cls = _REGISTRY.get(buf[0])
    if cls is None:
        raise InputError(f"field 'type' is {buf[0]}, not a registered message type ({sorted(_REGISTRY)})")
    return cls.decode(buf)


def message_types() -> dict[int, type[Any]]:
    """A copy of the registry: type id -> message class."""
    return dict(_REGISTRY)


@dataclass(frozen=True)
class FixedMessage:
    """Base of fixed-size messages: LAYOUT lists (field, struct code) in wire order; '3d' is a 3-tuple field."""

    TYPE_ID: ClassVar[int]
    VERSION: ClassVar[int] = 1
    LAYOUT: ClassVar[tuple[tuple[str, str], ...]] = ()
    _STRUCT: ClassVar[struct.Struct]
    _COUNTS: ClassVar[tuple[tuple[str, int, str], ...]]

    @classmethod
    def _build(cls) -> None:
        names = [f.name for f in fields(cls)]
        if [name for name, _ in cls.LAYOUT] != names:
            raise ValueError(f"{cls.__name__}.LAYOUT must list the dataclass fields in order: {names}")
        counts = []
        for name, code in cls.LAYOUT:
            n, kind = (int(code[:-1]), code[-1]) if len(code) > 1 else (1, code)
            counts.append((name, n, kind))
        cls._COUNTS = tuple(counts)
        cls._STRUCT = struct.Struct("<BB" + "".join(code for _, code in cls.LAYOUT))

    def __post_init__(self) -> None:
        for name, n, kind in self._COUNTS:
            value = getattr(self, name)
            cast = bool if kind == "?" else float if kind in "fd" else int
            try:
                if n == 1:
                    coerced: Any = cast(value)
                else:
                    coerced = tuple(cast(v) for v in value)
                    if len(coerced) != n:
                        raise ValueError(f"{len(coerced)} values")
            except (TypeError, ValueError) as exc:
                raise InputError(f"{type(self).__name__}.{name} must be {n} x {cast.__name__}, got {value!r} ({exc})") from None
            object.__setattr__(self, name, coerced)

    @property
    def size(self) -> int:
        """Encoded size [bytes]."""
        return self._STRUCT.size

    def encode(self) -> bytes:
        """The wire bytes: type, version, then LAYOUT fields little-endian."""
        flat: list[Any] = []
        for name, n, _ in self._COUNTS:
            value = getattr(self, name)
            if n > 1:
                flat.extend(value)
            else:
                flat.append(value)
        try:
            return self._STRUCT.pack(self.TYPE_ID, self.VERSION, *flat)
        except struct.error as exc:
            raise InputError(f"{type(self).__name__}: a field does not fit its wire type ({exc})") from None

    @classmethod
    def decode(cls: type[M], payload: Any) -> M:
        """Parse wire bytes; InputError on the wrong type, version or size."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        if len(buf) != cls._STRUCT.size:
            raise InputError(f"{cls.__name__}: field 'size' is {len(buf)} bytes, expected {cls._STRUCT.size}")
        flat = cls._STRUCT.unpack(buf)[2:]
        kwargs: dict[str, Any] = {}
        i = 0
        for name, n, _ in cls._COUNTS:
            kwargs[name] = flat[i] if n == 1 else flat[i : i + n]
            i += n
        return cls(**kwargs)


@register(1)
@dataclass(frozen=True)
class DroneState(FixedMessage):
    """One drone at one mocap frame, on fleet/state/<drone>.

    drone_id   : index of the drone in the lab's drone map
    frame      : mocap frame number
    capture_ns : camera mid-exposure, estimated on this host's monotonic clock [ns]
    position   : (x, y, z) [m, world Z-up]; quaternion (x, y, z, w) body -> world; yaw [rad] about world z
    velocity   : (vx, vy, vz) filtered estimate [m/s, world]
    tracking   : the mocap tracked the body in this frame (else position/velocity are held)
    publish_ns : when the state publisher sent it [ns, monotonic]
    """

    LAYOUT: ClassVar = (
        ("drone_id", "H"),
        ("frame", "I"),
        ("capture_ns", "q"),
        ("position", "3d"),
        ("quaternion", "4d"),
        ("yaw", "d"),
        ("velocity", "3d"),
        ("tracking", "?"),
        ("publish_ns", "q"),
    )
    drone_id: int
    frame: int
    capture_ns: int
    position: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]
    yaw: float
    velocity: tuple[float, float, float]
    tracking: bool
    publish_ns: int


class WatchdogKind(enum.IntEnum):
    """What a WatchdogEvent is about."""

    RATE = 1  # mocap frame rate outside its band; value = rate [Hz]
    BODY_AGE = 2  # a configured body unseen for too long; subject = drone id, value = age [s]
    LATENCY = 3  # mocap latency (mid-exposure -> transmit) above the limit; value = median [s]
    UNKNOWN_BODY = 4  # a rigid body not in the drone map (reported once); subject = body id


@register(2)
@dataclass(frozen=True)
class WatchdogEvent(FixedMessage):
    """A watchdog condition raised (active=True) or cleared, on fleet/health/mocap/event.

    subject : drone id (BODY_AGE), rigid-body id (UNKNOWN_BODY), else -1
    value, limit : the measured value and the bound it broke, in the kind's unit (Hz or s; 0 if none)
    stamp_ns : when the condition was evaluated [ns, monotonic]
    """

    LAYOUT: ClassVar = (
        ("kind", "B"),
        ("active", "?"),
        ("subject", "i"),
        ("value", "d"),
        ("limit", "d"),
        ("stamp_ns", "q"),
    )
    kind: WatchdogKind
    active: bool
    subject: int
    value: float
    limit: float
    stamp_ns: int

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            object.__setattr__(self, "kind", WatchdogKind(self.kind))
        except ValueError:
            raise InputError(f"WatchdogEvent: field 'kind' is {self.kind}, not one of {[k.value for k in WatchdogKind]}") from None


@register(3)
@dataclass(frozen=True)
class MocapHealth(FixedMessage):
    """Mocap pipeline health over the watchdog window, on fleet/health/mocap.

    rate_hz    : frames received per second over the window
    latency_s  : median mocap latency, camera mid-exposure -> server transmit [s]
    max_age_s  : age of the stalest configured body [s] (a body never seen ages from the stream's start)
    frames_*   : totals since start; lost = gaps in mocap frame numbers; malformed = packets the client skipped
    unknown_bodies : distinct rigid bodies seen that are not in the drone map
    """

    LAYOUT: ClassVar = (
        ("rate_hz", "d"),
        ("latency_s", "d"),
        ("max_age_s", "d"),
        ("frames_received", "Q"),
        ("frames_published", "Q"),
        ("frames_lost", "Q"),
        ("malformed", "Q"),
        ("unknown_bodies", "I"),
        ("publish_ns", "q"),
    )
    rate_hz: float
    latency_s: float
    max_age_s: float
    frames_received: int
    frames_published: int
    frames_lost: int
    malformed: int
    unknown_bodies: int
    publish_ns: int


SWARM_RECORD = np.dtype(
    [
        ("drone_id", "<u2"),
        ("position", "<f8", (3,)),
        ("quaternion", "<f8", (4,)),
        ("yaw", "<f8"),
        ("velocity", "<f8", (3,)),
        ("tracking", "?"),
    ]
)
_SWARM_HEAD = struct.Struct("<BBIqqH")  # type, version, frame, capture_ns, publish_ns, n
Array = npt.NDArray[np.float64]


@register(4)
@dataclass(frozen=True, eq=False)
class SwarmState:
    """Every drone of one mocap frame in one message, on fleet/swarm: a header then N fixed 91-byte records.

    frame, capture_ns, publish_ns : as in DroneState, shared by all records
    drone_id (N,) int; position (N, 3) [m]; quaternion (N, 4) xyzw; yaw (N,) [rad]; velocity (N, 3) [m/s];
    tracking (N,) bool.  Decoded arrays are read-only views of the payload.
    """

    TYPE_ID: ClassVar[int]
    VERSION: ClassVar[int] = 1
    frame: int
    capture_ns: int
    publish_ns: int
    drone_id: npt.NDArray[np.int64]
    position: Array
    quaternion: Array
    yaw: Array
    velocity: Array
    tracking: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        n = len(self.drone_id)
        for name, width in (("position", 3), ("quaternion", 4), ("yaw", 0), ("velocity", 3), ("tracking", 0)):
            shape = (n, width) if width else (n,)
            if np.shape(getattr(self, name)) != shape:
                raise InputError(f"SwarmState.{name} must have shape {shape}, got {np.shape(getattr(self, name))}")
        if n > 0xFFFF:
            raise InputError(f"SwarmState holds at most 65535 drones, got {n}")

    def __len__(self) -> int:
        return len(self.drone_id)

    @property
    def size(self) -> int:
        """Encoded size [bytes]."""
        return _SWARM_HEAD.size + len(self) * SWARM_RECORD.itemsize

    def encode(self) -> bytes:
        """The wire bytes: header then one SWARM_RECORD per drone."""
        rec = np.empty(len(self), SWARM_RECORD)
        for name in SWARM_RECORD.names:
            rec[name] = getattr(self, name)
        head = _SWARM_HEAD.pack(self.TYPE_ID, self.VERSION, self.frame, self.capture_ns, self.publish_ns, len(self))
        return head + rec.tobytes()

    @classmethod
    def decode(cls, payload: Any) -> SwarmState:
        """Parse wire bytes; InputError on the wrong type, version or size."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        if len(buf) < _SWARM_HEAD.size:
            raise InputError(f"SwarmState: field 'size' is {len(buf)} bytes, shorter than the {_SWARM_HEAD.size}-byte header")
        _, _, frame, capture_ns, publish_ns, n = _SWARM_HEAD.unpack_from(buf)
        expected = _SWARM_HEAD.size + n * SWARM_RECORD.itemsize
        if len(buf) != expected:
            raise InputError(f"SwarmState: field 'size' is {len(buf)} bytes, expected {expected} for n={n} drones")
        rec = np.frombuffer(buf, SWARM_RECORD, count=n, offset=_SWARM_HEAD.size)
        return cls(frame, capture_ns, publish_ns, **{name: rec[name] for name in SWARM_RECORD.names})

    def drone(self, i: int) -> DroneState:
        """Record i as a DroneState (same frame and stamps)."""
        return DroneState(
            int(self.drone_id[i]), self.frame, self.capture_ns, self.position[i], self.quaternion[i],
            self.yaw[i], self.velocity[i], self.tracking[i], self.publish_ns,
        )
