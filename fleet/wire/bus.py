"""The zenoh bus: explicit session configuration, the hub and client sessions, access control, every key expression.

Zenoh's defaults listen on every interface and scout by multicast; here nothing is implicit. Every session has
multicast and gossip scouting off, explicit endpoints (loopback unless the lab config names another interface)
and a transport lease of at most 1 s, so a hung process is declared gone within about 0.75 s. There is no
zenohd on PyPI: the hub is a Python session in router mode, and every other process is a client of it.

Every link is mutual TLS (`tls/` endpoints): each process presents its role's certificate from the lab's
certificate directory (fleet.wire.certs) and trusts only the lab CA; the hub refuses a client without one. The hub
enforces `access_control(drones)`, default deny, by the client certificate's common name. The certificate
directory is the one passed in, else $TELLO_FLEET_CERTS. A `tcp/` endpoint opens a plain, unauthenticated
link without access control: the lab config refuses it; only the TLS-cost benchmark uses it.
"""

from __future__ import annotations

import json
import logging
import os
import re
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import zenoh

from fleet.wire import certs
from planner.errors import InputError

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tls/127.0.0.1:7447"
CERTS_ENV = "TELLO_FLEET_CERTS"  # the certificate directory when none is passed
MAX_LEASE_MS = 1000
MODES = ("router", "client", "peer")
REAL_TIME_QUEUE = 16  # tx queue [batches] of the REAL_TIME priority, used by drone states

# --- key expressions (the only place they are spelled) -------------------------------------------------------
KEY_SWARM = "fleet/swarm"  # SwarmState, one per mocap frame (planners take theirs from key_turn)
KEY_HEALTH_MOCAP = "fleet/health/mocap"  # MocapHealth, a few per second
KEY_WATCHDOG_MOCAP = "fleet/health/mocap/event"  # WatchdogEvent, on change
KEY_MISSION = "fleet/hub/mission"  # MissionState, ≥ 10 Hz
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
    """Key of the SwarmStates one drone's planner plans on (dealt to it by fleet.hub.turns): fleet/turn/<drone>."""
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
    """Key of one hub instance's beat (fleet.wire.beacon): fleet/hub/<instance>, the instance id its planners got."""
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
    mode: str,
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    lease_ms: int = MAX_LEASE_MS,
    identity: certs.Identity | None = None,
    acl: dict[str, Any] | None = None,
) -> zenoh.Config:
    """A zenoh.Config with nothing left to defaults that matter: mode, endpoints, scouting off, lease ≤ 1 s,
    a deeper REAL_TIME tx queue.

    mode     : 'router' (the hub), 'client' (everyone else) or 'peer'
    listen   : endpoints to listen on (port 0 allowed: the OS picks)
    connect  : endpoints to connect to
    lease_ms : transport lease [ms], 1..1000; keep-alives are sent 4 times per lease
    identity : the certificate this session presents on its tls/ links (mutual TLS, only the lab CA trusted;
               a client checks the hub's certificate names its host); required with any tls/ endpoint
    acl      : zenoh access_control (a router's, see access_control)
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
    if any(e.startswith("tls/") for e in (*listen, *connect)):
        if identity is None:
            raise InputError("a tls/ zenoh endpoint needs a certificate (identity)")
        tls: dict[str, Any] = {"root_ca_certificate": str(identity.ca), "enable_mtls": True}
        if listen:
            tls.update(listen_certificate=str(identity.cert), listen_private_key=str(identity.key))
        if connect:
            tls.update(
                connect_certificate=str(identity.cert),
                connect_private_key=str(identity.key),
                verify_name_on_connect=True,
            )
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    if acl is not None:
        cfg.insert_json5("access_control", json.dumps(acl))
    return cfg


# --- access control (the hub's) -----------------------------------------------------------------------------
_ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)


def planner_inputs(drone: str) -> list[str]:
    """The keys a drone's planner subscribes to: its turns and mode, the mission, shapes, obstacles and routes, and
    the hub's beat (fleet.wire.beacon: a planner that loses it lands its drone)."""
    return [key_turn(drone), key_mode(drone), KEY_MISSION, KEY_SHAPE, KEY_OBSTACLES, KEY_ROUTE, "fleet/hub/*"]


def access_control(drones: Sequence[str]) -> dict[str, Any]:
    """The hub's zenoh access_control, default deny, subjects by certificate common name (fleet.wire.certs):

    manager           everything on fleet/** (the hub is the manager; a manager-role client acts for it)
    planner-<drone>   puts only its own fleet/diag/<drone>, declares only its own liveliness token
                      fleet/alive/<drone>; subscribes to (and is sent) only planner_inputs(drone)
    observer          subscribes to and queries fleet/** (states, liveliness); publishes nothing
    anything else     nothing (a certificate of the lab CA with an unknown name connects and is ignored)
    """
    rules: list[dict[str, Any]] = [
        {
            "id": "manager",
            "messages": list(_ALL_MESSAGES),
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["fleet/**"],
        },
        {
            "id": "observer-in",
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": ["fleet/**"],
        },
        {
            "id": "observer-out",
            "messages": ["put", "delete", "liveliness_token"],
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": ["fleet/**"],
        },
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "manager", "cert_common_names": [certs.MANAGER]},
        {"id": "observer", "cert_common_names": [certs.OBSERVER]},
    ]
    policies: list[dict[str, Any]] = [
        {"rules": ["manager"], "subjects": ["manager"]},
        {"rules": ["observer-in", "observer-out"], "subjects": ["observer"]},
    ]
    for drone in dict.fromkeys(drones):
        sid = certs.planner_name(key_segment(drone))
        own = [
            {"id": f"{sid}-diag", "messages": ["put"], "flows": ["ingress"], "key_exprs": [key_diag(drone)]},
            # the hub's subscriptions to its diagnostics are declared to it: without them its client drops its puts
            {
                "id": f"{sid}-diag-sub",
                "messages": ["declare_subscriber"],
                "flows": ["egress"],
                "key_exprs": [key_diag(drone), key_all("diag"), "fleet/**"],
            },
            {
                "id": f"{sid}-alive",
                "messages": ["liveliness_token"],
                "flows": ["ingress"],
                "key_exprs": [key_alive(drone)],
            },
            {
                "id": f"{sid}-sub",
                "messages": ["declare_subscriber"],
                "flows": ["ingress"],
                "key_exprs": planner_inputs(drone),
            },
            {"id": f"{sid}-recv", "messages": ["put"], "flows": ["egress"], "key_exprs": planner_inputs(drone)},
        ]
        rules += [{**r, "permission": "allow"} for r in own]
        subjects.append({"id": sid, "cert_common_names": [sid]})
        policies.append({"rules": [r["id"] for r in own], "subjects": [sid]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def cert_dir(path: str | Path | None = None) -> Path:
    """The certificate directory: `path`, else $TELLO_FLEET_CERTS; InputError when there is neither."""
    if path is None:
        path = os.environ.get(CERTS_ENV) or None
    if path is None:
        raise InputError(
            f"no certificate directory for the zenoh bus: give one (lab config [zenoh] cert_dir, "
            f"--certs) or set ${CERTS_ENV}"
        )
    return Path(path)


def throwaway_certs(drones: Sequence[str]) -> Path:
    """For benchmarks and scripts: $TELLO_FLEET_CERTS if set, else a new lab CA and certificates for `drones`
    in a temporary directory (removed at exit) that $TELLO_FLEET_CERTS then names (children inherit it)."""
    if os.environ.get(CERTS_ENV):
        return Path(os.environ[CERTS_ENV])
    import atexit
    import shutil
    import tempfile

    tmp = Path(tempfile.mkdtemp(prefix="tello-fleet-certs-"))
    atexit.register(shutil.rmtree, tmp, ignore_errors=True)
    certs.create(tmp / "certs", drones)
    os.environ[CERTS_ENV] = str(tmp / "certs")
    return tmp / "certs"


def _is_tls(endpoint: str) -> bool:
    return endpoint.startswith("tls/")


def drones_with_certs(directory: str | Path) -> list[str]:
    """The drones that have a planner certificate (planner-<drone>.pem) in `directory`."""
    prefix = certs.PLANNER_PREFIX
    return sorted(p.stem[len(prefix) :] for p in Path(directory).glob(f"{prefix}*.pem"))


def open_hub(
    endpoint: str = DEFAULT_ENDPOINT,
    *,
    lease_ms: int = MAX_LEASE_MS,
    certs_dir: str | Path | None = None,
    drones: Sequence[str] | None = None,
) -> zenoh.Session:
    """Open the fleet hub: a router-mode session listening on `endpoint` that routes between clients.

    tls/ endpoint: it presents the manager certificate of `certs_dir` (fleet.wire.bus.cert_dir) and enforces
    access_control(drones) (None: every drone with a planner certificate there).
    """
    check_endpoint(endpoint)
    identity = acl = None
    if _is_tls(endpoint):
        directory = cert_dir(certs_dir)
        identity = certs.identity(directory, certs.MANAGER)
        acl = access_control(drones_with_certs(directory) if drones is None else drones)
    return zenoh.open(zenoh_config("router", listen=[endpoint], lease_ms=lease_ms, identity=identity, acl=acl))


def open_client(
    endpoint: str = DEFAULT_ENDPOINT,
    *,
    lease_ms: int = MAX_LEASE_MS,
    timeout_s: float = 5.0,
    certs_dir: str | Path | None = None,
    identity: str = certs.MANAGER,
) -> zenoh.Session:
    """Open a client session to the hub at `endpoint`, retrying every 50 ms for up to `timeout_s`.

    identity : the certificate it presents on a tls/ endpoint, from `certs_dir` (fleet.wire.bus.cert_dir): 'manager'
               (tools and tests acting for the manager), 'observer' or 'planner-<drone>'; what it may do is the
               hub's access_control. Raises InputError naming the file for a missing, foreign, expired or
               wrong-role certificate, and naming the endpoint if the hub never answers (a hub that refuses
               the certificate looks the same to a client).
    """
    check_endpoint(endpoint)
    ident = certs.identity(cert_dir(certs_dir), identity) if _is_tls(endpoint) else None
    cfg = zenoh_config("client", connect=[endpoint], lease_ms=lease_ms, identity=ident)
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            if time.monotonic() >= deadline:
                raise InputError(f"no zenoh hub answered at {endpoint} within {timeout_s:g} s ({exc})") from None
            log.debug("hub at %s not up yet: %s", endpoint, exc)
            time.sleep(0.05)


def free_endpoint(host: str = "127.0.0.1", proto: str = "tls") -> str:
    """A `proto` (tls or tcp) endpoint on `host` with a port the OS reports free right now (tests, benchmarks)."""
    if proto not in ("tls", "tcp"):
        raise InputError(f"endpoint protocol {proto!r} is not tls or tcp")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"{proto}/{host}:{s.getsockname()[1]}"
