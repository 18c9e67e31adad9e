"""The fleet manager: hub of the zenoh bus, owner of the drone link, the mission clock and the failsafes.

`Manager(cfg, options).run()` opens the hub, streams mocap into drone states (StatePublisher), connects every
drone (djitellopy through fleet.hub.drone_link), starts one planner process per drone (fleet.hub.supervisor), runs
the pre-flight checks (a pass/fail table), takes off, then ticks at TICK_HZ until every drone is down:
read (mocap, planners, link) → decide (fleet.hub.failsafe.decide) → act (mode messages, hover sticks, land,
emergency) → publish the mission (MissionState every tick, ShapeDef, ObstacleSet and RouteDef at 1 Hz) → log
(fleet.hub.flight_log, flushed at 1 Hz). SIGINT / SIGTERM land every drone; a second one is an emergency.

A lost or landed drone keeps its last pose in SwarmState (the state publisher holds it while untracked), and
planners treat every drone in SwarmState as a neighbour, so the others keep avoiding it. The manager sends
rc 0 0 0 0 itself (its own socket, fleet.node.rc_sender) to a drone in HOVER, so a dead planner cannot leave its
drone drifting. Link age is the age of the drone's latest valid state packet (fleet.hub.tello_rx, 10 Hz).

The manager beats on fleet/hub/<instance> (fleet.wire.beacon) while its loop ticks; its planners serve only that
instance and land their drones themselves when the beat stops. At the end every drone not confirmed on the
ground by its state is landed again (fleet.hub.landing) until it is, or its link has been silent land_give_up_s;
those left are named in `FlightResult.not_landed`. The run's outcome and exit code (fleet.hub.outcome) say whether
the mission was completed, refused, aborted (`FlightResult.aborts`: by whom, why), interrupted, ended with a
collision or with a drone not landed.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from common import realtime
from fleet.hub import failsafe
from fleet.hub.config import LabConfig
from fleet.hub.outcome import Abort, Outcome, outcome
from fleet.wire import bus, certs
from fleet.wire.messages import DroneMode, SwarmState
from fleet.wire.modes import Mode, transition
from planner.errors import InputError

log = logging.getLogger(__name__)

TICK_HZ = 20.0
PUBLISH_STATIC_S = 1.0  # ObstacleSet and every mode re-sent this often
RECORDING_LOW_MB = 20.0  # in flight, less free space than this on the output disk is an event
BEAT_STALE_S = 2.0  # in flight, the hub beats only while the loop ticked within this
_DOWN = frozenset({Mode.LANDED, Mode.CONNECTED, Mode.DISCONNECTED, Mode.EMERGENCY, Mode.LOST})
_FLYING = frozenset({Mode.TAKING_OFF, Mode.PLANNER, Mode.HOVER})
_EARLY_END = frozenset({Mode.LANDING, Mode.EMERGENCY, Mode.LOST})  # from _FLYING: a drone's flight ends


@dataclass(frozen=True)
class ManagerOptions:
    """out_dir: where flight-<time>.rrd goes; viewer: also stream to a spawned viewer; planner_args: more
    arguments for every planner; on_tick(manager, t_mission) called every tick (dry-run planner faults); timeouts
    in seconds."""

    out_dir: Path
    viewer: bool = False
    planner_args: tuple[str, ...] = ()
    on_tick: Callable[[Manager, float], None] | None = None
    planner_start_s: float = 30.0
    preflight_s: float = 2.0
    tail_s: float = 30.0  # after the mission's end, drones still in the air are landed within this
    link_ports: tuple[int, int] = (8889, 8890)  # UDP (control, state) of the drone link: a real Tello's


@dataclass(frozen=True)
class Snapshot:
    """What the console shows (Manager.snapshot): the stage ('connecting', 'starting planners …', 'pre-flight',
    'flying', 'down'), each drone's mode, the latest health (None before the first), each planner's latest plan
    time [µs], the mission time [s] (−1 before take-off) and step index, signals so far and failsafe events so
    far."""

    stage: str
    modes: dict[str, Mode]
    health: failsafe.FleetHealth | None
    plan_us: dict[str, float]
    t_mission: float
    step: int
    signals: int
    events: int


@dataclass
class FlightResult:
    """What a run leaves: its recording, the outcome and its exit code, who ended the flight early and why (aborts),
    the collision pairs seen by the mocap, counters end to end and the pre-flight table."""

    rrd: Path
    outcome: Outcome = Outcome.COMPLETED
    aborts: list[Abort] = field(default_factory=list)
    collisions: list[tuple[str, str]] = field(default_factory=list)
    refusal: str = ""  # why the flight was refused before take-off (the pre-flight's verdict line)
    preflight: list[failsafe.CheckResult] = field(default_factory=list)
    counts: dict[str, int | None] = field(default_factory=dict)
    data: Any = None  # fleet.hub.flight_report.FlightData
    resources: dict[str, Any] = field(default_factory=dict)
    not_landed: dict[str, str] = field(default_factory=dict)  # drone -> why it is not confirmed landed
    events: list[str] = field(default_factory=list)  # warnings and errors of the flight (e.g. a recording failure)
    link: dict[str, Any] = field(default_factory=dict)  # per drone: datagrams accepted / dropped, max state age

    @property
    def code(self) -> int:
        """The exit code of `fly` and `dryrun` (fleet.hub.outcome.EXIT_CODES)."""
        return self.outcome.code

    def outcome_fields(self) -> dict[str, Any]:
        """The outcome as summary.json has it: outcome, exit_code, aborts (who, why, when), not_landed."""
        return {
            "outcome": self.outcome.label,
            "exit_code": self.code,
            "aborts": [dataclasses.asdict(a) for a in self.aborts],
            "refusal": self.refusal,
            "not_landed": self.not_landed,
        }


@dataclass
class _Flight:
    """The flight loop's state from tick to tick."""

    takeoff: Future
    failsafe: failsafe.FailsafeState = field(default_factory=failsafe.FailsafeState)
    mission_t0: float | None = None  # monotonic [s] when the take-off was done
    last_static: float = -math.inf  # monotonic [s] of the last 1 Hz publication
    last_flush: float = -math.inf
    seq: int = 0  # MissionState sequence number
    landing_phase: bool = False  # the mission's land step has begun


def planner_args(cfg: LabConfig, extra: tuple[str, ...] = ()) -> dict[str, list[str]]:
    """Each drone's `tello-fleet planner` arguments after --drone/--hub: address, rate, preset, overrides, k, gains."""
    p = cfg.planner
    common = ["--rate", f"{p.rate_hz:g}", "--preset", p.preset, "--k", str(p.k_neighbours)]
    for name, value in p.overrides.items():
        common += ["--param", f"{name}={value}"]
    out = {}
    for d in cfg.drones:
        g = d.rc
        out[d.name] = [
            "--address",
            d.address,
            *common,
            "--gains",
            f"k_v={g.k_v:g},k_z={g.k_z:g},k_yaw={g.k_yaw:g},rc_max={g.rc_max}",
            *extra,
        ]
    return out


def _closing(stack: ExitStack, close: Callable[[], object]) -> None:
    """Push `close` on `stack`, its failure logged: every resource gets its turn."""

    def quietly() -> None:
        try:
            close()
        except Exception as exc:  # noqa: BLE001 - every resource gets its turn
            log.error("closing: %s", exc)

    stack.callback(quietly)


class Manager:
    """One flight of the lab in `cfg` (see the module docstring)."""

    def __init__(self, cfg: LabConfig, options: ManagerOptions) -> None:
        self.cfg, self.opt = cfg, options
        self.names = cfg.names
        self.modes: dict[str, Mode] = dict.fromkeys(self.names, Mode.DISCONNECTED)
        self.signals = 0
        self._mode_seq = 0
        self._lock = threading.Lock()
        self._pos = np.full((len(self.names), 3), np.nan)
        self._tracked = np.zeros(len(self.names), bool)
        self._seen_ns = np.full(len(self.names), -1, dtype=np.int64)  # last tracked [ns]
        self._frame_ns: list[int] = []  # receipt times of the last second of mocap frames
        self._last_frame_ns = -1
        self.states_received = 0
        # frames handed to this manager by the client (those decoded before start() had no consumer)
        self.frames_in = 0
        self.frame_span: tuple[int, int] | None = None  # first and latest frame number handed in
        self.supervisor: Any = None
        self.mission_t0: float | None = None  # monotonic [s] when the take-off was done
        self.link: Any = None
        # read by the console (snapshot, events_since); written by the manager's thread
        self.stage = "connecting"
        self.health: failsafe.FleetHealth | None = None
        self.plan_us: dict[str, float] = {}
        self.t_mission, self.step = -1.0, 0
        self.events: deque[tuple[float, failsafe.Event]] = deque(maxlen=500)  # (monotonic [s], event)
        self.event_count = 0
        self.hub_id = ""
        self._last_tick = -math.inf  # monotonic [s] of the flight loop's latest tick (inf: not flying yet)
        self._took_off = False
        self.recording_events: list[str] = []
        self._recording_events: set[str] = set()
        self._max_link_age: dict[str, float] = dict.fromkeys(self.names, 0.0)
        # what run() opens (None / empty until then; closed by its ExitStack)
        self.t0_ns = 0  # monotonic [ns] at the start of run()
        self._old_handlers: dict[int, Any] = {}  # SIGINT / SIGTERM handlers before run(), restored after
        self.flight_log: Any = None  # fleet.hub.flight_log.FlightLog
        self._source: Any = None  # mocap.frame_source.FrameSource
        self._publisher: Any = None  # fleet.hub.state_publisher.StatePublisher
        self._feed: Any = None  # fleet.hub.mission_feed.MissionFeed
        self._pub_mode: dict[str, Any] = {}
        self._hover: dict[str, Any] = {}  # fleet.node.rc_sender.RcSender per drone
        self._pool: Any = None  # the flight's ThreadPoolExecutor (take-off, landings), made by _fly
        self._landings: dict[str, Future] = {}
        self.resources: dict[str, Any] = {}  # CPU and memory at the end of the flight (_resources)
        self.aborts: list[Abort] = []  # who ended a drone's flight before the mission did (_abort)
        self._left_planner: dict[str, str] = {}  # drone -> why it left planner control for a hover

    # --- the console's read-only view --------------------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        """The fleet now, for the console (any thread; copies)."""
        return Snapshot(
            self.stage,
            dict(self.modes),
            self.health,
            dict(self.plan_us),
            self.t_mission,
            self.step,
            self.signals,
            self.event_count,
        )

    def events_since(self, count: int) -> tuple[int, list[tuple[float, failsafe.Event]]]:
        """The failsafe events so far, and those after the first `count` (as many as are kept), oldest first."""
        with self._lock:
            new = min(self.event_count - count, len(self.events))
            return self.event_count, list(self.events)[len(self.events) - new :] if new > 0 else []

    # --- callbacks (other threads) -----------------------------------------------------------------------------
    def _on_diag(self, diag: Any, recv_ns: int) -> None:
        if 0 <= diag.drone_id < len(self.names) and diag.choice >= 0:
            self.plan_us[self.names[diag.drone_id]] = float(diag.compute_us)
        self.flight_log.on_diag(diag, recv_ns)

    def _on_frame(self, frame: Any, recv_ns: int) -> None:
        self.frames_in += 1
        span = self.frame_span
        self.frame_span = (frame.number if span is None else span[0], frame.number)
        with self._lock:
            self._last_frame_ns = recv_ns
            self._frame_ns.append(recv_ns)
            if len(self._frame_ns) > 400:
                del self._frame_ns[:200]
        self._publisher.on_frame(frame, recv_ns)

    def _on_state(self, state: SwarmState, now: int) -> None:
        """The SwarmState just published (in the mocap client's thread): the failsafes' view and the log."""
        with self._lock:
            self.states_received += 1
            ok = np.asarray(state.tracking, bool)
            self._pos[ok] = state.position[ok]
            self._tracked = ok.copy()
            self._seen_ns[ok] = now
        self.flight_log.on_swarm(state, now)

    # --- the run -----------------------------------------------------------------------------------------------
    def run(self) -> FlightResult:
        """Fly the mission; returns a FlightResult (code 0: flown and landed, 3: pre-flight failed)."""
        cfg = self.cfg
        self.t0_ns = time.monotonic_ns()
        stamp = datetime.now(UTC).strftime("%Y%m%d-%H%M%S")
        from fleet.hub.out_dir import check_out_dir

        check_out_dir(self.opt.out_dir, cfg.failsafe.out_min_free_mb)
        result = FlightResult(self.opt.out_dir / f"flight-{stamp}.rrd")
        for name in self.names:  # the planners it starts present these: a bad one stops us here, in one line
            certs.identity(cfg.zenoh.cert_dir, certs.planner_name(name))
        stack = ExitStack()  # closed last thing in the finally below, in the reverse order of opening
        try:
            self._old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
            stack.callback(self._restore_signals)
            hub = self._open_hub(stack)
            self._open_flight_log(stack, hub, result.rrd, f"flight-{stamp}")
            self._start_mocap(stack, hub)
            self._connect_drones(stack)
            self._start_planners(stack, hub)
            if not self._passes_preflight(result):
                return result
            realtime.settle()
            try:
                self._fly()
            finally:
                result.not_landed = self._land_the_rest()
            return result
        finally:
            self.stage = "down"
            stack.close()
            self._collect(result)
            self._conclude(result)

    def _open_hub(self, stack: ExitStack) -> Any:
        """The zenoh hub (router mode, access control), its beat, and the mode publishers."""
        from fleet.wire.beacon import Beacon, new_instance_id

        z = self.cfg.zenoh
        hub = bus.open_hub(z.endpoint, lease_ms=z.lease_ms, certs_dir=z.cert_dir, drones=self.names)
        _closing(stack, hub.close)
        self.hub_id = new_instance_id()
        beacon = Beacon(hub, self.hub_id, self._beat_ok)
        _closing(stack, beacon.close)
        self._pub_mode = {n: hub.declare_publisher(bus.key_mode(n)) for n in self.names}
        return hub

    def _open_flight_log(self, stack: ExitStack, hub: Any, rrd: Path, recording_id: str) -> None:
        """The flight recording (geofence, planner settings first) and the mission feed that logs into it."""
        from fleet.hub.flight_log import FlightLog
        from fleet.hub.mission_feed import MissionFeed

        cfg = self.cfg
        self.flight_log = FlightLog(
            rrd, self.names, self.t0_ns, recording_id, r_cover=cfg.planner.params.r_a, viewer=self.opt.viewer
        )
        _closing(stack, self.flight_log.close)
        self.flight_log.geofence(cfg.arena.geofence.lo, cfg.arena.geofence.hi)
        self.flight_log.planners(planner_args(cfg, self.opt.planner_args), dataclasses.asdict(cfg.planner.params))
        self._feed = MissionFeed(hub, cfg.mission, cfg.arena.flight_height, self.flight_log)

    def _start_mocap(self, stack: ExitStack, hub: Any) -> None:
        """Connect to the mocap system (mocap.kinds, by `[mocap] kind`) and stream its frames into drone states on
        the bus."""
        from fleet.hub.state_publisher import DroneMap, StatePublisher
        from mocap.kinds import open_source

        source = open_source(self.cfg.mocap.spec())
        self._source = source
        after_source = stack.enter_context(ExitStack())  # what the source feeds, closed once it stopped
        _closing(stack, source.close)
        source.connect()  # MocapInputError naming the system when it does not answer
        self._publisher = StatePublisher(
            hub,
            DroneMap.from_pairs((d.name, d.body) for d in self.cfg.drones),
            malformed=lambda: source.stats.malformed,
            turn_hz=self.cfg.planner.rate_hz,
            on_state=self._on_state,
        )
        _closing(after_source, self._publisher.close)  # the source stops first
        source.start(self._on_frame)

    def _connect_drones(self, stack: ExitStack) -> None:
        """The drone link (djitellopy), the manager's own hover senders, and `command` to every drone."""
        from fleet.hub.drone_link import DroneAddress, DroneLink, DroneLinkError
        from fleet.node.rc_sender import RcSender

        drones = self.cfg.drones
        try:
            self.link = DroneLink(
                [DroneAddress(d.name, d.host, d.port) for d in drones],
                give_up_s=self.cfg.failsafe.land_give_up_s,
                ports=self.opt.link_ports,
            )
        except DroneLinkError as exc:
            raise InputError(f"drone link: {exc}") from None
        _closing(stack, self.link.close)
        self._hover = {d.name: RcSender((d.host, d.port)) for d in drones}
        for sender in self._hover.values():
            _closing(stack, sender.close)
        try:
            self.link.connect()
        except DroneLinkError as exc:
            raise InputError(f"connect: {exc}") from None
        for n in self.names:
            self._set_mode(n, Mode.CONNECTED)

    def _start_planners(self, stack: ExitStack, hub: Any) -> None:
        """One planner process per drone (fleet.hub.supervisor), waited for until alive."""
        from fleet.hub.supervisor import PlannerSupervisor

        cfg = self.cfg
        self.supervisor = PlannerSupervisor(
            hub,
            planner_args(cfg, (*self.opt.planner_args, "--hub-id", self.hub_id)),
            cfg.zenoh.endpoint,
            log_dir=self.opt.out_dir,
            on_diag=self._on_diag,
            certs_dir=cfg.zenoh.cert_dir,
        )
        _closing(stack, self.supervisor.close)
        self.stage = "starting planners (a machine's first run compiles their kernel: ≈ 1 min)"
        self.supervisor.start()
        missing = self.supervisor.wait_alive(self.opt.planner_start_s)
        if missing:
            log.error("planners not alive after %.0f s: %s", self.opt.planner_start_s, ", ".join(missing))

    def _passes_preflight(self, result: FlightResult) -> bool:
        """The pre-flight table, printed and recorded; True when every check passed and no signal came."""
        self.stage = "pre-flight"
        result.preflight = self._preflight()
        table = failsafe.format_table(result.preflight)
        print(table, file=sys.stderr, flush=True)
        verdict = table.splitlines()[-1]  # one entry: the verdict, then the table
        self.flight_log.event(time.monotonic_ns(), logging.INFO, f"{verdict}\n{table}")
        passed = all(r.ok for r in result.preflight) and not self.signals
        if not passed:
            result.refusal = verdict if self.signals == 0 else "interrupted before take-off"
        return passed

    def _collect(self, result: FlightResult) -> None:
        """What the flight leaves in `result` once everything is closed: link and mocap counts, the recording's
        data, the resources and the recording's own events."""
        if self.link is not None:
            result.link = {
                n: {**c, "max_state_age_s": round(self._max_link_age[n], 3)} for n, c in self.link.rx_counts().items()
            }
        result.events += self.recording_events
        stats = self._publisher.stats if self._publisher is not None else None
        if self._source is not None:
            span = self.frame_span or (None, None)
            result.counts = {
                "mocap_frames_received": self.frames_in,
                "mocap_frames_missed": self._source.stats.missed,
                "mocap_first_frame": span[0],
                "mocap_last_frame": span[1],
                "states_published": stats.frames_published if stats else 0,
                "states_received": self.states_received,
            }
        result.resources = self.resources
        if self.flight_log is not None:
            result.data = self.flight_log.data()
            result.counts["states_logged"] = len(result.data.t_ns)

    def _conclude(self, result: FlightResult) -> None:
        """The outcome of the run (fleet.hub.outcome), from what _collect gathered."""
        from fleet.hub.flight_report import collision_pairs

        if result.data is not None and len(result.data.t_ns):
            result.collisions = collision_pairs(result.data)
        result.aborts = list(self.aborts)
        result.outcome = outcome(
            refused=not self._took_off,
            not_landed=list(result.not_landed),
            collisions=len(result.collisions),
            interrupted=self.signals > 0,
            aborts=result.aborts,
        )

    def _abort(self, by: str, drone: str | None, why: str) -> None:
        """Record that `by` ended `drone`'s flight (None: every drone's) before the mission did (once a drone)."""
        if drone is not None and any(a.drone == drone for a in self.aborts):
            return
        self.aborts.append(Abort(by, drone, why, self.t_mission))

    def _event(self, level: int, drone: str | None, text: str, now: float | None = None) -> None:
        """A line for the log, the recording and the console."""
        event = failsafe.Event(level, drone, text)
        line = f"{drone}: {text}" if drone else text
        log.log(level, "%s", line)
        self.flight_log.event(time.monotonic_ns(), level, line)
        with self._lock:
            self.events.append((time.monotonic() if now is None else now, event))
            self.event_count += 1

    def _restore_signals(self) -> None:
        for s, h in self._old_handlers.items():
            signal.signal(s, h)

    def _beat_ok(self) -> bool:
        """The hub beats before the flight loop starts and, in flight, only while the loop ticks."""
        return not math.isfinite(self._last_tick) or time.monotonic() - self._last_tick < BEAT_STALE_S

    def _land_the_rest(self) -> dict[str, str]:
        """After the flight loop: land every drone not confirmed on the ground (fleet.hub.landing)."""
        if not self._took_off:
            return {}
        from fleet.hub.landing import land_the_rest

        self._last_tick = -math.inf  # the loop is over: the hub keeps beating while it lands the rest
        left = land_the_rest(self.link, self.names, cut=lambda: self.signals >= 2)
        for n in self.names:
            if n not in left and self.modes[n] in (Mode.LANDING, Mode.LOST):
                self._set_mode(n, Mode.LANDED if self.modes[n] == Mode.LANDING else Mode.CONNECTED)
        return left

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.signals += 1
        log.warning("signal %d (%d so far)", signum, self.signals)

    # --- health ------------------------------------------------------------------------------------------------
    def _health(self) -> failsafe.FleetHealth:
        now = time.monotonic_ns()
        with self._lock:
            pos, tracked, seen, last = self._pos.copy(), self._tracked.copy(), self._seen_ns.copy(), self._last_frame_ns
        drones = {}
        status = self.link.status()
        doubts = self._publisher.identity_doubts()
        for i, name in enumerate(self.names):
            bat = status[name].battery
            drones[name] = failsafe.DroneHealth(
                position=tuple(pos[i]),
                tracked=bool(tracked[i]) and last >= 0 and now - last < 5e8,
                pose_age_s=(now - seen[i]) / 1e9 if seen[i] >= 0 else math.inf,
                planner_alive=self.supervisor.alive(name),
                planner_age_s=self.supervisor.command_age_s(name),
                link_age_s=self.link.link_age(name),
                battery_pct=math.nan if bat is None else float(bat),
                identity_doubt=doubts.get(name, ""),
            )
        mocap_age = (now - last) / 1e9 if last >= 0 else math.inf
        self.health = failsafe.FleetHealth(drones, mocap_age, self.signals)
        return self.health

    def mocap_rate_hz(self) -> float:
        """Frames received over the last second [Hz]."""
        now = time.monotonic_ns()
        with self._lock:
            return float(sum(1 for t in self._frame_ns if now - t <= 1e9))

    def _preflight(self) -> list[failsafe.CheckResult]:
        deadline = time.monotonic() + self.opt.preflight_s
        while time.monotonic() < deadline and not self.signals:
            health = self._health()
            results = failsafe.preflight(health, self.mocap_rate_hz(), self.cfg.failsafe, self.cfg.arena.geofence)
            if all(r.ok for r in results):
                return results
            time.sleep(0.1)
        return failsafe.preflight(self._health(), self.mocap_rate_hz(), self.cfg.failsafe, self.cfg.arena.geofence)

    # --- modes and actions -------------------------------------------------------------------------------------
    def _set_mode(self, name: str, mode: Mode, *, force: bool = False) -> None:
        old = self.modes[name]
        if mode != old or force:
            self.modes[name] = transition(old, mode, name)
            self._mode_seq += 1
            i = self.names.index(name)
            now = time.monotonic_ns()
            self._pub_mode[name].put(DroneMode(i, mode, self._mode_seq, now).encode())
            if mode != old:
                self.flight_log.mode(now, i, mode)
                log.info("%s: %s → %s", name, old.name, mode.name)

    def _act(self, name: str, action: failsafe.Action) -> None:
        if action is failsafe.Action.HOVER:
            self._hover[name].set_enabled(True)
            self._hover[name].send((0, 0, 0, 0))
        elif action is failsafe.Action.LAND:
            self._landings[name] = self._pool.submit(self.link.land, name, cut=lambda: self.signals >= 2)
        else:
            try:
                self.link.emergency(name)
            except Exception as exc:  # noqa: BLE001 - logged, the drone stays in EMERGENCY
                log.error("%s: emergency: %s", name, exc)

    # --- flight ------------------------------------------------------------------------------------------------
    def _fly(self) -> None:
        """Take off, then tick at TICK_HZ until every drone is down (or the mission's tail is over)."""
        self._pool = ThreadPoolExecutor(max_workers=len(self.names) + 1, thread_name_prefix="manager")
        self._landings = {}
        self.stage = "flying"
        for n in self.names:
            self._set_mode(n, Mode.TAKING_OFF)
        self._took_off = True
        flight = _Flight(self._pool.submit(self.link.takeoff))
        self.mission_t0 = None
        period = 1.0 / TICK_HZ
        next_tick = time.monotonic()
        try:
            while not self._tick(flight, time.monotonic()):
                next_tick += period
                time.sleep(max(0.0, next_tick - time.monotonic()))
        finally:
            self._pool.shutdown(wait=True)
            self.resources = self._resources()

    def _tick(self, flight: _Flight, now: float) -> bool:
        """One tick: the mission clock → publish the mission → failsafes decide → act → log; True when the flight
        is over."""
        self._last_tick = now
        t_mission, phase = self._mission_clock(flight, now)
        self._enter_landing_phase(flight, phase)
        statics = now - flight.last_static >= PUBLISH_STATIC_S
        flight.seq += 1
        self._feed.publish(flight.seq, t_mission, phase, statics)
        if statics:
            flight.last_static = now
            for n in self.names:
                self._set_mode(n, self.modes[n], force=True)
        self._apply_failsafes(flight, now)
        self._tick_hover_and_landings()
        for ev in self._publisher.check():  # into the recording: a flight's mocap health, as it was
            level = logging.WARNING if ev.active else logging.INFO
            self.flight_log.event(ev.stamp_ns, level, self._publisher.describe(ev))
        if self.opt.on_tick is not None:
            self.opt.on_tick(self, t_mission)
        if now - flight.last_flush >= 1.0:
            flight.last_flush = now
            self._flush_recording()
        return self._flight_over(flight, t_mission)

    def _mission_clock(self, flight: _Flight, now: float) -> tuple[float, Any]:
        """The mission time (−1 before the take-off is done) and its phase; the link ages seen in flight."""
        if flight.mission_t0 is not None:
            for n in self.names:
                self._max_link_age[n] = max(self._max_link_age[n], self.link.link_age(n))
        if flight.mission_t0 is None and flight.takeoff.done():
            self._after_takeoff(flight.takeoff)
            flight.mission_t0 = self.mission_t0 = now
        plan = self.cfg.mission
        t_mission = -1.0 if flight.mission_t0 is None else now - flight.mission_t0
        phase = plan.phase_at(min(t_mission, plan.duration + 1.0) if flight.mission_t0 is not None else -1.0)
        self.t_mission, self.step = t_mission, phase.index
        return t_mission, phase

    def _enter_landing_phase(self, flight: _Flight, phase: Any) -> None:
        """At the mission's land step, every drone under planner control or hovering lands (once)."""
        if phase.kind != "land" or flight.landing_phase:
            return
        flight.landing_phase = True
        for n, mode in self.modes.items():
            if mode in (Mode.PLANNER, Mode.HOVER):
                self._set_mode(n, Mode.LANDING)
                self._act(n, failsafe.Action.LAND)

    def _apply_failsafes(self, flight: _Flight, now: float) -> None:
        """The failsafe rules on the fleet's health: their events logged, their modes set, their actions done."""
        decision = failsafe.decide(
            now, self.modes, self._health(), self.cfg.failsafe, flight.failsafe, geofence=self.cfg.arena.geofence
        )
        by = "operator" if decision.state.signals > flight.failsafe.signals else "failsafe"
        flight.failsafe = decision.state
        why: dict[str, str] = {}
        for event in decision.events:
            self._event(event.level, event.drone, event.text, now)
            if event.drone is not None:
                why[event.drone] = event.text
        for n, mode in decision.modes.items():
            if mode in _EARLY_END and self.modes[n] in _FLYING and not flight.landing_phase:
                self._abort(by, n, self._left_planner.get(n, why.get(n, mode.name)))
            if self.modes[n] in (Mode.PLANNER, Mode.TAKING_OFF) and mode == Mode.HOVER:
                self._left_planner[n] = why.get(n, "hover")
            elif mode == Mode.PLANNER:
                self._left_planner.pop(n, None)
            self._set_mode(n, mode)
        for n, actions in decision.actions.items():
            for a in actions:
                self._act(n, a)

    def _flight_over(self, flight: _Flight, t_mission: float) -> bool:
        """Every drone down (and no landing pending), or the mission's tail over with some still up."""
        if flight.mission_t0 is None:
            return False
        if all(m in _DOWN for m in self.modes.values()) and not self._busy():
            return True
        if t_mission > self.cfg.mission.duration + self.opt.tail_s:
            up = {n: m.name for n, m in self.modes.items() if m not in _DOWN}
            self._event(logging.ERROR, None, f"drones still up {self.opt.tail_s:.0f} s after the mission: {up}")
            for n in up:
                self._abort("manager", n, f"still up {self.opt.tail_s:.0f} s after the mission")
            return True
        return False

    def _flush_recording(self) -> None:
        """Flush the flight log; a failure or the output disk running full is an event (once), never the end of
        the flight."""
        import shutil

        problem = None
        try:
            self.flight_log.flush()
            free_mb = shutil.disk_usage(self.opt.out_dir).free / 2**20
            if free_mb < RECORDING_LOW_MB:
                problem = f"recording: {self.opt.out_dir} has {free_mb:.0f} MB free, the recording may be cut"
        except Exception as exc:  # noqa: BLE001 - the flight goes on without its recording
            problem = f"recording failed: {exc}"
        if problem and problem.split(":")[0] not in self._recording_events:
            self._recording_events.add(problem.split(":")[0])
            self.recording_events.append(problem)
            log.error("%s", problem)
            try:
                self.flight_log.event(time.monotonic_ns(), logging.ERROR, problem)
            except Exception as exc:  # noqa: BLE001 - the console line above stands
                log.debug("recording event not logged: %s", exc)

    def _resources(self) -> dict[str, Any]:
        """CPU [% of one core, since start] and memory [MB RSS] of this process and of each planner."""
        import psutil

        wall = (time.monotonic_ns() - self.t0_ns) / 1e9
        me = psutil.Process()
        out: dict[str, Any] = {
            "manager_cpu_pct": 100 * sum(me.cpu_times()[:2]) / wall,
            "manager_rss_mb": me.memory_info().rss / 2**20,
            "planner_cpu_pct": {},
        }
        for name, proc in self.supervisor.procs.items():
            try:
                p = psutil.Process(proc.pid)
                out["planner_cpu_pct"][name] = 100 * sum(p.cpu_times()[:2]) / (time.time() - p.create_time())
            except psutil.Error:
                out["planner_cpu_pct"][name] = None
        lat = np.array(self.flight_log.latency_ms)
        if len(lat):
            out["state_to_rc_ms"] = {
                "p50": float(np.percentile(lat, 50)),
                "p99": float(np.percentile(lat, 99)),
                "n": int(len(lat)),
            }
        return out

    def _busy(self) -> bool:
        return any(not f.done() for f in self._landings.values())

    def _after_takeoff(self, takeoff: Future) -> None:
        """Take-off done: drones still TAKING_OFF go to PLANNER (those that failed land)."""
        failed = getattr(takeoff.exception(), "failures", {}) if takeoff.exception() else {}
        for n in self.names:
            if self.modes[n] != Mode.TAKING_OFF:
                continue
            if n in failed:
                self._event(logging.ERROR, n, f"take-off failed: {failed[n]}")
                self._abort("manager", n, f"take-off failed: {failed[n]}")
                self._set_mode(n, Mode.LANDING)
                self._act(n, failsafe.Action.LAND)
            else:
                self._set_mode(n, Mode.PLANNER)

    def _tick_hover_and_landings(self) -> None:
        for n, mode in self.modes.items():
            if mode == Mode.HOVER:
                self._hover[n].set_enabled(True)
                self._hover[n].send((0, 0, 0, 0))
            else:
                self._hover[n].set_enabled(False)
        for n, fut in list(self._landings.items()):
            if fut.done():
                del self._landings[n]
                if fut.exception() is not None:
                    log.error("%s: land: %s", n, fut.exception())
                    if self.modes[n] == Mode.LANDING:
                        self._set_mode(n, Mode.LOST)  # its link is silent: fleet.hub.landing tries again at the end
                elif self.modes[n] == Mode.LANDING:
                    self._set_mode(n, Mode.LANDED)
