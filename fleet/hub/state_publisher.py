"""Mocap frames (mocap.frame_source.Frame, from any FrameSource) -> drone states on zenoh: map rigid bodies to
drones, confirm each drone's identity, estimate velocity, publish, watch.

Per mocap frame it publishes one SwarmState on fleet/swarm (every drone, one fixed record each), the same bytes
on fleet/turn/<drone> for the drones whose planners plan on this frame (fleet.hub.turns: each at the control rate,
read through a RingChannel), and one DroneState per drone on fleet/state/<drone> (for consumers of one drone:
tools, tests). Both carry the same numbers: the raw mocap position and quaternion (held
while untracked, NaN before the first sighting), yaw, the Kalman velocity of fleet.hub.velocity, the tracking
flag, the capture time on this host's clock and the publish stamp.

Bodies map to drones by the names the source gives them in each frame (or by id, for drones configured with a
streaming id), so the map follows a renamed or renumbered body frame by frame. Each drone's identity is judged
(fleet.hub.watchdog.IdentityWatch): while the body feeding a drone changed or jumped, and until it is confirmed
again, that drone is published untracked (its last trusted pose held) and `identity_doubts()` names it — the
manager hovers it. A rigid body not in the drone map is ignored and reported once (log + a WatchdogEvent).
Watchdogs (rate, body age, latency) are evaluated by `check`, which the owner calls on a timer and which also
publishes a MocapHealth. Threads: `on_frame` runs in the mocap source's thread, `check` and `preflight` in the
caller's; a lock keeps them apart.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh

from fleet.hub.turns import TurnDealer
from fleet.hub.velocity import CVState, VelocityFilterParams, cv_step
from fleet.hub.watchdog import (
    TEXT_PREFIX,
    BodyKey,
    IdentityConfig,
    IdentityWatch,
    MocapWatchdog,
    WatchdogConfig,
    describe,
)
from fleet.wire import bus
from fleet.wire.messages import MocapHealth, SwarmState, WatchdogEvent, WatchdogKind
from mocap import axes
from mocap.frame_source import Frame
from planner.errors import InputError

log = logging.getLogger(__name__)

BodyRef = str | int  # a rigid body by Motive name or by streaming id
_UNSEEN = (np.nan,) * 7  # a drone's pose row while its body is not in the frame


@dataclass(frozen=True)
class DroneMap:
    """Which rigid body is which drone: drone i is `drones[i]`, tracked as body `bodies[i]` (name or id)."""

    drones: tuple[str, ...]
    bodies: tuple[BodyRef, ...]

    @classmethod
    def from_pairs(cls, pairs: Iterable[tuple[str, BodyRef]]) -> DroneMap:
        """From (drone name, body name or streaming id) pairs, in drone-id order; rejects duplicates."""
        pairs = list(pairs)
        if not pairs:
            raise InputError("the drone map is empty: name at least one (drone, rigid body) pair")
        drones: list[str] = []
        bodies: list[BodyRef] = []
        for drone, body in pairs:
            bus.key_segment(drone)
            if isinstance(body, bool) or not isinstance(body, (str, int)) or body == "":
                raise InputError(f"drone {drone!r}: rigid body must be a name or a streaming id, got {body!r}")
            if drone in drones:
                raise InputError(f"drone {drone!r} appears twice in the drone map")
            if body in bodies:
                raise InputError(f"rigid body {body!r} is mapped to both {drones[bodies.index(body)]!r} and {drone!r}")
            drones.append(drone)
            bodies.append(body)
        return cls(tuple(drones), tuple(bodies))

    def __len__(self) -> int:
        return len(self.drones)

    def index(self) -> tuple[dict[str, int], dict[int, int]]:
        """(body name -> drone index, body id -> drone index), for the bodies named by name and by id."""
        by_name = {b: i for i, b in enumerate(self.bodies) if isinstance(b, str)}
        by_id = {b: i for i, b in enumerate(self.bodies) if isinstance(b, int)}
        return by_name, by_id


@dataclass(frozen=True)
class PublisherStats:
    """Totals since start: frames received from the client, published, lost (frame-number gaps)."""

    frames_received: int
    frames_published: int
    frames_lost: int
    unknown_bodies: tuple[int, ...]


class StatePublisher:
    """Feed it mocap frames (`on_frame` is a FrameSource callback); it publishes drone states on `session`."""

    def __init__(
        self,
        session: zenoh.Session,
        drone_map: DroneMap,
        *,
        malformed: Callable[[], int] = lambda: 0,
        filter_params: VelocityFilterParams = VelocityFilterParams(),  # noqa: B008 - frozen dataclass
        watchdog: WatchdogConfig = WatchdogConfig(),  # noqa: B008 - frozen dataclass
        identity: IdentityConfig = IdentityConfig(),  # noqa: B008 - frozen dataclass
        clock_ns: Callable[[], int] = time.monotonic_ns,
        turn_hz: float | None = None,
        on_state: Callable[[SwarmState, int], None] | None = None,
    ) -> None:
        """malformed(): packets the source skipped so far; turn_hz: the planners' control rate, at which frames
        are dealt to them on fleet/turn/<drone> (None: no turns); identity: when a drone's body is trusted to be
        it (fleet.hub.watchdog.IdentityWatch); on_state(state, publish_ns): called with each SwarmState once it
        is published (its arrays are the publisher's own until the next frame: copy what is kept)."""
        self.drone_map = drone_map
        self._names: dict[int, str] = {}  # body id -> name, of the bodies seen (for messages)
        self._by_name, self._by_id = drone_map.index()
        self._malformed, self._clock = malformed, clock_ns
        self._on_state = on_state
        self._params = filter_params
        n = len(drone_map)
        self._kf = CVState.empty(n)
        cv_step(self._kf, 0.0, np.zeros((n, 3)), np.zeros(n, bool), filter_params)  # compiled now, not at frame 1
        self._pos = np.full((n, 3), np.nan)
        self._quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
        self._ids = np.arange(n)
        self._seen = np.zeros(n, dtype=bool)
        self._all_seen = threading.Event()
        self._watchdog = MocapWatchdog(n, watchdog)
        self._identity = IdentityWatch(drone_map.drones, identity)
        self._identity_text: dict[tuple[int, bool, int], str] = {}  # (drone, raised, stamp) -> why, until check()
        self._identity_events: list[WatchdogEvent] = []  # raised in on_frame, handed to the next check()
        self._lock = threading.Lock()
        self._received = self._published = self._lost = 0
        self._last_frame: int | None = None
        self._unknown: set[int] = set()
        opts: dict[str, Any] = dict(
            congestion_control=zenoh.CongestionControl.DROP, priority=zenoh.Priority.REAL_TIME, express=True
        )
        self._pub_swarm = session.declare_publisher(bus.KEY_SWARM, **opts)
        self._pub_drone = [session.declare_publisher(bus.key_state(d), **opts) for d in drone_map.drones]
        self._dealer = None if turn_hz is None else TurnDealer(n, turn_hz)
        self._pub_turn = (
            [session.declare_publisher(bus.key_turn(d), **opts) for d in drone_map.drones]
            if turn_hz is not None
            else []
        )
        self._pub_health = session.declare_publisher(bus.KEY_HEALTH_MOCAP)
        self._pub_event = session.declare_publisher(
            bus.KEY_WATCHDOG_MOCAP, congestion_control=zenoh.CongestionControl.BLOCK
        )

    # --- client callback -------------------------------------------------------------------------------------
    def on_frame(self, frame: Frame, recv_ns: int) -> None:
        """Map, judge, filter and publish one mocap frame received at `recv_ns` [ns, monotonic]."""
        n = len(self.drone_map)
        poses = [_UNSEEN] * n  # (x, y, z, qx, qy, qz, qw) per drone, one array below
        keys: list[BodyKey | None] = [None] * n
        new_unknown = []
        for rb in frame.bodies:
            i = self._by_name.get(rb.name) if rb.name else None
            if i is None:
                i = self._by_id.get(rb.id)
            if i is None:
                if rb.id not in self._unknown:
                    new_unknown.append(rb.id)
                    self._names[rb.id] = rb.name
                continue
            keys[i] = (rb.id, rb.name)
            if rb.tracked:
                poses[i] = (*rb.position, *rb.quaternion)
        pose = np.array(poses, dtype=float)
        z, quat = pose[:, :3], pose[:, 3:]
        norm = np.sqrt(np.add.reduce(quat * quat, axis=1))
        sane = np.isfinite(pose).all(axis=1) & (np.abs(norm - 1.0) < 0.1)  # a tracked body with a sane pose
        latency = float(frame.latency_s)  # NaN without camera stamps: capture time = receipt
        capture_ns = recv_ns - int(latency * 1e9) if np.isfinite(latency) else recv_ns

        with self._lock:
            self._received += 1
            if self._last_frame is not None and frame.number > self._last_frame + 1:
                self._lost += frame.number - self._last_frame - 1
            self._last_frame = frame.number
            trusted, changes = self._identity.judge(recv_ns, keys, z, sane, frame.models_pending)
            valid = sane & trusted
            self._kf = cv_step(self._kf, float(frame.timestamp), z, valid, self._params)
            np.copyto(self._pos, z, where=valid[:, None])
            np.divide(quat, norm[:, None], out=self._quat, where=valid[:, None])
            self._seen |= valid
            self._unknown.update(new_unknown)
            velocity = np.where(self._kf.initialised[:, None], self._kf.velocity, np.nan)
            yaw = axes.yaw(self._quat)
            state = SwarmState(
                frame.number, capture_ns, self._clock(), self._ids, self._pos, self._quat, yaw, velocity, valid
            )
            payload = state.encode()
            if self._dealer is not None:  # first: a planner plans on its turn the moment it arrives
                for i in self._dealer.deal(float(frame.timestamp)):
                    self._pub_turn[i].put(payload)
            self._pub_swarm.put(payload)
            for pub, payload in zip(self._pub_drone, state.drone_payloads(), strict=True):
                pub.put(payload)
            self._watchdog.frame(recv_ns, latency, valid)  # after the puts: not on the frame → rc path
            self._published += 1
            if self._seen.all():
                self._all_seen.set()
        if self._on_state is not None:
            self._on_state(state, state.publish_ns)
        events = [WatchdogEvent(WatchdogKind.UNKNOWN_BODY, True, body_id, 0.0, 0.0, recv_ns) for body_id in new_unknown]
        for i, raised, text, distance in changes:
            self._identity_text[(i, raised, recv_ns)] = text
            events.append(WatchdogEvent(WatchdogKind.IDENTITY, raised, i, distance, 0.0, recv_ns))
        self._emit(events)
        if changes:
            with self._lock:
                self._identity_events.extend(e for e in events if e.kind is WatchdogKind.IDENTITY)

    def identity_doubts(self) -> dict[str, str]:
        """Drone name -> why its identity is in doubt, for the drones in doubt now (they are published untracked)."""
        with self._lock:
            return {self.drone_map.drones[i]: text for i, text in self._identity.doubts().items()}

    # --- caller side ---------------------------------------------------------------------------------------
    def preflight(self, timeout: float) -> list[str]:
        """Wait up to `timeout` [s] for every configured body to be tracked once; return those never seen."""
        self._all_seen.wait(timeout)
        with self._lock:
            return [str(body) for body, seen in zip(self.drone_map.bodies, self._seen, strict=True) if not seen]

    def check(self, now_ns: int | None = None) -> list[WatchdogEvent]:
        """Evaluate the watchdogs, publish and log their events and a MocapHealth; return the events."""
        now_ns = self._clock() if now_ns is None else now_ns
        with self._lock:
            readings, events = self._watchdog.evaluate(now_ns)
            health = MocapHealth(
                readings.rate_hz,
                readings.latency_s,
                float(np.max(readings.age_s)),
                self._received,
                self._published,
                self._lost,
                int(self._malformed()),
                len(self._unknown),
                now_ns,
            )
            identity, self._identity_events = self._identity_events, []
        self._emit(events)
        self._pub_health.put(health.encode())
        return identity + events

    @property
    def stats(self) -> PublisherStats:
        """Frame totals so far."""
        with self._lock:
            return PublisherStats(self._received, self._published, self._lost, tuple(sorted(self._unknown)))

    def describe(self, ev: WatchdogEvent) -> str:
        """An event as the line logged for it (fleet.hub.watchdog.describe; an identity event with its reason)."""
        text = self._identity_text.get((ev.subject, ev.active, ev.stamp_ns))
        if ev.kind is WatchdogKind.IDENTITY and text is not None:
            state = "raised" if ev.active else "cleared"
            return f"{TEXT_PREFIX}IDENTITY {self.drone_map.drones[ev.subject]} {state}: {text}"
        return describe(ev, self.drone_map.drones, self._names)

    def _emit(self, events: list[WatchdogEvent]) -> None:
        """Log each event and publish it on fleet/health/mocap/event."""
        for ev in events:
            log.log(logging.WARNING if ev.active else logging.INFO, "%s", self.describe(ev))
            self._pub_event.put(ev.encode())

    def close(self) -> None:
        """Undeclare the publishers (the session stays open: it belongs to the caller)."""
        for pub in (self._pub_swarm, self._pub_health, self._pub_event, *self._pub_drone, *self._pub_turn):
            pub.undeclare()

    def __enter__(self) -> StatePublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
