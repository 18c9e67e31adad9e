"""The planner process end to end: a real hub and a fake fleet in this process, `tello-fleet planner` as a
subprocess, and a UDP socket standing in for the drone. Loopback only; every wait is bounded."""

from __future__ import annotations

import math
import signal
import socket
import subprocess
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest
import zenoh

from fleet.commands._options import parse_address
from fleet.hub.planner_rig import PlannerRig
from fleet.hub.supervisor import planner_command
from fleet.hub.turns import TurnDealer
from fleet.node.core import ClockOffset, PlannerCore, observation
from fleet.node.rc import RcGains, parse_gains
from fleet.wire import bus
from fleet.wire.beacon import Beacon, new_instance_id
from fleet.wire.bus import KEY_OBSTACLES
from fleet.wire.messages import DroneMode, MissionState, ObstacleSet, PlannerDiag, RouteDef, ShapeDef, SwarmState
from fleet.wire.modes import Mode
from planner.candidates import predict
from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.params import preset
from planner.shapes import Shape
from planner.trajectory import Route
from sim_backend import scenarios

pytestmark = pytest.mark.timeout(60)

DRONE = "t1"
ME = 2  # the drone's index in the (fake) lab map
PARAMS = preset("real-cal")


def _swarm(me_pos, me_yaw, others=(), tracking=True, frame=1, publish_ns=None) -> SwarmState:
    pos = np.array([[*me_pos]] + [list(o) for o in others], dtype=float).reshape(-1, 3)
    n = len(pos)
    yaw = np.zeros(n)
    yaw[0] = me_yaw
    track = np.ones(n, bool)
    track[0] = tracking
    return SwarmState(
        frame,
        0,
        time.monotonic_ns() if publish_ns is None else publish_ns,
        np.arange(ME, ME + n),
        pos,
        np.tile([0.0, 0, 0, 1], (n, 1)),
        yaw,
        np.zeros((n, 3)),
        track,
    )


def _mission(v_d=(0.3, 0.0), height=1.0, shape_id=0, kind=2) -> MissionState:
    return MissionState(1, 5.0, 1, kind, shape_id, (0.0, 0.0), 0.0, (0.0, 0.0), (math.nan, math.nan), v_d, height, True)


class FakeFleet:
    """The manager's side: frames at 40 Hz dealt to the drone at 20 Hz (fleet.hub.turns), mission, shape and obstacles
    at 10 Hz, the drone's mode at 10 Hz."""

    def __init__(self, session: zenoh.Session, yaw: float) -> None:
        self.session, self.yaw = session, yaw
        self.mode = Mode.HOVER
        self.publish_swarm = True
        self.tracking = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        obstacles = ObstacleSet.of(Obstacles.empty()).encode()
        dealer = TurnDealer(1, 20.0)
        i = 0
        while not self._stop.wait(0.025):
            i += 1
            if self.publish_swarm and dealer.deal(i * 0.025):
                self.session.put(
                    bus.key_turn(DRONE),
                    _swarm((0.0, 0.0, 1.0), self.yaw, [(3.0, 3.0, 1.0)], self.tracking, frame=i).encode(),
                )
            if i % 4 == 0:
                self.session.put(bus.KEY_MISSION, _mission().encode())
                self.session.put(KEY_OBSTACLES, obstacles)
                self.session.put(bus.key_mode(DRONE), DroneMode(ME, self.mode, i, time.monotonic_ns()).encode())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


@dataclass
class Rig:
    """The planner on its rig (fleet.hub.planner_rig) and the fake fleet feeding it."""

    planner: PlannerRig
    fleet: FakeFleet

    @property
    def hub(self) -> zenoh.Session:
        return self.planner.hub

    @property
    def drone(self) -> socket.socket:
        return self.planner.drone

    @property
    def proc(self) -> subprocess.Popen:
        return self.planner.proc

    @property
    def diags(self) -> object:
        return self.planner.diags

    def collect(self, seconds: float) -> list[tuple[float, tuple[int, ...]]]:
        """(arrival time [s], sticks) of every rc datagram within `seconds`."""
        return [(t_ns / 1e9, rc) for t_ns, rc in self.planner.rc(seconds)]

    def settle(self, seconds: float = 0.4) -> None:
        self.collect(seconds)
        self.planner.sent()


def _wait(cond, seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def _start_rig(yaw: float) -> Rig:
    planner = PlannerRig.start(DRONE, args=("--rate", "20", "--stale-ms", "200"), stderr=subprocess.PIPE)
    return Rig(planner, FakeFleet(planner.hub, yaw))


def _stop_rig(rig: Rig) -> None:
    rig.fleet.close()
    rig.planner.close()


@pytest.fixture(scope="module")
def rig():
    r = _start_rig(yaw=0.0)
    try:
        assert _wait(lambda: r.planner.alive(), 10.0), "the planner's liveliness token never appeared"
        yield r
    finally:
        _stop_rig(r)


def _near_plan(rc, yaw: float) -> bool:
    """rc is what PlannerCore plans on the rig's state, within one stick unit: the node predicts the state ahead
    by the pose's measured age (a few ms), the offline plan by 5 ms."""
    return bool(np.abs(np.subtract(rc, _expected_rc(yaw))).max() <= 1)


def _expected_rc(yaw: float, ticks: int = 30) -> tuple[int, ...]:
    core = PlannerCore(PARAMS, 3, RcGains(), 200.0)
    for _ in range(ticks):
        tick = core.tick(ME, _swarm((0.0, 0.0, 1.0), yaw, [(3.0, 3.0, 1.0)]), 5.0, _mission(), 0.05)
    return tick.rc


def _heading_error(rc, yaw: float) -> float:
    """Angle [rad] between v_d (+x) and the world velocity the sticks a (right), b (forward) command at yaw."""
    forward, left = rc[1], -rc[0]
    vx, vy = math.cos(yaw) * forward - math.sin(yaw) * left, math.sin(yaw) * forward + math.cos(yaw) * left
    return abs(math.atan2(vy, vx))


def test_rc_at_the_rate_while_planner_and_matches_the_plan(rig):
    rig.fleet.mode = Mode.PLANNER
    rig.settle()
    got = rig.collect(2.0)
    rates = len(got) / 2.0
    assert 17.0 <= rates <= 22.0, rates
    gaps = np.diff([t for t, _ in got])
    assert np.median(gaps) == pytest.approx(0.05, abs=0.01)
    sticks = np.array([rc for _, rc in got])
    # facing +x, v_d = 0.3 m/s along +x (the other drone 4.2 m away): mostly forward stick, height and yaw held
    assert _heading_error(sticks[-1], 0.0) < math.radians(35) and sticks[-1][1] > 3
    assert tuple(sticks[-1][2:]) == (0, 0) and _near_plan(sticks[-1], 0.0)
    diags = []
    while (s := rig.diags.try_recv()) is not None:
        diags.append(PlannerDiag.decode(s.payload))
    fresh = [m for m in diags if not m.stale]
    assert len(fresh) >= 30 and all(m.enabled and m.drone_id == ME for m in fresh)
    assert fresh[-1].rc == tuple(sticks[-1]) and fresh[-1].v_cmd[0] > 0.05 and fresh[-1].choice >= 0
    # measured (their speed is bench/bench_plan.py's and bench/bench_planner_latency.py's)
    assert all(m.compute_us > 0 and 0 <= m.state_age_ms < math.inf for m in fresh)
    assert np.all(np.diff([m.seq for m in diags]) > 0)


def test_no_rc_unless_the_mode_is_planner(rig):
    rig.fleet.mode = Mode.PLANNER
    rig.settle()
    rig.fleet.mode = Mode.HOVER
    got = rig.collect(1.0)
    # the gate closes: at most the ticks before the mode arrived, then one explicit zero, then silence
    assert got and got[-1][1] == (0, 0, 0, 0)
    assert all(t <= got[-1][0] for t, _ in got)
    assert rig.collect(0.8) == []
    rig.fleet.mode = Mode.LANDED
    assert rig.collect(0.6) == []


@pytest.mark.parametrize("fault", ["swarm silent", "own drone untracked"])
def test_stale_inputs_send_zero_sticks_at_the_rate(rig, fault):
    rig.fleet.mode = Mode.PLANNER
    rig.settle()
    assert any(rc != (0, 0, 0, 0) for _, rc in rig.collect(0.3))
    if fault == "swarm silent":
        rig.fleet.publish_swarm = False
    else:
        rig.fleet.tracking = False
    try:
        rig.collect(0.35)  # the 200 ms stale limit passes
        got = rig.collect(1.0)
        assert 16 <= len(got) <= 22 and all(rc == (0, 0, 0, 0) for _, rc in got)
        stale = [PlannerDiag.decode(s.payload) for s in iter(rig.diags.try_recv, None)][-10:]
        assert len(stale) == 10 and all(m.stale and m.enabled and m.rc == (0, 0, 0, 0) for m in stale)
    finally:
        rig.fleet.publish_swarm, rig.fleet.tracking = True, True
    rig.collect(0.3)
    assert any(rc != (0, 0, 0, 0) for _, rc in rig.collect(0.5))


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_liveliness_appears_and_goes_with_the_process(sig):
    rig = _start_rig(yaw=math.pi / 2)
    watch = rig.hub.liveliness().declare_subscriber(bus.key_alive(DRONE), zenoh.handlers.FifoChannel(64), history=True)
    try:
        assert _wait(lambda: rig.planner.alive(), 10.0)
        rig.fleet.mode = Mode.PLANNER
        rig.collect(0.5)
        got = rig.collect(0.5)
        # facing +y, v_d along +x is to the drone's right: mostly stick a > 0; yaw held at the start yaw
        assert got and _near_plan(got[-1][1], math.pi / 2) and got[-1][1][0] > 3
        assert _heading_error(got[-1][1], math.pi / 2) < math.radians(35) and got[-1][1][3] == 0
        t0 = time.monotonic()
        rig.proc.send_signal(sig)
        code = rig.proc.wait(5)
        assert _wait(lambda: not rig.planner.alive(), 3.0)
        kinds: list[zenoh.SampleKind] = []  # the subscriber's DELETE may come a moment after the query says gone
        deadline = time.monotonic() + 3.0
        while (not kinds or kinds[-1] != zenoh.SampleKind.DELETE) and time.monotonic() < deadline:
            sample = watch.try_recv()
            if sample is None:
                time.sleep(0.02)
            else:
                kinds.append(sample.kind)
        assert kinds[0] == zenoh.SampleKind.PUT and kinds[-1] == zenoh.SampleKind.DELETE, kinds
        if sig == signal.SIGTERM:
            assert code == 0, rig.proc.stderr.read()
            assert rig.collect(0.3)[-1][1] == (0, 0, 0, 0)  # the gate closed with an explicit zero
        else:
            assert code == -signal.SIGKILL
            assert time.monotonic() - t0 < 2.5  # the 1 s lease declares it gone
    finally:
        watch.undeclare()
        _stop_rig(rig)


def test_hub_gone_the_planner_lands_its_drone_within_1s_and_exits():
    rig = _start_rig(yaw=0.0)
    try:
        assert _wait(lambda: rig.planner.alive(), 10.0)
        rig.fleet.mode = Mode.PLANNER
        assert _wait(lambda: rig.collect(0.2) != [], 10.0), "no rc while the hub beats"
        rig.planner.beacon.close()  # the manager hangs: no more beats (the hub session itself stays up)
        t0 = time.monotonic()
        words: list[tuple[float, bytes]] = []
        rig.drone.settimeout(0.1)
        while time.monotonic() - t0 < 5.0 and rig.proc.poll() is None:
            try:
                words.append((time.monotonic() - t0, rig.drone.recv(64)))
            except TimeoutError:
                pass
        lands = [t for t, w in words if w == b"land"]
        assert lands and lands[0] < 1.0 and len(lands) >= 5, words[-5:]
        assert not any(w.startswith(b"rc ") and w != b"rc 0 0 0 0" for t, w in words if t > lands[0])
        assert rig.proc.wait(5) == 3
        rig.planner.beacon = Beacon(rig.hub, new_instance_id())  # for _stop_rig
    finally:
        _stop_rig(rig)


def test_a_planner_never_serves_another_hub_instance():
    rig = _start_rig(yaw=0.0)
    try:
        assert _wait(lambda: rig.planner.alive(), 10.0)
        rig.fleet.mode = Mode.PLANNER
        assert _wait(lambda: rig.collect(0.2) != [], 10.0), "no rc while the hub beats"
        rig.planner.beacon.close()
        rig.planner.beacon = Beacon(rig.hub, new_instance_id())  # a new manager on the same endpoint
        time.sleep(1.0)  # its beat gone for 0.5 s: no rc since (what came before is drained here)
        rig.drone.setblocking(False)
        while True:
            try:
                rig.drone.recv(64)
            except BlockingIOError:
                break
        rig.drone.settimeout(0.1)
        got = []
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            try:
                got.append(rig.drone.recv(64))
            except TimeoutError:
                pass
        assert not any(w.startswith(b"rc ") and w != b"rc 0 0 0 0" for w in got), got[:5]
        assert b"land" in got
        assert rig.proc.wait(5) == 3, rig.proc.stderr.read()  # it landed its drone and left
    finally:
        _stop_rig(rig)


def test_hub_missing_is_a_one_line_error():
    proc = subprocess.run(
        planner_command(DRONE, bus.free_endpoint(), None, ("--hub-id", new_instance_id(), "--address", "127.0.0.1:9")),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert proc.returncode == 2 and "no zenoh hub answered" in proc.stderr and proc.stderr.count("\n") == 1


# --- the pure core ----------------------------------------------------------------------------------------------
def test_observation_keeps_k_nearest_including_untracked_last_poses():
    others = [(5.0, 0.0, 1.0), (0.5, 0.0, 0.0), (-1.0, 0.0, 1.0), (0.0, 2.0, 1.0)]
    sw = _swarm((0.0, 0.0, 1.0), 0.0, others)
    sw = SwarmState(
        sw.frame,
        0,
        sw.publish_ns,
        sw.drone_id,
        sw.position,
        sw.quaternion,
        sw.yaw,
        np.full((5, 3), 0.2),
        np.array([True, True, False, True, True]),
    )
    obs = observation(sw, 0, _mission(), 3, np.zeros(2), PARAMS.v_max)
    assert obs.nbr_valid.tolist() == [[True, True, True]]
    assert obs.nbr_p[0].tolist() == [[0.5, 0.0], [-1.0, 0.0], [0.0, 2.0]]  # a landed drone still counts
    assert obs.nbr_v[0].tolist() == [[0.0, 0.0], [0.2, 0.2], [0.2, 0.2]]  # untracked: velocity zero
    few = observation(sw, 0, _mission(), 6, np.zeros(2), PARAMS.v_max)
    assert few.nbr_valid[0].tolist() == [True] * 4 + [False] * 2 and np.all(few.nbr_p[0, 4:] == 0)
    # a drone never seen (NaN pose, as the manager publishes it before its first frame) is nobody to avoid,
    # and a NaN velocity of a tracked drone (its filter not started) counts as zero
    pos, vel = sw.position.copy(), sw.velocity.copy()
    pos[1], vel[3] = np.nan, np.nan
    unseen = SwarmState(sw.frame, 0, sw.publish_ns, sw.drone_id, pos, sw.quaternion, sw.yaw, vel, sw.tracking)
    obs = observation(unseen, 0, _mission(), 6, np.zeros(2), PARAMS.v_max)
    assert obs.nbr_valid[0].tolist() == [True] * 3 + [False] * 3
    assert obs.nbr_p[0, :3].tolist() == [[0.5, 0.0], [-1.0, 0.0], [0.0, 2.0]]  # not the NaN one at (5, 0)
    assert obs.nbr_v[0, :3].tolist() == [[0.0, 0.0], [0.0, 0.0], [0.2, 0.2]] and np.isfinite(obs.nbr_v).all()


def test_observation_predicts_own_and_neighbour_states_by_the_delay():
    sw = _swarm((0.0, 0.0, 1.0), 0.0, [(1.0, 1.0, 1.0)])
    vel = np.array([[0.2, 0.0, 0.0], [0.0, 0.1, 0.0]])
    sw = SwarmState(sw.frame, 0, sw.publish_ns, sw.drone_id, sw.position, sw.quaternion, sw.yaw, vel, sw.tracking)
    obs = observation(sw, 0, _mission(), 2, np.array([0.5, 0.0]), 0.5, delay_s=0.2)
    assert obs.p[0].tolist() == pytest.approx([0.2 * 0.2 + 0.5 * 0.5 * 0.04, 0.0])  # p + v t + ½ u t²
    assert obs.v[0].tolist() == pytest.approx([0.3, 0.0])
    assert obs.nbr_valid.tolist() == [[True, False]]
    assert np.allclose(obs.nbr_p[0], [[1.0, 1.02], [0.0, 0.0]])  # under zero input; the padding slot stays zero
    assert np.array_equal(observation(sw, 0, _mission(), 2, np.array([0.5, 0.0]), 0.5).p, [[0.0, 0.0]])
    with pytest.raises(ValueError, match="delay_s"):
        observation(sw, 0, _mission(), 2, np.zeros(2), 0.5, delay_s=math.nan)


def test_observation_prediction_is_planner_predict_bit_for_bit():
    """observation() predicts in Python floats; planner.candidates.predict (eq. dynamics, numpy) is the law: the
    same bits for 400 random states, over 100 of them clipped at v_max."""
    rng = np.random.default_rng(7)
    clipped = 0
    for _ in range(100):
        pos = np.c_[rng.uniform(-3, 3, (4, 2)), np.ones(4)]
        vel = np.c_[rng.uniform(-0.6, 0.6, (4, 2)), np.zeros(4)]
        sw = _swarm(tuple(pos[0]), 0.0, [tuple(p) for p in pos[1:]])
        sw = SwarmState(sw.frame, 0, sw.publish_ns, sw.drone_id, sw.position, sw.quaternion, sw.yaw, vel, sw.tracking)
        u, t = rng.uniform(-0.7, 0.7, 2), float(rng.uniform(0.0, 0.3))
        obs = observation(sw, 0, _mission(), 3, u, 0.5, delay_s=t)
        p_own, v_own = predict(pos[:1, :2], vel[:1, :2], u[None], t, 0.5)
        assert np.array_equal(obs.p, p_own) and np.array_equal(obs.v, v_own)
        order = np.argsort(np.square(pos[1:, :2] - pos[0, :2]).sum(axis=1), kind="stable") + 1
        p_nbr, v_nbr = predict(pos[order, :2], vel[order, :2], np.zeros((3, 2)), t, 0.5)
        assert np.array_equal(obs.nbr_p[0], p_nbr) and np.array_equal(obs.nbr_v[0], v_nbr)
        clipped += int(np.isclose(np.hypot(*v_own.T), 0.5).sum() + np.isclose(np.hypot(*v_nbr.T), 0.5).sum())
    assert clipped > 100


def _route_mission(route_id: int, t_route: float, leader) -> MissionState:
    return MissionState(
        1, 30.0 + t_route, 2, 3, 0, (0, 0), 0.0, (0, 0), tuple(leader), (0.3, 0.0), 1.0, True, route_id, t_route
    )


@pytest.mark.parametrize("t", [0.0, 6.0, 21.0, 60.0])
def test_route_phase_v_d_is_the_batch_simulators_navigation(t):
    sc = scenarios.build("passage", seed=3)
    rng = np.random.default_rng(int(t))
    p = sc.route.pose(t)[0] + rng.normal(0.0, 0.4, (sc.n, 2))  # scattered about the leader, some off the line
    goal, want = sc.navigation(t, p, None, PARAMS.v_max)
    route = RouteDef.decode(RouteDef.of(5, sc.route).encode()).route  # as the planner receives it
    sw = _swarm((*p[0], 1.0), 0.0, [(x, y, 1.0) for x, y in p[1:]])
    got = np.array(
        [
            observation(sw, i, _route_mission(5, t, goal[i]), 3, np.zeros(2), PARAMS.v_max, route).v_d[0]
            for i in range(sc.n)
        ]
    )
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    speed = np.linalg.norm(got, axis=1)
    assert np.all(speed <= 0.9 * PARAMS.v_max + 1e-12) and speed.max() > 0.3


def test_route_phase_needs_its_route_and_is_stale_until_it_arrives():
    route = Route([(0.0, 0.0), (3.0, 0.0)], speed=0.2)
    m = _route_mission(2, 5.0, (1.0, 0.0))
    sw = _swarm((0.0, 1.0, 1.0), 0.0)
    with pytest.raises(InputError, match="route 2"):
        observation(sw, 0, m, 3, np.zeros(2), 0.4)
    # 1 m behind the leader, 1 m beside the line: along 0.2 + 0.6·1 capped at 0.36, lateral pull capped at 0.15,
    # the sum capped at 0.36 (0.9 v_max)
    v_d = observation(sw, 0, m, 3, np.zeros(2), 0.4, route).v_d[0]
    want = np.array([0.36, -0.15]) * 0.36 / 0.39
    np.testing.assert_allclose(v_d, want, atol=1e-12)
    ahead = observation(_swarm((2.5, 0.1, 1.0), 0.0), 0, m, 3, np.zeros(2), 0.4, route).v_d[0]
    np.testing.assert_allclose(ahead, [0.0, -0.06], atol=1e-12)  # 1.5 m ahead it waits: only the lateral pull
    core = PlannerCore(PARAMS)
    assert core.tick(ME, _swarm((0.0, 1.0, 1.0), 0.0), 5.0, m, 0.0).stale
    core.routes[2] = route
    tick = core.tick(ME, _swarm((0.0, 1.0, 1.0), 0.0), 5.0, m, 0.0)
    assert not tick.stale and tick.result.u_star[0, 0] > 0 and tick.rc[1] > 0


def test_core_is_stale_without_inputs_or_shape_and_plans_in_a_region():
    core = PlannerCore(PARAMS)
    sw = _swarm((0.0, 0.0, 1.0), 0.0)
    assert core.tick(ME, sw, 5.0, None, 0.0).stale
    assert core.tick(None, sw, 5.0, _mission(), 0.0).stale
    assert core.tick(ME, sw, 250.0, _mission(), 0.0).stale
    assert core.tick(ME, sw, 5.0, _mission(), 1.5).stale
    assert core.tick(ME + 7, sw, 5.0, _mission(), 0.0).stale
    assert core.tick(ME, sw, 5.0, _mission(shape_id=4), 0.0).stale  # shape not received yet
    shape = Shape(np.ones((5, 5), bool), 0.2)
    core.add_shape(ShapeDef.decode(ShapeDef.of(4, shape).encode()))
    m = MissionState(1, 1.0, 1, 1, 4, (2.0, 0.0), 0.0, (0.0, 0.0), (2.0, 0.0), (0.0, 0.0), 1.2, True)
    tick = core.tick(ME, sw, 5.0, m, 0.0)
    assert not tick.stale and tick.result.terms["region_out"][0] > 0
    assert tick.result.u_star[0, 0] > 0 and tick.rc[1] > 0 and tick.rc[2] == round(150 * 0.2)


def test_clock_offset_and_argument_parsing():
    clock = ClockOffset()
    assert clock.age_ms(0, 10) == math.inf
    clock.update(1_000_000_000, 5_000_300_000)  # another host: 4 s ahead, 0.3 ms latency
    clock.update(1_100_000_000, 5_100_100_000)  # a faster sample: 0.1 ms
    assert clock.age_ms(1_100_000_000, 5_300_100_000) == pytest.approx(200.0)
    assert parse_address("192.168.10.1") == ("192.168.10.1", 8889)
    assert parse_address("127.0.0.5:12001") == ("127.0.0.5", 12001)
    with pytest.raises(InputError, match="HOST"):
        parse_address("127.0.0.1:x")
    assert parse_gains(["k_v=50,k_z=100", "rc_max=80"]) == RcGains(k_v=50.0, k_z=100.0, rc_max=80)
    with pytest.raises(InputError, match="'k_w=1'"):
        parse_gains(["k_w=1"])
