"""The zenoh bus: explicit session configuration, the hub and client sessions, and every key expression.

Zenoh's defaults listen on every interface and scout by multicast; here nothing is implicit. Every session has
multicast and gossip scouting off, explicit endpoints (loopback unless the lab config names another interface)
and a transport lease of at most 1 s, so a hung process is declared gone within about 0.75 s. There is no
zenohd on PyPI: the hub is a Python session in router mode, and every other process is a client of it.
"""

from __future__ import annotations

import json
import logging
import re
import socket
import time
from collections.abc import Sequence

import zenoh

from planner.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
MAX_LEASE_MS = 1000
MODES = ("router", "client", "peer")
REAL_TIME_QUEUE = 16  # tx queue [batches] of the REAL_TIME priority, used by drone states

# --- key expressions (the only place they are spelled) -------------------------------------------------------
KEY_SWARM = "fleet/swarm"  # SwarmState, one per mocap frame (planners take theirs from key_turn)
KEY_HEALTH_MOCAP = "fleet/health/mocap"  # MocapHealth, a few per second
KEY_WATCHDOG_MOCAP = "fleet/health/mocap/event"  # WatchdogEvent, on change
KEY_MISSION = "fleet/mission"  # MissionState, ≥ 10 Hz
KEY_SHAPE = "fleet/shape"  # ShapeDef, 1 Hz
KEY_OBSTACLES = "fleet/obstacles"  # ObstacleSet, 1 Hz
KEY_ROUTE = "fleet/route"  # RouteDef, each of the mission's routes at 1 Hz
_PER_DRONE = ("state", "mode", "diag", "alive", "turn")

_ENDPOINT_RE = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.\-]+):(\d{1,5})$")
_SEGMENT_RE = re.compile(r"^[A-Za-z0-9_\-.]+$")


def key_segment(name: str) -> str:
    """Check that `name` is usable as one key-expression chunk (no '/', wildcards or spaces); return it."""
    if not isinstance(name, str) or not _SEGMENT_RE.match(name):
        raise InputError(f"drone name {name!r} must be letters, digits, '_', '-' or '.' (it is a zenoh key chunk)")
    return name


def _per_drone(kind: str, drone: str) -> str:
    return f"fleet/{kind}/{key_segment(drone)}"


def key_state(drone: str) -> str:
    """Key of one drone's DroneState: fleet/state/<drone>."""
    return _per_drone("state", drone)


def key_turn(drone: str) -> str:
    """Key of the SwarmStates one drone's planner plans on (the frames dealt to it, fleet.turns): fleet/turn/<drone>."""
    return _per_drone("turn", drone)


def key_mode(drone: str) -> str:
    """Key of one drone's mode: fleet/mode/<drone>."""
    return _per_drone("mode", drone)


def key_diag(drone: str) -> str:
    """Key of one drone's planner diagnostics: fleet/diag/<drone>."""
    return _per_drone("diag", drone)


def key_alive(drone: str) -> str:
    """Liveliness token of one drone's process: fleet/alive/<drone>."""
    return _per_drone("alive", drone)


def key_hub(instance: str) -> str:
    """Key of one hub instance's beat (fleet.hub_beacon): fleet/hub/<instance>, the instance id its planners got."""
    return f"fleet/hub/{key_segment(instance)}"


def key_all(kind: str) -> str:
    """Wildcard over every drone for one per-drone kind, e.g. key_all('state') = 'fleet/state/*'."""
    if kind not in _PER_DRONE:
        raise InputError(f"per-drone key kind {kind!r} is not one of {', '.join(_PER_DRONE)}")
    return f"fleet/{kind}/*"


# --- configuration -------------------------------------------------------------------------------------------
def check_endpoint(endpoint: str, *, allow_port_zero: bool = False) -> str:
    """Validate a zenoh locator '<proto>/<host>:<port>' (proto tcp/udp/tls/quic); return it unchanged."""
    m = _ENDPOINT_RE.match(endpoint) if isinstance(endpoint, str) else None
    if m is None:
        raise InputError(f"zenoh endpoint {endpoint!r} must look like 'tcp/127.0.0.1:7447'")
    port = int(m.group(3))
    if port > 65535 or (port == 0 and not allow_port_zero):
        raise InputError(f"zenoh endpoint {endpoint!r}: port {port} is out of range")
    return endpoint


def zenoh_config(
    mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = (), lease_ms: int = MAX_LEASE_MS
) -> zenoh.Config:
    """A zenoh.Config with nothing left to defaults that matter: mode, endpoints, scouting off, lease ≤ 1 s,
    a deeper REAL_TIME tx queue.

    mode     : 'router' (the hub), 'client' (everyone else) or 'peer'
    listen   : endpoints to listen on (port 0 allowed: the OS picks)
    connect  : endpoints to connect to
    lease_ms : transport lease [ms], 1..1000; keep-alives are sent 4 times per lease
    """
    if mode not in MODES:
        raise InputError(f"zenoh mode {mode!r} is not one of {', '.join(MODES)}")
    if not isinstance(lease_ms, int) or not 0 < lease_ms <= MAX_LEASE_MS:
        raise InputError(f"zenoh lease_ms must be a whole number in 1..{MAX_LEASE_MS}, got {lease_ms!r}")
    listen = [check_endpoint(e, allow_port_zero=True) for e in listen]
    connect = [check_endpoint(e) for e in connect]
    if mode == "client" and not connect:
        raise InputError("a zenoh client needs at least one connect endpoint")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    cfg.insert_json5("transport/link/tx/lease", str(lease_ms))
    # Express REAL_TIME puts are one batch each; with the default 2-batch queue, frames fed back to back (11
    # states each) lost about 1 sample in 300 on a 2-core host (DROP waits only 1 ms), with 16 none in 2880.
    cfg.insert_json5("transport/link/tx/queue/size/real_time", str(REAL_TIME_QUEUE))
    return cfg


def open_hub(endpoint: str = DEFAULT_ENDPOINT, *, lease_ms: int = MAX_LEASE_MS) -> zenoh.Session:
    """Open the fleet hub: a router-mode session listening on `endpoint` that routes between clients."""
    return zenoh.open(zenoh_config("router", listen=[check_endpoint(endpoint)], lease_ms=lease_ms))


def open_client(
    endpoint: str = DEFAULT_ENDPOINT, *, lease_ms: int = MAX_LEASE_MS, timeout_s: float = 5.0
) -> zenoh.Session:
    """Open a client session to the hub at `endpoint`, retrying every 50 ms for up to `timeout_s`.

    Raises InputError naming the endpoint if the hub never answers (a client cannot open without it).
    """
    cfg = zenoh_config("client", connect=[endpoint], lease_ms=lease_ms)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise InputError(f"no zenoh hub answered at {endpoint} within {timeout_s:g} s ({exc})") from None
            log.debug("hub at %s not up yet: %s", endpoint, exc)
            time.sleep(0.05)


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A tcp endpoint on `host` with a port the OS reports free right now (for tests and benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"
