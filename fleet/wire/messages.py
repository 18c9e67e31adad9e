"""Bus message types: small frozen dataclasses, one fixed-layout little-endian codec each, and a type registry.

Every message starts with two bytes, type id then layout version. `decode(payload)` dispatches on the type id;
`Cls.decode(payload)` insists on its own type. A wrong type, version or size raises InputError naming the field,
and so does a decoded value no fleet process sends (`_validate`, on decode only): a non-finite number where NaN
does not mean "none", a count or size beyond the limits below, a position outside the world box (WORLD_M), a
drone id beyond MAX_DRONES or repeated. Bus input is untrusted even behind mutual TLS: a decoder raises nothing
but InputError (tests/fleet/test_messages_fuzz.py).
To add a message type: a frozen dataclass subclassing `FixedMessage` with a `LAYOUT` of (field, struct code)
pairs, decorated with `@register(type_id)`; bump `VERSION` whenever the layout changes.

Frames and units everywhere: world frame Z-up (x forward, y left), metres, m/s, radians; `*_ns` stamps are
CLOCK_MONOTONIC nanoseconds of the host that wrote them (all fleet processes share one host clock).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Protocol, Self, TypeVar

import numpy as np
import numpy.typing as npt

from fleet.wire.modes import Mode
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.plan import TERMS
from planner.shapes import Shape
from planner.trajectory import Route

HEADER = struct.Struct("<BB")  # type id, layout version

# --- limits of decoded values (generous for any lab; what is beyond them is no fleet's message) --------------
MAX_DRONES = 256  # drone ids 0..255 (tello-fleet init makes at most 250)
WORLD_M = 100.0  # every position coordinate within ±WORLD_M [m]
MAX_SPEED = 50.0  # every velocity component within ±MAX_SPEED [m/s] (a Tello flies ≤ 8 m/s)
MAX_TIME_S = 1e6  # mission and route times within ±MAX_TIME_S [s]
MAX_ANGLE = 100.0  # headings and yaws within ±MAX_ANGLE [rad] (unwrapped ones included)
MAX_SHAPE_CELLS = 1 << 20  # H × W of a ShapeDef (the lab's letters: about 100 × 100)
MAX_CIRCLES, MAX_POLYLINES, MAX_VERTICES = 4096, 1024, 65535  # of an ObstacleSet (vertices in total)
MAX_WAYPOINTS = 65535
RC_LIMIT = 100  # rc sticks within ±RC_LIMIT

_REGISTRY: dict[int, type[Any]] = {}
M = TypeVar("M")


class Message(Protocol):
    """What every message class has: `decode` (wire bytes or a zenoh ZBytes → the message) and `encode`."""

    @classmethod
    def decode(cls, payload: Any) -> Self: ...

    def encode(self) -> bytes: ...


MessageT = TypeVar("MessageT", bound=Message)  # a message class's instances: `def f(cls: type[MessageT]) -> MessageT`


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


def _all_are(values: tuple[Any, ...], cast: type) -> bool:
    return all(type(v) is cast for v in values)


def _bad(cls: type[Any] | str, name: str, reason: str) -> InputError:
    return InputError(f"{cls if isinstance(cls, str) else cls.__name__}: field '{name}' {reason}")


def _finite(cls: type[Any] | str, name: str, value: Any, limit: float) -> None:
    """Every number of `value` finite and within ±limit, else InputError naming the field."""
    if isinstance(value, tuple | float | int):  # a decoded field: no numpy for a handful of numbers
        try:
            if all(abs(v) <= limit and math.isfinite(v) for v in (value if isinstance(value, tuple) else (value,))):
                return
        except TypeError:
            pass  # not numbers: the error below names the field
    a = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(a)):
        raise _bad(cls, name, f"is not finite ({a.tolist()})")
    if np.any(np.abs(a) > limit):
        raise _bad(cls, name, f"is beyond ±{limit:g} ({a.tolist()})")


def _finite_or_none(cls: type[Any] | str, name: str, value: Any, limit: float) -> None:
    """Like _finite, but a vector that is NaN throughout (meaning 'none') passes too."""
    a = np.asarray(value, dtype=float)
    if not np.all(np.isnan(a)):
        _finite(cls, name, a, limit)


def _drone_id(cls: type[Any] | str, name: str, value: int) -> None:
    if not 0 <= value < MAX_DRONES:
        raise _bad(cls, name, f"is {value}, not a drone id (0..{MAX_DRONES - 1})")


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
    _COUNTS: ClassVar[tuple[tuple[str, int, str, type], ...]]  # field, count, struct code, Python type

    @classmethod
    def _build(cls) -> None:
        names = [f.name for f in fields(cls)]
        if [name for name, _ in cls.LAYOUT] != names:
            raise ValueError(f"{cls.__name__}.LAYOUT must list the dataclass fields in order: {names}")
        counts = []
        for name, code in cls.LAYOUT:
            n, kind = (int(code[:-1]), code[-1]) if len(code) > 1 else (1, code)
            counts.append((name, n, kind, bool if kind == "?" else float if kind in "fd" else int))
        cls._COUNTS = tuple(counts)
        cls._STRUCT = struct.Struct("<BB" + "".join(code for _, code in cls.LAYOUT))

    def __post_init__(self) -> None:
        for name, n, _, cast in self._COUNTS:
            value = getattr(self, name)
            if type(value) is cast if n == 1 else type(value) is tuple and len(value) == n and _all_are(value, cast):
                continue  # already the wire type (decoded): nothing to coerce
            try:
                if n == 1:
                    coerced: Any = cast(value)
                else:
                    coerced = tuple(cast(v) for v in value)
                    if len(coerced) != n:
                        raise ValueError(f"{len(coerced)} values")
            except (TypeError, ValueError) as exc:
                raise InputError(
                    f"{type(self).__name__}.{name} must be {n} x {cast.__name__}, got {value!r} ({exc})"
                ) from None
            object.__setattr__(self, name, coerced)

    @property
    def size(self) -> int:
        """Encoded size [bytes]."""
        return self._STRUCT.size

    def encode(self) -> bytes:
        """The wire bytes: type, version, then LAYOUT fields little-endian."""
        flat: list[Any] = []
        for name, n, _, _ in self._COUNTS:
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
    def decode(cls, payload: Any) -> Self:
        """Parse wire bytes; InputError on the wrong type, version or size."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        if len(buf) != cls._STRUCT.size:
            raise InputError(f"{cls.__name__}: field 'size' is {len(buf)} bytes, expected {cls._STRUCT.size}")
        flat = cls._STRUCT.unpack(buf)[2:]
        kwargs: dict[str, Any] = {}
        i = 0
        for name, n, _, _ in cls._COUNTS:
            kwargs[name] = flat[i] if n == 1 else flat[i : i + n]
            i += n
        msg = cls(**kwargs)
        msg._validate()
        return msg

    def _validate(self) -> None:
        """Decoded values a fleet process sends (InputError naming the field otherwise); every float finite."""
        for name, _, kind, _ in self._COUNTS:
            if kind in "fd":
                _finite(type(self), name, getattr(self, name), math.inf)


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

    def _validate(self) -> None:
        _drone_id(type(self), "drone_id", self.drone_id)
        for name, value, limit in (
            ("position", self.position, WORLD_M),
            ("quaternion", self.quaternion, 2.0),
            ("yaw", self.yaw, MAX_ANGLE),
            ("velocity", self.velocity, MAX_SPEED),
        ):
            (_finite if self.tracking and name != "velocity" else _finite_or_none)(type(self), name, value, limit)


class WatchdogKind(enum.IntEnum):
    """What a WatchdogEvent is about."""

    RATE = 1  # mocap frame rate outside its band; value = rate [Hz]
    BODY_AGE = 2  # a configured body unseen for too long; subject = drone id, value = age [s]
    LATENCY = 3  # mocap latency (mid-exposure -> transmit) above the limit; value = median [s]
    UNKNOWN_BODY = 4  # a rigid body not in the drone map (reported once); subject = body id
    IDENTITY = 5  # a drone's body may not be that drone (renumbered, renamed, jumped); subject = drone id,
    # value = the jump [m] (0 when the body changed), limit = 0


@register(2)
@dataclass(frozen=True)
class WatchdogEvent(FixedMessage):
    """A watchdog condition raised (active=True) or cleared, on fleet/health/mocap/event.

    subject : drone id (BODY_AGE, IDENTITY), rigid-body id (UNKNOWN_BODY), else -1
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
            raise InputError(
                f"WatchdogEvent: field 'kind' is {self.kind}, not one of {[k.value for k in WatchdogKind]}"
            ) from None

    def _validate(self) -> None:
        for name in ("value", "limit"):  # an age may be +inf (a body never seen); NaN means nothing
            if math.isnan(getattr(self, name)):
                raise _bad(type(self), name, "is NaN")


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

    def _validate(self) -> None:
        for name in ("rate_hz", "latency_s", "max_age_s"):  # NaN: not measurable yet; +inf: a body never seen
            value = getattr(self, name)
            if value < 0 or value == -math.inf:
                raise _bad(type(self), name, f"is negative ({value})")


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
# the record's field names and the offset of its 11 contiguous doubles (a structured dtype has both)
_SWARM_NAMES: tuple[str, ...] = SWARM_RECORD.names or ()
_SWARM_FLOATS_AT: int = dict(SWARM_RECORD.fields or {})["position"][1]
_SWARM_HEAD = struct.Struct("<BBIqqH")  # type, version, frame, capture_ns, publish_ns, n
# (field, its columns of a record's 11 doubles, limit, NaN throughout allowed even when tracked)
_SWARM_GROUPS = (
    ("position", slice(0, 3), WORLD_M, False),
    ("quaternion", slice(3, 7), 2.0, False),
    ("yaw", slice(7, 8), MAX_ANGLE, False),
    ("velocity", slice(8, 11), MAX_SPEED, True),
)
_SWARM_LIMITS = np.concatenate([np.full(g[1].stop - g[1].start, g[2]) for g in _SWARM_GROUPS])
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
            value = getattr(self, name)
            got = value.shape if isinstance(value, np.ndarray) else np.shape(value)  # decoded: arrays, no np.shape call
            if got != shape:
                raise InputError(f"SwarmState.{name} must have shape {shape}, got {got}")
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
        for name in _SWARM_NAMES:
            rec[name] = getattr(self, name)
        head = _SWARM_HEAD.pack(self.TYPE_ID, self.VERSION, self.frame, self.capture_ns, self.publish_ns, len(self))
        return head + rec.tobytes()

    @classmethod
    def decode(cls, payload: Any) -> SwarmState:
        """Parse wire bytes; InputError on the wrong type, version or size."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        if len(buf) < _SWARM_HEAD.size:
            raise InputError(
                f"SwarmState: field 'size' is {len(buf)} bytes, shorter than the {_SWARM_HEAD.size}-byte header"
            )
        _, _, frame, capture_ns, publish_ns, n = _SWARM_HEAD.unpack_from(buf)
        expected = _SWARM_HEAD.size + n * SWARM_RECORD.itemsize
        if len(buf) != expected:
            raise InputError(f"SwarmState: field 'size' is {len(buf)} bytes, expected {expected} for n={n} drones")
        if n > MAX_DRONES:
            raise _bad(cls, "n", f"is {n}, more than {MAX_DRONES} drones")
        rec = np.frombuffer(buf, SWARM_RECORD, count=n, offset=_SWARM_HEAD.size)
        msg = cls(frame, capture_ns, publish_ns, **{name: rec[name] for name in _SWARM_NAMES})
        # the 11 doubles of each record (position, quaternion, yaw, velocity) are contiguous: one (n, 11) view
        floats = (
            np.ndarray((n, 11), "<f8", buf, _SWARM_HEAD.size + _SWARM_FLOATS_AT, (SWARM_RECORD.itemsize, 8))
            if n
            else np.zeros((0, 11))
        )
        msg._validate(floats)
        return msg

    def _validate(self, floats: Array) -> None:
        """Known drone ids, each once; a tracked drone's pose finite within the world box, an untracked one's
        finite or NaN throughout (never seen); velocities finite or NaN throughout (filter not started).
        floats (N, 11): each record's position, quaternion, yaw and velocity (one pass for the common case)."""
        ids = self.drone_id.tolist()
        if ids and max(ids) >= MAX_DRONES:
            raise _bad(type(self), "drone_id", f"holds {max(ids)}, not a drone id (0..{MAX_DRONES - 1})")
        if len(set(ids)) != len(ids):
            raise _bad(type(self), "drone_id", f"repeats a drone ({ids})")
        bad = ~(np.abs(floats) <= _SWARM_LIMITS)  # NaN, ±inf or beyond the limit
        if not bad.any():
            return
        nan = np.isnan(floats)
        for name, cols, limit, always in _SWARM_GROUPS:
            rows = bad[:, cols].any(axis=1) & ~(nan[:, cols].all(axis=1) & (always | ~self.tracking))
            if rows.any():
                i = int(np.flatnonzero(rows)[0])
                what = "NaN for a tracked drone" if nan[i, cols].all() else f"not finite within ±{limit:g}"
                raise _bad(type(self), f"{name}[{i}]", f"is {what} ({floats[i, cols].tolist()})")

    def drone(self, i: int) -> DroneState:
        """Record i as a DroneState (same frame and stamps)."""
        return DroneState(
            int(self.drone_id[i]),
            self.frame,
            self.capture_ns,
            self.position[i],
            self.quaternion[i],
            self.yaw[i],
            self.velocity[i],
            self.tracking[i],
            self.publish_ns,
        )

    def drone_payloads(self) -> list[bytes]:
        """Every record's DroneState wire bytes, = [drone(i).encode() for each i] without building N messages
        (the state publisher sends them every mocap frame; this state's fields are already checked)."""
        pack, head = DroneState._STRUCT.pack, (DroneState.TYPE_ID, DroneState.VERSION)
        return [
            pack(*head, d, self.frame, self.capture_ns, *p, *q, y, *v, t, self.publish_ns)
            for d, p, q, y, v, t in zip(
                self.drone_id.tolist(),
                self.position.tolist(),
                self.quaternion.tolist(),
                self.yaw.tolist(),
                self.velocity.tolist(),
                self.tracking.tolist(),
                strict=True,
            )
        ]


# --- fleet manager <-> planner messages -------------------------------------------------------------------------
PHASE_KINDS = ("takeoff", "form", "hold", "route", "land")  # MissionState.phase_kind = index here (mission.step_kind)


@register(5)
@dataclass(frozen=True)
class DroneMode(FixedMessage):
    """One drone's mode as the manager commands it, on fleet/mode/<drone>; the planner sends rc only in PLANNER.

    drone_id : index of the drone in the lab's drone map (= its SwarmState drone_id)
    mode     : fleet.wire.modes.Mode (its one-byte code on the wire)
    seq      : the manager's counter of mode messages for this drone
    stamp_ns : when the manager sent it [ns, monotonic]
    """

    LAYOUT: ClassVar = (("drone_id", "H"), ("mode", "B"), ("seq", "I"), ("stamp_ns", "Q"))
    drone_id: int
    mode: Mode
    seq: int
    stamp_ns: int

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            object.__setattr__(self, "mode", Mode(self.mode))
        except ValueError:
            raise InputError(f"DroneMode: field 'mode' is {self.mode}, not one of {[m.value for m in Mode]}") from None

    def _validate(self) -> None:
        _drone_id(type(self), "drone_id", self.drone_id)


@register(6)
@dataclass(frozen=True)
class MissionState(FixedMessage):
    """What the swarm does now, on fleet/hub/mission, ≥ 10 Hz (world frame, planar, metres, seconds, radians).

    seq           : the manager's counter; t_mission : mission time [s] (< 0 during the take-off)
    phase_index   : the step's index in the mission (−1 before the mission starts); phase_kind index into
                    PHASE_KINDS
    shape_id      : the ShapeDef on fleet/shape that is the region (0 = no region)
    centre, heading, region_velocity : the region's pose (2,) [m], heading [rad], velocity (2,) [m/s]
    goal          : navigation target (γ-agent) (2,) [m] (NaN when none); v_d : desired velocity (2,) [m/s]
    height        : flight height the drones hold [m]; mean_shift : ψ_ri pulls to the mean-shift target
    route_id      : the RouteDef on fleet/route the swarm follows (0 = none; planners then fly
                    planner.navigation.follow_route instead of v_d); t_route : time its leader has followed it [s]
    """

    VERSION: ClassVar[int] = 2
    LAYOUT: ClassVar = (
        ("seq", "I"),
        ("t_mission", "d"),
        ("phase_index", "h"),
        ("phase_kind", "B"),
        ("shape_id", "I"),
        ("centre", "2d"),
        ("heading", "d"),
        ("region_velocity", "2d"),
        ("goal", "2d"),
        ("v_d", "2d"),
        ("height", "d"),
        ("mean_shift", "?"),
        ("route_id", "I"),
        ("t_route", "d"),
    )
    seq: int
    t_mission: float
    phase_index: int
    phase_kind: int
    shape_id: int
    centre: tuple[float, float]
    heading: float
    region_velocity: tuple[float, float]
    goal: tuple[float, float]
    v_d: tuple[float, float]
    height: float
    mean_shift: bool
    route_id: int = 0
    t_route: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 <= self.phase_kind < len(PHASE_KINDS):
            raise InputError(f"MissionState: field 'phase_kind' is {self.phase_kind}, not an index of {PHASE_KINDS}")

    def _validate(self) -> None:
        cls = type(self)
        for name, limit in (
            ("t_mission", MAX_TIME_S),
            ("centre", WORLD_M),
            ("heading", MAX_ANGLE),
            ("region_velocity", MAX_SPEED),
            ("v_d", MAX_SPEED),
            ("height", WORLD_M),
            ("t_route", MAX_TIME_S),
        ):
            _finite(cls, name, getattr(self, name), limit)
        _finite_or_none(cls, "goal", self.goal, WORLD_M)  # NaN, NaN: no goal
        if self.phase_index < -1:
            raise _bad(cls, "phase_index", f"is {self.phase_index} (−1 before the mission, else a step index)")
        if self.height < 0:
            raise _bad(cls, "height", f"is negative ({self.height} m)")

    @property
    def kind(self) -> str:
        """The phase's name (PHASE_KINDS)."""
        return PHASE_KINDS[self.phase_kind]


class _Reader:
    """Bounds-checked little-endian reads from one message's bytes; errors name the message and field."""

    def __init__(self, buf: bytes, what: str) -> None:
        self.buf, self.at, self.what = buf, HEADER.size, what

    def take(self, fmt: str, field_name: str) -> tuple[Any, ...]:
        s = struct.Struct("<" + fmt)
        if self.at + s.size > len(self.buf):
            raise InputError(f"{self.what}: field 'size' is {len(self.buf)} bytes, too short for '{field_name}'")
        out = s.unpack_from(self.buf, self.at)
        self.at += s.size
        return out

    def array(self, dtype: str, count: int, field_name: str) -> npt.NDArray[Any]:
        n = np.dtype(dtype).itemsize * count
        if self.at + n > len(self.buf):
            raise InputError(f"{self.what}: field 'size' is {len(self.buf)} bytes, too short for '{field_name}'")
        out = np.frombuffer(self.buf, dtype, count=count, offset=self.at)
        self.at += n
        return out

    def end(self) -> None:
        if self.at != len(self.buf):
            raise InputError(f"{self.what}: field 'size' is {len(self.buf)} bytes, expected {self.at}")


_SHAPE_HEAD = struct.Struct("<BBIdHH")  # type, version, shape_id, cell_size, H, W


@register(7)
@dataclass(frozen=True, eq=False)
class ShapeDef:
    """A region bitmap, on fleet/shape (1 Hz): header then the (H, W) mask row-major as np.packbits bytes.

    shape_id : ≥ 1, the id MissionState.shape_id refers to; cell_size [m]; mask (H, W) bool, row 0 on top
    (planner.shapes.Shape's frame). `shape()` rebuilds the Shape.
    """

    TYPE_ID: ClassVar[int]
    VERSION: ClassVar[int] = 1
    shape_id: int
    cell_size: float
    mask: npt.NDArray[np.bool_]

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask, dtype=bool)
        if mask.ndim != 2 or not 0 < mask.shape[0] <= 0xFFFF or not 0 < mask.shape[1] <= 0xFFFF:
            raise InputError(f"ShapeDef.mask must be (H, W) with 1 ≤ H, W ≤ 65535, got shape {mask.shape}")
        if not 0 < int(self.shape_id) <= 0xFFFFFFFF:
            raise InputError(f"ShapeDef.shape_id must be within 1..2**32-1 (0 means no shape), got {self.shape_id}")
        object.__setattr__(self, "mask", mask)
        object.__setattr__(self, "shape_id", int(self.shape_id))
        object.__setattr__(self, "cell_size", float(self.cell_size))

    @classmethod
    def of(cls, shape_id: int, shape: Shape) -> ShapeDef:
        """The definition of planner.shapes.Shape `shape` under `shape_id`."""
        return cls(shape_id, shape.cell_size, shape.mask)

    def shape(self) -> Shape:
        """The planner.shapes.Shape (InputError if the mask is empty or the cell size not positive)."""
        return Shape(self.mask, self.cell_size)

    @property
    def size(self) -> int:
        """Encoded size [bytes]."""
        return _SHAPE_HEAD.size + (self.mask.size + 7) // 8

    def encode(self) -> bytes:
        """The wire bytes: header then the packed mask bits."""
        h, w = self.mask.shape
        return (
            _SHAPE_HEAD.pack(self.TYPE_ID, self.VERSION, self.shape_id, self.cell_size, h, w)
            + np.packbits(self.mask, axis=None).tobytes()
        )

    @classmethod
    def decode(cls, payload: Any) -> ShapeDef:
        """Parse wire bytes; InputError on the wrong type, version or size."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        r = _Reader(buf, cls.__name__)
        shape_id, cell_size, h, w = r.take("IdHH", "shape_id")
        if not (math.isfinite(cell_size) and 0 < cell_size <= 10.0):
            raise _bad(cls, "cell_size", f"is {cell_size} m, not within (0, 10]")
        if not (0 < h and 0 < w and h * w <= MAX_SHAPE_CELLS):
            raise _bad(cls, "mask", f"is {h} x {w} cells, not 1..{MAX_SHAPE_CELLS} cells")
        if max(h, w) * cell_size > 2 * WORLD_M:
            raise _bad(cls, "cell_size", f"makes the shape {max(h, w) * cell_size:g} m wide, beyond the world")
        bits = r.array("u1", (h * w + 7) // 8, "mask")
        r.end()
        return cls(shape_id, cell_size, np.unpackbits(bits, count=h * w).reshape(h, w).astype(bool))


@register(8)
@dataclass(frozen=True, eq=False)
class ObstacleSet:
    """The mission's obstacles, on fleet/obstacles (1 Hz; world frame, metres).

    circles (C, 3) rows (x, y, r); polylines: P vertex arrays (V_p, 2), closed (P,) bool (True: a polygon,
    False: an open wall). Wire: header, C u16, P u16, C × 3 f64, P × (V_p u16, closed u8), then all vertices f64.
    Lost drones' last poses are not here: planners see them in SwarmState.
    """

    TYPE_ID: ClassVar[int]
    VERSION: ClassVar[int] = 1
    circles: Array
    polylines: tuple[Array, ...]
    closed: tuple[bool, ...]

    def __post_init__(self) -> None:
        circles = np.asarray(self.circles, dtype=float).reshape(-1, 3) if np.size(self.circles) else np.zeros((0, 3))
        lines = tuple(np.asarray(v, dtype=float) for v in self.polylines)
        closed = tuple(bool(c) for c in self.closed)
        if len(lines) != len(closed):
            raise InputError(f"ObstacleSet: {len(lines)} polylines but {len(closed)} closed flags")
        if len(circles) > 0xFFFF or len(lines) > 0xFFFF:
            raise InputError(f"ObstacleSet holds at most 65535 circles and polylines, got {len(circles)}, {len(lines)}")
        for i, (v, c) in enumerate(zip(lines, closed, strict=True)):
            if v.ndim != 2 or v.shape[1] != 2 or not (3 if c else 2) <= len(v) <= 0xFFFF:
                raise InputError(f"ObstacleSet.polylines[{i}] must be (V, 2) with V ≥ {3 if c else 2}, got {v.shape}")
        object.__setattr__(self, "circles", circles)
        object.__setattr__(self, "polylines", lines)
        object.__setattr__(self, "closed", closed)

    @classmethod
    def of(cls, obstacles: Obstacles) -> ObstacleSet:
        """The set of planner.obstacles.Obstacles (its segments joined back into vertex lists)."""
        n_c = len(obstacles.radii)
        lines = []
        for j, is_closed in enumerate(obstacles.closed):
            seg = obstacles.segments[obstacles.owner == n_c + j]
            lines.append(seg[:, 0] if is_closed else np.concatenate([seg[:, 0], seg[-1:, 1]]))
        return cls(np.column_stack([obstacles.centres, obstacles.radii]), tuple(lines), tuple(obstacles.closed))

    def obstacles(self) -> Obstacles:
        """As planner.obstacles.Obstacles (circles, then polygons and walls)."""
        polygons = [v for v, c in zip(self.polylines, self.closed, strict=True) if c]
        walls = [v for v, c in zip(self.polylines, self.closed, strict=True) if not c]
        try:
            return Obstacles.build([tuple(c) for c in self.circles], polygons, walls)
        except ValueError as exc:
            raise InputError(f"ObstacleSet: {exc}") from None

    @property
    def size(self) -> int:
        """Encoded size [bytes]."""
        return HEADER.size + 4 + 24 * len(self.circles) + sum(3 + 16 * len(v) for v in self.polylines)

    def encode(self) -> bytes:
        """The wire bytes (class docstring)."""
        table = np.array(
            [(len(v), c) for v, c in zip(self.polylines, self.closed, strict=True)],
            dtype=[("n", "<u2"), ("closed", "u1")],
        )
        verts = np.concatenate(self.polylines) if self.polylines else np.zeros((0, 2))
        return b"".join(
            [
                struct.pack("<BBHH", self.TYPE_ID, self.VERSION, len(self.circles), len(self.polylines)),
                self.circles.astype("<f8").tobytes(),
                table.tobytes(),
                verts.astype("<f8").tobytes(),
            ]
        )

    @classmethod
    def decode(cls, payload: Any) -> ObstacleSet:
        """Parse wire bytes; InputError on the wrong type, version or size."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        r = _Reader(buf, cls.__name__)
        n_c, n_p = r.take("HH", "counts")
        if n_c > MAX_CIRCLES or n_p > MAX_POLYLINES:
            raise _bad(
                cls, "counts", f"are {n_c} circles and {n_p} polylines, beyond {MAX_CIRCLES} and {MAX_POLYLINES}"
            )
        circles = r.array("<f8", 3 * n_c, "circles").reshape(n_c, 3)
        table = r.array("u1", 3 * n_p, "polylines").reshape(n_p, 3)
        counts = table[:, 0].astype(np.int64) | (table[:, 1].astype(np.int64) << 8)
        if int(counts.sum()) > MAX_VERTICES:
            raise _bad(cls, "polylines", f"hold {int(counts.sum())} vertices, beyond {MAX_VERTICES}")
        if np.any(table[:, 2] > 1):
            raise _bad(cls, "polylines", "has a closed flag that is neither 0 nor 1")
        verts = r.array("<f8", 2 * int(counts.sum()), "vertices").reshape(-1, 2)
        r.end()
        _finite(cls, "circles", circles[:, :2], WORLD_M)
        _finite(cls, "circles", circles[:, 2], WORLD_M)
        if np.any(circles[:, 2] <= 0):
            raise _bad(cls, "circles", "has a radius that is not positive")
        _finite(cls, "vertices", verts, WORLD_M)
        return cls(circles, tuple(np.split(verts, np.cumsum(counts)[:-1])) if n_p else (), tuple(table[:, 2] != 0))


_ROUTE_HEAD = struct.Struct("<BBIdH")  # type, version, route_id, speed, W


@register(10)
@dataclass(frozen=True, eq=False)
class RouteDef:
    """A navigation route, on fleet/route (1 Hz): header then the (W, 2) waypoints as f64, row-major.

    route_id : ≥ 1, the id MissionState.route_id refers to; speed : the virtual leader's [m/s];
    waypoints (W, 2) [m, world], 2 ≤ W ≤ 65535. Checked as a planner.trajectory.Route on construction; `route`
    is that Route.
    """

    TYPE_ID: ClassVar[int]
    VERSION: ClassVar[int] = 1
    route_id: int
    speed: float
    waypoints: Array
    route: Route = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = np.asarray(self.waypoints, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2 or not 2 <= len(pts) <= 0xFFFF:
            raise InputError(f"RouteDef.waypoints must be (W, 2) with 2 ≤ W ≤ 65535, got shape {pts.shape}")
        if not 0 < int(self.route_id) <= 0xFFFFFFFF:
            raise InputError(f"RouteDef.route_id must be within 1..2**32-1 (0 means no route), got {self.route_id}")
        try:
            speed = float(self.speed)
        except (TypeError, ValueError):
            raise InputError(f"RouteDef.speed must be a number of m/s, got {self.speed!r}") from None
        try:
            route = Route(pts, speed)
        except InputError as exc:
            raise InputError(f"RouteDef: {exc}") from None
        object.__setattr__(self, "route_id", int(self.route_id))
        object.__setattr__(self, "speed", speed)
        object.__setattr__(self, "waypoints", pts)
        object.__setattr__(self, "route", route)

    @classmethod
    def of(cls, route_id: int, route: Route) -> RouteDef:
        """The definition of planner.trajectory.Route `route` under `route_id` (its heading is not sent)."""
        return cls(route_id, route.speed, route.waypoints)

    @property
    def size(self) -> int:
        """Encoded size [bytes]."""
        return _ROUTE_HEAD.size + 16 * len(self.waypoints)

    def encode(self) -> bytes:
        """The wire bytes: header then the waypoints."""
        head = _ROUTE_HEAD.pack(self.TYPE_ID, self.VERSION, self.route_id, self.speed, len(self.waypoints))
        return head + self.waypoints.astype("<f8").tobytes()

    @classmethod
    def decode(cls, payload: Any) -> RouteDef:
        """Parse wire bytes; InputError on the wrong type, version or size, or an invalid route."""
        buf = _as_bytes(payload)
        _check_header(buf, cls)
        r = _Reader(buf, cls.__name__)
        route_id, speed, w = r.take("IdH", "route_id")
        if speed > MAX_SPEED:  # not positive or NaN: Route says so
            raise _bad(cls, "speed", f"is {speed} m/s, beyond {MAX_SPEED:g}")
        pts = r.array("<f8", 2 * w, "waypoints").reshape(w, 2)
        r.end()
        _finite(cls, "waypoints", pts, WORLD_M)
        return cls(route_id, speed, pts)


@register(9)
@dataclass(frozen=True)
class PlannerDiag(FixedMessage):
    """One planner tick, on fleet/diag/<drone> (world frame, m/s, m/s²).


    drone_id, seq  : the drone's index and the planner's tick counter; stamp_ns : when sent [ns, monotonic]
    frame          : mocap frame of the SwarmState used (0 before any)
    state_age_ms   : age of that state at the tick [ms]; compute_us : time in planner.plan.plan [µs]
    choice, sweeps : PlanResult's (−1 and 0 when no plan ran); u_star, v_cmd (2,) : PlanResult's
    rc             : the sticks a b c d of this tick (zeros when stale)
    terms          : the chosen candidate's energy terms in TERMS order (planner.plan.TERMS)
    stale, enabled : inputs were stale; the rc gate was open (mode PLANNER)
    errors         : ticks so far that failed with an exception (each sent rc 0 0 0 0 instead)
    malformed      : inputs skipped so far as malformed (InputError at decode or when applied)
    The tick's other inputs, so that a recording replays it exactly (fleet.offline.replan; the frame and mission are
    logged by the manager):
    mission_seq    : seq of the MissionState used (0: none); ages : (state age [ms], mission age [s]) as judged
    u_last         : the planner's last acceleration entering the tick [m/s²]; yaw : own mocap yaw [rad] (NaN: no
                     record); yaw_ref : the held heading entering the tick [rad] (NaN: not set yet)
    q_peak         : max_a Q_i(a) of the final marginal (NaN when no plan ran)
    have           : bit 0 the mission's shape was known, bit 1 its route
    obstacles_crc  : zlib.crc32 of the ObstacleSet payload in use (0: none received)
    link_delay_s   : the radio's one-way delay [s] the tick predicted its states ahead by, beside the state age
    """

    VERSION: ClassVar[int] = 3
    TERMS: ClassVar = TERMS
    LAYOUT: ClassVar = (
        ("drone_id", "H"),
        ("seq", "I"),
        ("stamp_ns", "Q"),
        ("frame", "I"),
        ("state_age_ms", "f"),
        ("compute_us", "f"),
        ("choice", "h"),
        ("sweeps", "H"),
        ("u_star", "2f"),
        ("v_cmd", "2f"),
        ("rc", "4h"),
        ("terms", f"{len(TERMS)}f"),
        ("stale", "?"),
        ("enabled", "?"),
        ("errors", "I"),
        ("malformed", "I"),
        ("mission_seq", "I"),
        ("ages", "2d"),
        ("u_last", "2d"),
        ("yaw", "d"),
        ("yaw_ref", "d"),
        ("q_peak", "f"),
        ("have", "B"),
        ("obstacles_crc", "I"),
        ("link_delay_s", "d"),
    )
    drone_id: int
    seq: int
    stamp_ns: int
    frame: int
    state_age_ms: float
    compute_us: float
    choice: int
    sweeps: int
    u_star: tuple[float, float]
    v_cmd: tuple[float, float]
    rc: tuple[int, int, int, int]
    terms: tuple[float, ...]
    stale: bool
    enabled: bool
    errors: int = 0
    malformed: int = 0
    mission_seq: int = 0
    ages: tuple[float, float] = (float("nan"), float("nan"))
    u_last: tuple[float, float] = (0.0, 0.0)
    yaw: float = float("nan")
    yaw_ref: float = float("nan")
    q_peak: float = float("nan")
    have: int = 0
    obstacles_crc: int = 0
    link_delay_s: float = 0.0

    def _validate(self) -> None:
        cls = type(self)
        _drone_id(cls, "drone_id", self.drone_id)
        if not 0.0 <= self.link_delay_s <= 10.0:
            raise _bad(cls, "link_delay_s", f"is {self.link_delay_s}, not within 0..10 s")
        for name in ("u_star", "v_cmd", "compute_us", "state_age_ms"):
            _finite(cls, name, getattr(self, name), math.inf)
        if any(math.isnan(t) for t in self.terms):
            raise _bad(cls, "terms", "holds NaN")
        if any(abs(v) > RC_LIMIT for v in self.rc):
            raise _bad(cls, "rc", f"is {self.rc}, beyond ±{RC_LIMIT}")
