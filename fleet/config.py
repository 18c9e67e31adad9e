"""The lab config (TOML): load, validate, explain errors; `tello-fleet init` writes a commented example.

`load(path)` reads the file with tomllib into frozen dataclasses. Every problem raises ConfigError
"<file>: <dotted.key>: <reason>" (e.g. `lab.toml: drones[2].address: '300.1.1.1' is not an IPv4 address`,
array indices from 0): unknown keys (listing the known ones), wrong types and impossible values, among them
duplicate drone names, addresses or bodies, start positions outside the geofence, a flight height above the
ceiling, planner overrides GRFParams does not know, and shape images that do not exist (paths relative to
the config file). A drone's address is HOST (a real Tello, port 8889) or HOST:PORT (a simulated one).
World frame Z-up (x forward, y left), metres, seconds; headings in the file are degrees, radians inside.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from datetime import date
from functools import cached_property
from importlib import resources
from pathlib import Path
from string import Template

import numpy as np
import numpy.typing as npt

from fleet.mission import FollowRoute, Form, Hold, Land, MissionPlan, ShapeSource, Step, TakeOff
from fleet.rc import RcGains
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.params import GRFParams, preset
from planner.trajectory import Route, SCurve, Static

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


def _ipv4(name: str, text: str) -> None:
    try:
        ipaddress.IPv4Address(text)
    except ValueError:
        raise FieldError(name, f"{text!r} is not an IPv4 address") from None


def _port(name: str, port: int) -> None:
    if not 1 <= port <= 65535:
        raise FieldError(name, f"port {port} is not within 1..65535")


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not value > 0:
            raise FieldError(name, f"must be positive, got {value!r}")


def parse_address(text: str) -> tuple[str, int]:
    """'HOST' → (HOST, 8889), a real Tello; 'HOST:PORT' → (HOST, PORT), a simulated one. HOST is IPv4."""
    host, sep, port_text = text.partition(":")
    _ipv4("address", host)
    if not sep:
        return host, TELLO_PORT
    if not port_text.isdigit():
        raise FieldError("address", f"{text!r}: port {port_text!r} is not a number")
    _port("address", int(port_text))
    return host, int(port_text)


@dataclass(frozen=True)
class DroneConfig:
    """One drone: `name`, Tello address (host, port), rigid `body` (Motive name or streaming id), `start`
    (x, y) [m] where it stands before take-off, rc gains (from [rc] and its [calibration.<name>] table) and
    the calibration values themselves (gain_xy, tau_xy, delay_xy, …; see fleet.calibrate)."""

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
    """The NatNet server (Motive) and how to receive from it: unicast, or multicast to `multicast_group`, on
    the local `interface` address; `up_axis` is Motive's streamed up axis ('y' by default, or 'z')."""

    server: str = "127.0.0.1"
    interface: str = "127.0.0.1"
    transport: str = "unicast"
    multicast_group: str = "239.255.42.99"
    command_port: int = 1510
    data_port: int = 1511
    up_axis: str = "y"

    def __post_init__(self) -> None:
        _ipv4("server", self.server)
        _ipv4("interface", self.interface)
        if self.transport not in ("unicast", "multicast"):
            raise FieldError("transport", f"must be 'unicast' or 'multicast', got {self.transport!r}")
        _ipv4("multicast_group", self.multicast_group)
        if not ipaddress.IPv4Address(self.multicast_group).is_multicast:
            raise FieldError("multicast_group", f"{self.multicast_group!r} is not a multicast address (224.0.0.0/4)")
        _port("command_port", self.command_port)
        _port("data_port", self.data_port)
        if self.up_axis not in ("y", "z"):
            raise FieldError("up_axis", f"must be 'y' or 'z', got {self.up_axis!r}")

    @property
    def group(self) -> str | None:
        """The multicast group to join, None for unicast (NatNetClient's multicast_group)."""
        return self.multicast_group if self.transport == "multicast" else None


@dataclass(frozen=True)
class ZenohConfig:
    """The fleet hub's zenoh endpoint (every process connects to it) and the transport lease [ms]."""

    endpoint: str = "tcp/127.0.0.1:7447"
    lease_ms: int = 1000

    def __post_init__(self) -> None:
        from fleet.bus import MAX_LEASE_MS, check_endpoint  # imports zenoh

        try:
            check_endpoint(self.endpoint)
        except InputError as exc:
            raise FieldError("endpoint", str(exc)) from None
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
        _positive(self, "ceiling", "flight_height")
        if self.flight_height >= self.ceiling:
            raise FieldError("flight_height", f"{self.flight_height} m is not below the ceiling ({self.ceiling} m)")
        half = min(self.x[1] - self.x[0], self.y[1] - self.y[0]) / 2
        if not 0 <= self.geofence_margin < half:
            raise FieldError("geofence_margin", f"must be within [0, {half:g}) m (half the room), got {self.geofence_margin}")

    @property
    def geofence(self) -> Geofence:
        m = self.geofence_margin
        return Geofence((self.x[0] + m, self.y[0] + m, -math.inf), (self.x[1] - m, self.y[1] - m, self.ceiling))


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
        if self.k_neighbours < 0:
            raise FieldError("k_neighbours", f"must be zero or more, got {self.k_neighbours}")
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
FAILSAFE_MAX_S = {"pose_stale_s": 2.0, "mocap_stale_s": 2.0, "mocap_land_after_s": 10.0, "planner_timeout_s": 3.0,
                  "hover_then_land_s": 10.0, "link_timeout_s": 5.0, "land_give_up_s": 120.0}


@dataclass(frozen=True)
class FailsafeConfig:
    """Failsafe and pre-flight thresholds (fleet.failsafe). Times [s], battery [%], rates [Hz].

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
                raise FieldError(name, f"must be at most {bound:g} s (larger switches the failsafe off), "
                                 f"got {getattr(self, name)!r}")
        if not 0 <= self.out_min_free_mb <= 1e6:
            raise FieldError("out_min_free_mb", f"must be within 0..1e6 MB, got {self.out_min_free_mb!r}")
        if self.mocap_land_after_s < self.mocap_stale_s:
            raise FieldError("mocap_land_after_s", f"must be at least mocap_stale_s ({self.mocap_stale_s} s)")
        if not 0 <= self.battery_critical < self.battery_takeoff_min <= 100:
            raise FieldError("battery_critical", f"need 0 ≤ battery_critical ({self.battery_critical}) < "
                             f"battery_takeoff_min ({self.battery_takeoff_min}) ≤ 100")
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


class _Bad(Exception):
    """A problem at a dotted key, before the file name is known."""

    def __init__(self, key: str, reason: str) -> None:
        super().__init__(key, reason)
        self.key, self.reason = key, reason


_REQUIRED = object()


def _key(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _type_name(value: object) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(value), type(value).__name__)


def _convert(value: object, typ: object, key: str) -> object:
    """`value` read from TOML as `typ` (float, int, str, bool, tuple[...], list[...], a union, a Mapping)."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if typ is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise _Bad(key, f"must be a number, got {_type_name(value)} ({value!r})")
        if not math.isfinite(value):
            raise _Bad(key, f"must be finite, got {value!r}")
        return float(value)
    if typ in (int, str, bool):
        if type(value) is not typ:
            raise _Bad(key, f"must be {_type_name(typ())}, got {_type_name(value)} ({value!r})")
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            if type(value) is option:
                return value
        raise _Bad(key, f"must be {' or '.join(_type_name(a()) for a in args)}, got {_type_name(value)} ({value!r})")
    if origin is tuple or origin is list:
        if not isinstance(value, list):
            raise _Bad(key, f"must be an array, got {_type_name(value)} ({value!r})")
        if origin is tuple:
            if len(value) != len(args):
                raise _Bad(key, f"must be an array of {len(args)}, got {len(value)} ({value!r})")
            return tuple(_convert(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        return [_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value)]
    if origin is Mapping or typ is Mapping:
        if not isinstance(value, dict):
            raise _Bad(key, f"must be a table, got {_type_name(value)} ({value!r})")
        return dict(value)
    raise TypeError(f"no TOML reader for {typ!r}")  # a bug here, not in the file


class _Table:
    """A TOML table under `path` whose keys must all be among `known` (checked first)."""

    def __init__(self, data: object, path: str, known: Sequence[str]) -> None:
        if not isinstance(data, dict):
            raise _Bad(path, f"must be a table, got {_type_name(data)} ({data!r})")
        for name in data:
            if name not in known:
                raise _Bad(_key(path, name), f"unknown key; known: {', '.join(known) or '(none)'}")
        self.data, self.path = data, path

    def get(self, name: str, typ: object, default: object = _REQUIRED) -> typing.Any:
        if name not in self.data:
            if default is _REQUIRED:
                raise _Bad(_key(self.path, name), "is required")
            return default
        return _convert(self.data[name], typ, _key(self.path, name))


def _blame(path: str, names: Sequence[str], exc: Exception) -> _Bad:
    """A _Bad for an error raised while building something from `names`: at the field the message names first."""
    if isinstance(exc, FieldError):
        return _Bad(_key(path, exc.field), exc.reason)
    text = str(exc)
    hits = [(m.start(), n) for n in names if (m := re.search(rf"(?<!\w){re.escape(n)}(?!\w)", text))]
    if not hits:
        return _Bad(path, text)
    name = min(hits)[1]
    return _Bad(_key(path, name), text.removeprefix(f"{name} "))


def _dataclass(cls: type, data: object, path: str, **fixed: object) -> typing.Any:
    """A config dataclass from a table whose keys are its fields (all but `fixed`); types from the annotations."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init and f.name not in fixed]
    table = _Table({} if data is None else data, path, names)
    kwargs = {n: table.get(n, hints[n]) for n in names if n in table.data}
    missing = [f.name for f in dataclasses.fields(cls) if f.name in names and f.name not in kwargs
               and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    if missing:
        raise _Bad(_key(path, missing[0]), "is required")
    try:
        return cls(**kwargs, **fixed)
    except (InputError, ValueError) as exc:
        raise _blame(path, names, exc) from None


_CAL_KEYS = tuple(f"{q}_{axis}" for axis in ("xy", "z", "yaw") for q in ("gain", "tau", "delay")) + ("calibrated_at",)


def _calibration(data: object, path: str) -> dict[str, float]:
    """A [calibration.<drone>] table: gains and time constants > 0, delays ≥ 0, calibrated_at (a date)."""
    table = _Table(data, path, _CAL_KEYS)
    out: dict[str, float] = {}
    for name in _CAL_KEYS[:-1]:
        value = table.get(name, float, None)
        if value is None:
            continue
        if not (value >= 0 if name.startswith("delay") else value > 0):
            raise _Bad(_key(path, name), f"must be {'≥ 0' if name.startswith('delay') else 'positive'}, got {value}")
        out[name] = value
    stamp = table.data.get("calibrated_at")
    if stamp is not None and not isinstance(stamp, (date, str)):
        raise _Bad(_key(path, "calibrated_at"), f"must be a date-time, got {_type_name(stamp)} ({stamp!r})")
    return out


def _drones(data: list, calibration: Mapping[str, dict[str, float]], rc: RcGains) -> tuple[DroneConfig, ...]:
    out = []
    for i, raw in enumerate(data):
        path = f"drones[{i}]"
        t = _Table(raw, path, ("name", "address", "body", "start"))
        name = t.get("name", str)
        try:
            host, port = parse_address(t.get("address", str))
        except FieldError as exc:
            raise _Bad(_key(path, "address"), exc.reason) from None
        cal = calibration.get(name, {})
        gains = RcGains.from_calibration(cal["gain_xy"], k_z=rc.k_z, k_yaw=rc.k_yaw, rc_max=rc.rc_max) if "gain_xy" in cal else rc
        body, start = t.get("body", str | int), t.get("start", tuple[float, float])
        try:
            out.append(DroneConfig(name, host, port, body, start, gains, cal))
        except FieldError as exc:
            raise _Bad(_key(path, exc.field), exc.reason) from None
    return tuple(out)


_OBSTACLE_TYPES = {
    "circles": list[tuple[float, float, float]],
    "polygons": list[list[tuple[float, float]]],
    "walls": list[list[tuple[float, float]]],
}


def _obstacles(data: object, path: str) -> Obstacles:
    """{circles = [[x, y, r], …], polygons = [[[x, y], …], …], walls = [[[x, y], …], …]}."""
    if data is None:
        return Obstacles.empty()
    t = _Table(data, path, tuple(_OBSTACLE_TYPES))
    parts = {k: t.get(k, typ, []) for k, typ in _OBSTACLE_TYPES.items()}
    try:
        return Obstacles.build(**parts)
    except ValueError as exc:  # "obstacle circle …", "obstacle polygon 2 …": the key is the plural
        kind = next((k for k in _OBSTACLE_TYPES if f"obstacle {k[:-1]}" in str(exc)), None)
        raise _Bad(_key(path, kind) if kind else path, str(exc)) from None


def _variant(data: object, path: str, keys: Mapping[str, tuple[str, ...]], default: str | None = None) -> tuple[str, _Table]:
    """A table with a `kind` among `keys` (or `default` when absent) whose other keys are that kind's."""
    if data is None and default is not None:
        data = {}
    if not isinstance(data, dict):
        raise _Bad(path, f"must be a table, got {_type_name(data)} ({data!r})")
    if "kind" not in data and default is None:
        raise _Bad(_key(path, "kind"), f"is required (one of {', '.join(keys)})")
    kind = _convert(data["kind"], str, _key(path, "kind")) if "kind" in data else default
    if kind not in keys:
        raise _Bad(_key(path, "kind"), f"must be one of {', '.join(keys)}, got {kind!r}")
    return kind, _Table(data, path, ("kind", *keys[kind]))


_TRAJECTORY_KEYS = {"static": (), "route": ("waypoints", "speed"), "scurve": ("end", "speed", "amplitude")}


def _trajectory(data: object, path: str, centre: tuple[float, float], heading: float) -> Static | Route:
    """{kind = "static"} (the default) | {kind = "route", waypoints, speed} | {kind = "scurve", end, speed, amplitude}."""
    kind, t = _variant(data, path, _TRAJECTORY_KEYS, "static")
    try:
        if kind == "static":
            return Static(np.array(centre), heading)
        if kind == "route":
            waypoints = [centre, *t.get("waypoints", list[tuple[float, float]])]
            return Route(np.array(waypoints), t.get("speed", float), heading)
        return SCurve(np.array(centre), np.array(t.get("end", tuple[float, float])), t.get("speed", float),
                      t.get("amplitude", float), heading)
    except InputError as exc:
        raise _blame(path, _TRAJECTORY_KEYS[kind], exc) from None


_STEP_KEYS = {
    "takeoff": ("height",),
    "form": ("text", "image", "size", "cell_size", "centre", "heading_deg", "trajectory", "hold_s", "obstacles"),
    "hold": ("seconds",),
    "route": ("waypoints", "speed", "obstacles"),
    "land": (),
}


def _step(data: object, path: str, arena: ArenaConfig, base_dir: Path) -> Step:
    kind, t = _variant(data, path, _STEP_KEYS)
    fence = arena.geofence
    try:
        if kind == "takeoff":
            height = t.get("height", float, arena.flight_height)
            if height >= arena.ceiling:
                raise _Bad(_key(path, "height"), f"{height} m is not below the ceiling ({arena.ceiling} m)")
            return TakeOff(height)
        if kind == "hold":
            return Hold(t.get("seconds", float))
        if kind == "land":
            return Land()
        obstacles = _obstacles(t.data.get("obstacles"), _key(path, "obstacles"))
        if kind == "route":
            route = Route(np.array(t.get("waypoints", list[tuple[float, float]])), t.get("speed", float))
            _inside(fence, route.waypoints, _key(path, "waypoints"))
            return FollowRoute(route, obstacles)
        shape = _shape(t, path, base_dir)
        centre = t.get("centre", tuple[float, float])
        trajectory = _trajectory(t.data.get("trajectory"), _key(path, "trajectory"), centre,
                                 math.radians(t.get("heading_deg", float, 0.0)))
        _inside(fence, trajectory.waypoints if isinstance(trajectory, Route) else [centre],
                _key(path, "trajectory" if isinstance(trajectory, Route) else "centre"))
        return Form(shape, trajectory, t.get("hold_s", float), obstacles)
    except InputError as exc:
        raise _blame(path, _STEP_KEYS[kind], exc) from None


def _shape(t: _Table, path: str, base_dir: Path) -> ShapeSource:
    """The form step's shape: `text` or `image` (relative to the config file), `size` and `cell_size` [m]."""
    text, image = t.get("text", str, None), t.get("image", str, None)
    if (text is None) == (image is None):
        raise _Bad(path, "a form step needs exactly one of text or image")
    image_path = None
    if image is not None:
        image_path = (base_dir / image).resolve() if not Path(image).is_absolute() else Path(image)
        if not image_path.is_file():
            raise _Bad(_key(path, "image"), f"image file {str(image_path)!r} does not exist")
    source = ShapeSource(t.get("size", float), text, image_path, t.get("cell_size", float, None))
    try:
        source.shape  # noqa: B018 - render now: a bad image or size fails at load
    except InputError as exc:
        bad = _blame(path, ("cell_size", "size"), exc)
        if bad.key == path:
            bad = _Bad(_key(path, "text" if text is not None else "image"), bad.reason)
        raise bad from None
    return source


def _inside(fence: Geofence, points: npt.ArrayLike, key: str) -> None:
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.flatnonzero(~fence.contains(pts))
    if len(out):
        raise _Bad(key, f"{pts[out[0]].round(3).tolist()} is outside the geofence {_fence_text(fence)}")


def _mission(data: object, arena: ArenaConfig, base_dir: Path) -> MissionPlan:
    t = _Table(data, "mission", ("steps",))
    raw = t.get("steps", list[Mapping])
    steps = [_step(s, f"mission.steps[{i}]", arena, base_dir) for i, s in enumerate(raw)]
    try:
        return MissionPlan.compile(steps)
    except InputError as exc:
        raise _Bad("mission.steps", str(exc)) from None


_TOP_KEYS = ("version", "drones", "mocap", "zenoh", "arena", "planner", "rc", "failsafe", "mission", "calibration")


def _lab(doc: dict, source: str, base_dir: Path) -> LabConfig:
    top = _Table(doc, "", _TOP_KEYS)
    version = top.get("version", int, VERSION)
    if version != VERSION:
        raise _Bad("version", f"this tello-fleet reads version {VERSION}, got {version}")
    rc = _dataclass(RcGains, doc.get("rc"), "rc")
    cal_tables = top.get("calibration", Mapping, {})
    calibration = {name: _calibration(v, f"calibration.{name}") for name, v in cal_tables.items()}
    drones = _drones(top.get("drones", list[Mapping]), calibration, rc)
    names = [d.name for d in drones]
    for name in calibration:
        if name not in names:
            raise _Bad(f"calibration.{name}", f"no drone named {name!r}; drones: {', '.join(names)}")
    arena = _dataclass(ArenaConfig, top.get("arena", Mapping), "arena")
    sections = {name: _dataclass(cls, doc.get(name), name) for name, cls in
                (("mocap", MocapConfig), ("zenoh", ZenohConfig), ("planner", PlannerConfig), ("failsafe", FailsafeConfig))}
    mission = _mission(top.get("mission", Mapping), arena, base_dir)
    try:
        return LabConfig(source, drones, arena, mission, rc=rc, **sections)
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
        blocks.append(f'[[drones]]\nname = "tello{k}"\naddress = "{address}"\nbody = "tello{k}"\n'
                      f"start = [0.0, {round((k - 1) * spacing, 6)}]\n")
    template = Template(resources.files("fleet").joinpath("config_example.toml").read_text(encoding="utf-8"))
    return template.substitute(
        drones="\n".join(blocks).rstrip("\n"),
        y_max=f"{max(5.5, round((n - 1) * spacing + 1.0, 6)):g}",
        mocap_server="127.0.0.1" if sim else "192.168.1.2",
        mocap_interface="127.0.0.1" if sim else "192.168.1.3",
    )


def dryrun_config(n: int, *, spacing: float = 0.5, base_port: int = 12001) -> LabConfig:
    """The example config with n simulated drones (`tello-fleet sim-tellos` addresses, loopback mocap)."""
    return loads(example_text(n, sim=True, spacing=spacing, base_port=base_port), source="<dry run>")
