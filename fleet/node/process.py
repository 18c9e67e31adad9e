"""One drone's planner process: latest swarm state + mission in, GRF plan for M = 1, rc out, diagnostics back.

The I/O shell (`PlannerNode`) of the pure core (fleet.node.core.PlannerCore): a zenoh client of the hub reading
every input through a `RingChannel(1)` (the newest sample only: the frames dealt to this drone read by a receiving
thread, the others polled once per tick, after its rc went out), an RcSender gated by the drone's mode (PLANNER), and a
PlannerDiag published per tick.

Timing: the manager deals the mocap frames to the planners at the control rate (fleet.hub.turns: each drone gets
every S-th frame on fleet/turn/<drone>, the drones of a fleet spread evenly over the frames of a period). The
receiving thread blocks in the channel's `recv()` (the GIL released) and runs the tick itself on each arrival (no
hand-over to another thread on the latency path), so mocap frame → rc is transport + plan + send; a frame
dealt sooner than half a period after the last one planned on is only kept. The main thread runs the tick when
no frame came for a period and FRESH_WAIT of one, then every period (stale inputs still get their rc 0 0 0 0,
at the rate). A new shape's mean-shift tables are built when its ShapeDef arrives (the manager sends every shape
of the mission from take-off on), not in the first tick flying it.

Hub: a planner serves only the hub instance it was started for (`hub_id`, fleet.wire.beacon): its rc gate opens
only while that hub's beat is fresh, and once the beat is gone for LOSS_S (a dead, hung or stopped manager) it
sends `land` to its drone itself every SELF_LAND_EVERY_S for SELF_LAND_S and exits.
"""

from __future__ import annotations

import logging
import math
import threading
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from common import realtime
from fleet.node.core import ZERO_RC, ClockOffset, PlannerCore, Tick, TickInputs, diag
from fleet.node.rc import RcGains
from fleet.wire.certs import planner_name
from fleet.wire.messages import DroneMode, MessageT, MissionState, ObstacleSet, RouteDef, ShapeDef, SwarmState
from fleet.wire.modes import Mode
from planner.errors import InputError
from planner.params import GRFParams

if TYPE_CHECKING:
    from fleet.wire.beacon import HubWatch

log = logging.getLogger(__name__)

FRESH_WAIT = 1.0  # after a dealt frame, the next is waited for this fraction of a period beyond one period
ROUTE_QUEUE = 64  # RouteDefs kept between two ticks (the newest; every route of a mission at 1 Hz)
SELF_LAND_S = 3.0  # the hub gone: `land` is sent to the drone for this long …
SELF_LAND_EVERY_S = 0.25  # … this often (a datagram or two may be lost)


class Newest:
    """The newest sample of a channel subscriber, read by its own thread: it blocks in `recv()`, stamps each
    arrival [ns, monotonic] and runs `on_arrival()`. Only this thread touches the subscriber (zenoh refuses a
    second caller while `recv` blocks); it ends when the session closes (`recv` raises).
    """

    def __init__(self, sub: Any, name: str) -> None:
        self._sub = sub
        self._lock = threading.Lock()
        self._sample: object = None
        self.recv_ns = 0  # arrival of the newest sample [ns, monotonic]
        self.count = 0  # samples read so far
        self._taken = 0
        self.on_arrival: Callable[[], None] | None = None
        self._thread = threading.Thread(target=self._loop, name=f"recv-{name}", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while True:
            try:
                sample = self._sub.recv()
            except Exception:  # noqa: BLE001 -- ZError "channel is empty and closed": the session closed
                return
            recv_ns = time.monotonic_ns()
            with self._lock:
                self._sample, self.recv_ns = sample, recv_ns
                self.count += 1
            handler = self.on_arrival
            if handler is not None:
                try:
                    handler()
                except Exception:  # keep receiving; the main thread's fallback tick goes on
                    log.exception("swarm arrival handler failed")

    def take(self) -> tuple[object, int] | None:
        """(sample, arrival ns) of the newest sample not taken yet, else None."""
        with self._lock:
            if self.count == self._taken:
                return None
            self._taken = self.count
            return self._sample, self.recv_ns

    def join(self, timeout_s: float = 2.0) -> None:
        """After the session closed (its recv raises then): wait for the thread to end."""
        self._thread.join(timeout_s)


@dataclass(frozen=True)
class NodeConfig:
    """How to run one planner process.

    drone   : the drone's name (its zenoh key chunk); hub : the hub's zenoh endpoint
    address : the drone's (host, port) for rc datagrams; rate_hz : control rate [Hz]
    certs_dir : the lab's certificate directory (None: $TELLO_FLEET_CERTS); the node presents planner-<drone>
    """

    drone: str
    hub: str
    address: tuple[str, int]
    params: GRFParams
    rate_hz: float = 20.0
    k: int = 3
    stale_ms: float = 200.0
    gains: RcGains = field(default_factory=RcGains)
    certs_dir: str | None = None
    hub_id: str | None = None  # the hub instance served (fleet.wire.beacon); None: no hub watch (tests only)

    def __post_init__(self) -> None:
        if not 0 < self.rate_hz <= 200:
            raise InputError(f"planner rate must be within (0, 200] Hz, got {self.rate_hz}")


class PlannerNode:
    """The planner process's I/O: zenoh inputs, the rc sender and the diagnostics publisher (see module doc).

    Open with `with PlannerNode(cfg) as node: node.run(stop)`; `stop` (a threading.Event) ends the loop.
    """

    def __init__(self, cfg: NodeConfig) -> None:
        from fleet.node.rc_sender import RcSender
        from fleet.wire import bus

        self.cfg = cfg
        self.core = PlannerCore(cfg.params, cfg.k, cfg.gains, cfg.stale_ms)
        self.drone_id: int | None = None
        self.mode = Mode.DISCONNECTED
        self.swarm: SwarmState | None = None
        self.mission: MissionState | None = None
        self.mission_at = -math.inf
        self.clock = ClockOffset()
        self.malformed = 0
        self.errors = 0  # ticks (or input updates) that failed with an exception
        self._error_kinds: set[str] = set()
        self.ticks = 0
        self.obstacles_crc = 0  # zlib.crc32 of the ObstacleSet payload in use
        self._tick_lock = threading.Lock()
        self._ticked = threading.Condition()  # notified after each tick of run()
        self._period, self._last_turn, self._turned = 1.0 / cfg.rate_hz, -math.inf, False
        self._closers: list = []
        self.hub: HubWatch | None = None
        self.hub_lost: str | None = None
        try:
            self.session = bus.open_client(cfg.hub, certs_dir=cfg.certs_dir, identity=planner_name(cfg.drone))
            self._closers.append(self.session.close)
            if cfg.hub_id is not None:
                from fleet.wire.beacon import HubWatch

                self.hub = HubWatch(self.session, cfg.hub_id)
                self._closers.append(self.hub.close)
            self.token = self.session.liveliness().declare_token(bus.key_alive(cfg.drone))
            self._closers.append(self.token.undeclare)
            self.rc = RcSender(cfg.address, max_rate_hz=min(1000.0, 2.0 * cfg.rate_hz), probe=True)
            self._closers.append(self.rc.close)
            self.diag_pub = self.session.declare_publisher(bus.key_diag(cfg.drone))
            self._closers.append(self.diag_pub.undeclare)
            self.subs = {
                name: self.session.declare_subscriber(key, _ring())
                for name, key in (
                    ("mission", bus.KEY_MISSION),
                    ("shape", bus.KEY_SHAPE),
                    ("obstacles", bus.KEY_OBSTACLES),
                    ("mode", bus.key_mode(cfg.drone)),
                )
            }
            self.subs["route"] = self.session.declare_subscriber(bus.KEY_ROUTE, _ring(ROUTE_QUEUE))
            self._closers.extend(s.undeclare for s in self.subs.values())
            # undeclared by session.close (undeclaring it while its thread blocks in recv() is refused)
            self.swarm_in = Newest(
                self.session.declare_subscriber(bus.key_turn(cfg.drone), _ring()), f"{cfg.drone}-turn"
            )
            self._closers.insert(0, self.swarm_in.join)  # after session.close has ended its recv()
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> PlannerNode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Gate closed (a final rc 0 0 0 0 if it moved), subscribers and token undeclared, session closed."""
        while self._closers:
            closer = self._closers.pop()
            try:
                closer()
            except Exception as exc:  # noqa: BLE001 -- keep closing the rest
                log.warning("planner %s: closing failed: %s", self.cfg.drone, exc)

    def _poll(self, name: str, cls: type[MessageT]) -> MessageT | None:
        sample = self.subs[name].try_recv()
        return None if sample is None else self._decode(name, cls, sample)

    def _decode(self, name: str, cls: type[MessageT], sample: Any) -> MessageT | None:
        try:
            return cls.decode(sample.payload)
        except InputError as exc:
            self.malformed += 1
            log.warning("planner %s: skipped a malformed %s: %s", self.cfg.drone, name, exc)
            return None

    def poll_swarm_and_mode(self) -> None:
        """Take the newest swarm state and mode (each at most once): what the rc about to go out depends on."""
        newest = self.swarm_in.take()
        if newest is not None:
            sample, recv_ns = newest
            swarm = self._decode("swarm", SwarmState, sample)
            if swarm is not None:
                self.swarm = swarm
                self.clock.update(swarm.publish_ns, recv_ns)
        mode = self._poll("mode", DroneMode)
        if mode is not None:
            self.drone_id, self.mode = mode.drone_id, mode.mode

    def poll_mission(self) -> None:
        """Take the newest mission, shape, routes and obstacles (each at most once); a new shape's tables are
        built here."""
        now = time.monotonic_ns()
        mission = self._poll("mission", MissionState)
        if mission is not None:
            self.mission, self.mission_at = mission, now / 1e9
        shape = self._poll("shape", ShapeDef)
        if shape is not None:
            try:
                self.core.add_shape(shape)
            except InputError as exc:
                self.malformed += 1
                log.warning("planner %s: skipped shape: %s", self.cfg.drone, exc)
        for sample in iter(self.subs["route"].try_recv, None):
            route = self._decode("route", RouteDef, sample)
            if route is not None:
                self.core.routes[route.route_id] = route.route
        latest = self.subs["obstacles"].try_recv()
        obstacles = None if latest is None else self._decode("obstacles", ObstacleSet, latest)
        if latest is not None and obstacles is not None:
            try:
                self.core.obstacles = obstacles.obstacles()
                self.obstacles_crc = zlib.crc32(latest.payload.to_bytes())
            except InputError as exc:
                self.malformed += 1
                log.warning("planner %s: skipped obstacles: %s", self.cfg.drone, exc)

    def _failed(self, where: str, exc: Exception) -> None:
        """Count an exception of a tick (its kind logged once, with its traceback); the drone's input is zeroed."""
        self.errors += 1
        self.core.u_last = np.zeros(2)
        kind = f"{where}: {type(exc).__name__}"
        if kind not in self._error_kinds:
            self._error_kinds.add(kind)
            log.error(
                "planner %s: %s failed (rc 0 0 0 0 sent; counted in diagnostics, logged once): %s",
                self.cfg.drone,
                where,
                exc,
                exc_info=exc,
            )

    def step(self) -> Tick:
        """One control tick: take the swarm state and mode, plan, gate by mode, send rc; then take the mission
        inputs for the next tick (before this one too while there is no mission yet: they change at ≤ 10 Hz,
        and a new shape's table build must not hold up an rc) and publish the diagnostics (stamped when the rc
        went out, so a receipt at the drone is never earlier than its diagnostics stamp).

        No exception ends it: a failing plan (or input update) sends rc 0 0 0 0 instead, counted in
        PlannerDiag.errors and logged once per kind."""
        self.poll_swarm_and_mode()
        if self.mission is None:
            self._guarded("mission inputs", self.poll_mission)
        now = time.monotonic_ns()
        age = self.clock.age_ms(self.swarm.publish_ns, now) if self.swarm is not None else math.inf
        inputs = self._inputs(now / 1e9 - self.mission_at, self.rc.one_way_s())
        try:
            tick = self.core.tick(
                self.drone_id, self.swarm, age, self.mission, inputs.mission_age_s, inputs.link_delay_s
            )
        except Exception as exc:  # noqa: BLE001 - the drone gets zero sticks, the planner lives on
            self._failed("plan", exc)
            tick = Tick(ZERO_RC, True, None, self.swarm.frame if self.swarm is not None else 0, age, 0.0)
        enabled = self.mode == Mode.PLANNER and (self.hub is None or self.hub.fresh())
        self.rc.set_enabled(enabled)
        sent_ns = time.monotonic_ns()
        if enabled:
            self.rc.send(tick.rc)
        else:  # the drone is not flying these plans: its applied acceleration is zero
            self.core.u_last = np.zeros(2)
        self._guarded("mission inputs", self.poll_mission)
        drone_id = self.drone_id
        if drone_id is not None:
            self._guarded(
                "diagnostics",
                lambda: self.diag_pub.put(
                    diag(drone_id, self.ticks, sent_ns, tick, enabled, inputs, self.errors, self.malformed).encode()
                ),
            )
        self.ticks += 1
        return tick

    def _guarded(self, where: str, fn: Callable[[], object]) -> None:
        try:
            fn()
        except Exception as exc:  # noqa: BLE001 - counted and logged once; the next tick goes on
            self._failed(where, exc)

    def _inputs(self, mission_age_s: float, link_delay_s: float) -> TickInputs:
        """The core's state and the mission inputs a tick is about to start from (logged with its diagnostics)."""
        core, m = self.core, self.mission
        have = 0 if m is None else (m.shape_id in core.shapes) | (m.route_id in core.routes) << 1
        return TickInputs(
            0 if m is None else m.seq,
            mission_age_s,
            (float(core.u_last[0]), float(core.u_last[1])),
            math.nan if core.yaw_ref is None else core.yaw_ref,
            have,
            self.obstacles_crc,
            link_delay_s,
        )

    def run(self, stop: threading.Event) -> int:
        """Tick on every frame dealt to this drone, in the swarm thread as it arrives, and here when none came for a
        period (plus FRESH_WAIT of one after a dealt frame), until `stop` is set or the hub is lost (then the drone
        is landed from here: `hub_lost` says why). Returns the number of ticks."""
        first = self.ticks
        realtime.settle()
        self.swarm_in.on_arrival = self._on_turn
        try:
            while not stop.is_set():
                ticks, wait = self.ticks, self._period * (1.0 + FRESH_WAIT if self._turned else 1.0)
                with self._ticked:
                    self._ticked.wait_for(lambda: self.ticks != ticks or stop.is_set(), wait)  # noqa: B023 -- called in this iteration
                if self.ticks == ticks and not stop.is_set():
                    self._tick(turned=False)
                if self.hub is not None and (reason := self.hub.lost()) is not None:
                    self.hub_lost = reason
                    break
        finally:
            self.swarm_in.on_arrival = None
            with self._tick_lock:  # a tick running in the swarm thread ends before the node closes
                pass
        if self.hub_lost is not None:
            self.land_self()
        return self.ticks - first

    def land_self(self) -> None:
        """The hub is gone: rc gate closed (rc 0 0 0 0 if it moved), then `land` every SELF_LAND_EVERY_S for
        SELF_LAND_S (a landed Tello answers `error`: harmless)."""
        log.error("planner %s: %s: landing the drone at %s:%d", self.cfg.drone, self.hub_lost, *self.cfg.address)
        self.rc.set_enabled(False)
        t_end = time.monotonic() + SELF_LAND_S
        while time.monotonic() < t_end:
            self.rc.send_command("land")
            time.sleep(SELF_LAND_EVERY_S)

    def _on_turn(self) -> None:
        """A frame was dealt: tick on it unless the last frame ticked on was less than half a period ago (a main
        thread's tick in between does not count: a late frame is planned on at once)."""
        now = time.monotonic()
        if now - self._last_turn >= self._period / 2:
            self._last_turn = now
            self._tick(turned=True)

    def _tick(self, turned: bool) -> None:
        """Run one tick (from either thread, one at a time) and wake the main thread's wait."""
        with self._tick_lock:
            busy_since = time.monotonic()
            try:
                self.step()
            except Exception as exc:  # noqa: BLE001 - step() guards its parts; this is the last line
                self._failed("tick", exc)
                self._guarded("rc", lambda: self.rc.send(ZERO_RC) if self.mode == Mode.PLANNER else None)
                self.ticks += 1
            finally:
                if self.hub is not None:  # a tick in zenoh's receive thread holds back the hub's beats meanwhile
                    self.hub.listening(busy_since)
            self._turned = turned
            with self._ticked:  # step() counted it in self.ticks
                self._ticked.notify_all()


def _ring(size: int = 1):
    import zenoh

    return zenoh.handlers.RingChannel(size)
