"""One drone's planning, no I/O: a tick's inputs in, a Tick (sticks, the plan) and its PlannerDiag out.

PlannerCore.tick plans for M = 1 on the newest swarm state and mission (fleet.node.process is its I/O shell,
fleet.offline.replan replays it from a recording). No sockets, threads or clocks here but perf_counter for compute_us.

Neighbours: every other record of SwarmState is a neighbour candidate, tracked or not — the manager keeps
publishing a lost or landed drone's last pose there, so the k nearest by position always include it and the
planner keeps clear of it. Its velocity counts as zero when it is not tracked.

Staleness: a swarm state is judged by its publish stamp against this host's monotonic clock, corrected by the
smallest (receive − publish) offset seen so far, so the same rule works when the planner runs on another lab
machine (a different monotonic clock) and equals the plain stamp age on one host up to the minimum transport
latency. Stale (older than stale_ms, own drone absent or untracked, no mission for MISSION_STALE_S, or the
mission's shape or route not received yet) → rc 0 0 0 0 is sent explicitly at the rate while the gate is open.

Delay: a command planned now takes effect when it reaches the drone, so every state (own and neighbours') is
predicted ahead by the pose's age at plan time plus the radio's one-way delay (RcSender.one_way_s, measured by
`battery?` round trips on the rc socket) before planning (`observation`'s delay_s).

Route phases fly planner.navigation.follow_route on the mission's RouteDef at its t_route, the law of the
batch simulator (sim_backend.scenarios). Every RouteDef of a tick is kept (the manager sends them all at 1 Hz).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from fleet.node.rc import RcGains, rc_sticks
from fleet.wire.messages import MissionState, PlannerDiag, ShapeDef, SwarmState
from planner.errors import InputError
from planner.navigation import follow_route
from planner.obstacles import Obstacles
from planner.params import GRFParams
from planner.plan import TERMS, plan
from planner.shapes import RegionView, Shape, prepare
from planner.trajectory import Route
from planner.types import Observation, PlanResult, Scene

Array = npt.NDArray[np.float64]
MISSION_STALE_S = 1.0  # no MissionState for this long (≥ 10 missed at 10 Hz) → stale
ZERO_RC = (0, 0, 0, 0)


@dataclass(frozen=True)
class Tick:
    """What one tick decided: sticks, whether inputs were stale, the plan (None when stale) and its cost.

    frame, age_ms : the mocap frame used and its age [ms] (0 / NaN when there was none)
    yaw : own mocap yaw [rad] (NaN without a record of the drone)
    """

    rc: tuple[int, int, int, int]
    stale: bool
    result: PlanResult | None
    frame: int
    age_ms: float
    compute_us: float
    yaw: float = math.nan


class ClockOffset:
    """Age of a remote stamp on this host's clock: min over samples of (receive − publish) is the offset [ns]."""

    def __init__(self) -> None:
        self.offset_ns: int | None = None

    def update(self, publish_ns: int, receive_ns: int) -> None:
        d = receive_ns - publish_ns
        self.offset_ns = d if self.offset_ns is None else min(self.offset_ns, d)

    def age_ms(self, publish_ns: int, now_ns: int) -> float:
        """now − (publish + offset) [ms]; +inf before any sample."""
        if self.offset_ns is None:
            return math.inf
        return (now_ns - publish_ns - self.offset_ns) / 1e6


def observation(
    swarm: SwarmState,
    me: int,
    mission: MissionState,
    k: int,
    u_last: Array,
    v_max: float,
    route: Route | None = None,
    delay_s: float = 0.0,
) -> Observation:
    """The Observation (M = 1) of record `me` of `swarm`: its k nearest other records by planar position, every
    state predicted delay_s [s] ahead (eq. dynamics, planner.candidates.predict: the drone under u_last, each
    neighbour under zero input — its own is unknown —, speeds clipped at v_max).

    u_last (2,) own last acceleration [m/s²]; neighbours' u are unknown (zeros); untracked records are kept
    at their last pose with zero velocity (a record with no position yet is no neighbour: nothing to keep clear
    of). v_d: mission.v_d, or with a mission.route_id planner.navigation's follow_route along `route` (that
    route's, required then) at mission.t_route, from the pose as measured. Built in Python floats: it runs on the
    latency path, where numpy's calls on (1, 2) arrays cost more than the arithmetic (tests: bit-identical to
    predict).
    """
    if not (math.isfinite(delay_s) and delay_s >= 0):
        raise ValueError(f"observation: delay_s must be finite and ≥ 0, got {delay_s!r}")
    xy = swarm.position[:, :2].tolist()
    px, py = xy[me]
    d2 = [(x - px) * (x - px) + (y - py) * (y - py) for x, y in xy]
    nearest = sorted((i for i, d in enumerate(d2) if i != me and math.isfinite(d)), key=d2.__getitem__)[:k]
    vel, tracked = swarm.velocity[:, :2].tolist(), swarm.tracking.tolist()
    states = [_state(xy[i], vel[i], tracked[i]) for i in (me, *nearest)]
    ux, uy = np.asarray(u_last, dtype=float).tolist()
    if delay_s > 0:
        own = _ahead(states[0], ux, uy, delay_s, v_max)
        states = [own] + [_ahead(s, 0.0, 0.0, delay_s, v_max) for s in states[1:]]
    n = len(nearest)
    pad = [(0.0, 0.0, 0.0, 0.0)] * (k - n)
    v_d = np.array([mission.v_d], dtype=float)
    if mission.route_id:
        if route is None:
            raise InputError(f"mission route {mission.route_id} is needed for its v_d and was not given")
        v_d = follow_route(route, mission.t_route, np.array([[px, py]]), v_max).reshape(1, 2)
    goal = mission.goal if all(map(math.isfinite, mission.goal)) else (px, py)
    (x, y, vx, vy), nbr = states[0], states[1:] + pad
    return Observation(
        p=np.array([[x, y]]),
        v=np.array([[vx, vy]]),
        u_last=np.array([[ux, uy]]),
        v_d=v_d,
        goal=np.array([goal], dtype=float),
        nbr_p=np.array([[s[:2] for s in nbr]], dtype=float).reshape(1, k, 2),
        nbr_v=np.array([[s[2:] for s in nbr]], dtype=float).reshape(1, k, 2),
        nbr_u=np.zeros((1, k, 2)),
        nbr_valid=np.array([[True] * n + [False] * (k - n)], dtype=bool).reshape(1, k),
    )


def _state(p: list[float], v: list[float], tracked: bool) -> tuple[float, float, float, float]:
    """A record's (x, y, vx, vy) as a neighbour's: its velocity zero when untracked, each non-finite component zero."""
    (x, y), (vx, vy) = p, v
    return x, y, vx if tracked and math.isfinite(vx) else 0.0, vy if tracked and math.isfinite(vy) else 0.0


def _ahead(
    state: tuple[float, float, float, float], ux: float, uy: float, t: float, v_max: float
) -> tuple[float, float, float, float]:
    """(x, y, vx, vy) of one state after t [s] under input u (eq. dynamics): planner.candidates.predict's
    arithmetic, in the same order — v' = v + u·t scaled to ‖v'‖ ≤ v_max, p' = p + ½t(v + v')."""
    px, py, vx, vy = state
    nx, ny = vx + ux * t, vy + uy * t
    speed = math.sqrt(nx * nx + ny * ny)
    if speed > v_max:
        scale = v_max / speed
        nx, ny = nx * scale, ny * scale
    return px + 0.5 * t * (vx + nx), py + 0.5 * t * (vy + ny), nx, ny


def scene(mission: MissionState, shape: Shape | None, obstacles: Obstacles) -> Scene:
    """The Scene of a mission state: its region (the shape posed at centre/heading/velocity) and obstacles."""
    region = None
    if mission.shape_id and shape is not None:
        region = RegionView(shape, np.asarray(mission.centre), mission.heading, np.asarray(mission.region_velocity))
    return Scene(obstacles=obstacles, region=region, mean_shift=mission.mean_shift)


@dataclass
class PlannerCore:
    """One drone's planning state, no I/O: own last input, held yaw, shape and route caches, latest obstacles.

    params, k, gains : GRF parameters, neighbours perceived, rc gains; stale_ms : swarm age limit [ms]
    """

    params: GRFParams
    k: int = 3
    gains: RcGains = field(default_factory=RcGains)
    stale_ms: float = 200.0
    u_last: Array = field(default_factory=lambda: np.zeros(2))
    yaw_ref: float | None = None
    shapes: dict[int, Shape] = field(default_factory=dict)
    routes: dict[int, Route] = field(default_factory=dict)
    obstacles: Obstacles = field(default_factory=Obstacles.empty)
    _scene: tuple[MissionState, Shape | None, Obstacles, Scene] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.k < 0:
            raise InputError(f"planner k (neighbours) must be ≥ 0, got {self.k}")
        if not self.stale_ms > 0:
            raise InputError(f"planner stale_ms must be positive, got {self.stale_ms}")

    def add_shape(self, shape_def: ShapeDef) -> None:
        """Cache a ShapeDef's Shape by id (rebuilt only for a new id) and build its mean-shift tables now (the
        costly part of the first plan in it)."""
        if shape_def.shape_id not in self.shapes:
            shape = shape_def.shape()
            prepare(shape, self.params.r_sen, self.params.r_a)
            self.shapes[shape_def.shape_id] = shape

    def judge(
        self,
        drone_id: int | None,
        swarm: SwarmState | None,
        age_ms: float,
        mission: MissionState | None,
        mission_age_s: float,
    ) -> tuple[int | None, Shape | None, Route | None, bool]:
        """(own record, the mission's shape and route, whether the inputs are stale) of a tick's inputs."""
        me = _row(swarm, drone_id) if swarm is not None and drone_id is not None else None
        shape = self.shapes.get(mission.shape_id) if mission is not None else None
        route = self.routes.get(mission.route_id) if mission is not None else None
        stale = bool(
            me is None
            or swarm is None
            or not swarm.tracking[me]
            or not age_ms <= self.stale_ms
            or not np.isfinite(swarm.position[me]).all()  # a NaN pose is no pose
            or mission is None
            or not mission_age_s <= MISSION_STALE_S
            or (mission.shape_id and shape is None)
            or (mission.route_id and route is None)
        )
        return me, shape, route, stale

    def tick(
        self,
        drone_id: int | None,
        swarm: SwarmState | None,
        age_ms: float,
        mission: MissionState | None,
        mission_age_s: float,
        link_delay_s: float = 0.0,
    ) -> Tick:
        """Plan one step for drone `drone_id` (its SwarmState drone_id; None while unknown).

        age_ms: age of `swarm` [ms]; mission_age_s: since the last MissionState [s]. Stale inputs → zero sticks.
        link_delay_s: the radio's one-way delay [s]; every state is predicted age + link delay ahead (planner.plan
        advance), to when the command takes effect.
        """
        frame = swarm.frame if swarm is not None else 0
        me, shape, route, stale = self.judge(drone_id, swarm, age_ms, mission, mission_age_s)
        own_yaw = float(swarm.yaw[me]) if me is not None else math.nan  # type: ignore[union-attr]
        if stale:
            self.u_last = np.zeros(2)
            return Tick(ZERO_RC, True, None, frame, age_ms, 0.0, own_yaw)
        assert me is not None and swarm is not None and mission is not None
        yaw = float(swarm.yaw[me])
        if self.yaw_ref is None:
            self.yaw_ref = yaw
        t0 = time.perf_counter()
        obs = planned_observation(
            swarm, me, mission, self.k, self.u_last, self.params.v_max, route, age_ms, link_delay_s
        )
        if (
            self._scene is None
            or self._scene[0] is not mission
            or self._scene[1] is not shape
            or self._scene[2] is not self.obstacles
        ):  # a new mission state (≤ 10 Hz), shape or obstacle set
            self._scene = (mission, shape, self.obstacles, scene(mission, shape, self.obstacles))
        result = plan(obs, self._scene[3], self.params)
        compute_us = (time.perf_counter() - t0) * 1e6
        self.u_last = result.u[0].copy()
        vx, vy = result.v_cmd[0].tolist()
        rc = rc_sticks(vx, vy, float(swarm.position[me, 2]), yaw, mission.height, self.yaw_ref, self.gains)
        return Tick(rc, False, result, frame, age_ms, compute_us, own_yaw)


def planned_observation(
    swarm: SwarmState,
    me: int,
    mission: MissionState,
    k: int,
    u_last: np.ndarray,
    v_max: float,
    route: Route | None,
    age_ms: float,
    link_delay_s: float,
) -> Observation:
    """What a tick plans on: the observation of record `me`, predicted the pose age plus the radio's one-way delay
    ahead, to when the command takes effect."""
    return observation(swarm, me, mission, k, u_last, v_max, route, max(0.0, age_ms) / 1e3 + link_delay_s)


def _row(swarm: SwarmState, drone_id: int) -> int | None:
    """The record of `drone_id` in `swarm` (the manager's records are in drone-id order: checked first), or None."""
    ids = swarm.drone_id
    if 0 <= drone_id < len(ids) and ids[drone_id] == drone_id:
        return drone_id
    rows = np.flatnonzero(ids == drone_id)
    return int(rows[0]) if rows.size else None


@dataclass(frozen=True)
class TickInputs:
    """What a tick started from besides the frame and the mission (PlannerDiag's replay fields)."""

    mission_seq: int = 0
    mission_age_s: float = math.nan
    u_last: tuple[float, float] = (0.0, 0.0)
    yaw_ref: float = math.nan
    have: int = 0  # bit 0 the mission's shape was known, bit 1 its route
    obstacles_crc: int = 0
    link_delay_s: float = 0.0  # the radio's one-way delay the tick predicted ahead by


def diag(
    drone_id: int,
    seq: int,
    stamp_ns: int,
    tick: Tick,
    enabled: bool,
    inputs: TickInputs = TickInputs(),
    errors: int = 0,
    malformed: int = 0,
) -> PlannerDiag:
    """The PlannerDiag of one tick (with the inputs it started from; errors, malformed: the node's counts)."""
    r = tick.result
    q_peak = math.nan
    if r is None:
        choice, sweeps, u_star, v_cmd, terms = -1, 0, (0.0, 0.0), (0.0, 0.0), (0.0,) * len(TERMS)
    else:
        choice, sweeps = int(r.choice[0]), int(r.sweeps[0])
        u_star, v_cmd = tuple(r.u_star[0]), tuple(r.v_cmd[0])
        terms = tuple(float(r.terms[name][0]) for name in TERMS)
        q_peak = float(r.q_peak[0]) if r.q_peak is not None else math.nan
    age = tick.age_ms if math.isfinite(tick.age_ms) else -1.0
    return PlannerDiag(
        drone_id,
        seq & 0xFFFFFFFF,
        stamp_ns,
        tick.frame & 0xFFFFFFFF,
        age,
        tick.compute_us,
        choice,
        sweeps,
        u_star,
        v_cmd,
        tick.rc,
        terms,
        tick.stale,
        enabled,
        errors & 0xFFFFFFFF,
        malformed & 0xFFFFFFFF,
        inputs.mission_seq,
        (tick.age_ms, inputs.mission_age_s),
        inputs.u_last,
        tick.yaw,
        inputs.yaw_ref,
        q_peak,
        inputs.have,
        inputs.obstacles_crc,
        inputs.link_delay_s,
    )
