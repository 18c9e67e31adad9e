"""The lab config (TOML): load, validate, explain errors; `tello-fleet init` writes a commented example.

`load(path)` reads the file with tomllib, validates it with pydantic (the schema: the frozen dataclasses for
the sections, TypedDicts for the other tables) and builds the config. Every problem raises ConfigError
"<file>: <dotted.key>: <reason>" (e.g. `lab.toml: drones[2].address: '300.1.1.1' is not an IPv4 address`,
array indices from 0): unknown keys (listing the known ones), wrong types and impossible values, among them
duplicate drone names, addresses or bodies, start positions outside the geofence, a flight height above the
ceiling, planner overrides GRFParams does not know, and shape images that do not exist (paths relative to
the config file). A drone's address is HOST (a real Tello, port 8889) or HOST:PORT (a simulated one).
World frame Z-up (x forward, y left), metres, seconds; headings in the file are degrees, radians inside.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import date, datetime
from functools import cache, cached_property
from importlib import resources
from pathlib import Path
from string import Template
from typing import Annotated, Any, Literal, NotRequired

import numpy as np
import numpy.typing as npt
from pydantic import AfterValidator, ConfigDict, Discriminator, Field, Tag, TypeAdapter, ValidationError, with_config
from typing_extensions import TypedDict, is_typeddict  # pydantic needs typing_extensions' TypedDict before 3.12

from common.addresses import AddressError, parse_ipv4, parse_port
from common.addresses import parse_address as parse_address_text
from fleet.hub.mission import FollowRoute, Form, Hold, Land, MissionPlan, ShapeSource, Step, TakeOff
from fleet.node.rc import RcGains
from mocap.frame_source import SourceSpec
from mocap.kinds import KINDS, check
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.params import GRFParams, preset
from planner.shapes import RegionView, check_stencil
from planner.trajectory import Route, SCurve, Static
from tello import response

VERSION = 1  # the `version` key of the file
TELLO_PORT = 8889
_NAME_RE = re.compile(r"^[A-Za-z0-9_-]+$")  # a bare TOML key (calibration tables) and a zenoh key chunk


class ConfigError(InputError):
    """A bad lab config: `source` (the file), `key` (dotted, '' for the whole file) and `reason`."""

    def __init__(self, source: str, key: str, reason: str) -> None:
        self.source, self.key, self.reason = source, key, reason
        super().__init__(f"{source}: {key}: {reason}" if key else f"{source}: {reason}")


class FieldError(InputError):
    """An impossible value in a config dataclass; `field` names it (dotted below the dataclass)."""

    def __init__(self, field: str, reason: str) -> None:
        self.field, self.reason = field, reason
        super().__init__(f"{field}: {reason}")


# ------------------------------------------------------------------------------------------ the dataclasses


def _ipv4(name: str, text: str, *, multicast: bool = False) -> None:
    try:
        parse_ipv4(text, multicast=multicast)
    except AddressError as exc:
        raise FieldError(name, str(exc)) from None


def _port(name: str, port: int) -> None:
    try:
        parse_port(port)
    except AddressError as exc:
        raise FieldError(name, str(exc)) from None


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise FieldError(name, f"must be positive, got {value!r}")


def parse_address(text: str) -> tuple[str, int]:
    """'HOST' → (HOST, 8889), a real Tello; 'HOST:PORT' → (HOST, PORT), a simulated one. HOST is IPv4."""
    try:
        return parse_address_text(text, TELLO_PORT, version=4)
    except AddressError as exc:
        raise FieldError("address", str(exc)) from None


@dataclass(frozen=True)
class DroneConfig:
    """One drone: `name`, Tello address (host, port), rigid `body` (Motive name or streaming id), `start`
    (x, y) [m] where it stands before take-off, rc gains (from [rc] and its [calibration.<name>] table) and
    the calibration values themselves (gain_xy, tau_xy, delay_xy, …; see fleet.hub.calibrate)."""

    name: str
    host: str
    port: int
    body: str | int
    start: tuple[float, float]
    rc: RcGains = field(default_factory=RcGains)
    calibration: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not _NAME_RE.match(self.name):
            raise FieldError("name", f"{self.name!r} must be letters, digits, '_' or '-'")
        _ipv4("address", self.host)
        _port("address", self.port)
        if self.body == "" or (isinstance(self.body, int) and self.body < 0):
            raise FieldError("body", f"must be a rigid body name or a streaming id ≥ 0, got {self.body!r}")

    @property
    def address(self) -> str:
        """'host:port'."""
        return f"{self.host}:{self.port}"


@dataclass(frozen=True)
class MocapConfig:
    """The motion-capture system and how to reach it (mocap.kinds opens it).

    kind      : 'natnet' (OptiTrack Motive through this package's NatNet client) or 'libmotioncapture' (the
                motioncapture package: `system` names its backend — optitrack, vicon, qualisys, vrpn, …)
    server    : the mocap host; interface: this computer's address on the mocap network
    transport, multicast_group, data_port : NatNet's unicast, or multicast to the group (Motive's Transmission Type)
    command_port : NatNet's command port (libmotioncapture's optitrack: port_command)
    up_axis   : the streamed up axis, 'y' (Motive's default) or 'z' (Vicon, Qualisys, Motive set to Z up)
    options   : more libmotioncapture settings, strings passed on as they are (e.g. qualisys port = "22222")
    """

    kind: str = "natnet"
    server: str = "127.0.0.1"
    interface: str = "127.0.0.1"
    transport: str = "unicast"
    multicast_group: str = "239.255.42.99"
    command_port: int = 1510
    data_port: int = 1511
    up_axis: str = "y"
    system: str = "optitrack"
    options: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise FieldError("kind", f"must be one of {', '.join(map(repr, KINDS))}, got {self.kind!r}")
        _ipv4("server", self.server)
        _ipv4("interface", self.interface)
        if self.transport not in ("unicast", "multicast"):
            raise FieldError("transport", f"must be 'unicast' or 'multicast', got {self.transport!r}")
        _ipv4("multicast_group", self.multicast_group, multicast=True)
        _port("command_port", self.command_port)
        _port("data_port", self.data_port)
        if self.up_axis not in ("y", "z"):
            raise FieldError("up_axis", f"must be 'y' or 'z', got {self.up_axis!r}")
        try:  # the kind's own check: a backend the installed package lacks
            check(self.spec())
        except InputError as exc:
            raise FieldError("system" if self.kind == "libmotioncapture" else "kind", str(exc)) from None

    @property
    def group(self) -> str | None:
        """The multicast group to join, None for unicast."""
        return self.multicast_group if self.transport == "multicast" else None

    def spec(self) -> SourceSpec:
        """What mocap.kinds.open_source opens."""
        return SourceSpec(
            self.kind,
            self.server,
            self.interface,
            self.command_port,
            self.data_port,
            self.group,
            self.up_axis,
            self.system,
            dict(self.options),
        )


@dataclass(frozen=True)
class ZenohConfig:
    """The fleet hub's zenoh endpoint (every process connects to it, mutual TLS), the transport lease [ms] and the
    lab's certificate directory (fleet.wire.certs; relative to the config file's directory once loaded)."""

    endpoint: str = "tls/127.0.0.1:7447"
    lease_ms: int = 1000
    cert_dir: str = "certs"

    def __post_init__(self) -> None:
        from fleet.wire.bus import MAX_LEASE_MS, check_endpoint  # imports zenoh

        try:
            check_endpoint(self.endpoint)
        except InputError as exc:
            raise FieldError("endpoint", str(exc)) from None
        if not self.endpoint.startswith("tls/"):
            raise FieldError(
                "endpoint", f"must be a tls/ endpoint (every zenoh link is mutual TLS), got {self.endpoint!r}"
            )
        if not self.cert_dir.strip():
            raise FieldError("cert_dir", "must name the certificate directory (`tello-fleet certs DIR` makes one)")
        if Path(self.cert_dir).exists() and not Path(self.cert_dir).is_dir():
            raise FieldError("cert_dir", f"{self.cert_dir} is not a directory")
        if not 1 <= self.lease_ms <= MAX_LEASE_MS:
            raise FieldError("lease_ms", f"must be within 1..{MAX_LEASE_MS}, got {self.lease_ms}")


@dataclass(frozen=True)
class Geofence:
    """An axis-aligned box lo (3,) .. hi (3,) [m, world]; outside it a drone is stopped and landed."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def contains(self, points: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """(N,) whether each point (N, 3) — or (N, 2), planar only — lies inside (boundary included)."""
        p = np.asarray(points, dtype=float)
        p = p.reshape(1, -1) if p.ndim == 1 else p
        d = p.shape[1]
        return np.all((p >= np.array(self.lo[:d])) & (p <= np.array(self.hi[:d])), axis=1)


MAX_ROOM_M = 100.0  # the longest side of an arena [m]: a larger one is a typo, and would switch the geofence off
MAX_CEILING_M = 10.0


@dataclass(frozen=True)
class ArenaConfig:
    """The flyable room: x and y (min, max) [m], `ceiling` [m]; the geofence is the room shrunk by
    `geofence_margin` [m] in x and y, up to the ceiling; drones fly at `flight_height` [m]."""

    x: tuple[float, float]
    y: tuple[float, float]
    ceiling: float = 2.5
    flight_height: float = 1.0
    geofence_margin: float = 0.3

    def __post_init__(self) -> None:
        for name in ("x", "y"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise FieldError(name, f"must be (min, max) with min < max, got {[lo, hi]}")
            if hi - lo > MAX_ROOM_M:
                raise FieldError(name, f"spans {hi - lo:g} m, more than a room's {MAX_ROOM_M:g} m, got {[lo, hi]}")
        _positive(self, "ceiling", "flight_height")
        if self.ceiling > MAX_CEILING_M:
            raise FieldError(
                "ceiling", f"must be at most {MAX_CEILING_M:g} m (the geofence's top), got {self.ceiling!r}"
            )
        if self.flight_height >= self.ceiling:
            raise FieldError("flight_height", f"{self.flight_height} m is not below the ceiling ({self.ceiling} m)")
        half = min(self.x[1] - self.x[0], self.y[1] - self.y[0]) / 2
        if not 0 <= self.geofence_margin < half:
            raise FieldError(
                "geofence_margin", f"must be within [0, {half:g}) m (half the room), got {self.geofence_margin}"
            )

    @property
    def geofence(self) -> Geofence:
        m = self.geofence_margin
        return Geofence((self.x[0] + m, self.y[0] + m, -math.inf), (self.x[1] - m, self.y[1] - m, self.ceiling))


MAX_RATE_HZ = 60.0
MAX_K = 16  # neighbours of a clique: its tables and sweeps cost grows with k


@dataclass(frozen=True)
class PlannerConfig:
    """GRF planner: a planner.params preset with `overrides` (GRFParams field → value), the planning rate
    [Hz] and k of the k-nearest-neighbour graph (GRFParams.k_neighbours)."""

    preset: str = "real-cal"
    overrides: Mapping[str, object] = field(default_factory=dict)
    rate_hz: float = 20.0
    k_neighbours: int = 3

    def __post_init__(self) -> None:
        _positive(self, "rate_hz")
        if self.rate_hz > MAX_RATE_HZ:
            raise FieldError(
                "rate_hz",
                f"must be at most {MAX_RATE_HZ:g} Hz (a planner plans on every other frame of a 120 Hz mocap at "
                f"most), got {self.rate_hz!r}",
            )
        if not 0 <= self.k_neighbours <= MAX_K:
            raise FieldError("k_neighbours", f"must be within 0..{MAX_K}, got {self.k_neighbours}")
        try:
            base = preset(self.preset)
        except InputError as exc:
            raise FieldError("preset", str(exc)) from None
        for name, value in self.overrides.items():
            if name == "k_neighbours":
                raise FieldError("overrides.k_neighbours", "set k_neighbours in [planner] itself")
            try:
                base.with_overrides({name: value})
            except InputError as exc:
                raise FieldError(f"overrides.{name}", str(exc)) from None
        try:
            self.params  # noqa: B018 - the overrides together (e.g. delta_u ≤ u_max)
        except InputError as exc:
            raise FieldError("overrides", str(exc)) from None

    @cached_property
    def params(self) -> GRFParams:
        """The preset with the overrides and k_neighbours applied."""
        return preset(self.preset).with_overrides({**self.overrides, "k_neighbours": self.k_neighbours})


# upper bounds of the failsafe times [s]: the link one stays well inside the Tello's own 15 s auto-land
FAILSAFE_MAX_S = {
    "pose_stale_s": 2.0,
    "mocap_stale_s": 2.0,
    "mocap_land_after_s": 10.0,
    "planner_timeout_s": 3.0,
    "hover_then_land_s": 10.0,
    "link_timeout_s": 5.0,
    "land_give_up_s": 120.0,
}


@dataclass(frozen=True)
class FailsafeConfig:
    """Failsafe and pre-flight thresholds (fleet.hub.failsafe). Times [s], battery [%], rates [Hz].

    pose_stale_s        : a drone's body untracked this long is lost (the drone hovers, then lands)
    mocap_stale_s       : no mocap frame this long: the stream is stale (every drone hovers)
    mocap_land_after_s  : the stream stale this long: every drone lands
    planner_timeout_s   : no command from a drone's planner this long: it is hung (the drone hovers, then lands)
    hover_then_land_s   : how long a failsafe hover lasts before the landing
    link_timeout_s      : no reply or state from a drone this long: it is lost (the others avoid it)
    battery_takeoff_min : pre-flight: every battery at least this
    battery_critical    : in flight: a battery at or below this lands its drone
    mocap_rate_band_hz  : pre-flight: the mocap frame rate within (low, high)
    land_give_up_s      : landing at the end is re-sent until the state shows the drone down, or its link has
                          been silent this long
    out_min_free_mb     : pre-flight: the output directory has at least this much free space [MB]
    Every time has an upper bound (FAILSAFE_MAX_S): a huge value would switch its failsafe off.
    """

    pose_stale_s: float = 0.25
    mocap_stale_s: float = 0.25
    mocap_land_after_s: float = 3.0
    planner_timeout_s: float = 0.5
    hover_then_land_s: float = 2.0
    link_timeout_s: float = 1.5
    battery_takeoff_min: float = 40.0
    battery_critical: float = 15.0
    mocap_rate_band_hz: tuple[float, float] = (80.0, 140.0)
    land_give_up_s: float = 10.0
    out_min_free_mb: float = 200.0

    def __post_init__(self) -> None:
        _positive(self, *FAILSAFE_MAX_S)
        for name, bound in FAILSAFE_MAX_S.items():
            if getattr(self, name) > bound:
                raise FieldError(
                    name, f"must be at most {bound:g} s (larger switches the failsafe off), got {getattr(self, name)!r}"
                )
        if not 0 <= self.out_min_free_mb <= 1e6:
            raise FieldError("out_min_free_mb", f"must be within 0..1e6 MB, got {self.out_min_free_mb!r}")
        if self.mocap_land_after_s < self.mocap_stale_s:
            raise FieldError("mocap_land_after_s", f"must be at least mocap_stale_s ({self.mocap_stale_s} s)")
        if not 0 <= self.battery_critical < self.battery_takeoff_min <= 100:
            raise FieldError(
                "battery_critical",
                f"need 0 ≤ battery_critical ({self.battery_critical}) < "
                f"battery_takeoff_min ({self.battery_takeoff_min}) ≤ 100",
            )
        lo, hi = self.mocap_rate_band_hz
        if not 0 <= lo < hi:
            raise FieldError("mocap_rate_band_hz", f"must be (low, high) with 0 ≤ low < high, got {[lo, hi]}")


@dataclass(frozen=True)
class LabConfig:
    """The whole lab: drones, mocap, zenoh, arena, planner, default rc gains, failsafes and the mission.

    source is the file it came from (errors and relative paths name it)."""

    source: str
    drones: tuple[DroneConfig, ...]
    arena: ArenaConfig
    mission: MissionPlan
    mocap: MocapConfig = field(default_factory=MocapConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    rc: RcGains = field(default_factory=RcGains)
    failsafe: FailsafeConfig = field(default_factory=FailsafeConfig)

    def __post_init__(self) -> None:
        if not self.drones:
            raise FieldError("drones", "name at least one drone ([[drones]] tables)")
        fence = self.arena.geofence
        # one host per drone: djitellopy tells drones apart by the IP their replies come from;
        # a body name never equals a body id (str vs int)
        for what, key in (("name", "name"), ("host", "address"), ("body", "body")):
            seen: dict[object, int] = {}
            for i, d in enumerate(self.drones):
                value = getattr(d, what)
                if value in seen:
                    raise FieldError(f"drones[{i}].{key}", f"{what} {value!r} is also drones[{seen[value]}]'s")
                seen[value] = i
        for i, d in enumerate(self.drones):
            if not fence.contains(d.start)[0]:
                raise FieldError(f"drones[{i}].start", f"{list(d.start)} is outside the geofence {_fence_text(fence)}")
        for i, step in enumerate(self.mission.steps):  # the planners' tables of each shape: built in flight
            if isinstance(step, Form):
                try:
                    check_stencil(step.shape.shape, self.planner.params.r_sen)
                except InputError as exc:
                    raise FieldError(f"mission.steps[{i}].cell_size", str(exc)) from None
        if len(self.drones) > 1 and self.planner.k_neighbours == 0:
            raise FieldError("planner.k_neighbours", f"is 0: none of the {len(self.drones)} drones would avoid another")
        period, timeout = 1.0 / self.planner.rate_hz, self.failsafe.planner_timeout_s
        if 2 * period > timeout:
            raise FieldError(
                "planner.rate_hz",
                f"{self.planner.rate_hz:g} Hz plans every {period:.3g} s: fewer than two plans within "
                f"failsafe.planner_timeout_s ({timeout:g} s), so a planner would be judged hung",
            )

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(d.name for d in self.drones)

    def drone(self, name: str) -> DroneConfig:
        """The drone called `name`; InputError listing the names if there is none."""
        for d in self.drones:
            if d.name == name:
                return d
        raise InputError(f"{self.source}: no drone named {name!r}; drones: {', '.join(self.names)}")


def _fence_text(fence: Geofence) -> str:
    return f"x {fence.lo[0]:g}..{fence.hi[0]:g}, y {fence.lo[1]:g}..{fence.hi[1]:g}"


# ------------------------------------------------------------------------------------------ reading TOML
# The file's schema: TypedDicts for the tables that are not dataclasses, the dataclasses above for the sections.
# pydantic validates the whole document (strict types, no unknown keys, finite numbers, the dataclasses'
# __post_init__ checks); _explain turns its first error into "<dotted.key>: <reason>".

_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
_Positive = Annotated[float, Field(gt=0)]
_NonNegative = Annotated[float, Field(ge=0)]
_XY = tuple[float, float]


@with_config(_STRICT)
class _DroneTable(TypedDict):
    name: str
    address: str
    body: str | int
    start: _XY


def _response_value(key: str) -> Any:
    """A float the drone's response key `key` may be (tello.response.problem: τ and dead time in their ranges)."""

    def check(value: float) -> float:
        reason = response.problem(key, value)
        if reason is not None:
            raise ValueError(reason)
        return value

    return Annotated[float, AfterValidator(check)]


@with_config(_STRICT)
class _CalibrationTable(TypedDict, total=False):
    gain_xy: _Positive
    tau_xy: _response_value("tau_xy")  # type: ignore[valid-type]
    delay_xy: _response_value("delay_xy")  # type: ignore[valid-type]
    gain_z: _Positive
    tau_z: _response_value("tau_z")  # type: ignore[valid-type]
    delay_z: _response_value("delay_z")  # type: ignore[valid-type]
    gain_yaw: _Positive
    tau_yaw: _response_value("tau_yaw")  # type: ignore[valid-type]
    delay_yaw: _response_value("delay_yaw")  # type: ignore[valid-type]
    calibrated_at: datetime | date | str


@with_config(_STRICT)
class _ObstacleTable(TypedDict, total=False):
    circles: list[tuple[float, float, float]]
    polygons: list[list[_XY]]
    walls: list[list[_XY]]


def _kind(default: str | None) -> Callable[[object], str | None]:
    """A pydantic discriminator: the table's `kind` (`default` when absent)."""
    return lambda value: value.get("kind", default) if isinstance(value, dict) else None


@with_config(_STRICT)
class _StaticTable(TypedDict):
    kind: NotRequired[Literal["static"]]


@with_config(_STRICT)
class _RouteTable(TypedDict):
    kind: Literal["route"]
    waypoints: list[_XY]
    speed: float


@with_config(_STRICT)
class _SCurveTable(TypedDict):
    kind: Literal["scurve"]
    end: _XY
    speed: float
    amplitude: float


_Trajectory = Annotated[
    Annotated[_StaticTable, Tag("static")]
    | Annotated[_RouteTable, Tag("route")]
    | Annotated[_SCurveTable, Tag("scurve")],
    Discriminator(_kind("static")),
]


@with_config(_STRICT)
class _TakeOffStep(TypedDict):
    kind: Literal["takeoff"]
    height: NotRequired[float]


@with_config(_STRICT)
class _FormStep(TypedDict):
    kind: Literal["form"]
    text: NotRequired[str]
    image: NotRequired[str]
    size: float
    cell_size: NotRequired[float]
    centre: _XY
    heading_deg: NotRequired[float]
    trajectory: NotRequired[_Trajectory]
    hold_s: float
    obstacles: NotRequired[_ObstacleTable]


@with_config(_STRICT)
class _HoldStep(TypedDict):
    kind: Literal["hold"]
    seconds: float


@with_config(_STRICT)
class _RouteStep(TypedDict):
    kind: Literal["route"]
    waypoints: list[_XY]
    speed: float
    obstacles: NotRequired[_ObstacleTable]


@with_config(_STRICT)
class _LandStep(TypedDict):
    kind: Literal["land"]


_Step = Annotated[
    Annotated[_TakeOffStep, Tag("takeoff")]
    | Annotated[_FormStep, Tag("form")]
    | Annotated[_HoldStep, Tag("hold")]
    | Annotated[_RouteStep, Tag("route")]
    | Annotated[_LandStep, Tag("land")],
    Discriminator(_kind(None)),
]


@with_config(_STRICT)
class _MissionTable(TypedDict):
    steps: list[_Step]


@with_config(_STRICT)
class _LabFile(TypedDict):
    version: NotRequired[int]
    drones: list[_DroneTable]
    mocap: NotRequired[MocapConfig]
    zenoh: NotRequired[ZenohConfig]
    arena: ArenaConfig
    planner: NotRequired[PlannerConfig]
    rc: NotRequired[RcGains]
    failsafe: NotRequired[FailsafeConfig]
    mission: _MissionTable
    calibration: NotRequired[dict[str, _CalibrationTable]]


@cache
def _schema() -> TypeAdapter[_LabFile]:
    return TypeAdapter(_LabFile)


class _Bad(Exception):
    """A problem at a dotted key, before the file name is known."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(key, reason)
        self.key, self.reason = key, reason


def _key(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _type_name(value: object) -> str:
    return {
        bool: "a boolean",
        int: "an integer",
        float: "a number",
        str: "a string",
        list: "an array",
        dict: "a table",
        type(None): "nothing",
    }.get(type(value), type(value).__name__)


_WORDS = {
    str: "a string",
    int: "an integer",
    float: "a number",
    bool: "a boolean",
    datetime: "a date-time",
    date: "a date",
}
_EXPECTED = {
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "string_type": "a string",
    "bool_type": "a boolean",
    "list_type": "an array",
    "tuple_type": "an array",
    "dict_type": "a table",
    "dataclass_type": "a table",
    "model_type": "a table",
    "literal_error": "one of the listed words",
}


def _strip(typ: Any) -> Any:
    """The type under Annotated and NotRequired."""
    while typing.get_origin(typ) in (Annotated, NotRequired):
        typ = typing.get_args(typ)[0]
    return typ


def _branches(typ: Any) -> dict[object, Any] | None:
    """A union's branches by the tag pydantic puts in an error's location (Tag, else the type's name)."""
    typ = typ if typing.get_origin(typ) is not NotRequired else typing.get_args(typ)[0]
    if typing.get_origin(typ) is Annotated:
        typ = typing.get_args(typ)[0]
    if typing.get_origin(typ) not in (typing.Union, types.UnionType):
        return None
    out = {}
    for arg in typing.get_args(typ):
        tags = [m.tag for m in getattr(arg, "__metadata__", ()) if isinstance(m, Tag)]
        out[tags[0] if tags else _strip(arg).__name__] = _strip(arg)
    return out


def _fields(typ: Any) -> dict[str, Any] | None:
    """A table type's keys and their types, in order (TypedDict or dataclass)."""
    if is_typeddict(typ):
        return typing.get_type_hints(typ, include_extras=True)
    if dataclasses.is_dataclass(typ):
        hints = typing.get_type_hints(typ, include_extras=True)
        return {f.name: hints[f.name] for f in dataclasses.fields(typ) if f.init}
    return None


def _locate(doc: object, loc: Sequence[object]) -> tuple[str, Any, object, Any]:
    """An error location → (dotted key, its type, its value in `doc`, the union it went through or None)."""
    typ: Any = _LabFile
    value, key, union = doc, "", None
    for part in loc:
        branches = _branches(typ)
        if branches is not None and part in branches:
            typ, union = branches[part], branches
            continue
        typ = _strip(typ)
        origin, args = typing.get_origin(typ), typing.get_args(typ)
        if isinstance(part, int):
            key += f"[{part}]"
            fixed = origin is tuple and Ellipsis not in args
            typ = (args[part] if part < len(args) else Any) if fixed else args[0] if args else Any
            value = value[part] if isinstance(value, list) and part < len(value) else None
        else:
            key = _key(key, str(part))
            fields = _fields(typ)
            typ = fields.get(str(part), Any) if fields is not None else args[1] if len(args) == 2 else Any
            value = value.get(part) if isinstance(value, dict) else None
    return key, _strip(typ), value, union


def _explain(doc: object, error: Mapping[str, Any]) -> _Bad:
    """A pydantic error from validating `doc` as the key and reason a person reads."""
    kind, loc, ctx = error["type"], tuple(error["loc"]), error.get("ctx") or {}
    key, typ, value, union = _locate(doc, loc)
    if kind in ("extra_forbidden", "unexpected_keyword_argument"):
        known = _fields(_locate(doc, loc[:-1])[1]) or {}
        return _Bad(key, f"unknown key; known: {', '.join(known) or '(none)'}")
    if kind == "missing" or kind in ("too_short", "too_long"):
        if kind == "missing" and loc and isinstance(loc[-1], int):
            key, typ, value, _ = _locate(doc, loc[:-1])
        if typing.get_origin(typ) is tuple and isinstance(value, list):
            return _Bad(key, f"must be an array of {len(typing.get_args(typ))}, got {len(value)} ({value!r})")
        return _Bad(key, "is required")
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        tags = ", ".join(str(t) for t in _branches(typ) or ())
        if kind == "union_tag_not_found":
            return _Bad(_key(key, "kind"), f"is required (one of {tags})")
        return _Bad(_key(key, "kind"), f"must be one of {tags}, got {ctx.get('tag')!r}")
    if kind in ("value_error", "assertion_error") and isinstance(ctx.get("error"), Exception):
        exc = ctx["error"]
        if isinstance(exc, FieldError):
            return _Bad(_key(key, exc.field), exc.reason)
        return _named(key, tuple(_fields(typ) or ()), exc)
    if kind == "finite_number":
        return _Bad(key, f"must be finite, got {value!r}")
    if kind == "greater_than":
        gt = ctx.get("gt")
        return _Bad(key, f"must be positive, got {value!r}" if gt == 0 else f"must be > {gt:g}, got {value!r}")
    if kind == "greater_than_equal":
        return _Bad(key, f"must be ≥ {ctx.get('ge'):g}, got {value!r}")
    if union is not None and all(b in _WORDS for b in union.values()):
        words = [_WORDS[b] for b in union.values()]
        expected = " or ".join(words) if len(words) < 3 else f"{', '.join(words[:-1])} or {words[-1]}"
        return _Bad(key, f"must be {expected}, got {_type_name(value)} ({value!r})")
    if kind in _EXPECTED:
        return _Bad(key, f"must be {_EXPECTED[kind]}, got {_type_name(value)} ({value!r})")
    return _Bad(key, f"{error['msg']} ({value!r})")


# ------------------------------------------------------------------------------------------ building the config
# From the validated document: what needs more than one key (addresses, calibrated gains, shapes, the geofence).


def _named(path: str, names: Sequence[str], exc: Exception) -> _Bad:
    """An error of a constructor whose message names its argument ('hold_s must be …'): at the first named."""
    text = str(exc)
    hits = [(m.start(), n) for n in names if (m := re.search(rf"(?<!\w){re.escape(n)}(?!\w)", text))]
    if not hits:
        return _Bad(path, text)
    name = min(hits)[1]
    return _Bad(_key(path, name), text.removeprefix(f"{name} "))


def _drones(
    tables: Sequence[Mapping[str, Any]], calibration: Mapping[str, Mapping[str, Any]], rc: RcGains
) -> tuple[DroneConfig, ...]:
    out = []
    for i, t in enumerate(tables):
        path = f"drones[{i}]"
        try:
            host, port = parse_address(t["address"])
        except FieldError as exc:
            raise _Bad(_key(path, "address"), exc.reason) from None
        cal = {k: v for k, v in calibration.get(t["name"], {}).items() if k != "calibrated_at"}
        gains = (
            RcGains.from_calibration(cal["gain_xy"], k_z=rc.k_z, k_yaw=rc.k_yaw, rc_max=rc.rc_max)
            if "gain_xy" in cal
            else rc
        )
        try:
            out.append(DroneConfig(t["name"], host, port, t["body"], t["start"], gains, cal))
        except FieldError as exc:
            raise _Bad(_key(path, exc.field), exc.reason) from None
    return tuple(out)


def _obstacles(t: Mapping[str, Any] | None, path: str) -> Obstacles:
    """{circles = [[x, y, r], …], polygons = [[[x, y], …], …], walls = [[[x, y], …], …]}."""
    if t is None:
        return Obstacles.empty()
    try:
        return Obstacles.build(**{k: t.get(k, []) for k in ("circles", "polygons", "walls")})
    except ValueError as exc:  # "obstacle circle …", "obstacle polygon 2 …": the key is the plural
        kind = next((k for k in ("circles", "polygons", "walls") if f"obstacle {k[:-1]}" in str(exc)), None)
        raise _Bad(_key(path, kind) if kind else path, str(exc)) from None


def _trajectory(t: Mapping[str, Any] | None, path: str, centre: tuple[float, float], heading: float) -> Static | Route:
    """{kind = "static"} (the default) | {kind = "route", waypoints, speed} |
    {kind = "scurve", end, speed, amplitude}."""
    kind = (t or {}).get("kind", "static")
    try:
        if kind == "static":
            return Static(np.array(centre), heading)
        assert t is not None
        if kind == "route":
            return Route(np.array([centre, *t["waypoints"]]), t["speed"], heading)
        return SCurve(np.array(centre), np.array(t["end"]), t["speed"], t["amplitude"], heading)
    except InputError as exc:
        raise _named(path, tuple(t or ()), exc) from None


def _step(t: Mapping[str, Any], path: str, arena: ArenaConfig, base_dir: Path) -> Step:
    kind = t["kind"]
    fence = arena.geofence
    try:
        if kind == "takeoff":
            height = t.get("height", arena.flight_height)
            if height >= arena.ceiling:
                raise _Bad(_key(path, "height"), f"{height} m is not below the ceiling ({arena.ceiling} m)")
            return TakeOff(height)
        if kind == "hold":
            return Hold(t["seconds"])
        if kind == "land":
            return Land()
        obstacles = _obstacles(t.get("obstacles"), _key(path, "obstacles"))
        if kind == "route":
            route = Route(np.array(t["waypoints"]), t["speed"])
            _inside(fence, route.waypoints, _key(path, "waypoints"))
            return FollowRoute(route, obstacles)
        shape = _shape(t, path, base_dir)
        trajectory = _trajectory(
            t.get("trajectory"), _key(path, "trajectory"), t["centre"], math.radians(t.get("heading_deg", 0.0))
        )
        centres = trajectory.waypoints if isinstance(trajectory, Route) else np.array([t["centre"]], dtype=float)
        where = _key(path, "trajectory" if isinstance(trajectory, Route) else "centre")
        _inside(fence, centres, where)
        # every cell at every waypoint (the fence is a box: along the legs too), by the cells' extent at the heading
        cells = RegionView(shape.shape, np.zeros(2), trajectory.pose(0.0)[1]).cells_world()
        low, high = centres + cells.min(axis=0), centres + cells.max(axis=0)
        out = np.flatnonzero(~(fence.contains(low) & fence.contains(high)))
        if len(out):
            i = out[0]
            spans = f"x {_span(low[i, 0], high[i, 0])}, y {_span(low[i, 1], high[i, 1])}"
            raise _Bad(
                where,
                f"the shape (size {shape.size:g} m) centred at {_xy(centres[i])} spans {spans}: outside the "
                f"geofence {_fence_text(fence)}",
            )
        return Form(shape, trajectory, t["hold_s"], obstacles)
    except InputError as exc:
        raise _named(path, tuple(t), exc) from None


def _shape(t: Mapping[str, Any], path: str, base_dir: Path) -> ShapeSource:
    """The form step's shape: `text` or `image` (relative to the config file), `size` and `cell_size` [m]."""
    text, image = t.get("text"), t.get("image")
    if (text is None) == (image is None):
        raise _Bad(path, "a form step needs exactly one of text or image")
    image_path = None
    if image is not None:
        image_path = (base_dir / image).resolve() if not Path(image).is_absolute() else Path(image)
        if not image_path.is_file():
            raise _Bad(_key(path, "image"), f"image file {str(image_path)!r} does not exist")
    source = ShapeSource(t["size"], text, image_path, t.get("cell_size"))
    try:
        source.shape  # noqa: B018 - render now: a bad image or size fails at load
    except InputError as exc:
        bad = _named(path, ("cell_size", "size"), exc)
        if bad.key == path:
            bad = _Bad(_key(path, "text" if text is not None else "image"), bad.reason)
        raise bad from None
    return source


def _xy(point: npt.NDArray[np.float64]) -> list[float]:
    """A point for a message, to four significant digits."""
    return [float(f"{v:.4g}") for v in point]


def _span(lo: float, hi: float) -> str:
    return f"{lo:.4g}..{hi:.4g}"


def _inside(fence: Geofence, points: npt.ArrayLike, key: str) -> None:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.flatnonzero(~fence.contains(pts))
    if len(out):
        raise _Bad(key, f"{pts[out[0]].round(3).tolist()} is outside the geofence {_fence_text(fence)}")


def _lab(doc: dict, source: str, base_dir: Path) -> LabConfig:
    zenoh = doc.get("zenoh")
    if isinstance(zenoh, dict) and isinstance(zenoh.get("cert_dir"), str) and zenoh["cert_dir"].strip():
        doc = {**doc, "zenoh": {**zenoh, "cert_dir": str(base_dir / zenoh["cert_dir"])}}  # relative to the file
    elif zenoh is None or (isinstance(zenoh, dict) and "cert_dir" not in zenoh):
        doc = {**doc, "zenoh": {**(zenoh or {}), "cert_dir": str(base_dir / ZenohConfig.cert_dir)}}
    try:
        v = _schema().validate_json(json.dumps(doc, default=lambda x: x.isoformat()))
    except ValidationError as exc:
        raise _explain(doc, exc.errors()[0]) from None
    if v.get("version", VERSION) != VERSION:
        raise _Bad("version", f"this tello-fleet reads version {VERSION}, got {v['version']}")
    rc = v.get("rc", RcGains())
    calibration = v.get("calibration", {})
    drones = _drones(v["drones"], calibration, rc)
    names = [d.name for d in drones]
    for name in calibration:
        if name not in names:
            raise _Bad(f"calibration.{name}", f"no drone named {name!r}; drones: {', '.join(names)}")
    arena = v["arena"]
    steps = [_step(t, f"mission.steps[{i}]", arena, base_dir) for i, t in enumerate(v["mission"]["steps"])]
    try:
        mission = MissionPlan.compile(steps)
    except InputError as exc:
        raise _Bad("mission.steps", str(exc)) from None
    try:
        return LabConfig(
            source,
            drones,
            arena,
            mission,
            v.get("mocap", MocapConfig()),
            v.get("zenoh", ZenohConfig()),
            v.get("planner", PlannerConfig()),
            rc,
            v.get("failsafe", FailsafeConfig()),
        )
    except FieldError as exc:
        raise _Bad(exc.field, exc.reason) from None


def loads(text: str, source: str = "<string>", base_dir: str | Path = ".") -> LabConfig:
    """A LabConfig from TOML text; `source` names it in errors, relative image paths are under `base_dir`."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, "", f"not valid TOML: {exc}") from None
    try:
        return _lab(doc, source, Path(base_dir))
    except _Bad as bad:
        raise ConfigError(source, bad.key, bad.reason) from None


def load(path: str | Path) -> LabConfig:
    """The lab config in the TOML file at `path`; ConfigError "<file>: <dotted.key>: <reason>" if it is bad."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), "", f"cannot read the lab config: {exc}") from None
    return loads(text, str(path), path.parent)


# ------------------------------------------------------------------------------------------ the example


def example_text(n: int = 10, *, sim: bool = False, spacing: float = 0.5, base_port: int = 12001) -> str:
    """The commented example config (fleet/config_example.toml) for n drones on a line along +y from the origin.

    sim: addresses of `tello-fleet sim-tellos` (drone k on 127.0.0.<k+1>:<base_port + k − 1>) and loopback
    mocap; else placeholder lab addresses (192.168.1.10k) to edit.
    """
    if not 1 <= n <= 250:
        raise InputError(f"number of drones must be within 1..250, got {n}")
    if not (math.isfinite(spacing) and spacing > 0):
        raise InputError(f"drone spacing must be a positive number of metres, got {spacing!r}")
    blocks = []
    for k in range(1, n + 1):
        address = f"127.0.0.{k + 1}:{base_port + k - 1}" if sim else f"192.168.1.{100 + k}"
        blocks.append(
            f'[[drones]]\nname = "tello{k}"\naddress = "{address}"\nbody = "tello{k}"\n'
            f"start = [0.0, {round((k - 1) * spacing, 6)}]\n"
        )
    template = Template(resources.files("fleet.hub").joinpath("config_example.toml").read_text(encoding="utf-8"))
    return template.substitute(
        drones="\n".join(blocks).rstrip("\n"),
        y_max=f"{max(5.5, round((n - 1) * spacing + 1.0, 6)):g}",
        mocap_server="127.0.0.1" if sim else "192.168.1.2",
        mocap_interface="127.0.0.1" if sim else "192.168.1.3",
    )


def dryrun_config(
    n: int, *, spacing: float = 0.5, base_port: int = 12001, calibration: Mapping[str, Mapping[str, float]] = {}
) -> LabConfig:
    """The example config with n simulated drones (`tello-fleet sim-tellos` addresses, loopback mocap) and the
    `[calibration.<drone>]` tables given (drone → key → value), read as a lab file's are."""
    text = example_text(n, sim=True, spacing=spacing, base_port=base_port)
    for drone, values in calibration.items():
        text += f"\n[calibration.{drone}]\n" + "".join(f"{key} = {float(v)!r}\n" for key, v in values.items())
    return loads(text, source="<dry run>")
