"""Tello-like behaviour, batched over N drones and pure: `step` advances physics, `apply` executes one SDK command.

Frames and units: world is Z-up (x, y, z) [m], yaw ψ is CCW-positive about +z [rad] (the mocap convention); the
body frame is forward / left / up. rc sticks follow the SDK: a = +right, b = +forward, c = +up, d = +clockwise.

Motion model (what a Tello's own velocity loop looks like from outside): the sticks set a body-frame velocity
command through a gain (velocity at full stick), tracked through a first-order lag τ with an acceleration limit
(`sim_backend.dynamics.first_order_lag_step`), separately for the planar, vertical and yaw channels. The lag is
applied to world-frame vectors after rotating the command by ψ; since the lag and the norm limit are
rotation-invariant this is the same as applying them in the body frame. A dead time per channel (delay_xy,
delay_z, delay_yaw) holds back what new sticks do (the `World` keeps them until they act). The drone keeps
executing its last rc until new rc, `stop`, `land`, an emergency or the command timeout (15 s without any
command → auto-land).
Move commands (up/down/left/right/forward/back, cw/ccw, go x y z speed with x forward, y left) fly a position
loop to a body-frame target at the `speed` setting and answer when there; `flip` is accepted, not simulated.
`emergency` cuts the motors: the drone falls freely to the floor.

Default values, from what is public about Tellos: gain_xy 1.0 m/s and gain_z 0.6 m/s at full stick (a common
djitellopy wrapper's estimate), gain_yaw 1.55 rad/s (jeguzzi/drone_arena, calibrated with sticks), τ_xy 0.5 s
(tello_gazebo's velocity loop kp = 2), a_max_xy = g·tan 9° ≈ 1.55 m/s² (the slow mode's 9° tilt), takeoff to
0.9 m (real Tellos hover at ≈ 0.8–1 m), ≈ 13 min of flight on a full battery. No measured Tello step response
is public: calibrate (`tello-fleet calibrate`) and set the measured values. No dead time by default.

Airframes differ: `Response` holds each drone's gains, τ and dead times (the names `calibrate` writes, from
tello.response) for a fleet whose drones do not all answer alike; without it every drone flies `TelloParams`'.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from planner.limits import clip_norm
from sim_backend.dynamics import first_order_lag_step
from tello import response
from tello.sdk import Command, StateReport

Array = npt.NDArray[np.float64]
G = 9.81  # m/s²


class Mode(enum.IntEnum):
    """Flight mode of one drone."""

    LANDED = 0
    TAKEOFF = 1
    FLYING = 2
    LANDING = 3
    FALLING = 4  # after `emergency`: motors off, free fall to the ground


_LANDED, _TAKEOFF, _FLYING, _LANDING, _FALLING = (int(m) for m in Mode)  # plain ints: fast in the hot loop


class Await(enum.Enum):
    """A command whose reply comes when the manoeuvre ends (as on a real Tello)."""

    TAKEOFF = "takeoff"
    LAND = "land"
    MOVE = "move"


@dataclass(frozen=True)
class TelloParams:
    """Tello behaviour, shared by all simulated drones (defaults and their sources: module docstring)."""

    gain_xy: float = 1.0  # planar speed at full stick [m/s]
    gain_z: float = 0.6  # climb rate at full stick [m/s]
    gain_yaw: float = 1.55  # yaw rate at full stick [rad/s]
    tau_xy: float = 0.5  # planar velocity lag [s]
    tau_z: float = 0.3  # vertical velocity lag [s]
    tau_yaw: float = 0.2  # yaw-rate lag [s]
    delay_xy: float = 0.0  # dead time before new planar sticks act [s]
    delay_z: float = 0.0  # … vertical …
    delay_yaw: float = 0.0  # … yaw
    a_max_xy: float = 1.55  # planar acceleration limit [m/s²]
    a_max_z: float = 2.0  # vertical acceleration limit [m/s²]
    a_max_yaw: float = 3.14  # yaw acceleration limit [rad/s²]
    takeoff_height: float = 0.9  # height above the ground reached by `takeoff` [m]
    climb_speed: float = 0.4  # takeoff climb rate [m/s]
    land_speed: float = 0.4  # landing descent rate [m/s]
    move_gain: float = 1.5  # position loop of the move commands [1/s]
    default_speed: float = 1.0  # move speed until `speed x` [m/s] (`speed?` reports cm/s)
    command_timeout: float = 15.0  # no command for this long → auto-land [s]
    drain_flying: float = 100.0 / (13 * 60)  # battery use with motors on [%/s]
    drain_idle: float = 0.005  # battery use with motors off [%/s]
    battery_takeoff_min: float = 10.0  # takeoff refused below this [%]
    battery_land: float = 5.0  # auto-land at this level [%]

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise InputError(f"TelloParams.{name} must be a finite number ≥ 0, got {value!r}")
        for name in ("tau_xy", "tau_z", "tau_yaw", "command_timeout", "takeoff_height", "climb_speed", "land_speed"):
            if getattr(self, name) <= 0:
                raise InputError(f"TelloParams.{name} must be positive, got {getattr(self, name)!r}")
        for name in response.KEYS:
            reason = response.problem(name, getattr(self, name))
            if reason is not None:
                raise InputError(f"TelloParams.{name} {reason}")

    def with_overrides(self, overrides: Mapping[str, str | float]) -> TelloParams:
        """A copy with NAME=VALUE overrides (values as text or numbers); an unknown name is an error naming it."""
        known = {f.name for f in fields(self)}
        changed = {}
        for name, value in overrides.items():
            if name not in known:
                raise InputError(f"unknown Tello parameter {name!r}; known: {', '.join(sorted(known))}")
            try:
                changed[name] = float(value)
            except ValueError:
                raise InputError(f"Tello parameter {name!r} must be a number, got {value!r}") from None
        return replace(self, **changed)


@dataclass(frozen=True)
class Response:
    """Each drone's answer to its sticks, for N unlike airframes: gain [m/s or rad/s at full stick], τ [s] and dead
    time [s] per channel (tello.response.KEYS), each an (N,) array; the rest of TelloParams is shared."""

    gain_xy: Array
    tau_xy: Array
    delay_xy: Array
    gain_z: Array
    tau_z: Array
    delay_z: Array
    gain_yaw: Array
    tau_yaw: Array
    delay_yaw: Array

    @classmethod
    def of(cls, params: Sequence[TelloParams]) -> Response:
        """The response of drones flying params[i] each."""
        return cls(**{k: np.array([getattr(p, k) for p in params], dtype=float) for k in response.KEYS})

    @property
    def delays(self) -> Array:
        """(N, 3) dead times [s] of the planar, vertical and yaw sticks."""
        return np.column_stack([self.delay_xy, self.delay_z, self.delay_yaw])


@dataclass(frozen=True)
class TelloState:
    """N simulated Tellos at one instant (world Z-up, metres, radians, seconds).

    p (N, 3) position; v (N, 3) velocity; a (N, 3) acceleration over the last step; yaw (N,) ψ CCW+;
    yaw_rate (N,) ψ̇; ground (N,) floor height under each drone; yaw0 (N,) power-on yaw (Tello yaw is zeroed
    there); mode (N,) `Mode`; rc (N, 4) last sticks a b c d; target (N, 4) x y z ψ of a move command (NaN: none);
    speed (N,) move speed [m/s]; battery (N,) [%]; motor_time (N,) [s]; last_cmd (N,) time of the last command [s].
    """

    p: Array
    v: Array
    a: Array
    yaw: Array
    yaw_rate: Array
    ground: Array
    yaw0: Array
    mode: npt.NDArray[np.int64]
    rc: npt.NDArray[np.int64]
    target: Array
    speed: Array
    battery: Array
    motor_time: Array
    last_cmd: Array

    @classmethod
    def on_ground(
        cls,
        p0: npt.ArrayLike,
        yaw0: npt.ArrayLike,
        params: TelloParams,
        battery: npt.ArrayLike | None = None,
        t: float = 0.0,
    ) -> TelloState:
        """N landed drones at p0 (N, 3) facing yaw0 (N,), with battery (N,) [%] (default full)."""
        p0 = np.asarray(p0, dtype=float)
        n = p0.shape[0]
        if p0.shape != (n, 3):
            raise InputError(f"start positions must have shape (N, 3), got {p0.shape}")
        yaw0 = np.broadcast_to(np.asarray(yaw0, dtype=float), (n,)).copy()
        bat = np.full(n, 100.0) if battery is None else np.broadcast_to(np.asarray(battery, float), (n,)).copy()
        if np.any((bat < 0) | (bat > 100)):
            raise InputError(f"battery must be within 0..100 %, got {bat}")
        z3 = np.zeros((n, 3))
        return cls(
            p=p0.copy(),
            v=z3,
            a=z3.copy(),
            yaw=yaw0,
            yaw_rate=np.zeros(n),
            ground=p0[:, 2].copy(),
            yaw0=yaw0.copy(),
            mode=np.full(n, Mode.LANDED, dtype=np.int64),
            rc=np.zeros((n, 4), dtype=np.int64),
            target=np.full((n, 4), np.nan),
            speed=np.full(n, params.default_speed),
            battery=bat,
            motor_time=np.zeros(n),
            last_cmd=np.full(n, t),
        )

    @property
    def n(self) -> int:
        return int(self.p.shape[0])


def wrap_angle(x: Array) -> Array:
    """Angle(s) wrapped to [−π, π)."""
    return (np.asarray(x) + np.pi) % (2 * np.pi) - np.pi


def body_command(state: TelloState, params: TelloParams, each: Response | None = None) -> tuple[Array, Array, Array]:
    """The velocity each autopilot asks for: planar (N, 2) world [m/s], vertical (N,) [m/s], ψ̇ (N,) [rad/s];
    gains and τ are each drone's own (`each`) or params'."""
    mode, rc = state.mode, state.rc.astype(float) / 100.0
    g: TelloParams | Response = params if each is None else each
    c, s = np.cos(state.yaw), np.sin(state.yaw)
    fwd, left = g.gain_xy * rc[:, 1], -g.gain_xy * rc[:, 0]
    xy = np.stack([c * fwd - s * left, s * fwd + c * left], axis=1)
    z = g.gain_z * rc[:, 2]
    r = -g.gain_yaw * rc[:, 3]
    moving = (mode == _FLYING) & ~np.isnan(state.target[:, 0])
    if moving.any():  # move commands: P loop on the error left once the lag has coasted (p + τ·v), no overshoot
        tau = np.stack(np.broadcast_arrays(g.tau_xy, g.tau_xy, g.tau_z), axis=-1)
        err = np.where(moving[:, None], state.target[:, :3] - state.p - tau * state.v, 0.0)
        v_goto = clip_norm(params.move_gain * err, state.speed)
        xy = np.where(moving[:, None], v_goto[:, :2], xy)
        z = np.where(moving, v_goto[:, 2], z)
        yaw_err = wrap_angle(np.nan_to_num(state.target[:, 3]) - state.yaw - g.tau_yaw * state.yaw_rate)
        r = np.where(moving, np.clip(params.move_gain * yaw_err, -g.gain_yaw, g.gain_yaw), r)
    hold = mode != _FLYING  # takeoff, landing and the ground: no stick
    xy = np.where(hold[:, None], 0.0, xy)
    r = np.where(hold, 0.0, r)
    z = np.select([mode == _TAKEOFF, mode == _LANDING, hold], [params.climb_speed, -params.land_speed, 0.0], z)
    return xy, z, r


def step(
    state: TelloState,
    params: TelloParams,
    dt: float,
    t: float,
    drift: Array | None = None,
    each: Response | None = None,
) -> TelloState:
    """Advance all drones by dt [s] to time t [s]: autopilot, velocity lag, integration, mode changes, battery.
    drift (N, 3) [m/s, world]: moves every drone off the floor on top of its own velocity (wind, a biased velocity
    estimate); the drone does not know it (v and the state report leave it out), mocap sees it. each: every
    drone's own gains and τ (None: params'); the sticks in `state.rc` are those acting now (dead time: World)."""
    mode = state.mode.copy()
    airborne = (mode == _TAKEOFF) | (mode == _FLYING)
    give_up = airborne & ((t - state.last_cmd > params.command_timeout) | (state.battery <= params.battery_land))
    mode[give_up] = _LANDING
    rc = np.where(give_up[:, None], 0, state.rc)
    target = np.where(give_up[:, None], np.nan, state.target)
    state = replace(state, mode=mode, rc=rc, target=target)

    g: TelloParams | Response = params if each is None else each
    xy_cmd, z_cmd, r_cmd = body_command(state, params, each)
    v_xy = first_order_lag_step(state.v[:, :2], xy_cmd, dt, g.tau_xy, params.a_max_xy)
    v_z = first_order_lag_step(state.v[:, 2:], z_cmd[:, None], dt, g.tau_z, params.a_max_z)[:, 0]
    r = first_order_lag_step(state.yaw_rate[:, None], r_cmd[:, None], dt, g.tau_yaw, params.a_max_yaw)[:, 0]
    v = np.column_stack([v_xy, v_z])
    falling = mode == _FALLING
    v = np.where(falling[:, None], state.v - np.array([0.0, 0.0, G * dt]), v)
    r = np.where(falling, state.yaw_rate, r)
    landed = mode == _LANDED
    v = np.where(landed[:, None], 0.0, v)
    r = np.where(landed, 0.0, r)

    p = state.p + 0.5 * (state.v + v) * dt
    if drift is not None:
        p += np.where((mode != _LANDED)[:, None], drift, 0.0) * dt
    yaw = wrap_angle(state.yaw + 0.5 * (state.yaw_rate + r) * dt)
    on_floor = p[:, 2] <= state.ground
    p[:, 2] = np.maximum(p[:, 2], state.ground)
    touchdown = on_floor & ((mode == _LANDING) | falling)
    mode[touchdown] = _LANDED
    v[touchdown] = 0.0
    r[touchdown] = 0.0
    coast = params.climb_speed * g.tau_z  # the lag carries the climb on by v·τ after the command stops
    climbed = (mode == _TAKEOFF) & (p[:, 2] - state.ground >= params.takeoff_height - coast)
    mode[climbed] = _FLYING

    target = state.target
    arrived = (mode == _FLYING) & (np.linalg.norm(np.nan_to_num(target[:, :3] - p), axis=1) < 0.02)
    arrived &= np.abs(wrap_angle(np.nan_to_num(target[:, 3] - yaw))) < np.radians(2.0)
    arrived &= (np.linalg.norm(v, axis=1) < 0.05) & (np.abs(r) < np.radians(5.0))
    target = np.where(arrived[:, None], np.nan, target)

    motors = (mode == _TAKEOFF) | (mode == _FLYING) | (mode == _LANDING)
    battery = np.maximum(state.battery - dt * np.where(motors, params.drain_flying, params.drain_idle), 0.0)
    return replace(
        state,
        p=p,
        v=v,
        a=(v - state.v) / dt,
        yaw=yaw,
        yaw_rate=r,
        mode=mode,
        target=target,
        battery=battery,
        motor_time=state.motor_time + dt * motors,
    )


def _with_row(state: TelloState, i: int, **rows: object) -> TelloState:
    """A copy of state with row i of the named arrays replaced."""
    changed = {}
    for name, value in rows.items():
        arr = getattr(state, name).copy()
        arr[i] = value
        changed[name] = arr
    return replace(state, **changed)


_MOVE_AXES = {  # word -> unit displacement in the body frame (forward, left, up)
    "forward": (1, 0, 0),
    "back": (-1, 0, 0),
    "left": (0, 1, 0),
    "right": (0, -1, 0),
    "up": (0, 0, 1),
    "down": (0, 0, -1),
}


def _move_target(state: TelloState, i: int, cmd: Command) -> tuple[Array, float | None]:
    """World target (x, y, z, ψ) of a move command for drone i, and its speed [m/s] (None: the set speed)."""
    c, s = np.cos(state.yaw[i]), np.sin(state.yaw[i])
    yaw = state.yaw[i]
    speed = None
    if cmd.word in _MOVE_AXES:
        body = np.array(_MOVE_AXES[cmd.word], dtype=float) * int(cmd.args[0]) / 100.0
    elif cmd.word in ("cw", "ccw"):
        body = np.zeros(3)
        yaw = yaw + np.radians(int(cmd.args[0])) * (-1.0 if cmd.word == "cw" else 1.0)
    else:  # go x y z speed, body frame cm
        body = np.array(cmd.args[:3], dtype=float) / 100.0
        speed = int(cmd.args[3]) / 100.0
    offset = np.array([c * body[0] - s * body[1], s * body[0] + c * body[1], body[2]])
    return np.append(state.p[i] + offset, wrap_angle(yaw)), speed


def read_reply(state: TelloState, i: int, word: str, serial: str) -> str:
    """The answer of drone i to a read command (`battery?`, …), as integers djitellopy 2.5.0 parses; `height?`
    answers in dm with the unit, as real Tellos are reported to (djitellopy's query_height cannot parse that)."""
    replies = {
        "battery?": f"{int(round(state.battery[i]))}",
        "speed?": f"{int(round(state.speed[i] * 100))}",
        "time?": f"{int(state.motor_time[i])}",
        "height?": f"{int(round((state.p[i, 2] - state.ground[i]) * 10))}dm",
        "wifi?": "90",
        "sdk?": "20",
        "sn?": serial,
    }
    return replies[word]


def apply(
    state: TelloState, params: TelloParams, i: int, cmd: Command, t: float, serial: str = "0TQZSIM0000000"
) -> tuple[TelloState, str | Await | None]:
    """Execute one valid command on drone i at time t; returns the new state and the reply.

    The reply is a string sent at once, an `Await` settled later by `settle`, or None (rc while flying and
    `emergency` get no answer, as on a real Tello). Refusals answer `error` and change nothing but the
    command timer: rc or moves before takeoff, takeoff with a low battery or while airborne, land on the ground.
    """
    state = _with_row(state, i, last_cmd=t)
    mode, word = Mode(int(state.mode[i])), cmd.word
    flying = mode == Mode.FLYING
    if word in ("command", "keepalive"):
        return state, "ok"
    if word.endswith("?"):
        return state, read_reply(state, i, word, serial)
    if word == "speed":
        return _with_row(state, i, speed=int(cmd.args[0]) / 100.0), "ok"
    if word == "emergency":
        if mode in (Mode.TAKEOFF, Mode.FLYING, Mode.LANDING):
            state = _with_row(state, i, mode=Mode.FALLING, rc=0, target=np.nan)
        return state, None
    if word == "takeoff":
        if mode != Mode.LANDED or state.battery[i] < params.battery_takeoff_min:
            return state, "error"
        return _with_row(state, i, mode=Mode.TAKEOFF, rc=0, target=np.nan), Await.TAKEOFF
    if word == "land":
        if mode not in (Mode.TAKEOFF, Mode.FLYING, Mode.LANDING):
            return state, "error"
        return _with_row(state, i, mode=Mode.LANDING, rc=0, target=np.nan), Await.LAND
    if word == "rc":
        if not flying:
            return state, "error Not joystick"
        return _with_row(state, i, rc=np.array(cmd.args, dtype=np.int64), target=np.nan), None
    if not flying:
        return state, "error"
    if word == "stop":
        return _with_row(state, i, rc=0, target=np.nan), "ok"
    if word == "flip":  # accepted, not simulated
        return state, "ok"
    target, speed = _move_target(state, i, cmd)
    state = _with_row(state, i, rc=0, target=target)
    if speed is not None:
        state = _with_row(state, i, speed=speed)
    return state, Await.MOVE


def settle(state: TelloState, i: int, waiting: Await) -> str | None:
    """The reply of an awaited command once its manoeuvre ended ("ok" / "error"), None while it goes on."""
    mode = Mode(int(state.mode[i]))
    if waiting is Await.LAND:
        return "ok" if mode == Mode.LANDED else None
    if mode != Mode.FLYING:
        return None if (waiting is Await.TAKEOFF and mode == Mode.TAKEOFF) else "error"
    if waiting is Await.TAKEOFF:
        return "ok"
    return "ok" if np.isnan(state.target[i, 0]) else None


def report(state: TelloState, i: int) -> StateReport:
    """Drone i's state string: Tello yaw is CW-positive from power-on; velocities in the power-on frame (FRD)."""
    psi0 = state.yaw0[i]
    c0, s0 = np.cos(psi0), np.sin(psi0)
    vx, vy, vz = state.v[i]
    fwd0, left0 = c0 * vx + s0 * vy, -s0 * vx + c0 * vy
    c, s = np.cos(state.yaw[i]), np.sin(state.yaw[i])
    ax, ay, az = state.a[i]
    a_fwd, a_left = c * ax + s * ay, -s * ax + c * ay
    height = state.p[i, 2] - state.ground[i]
    tilt_pitch = np.degrees(np.arctan2(-a_fwd, G))  # nose down to accelerate forward
    tilt_roll = np.degrees(np.arctan2(-a_left, G))  # right side down to accelerate right
    airborne = Mode(int(state.mode[i])) != Mode.LANDED
    return StateReport(
        pitch=int(round(tilt_pitch)) if airborne else 0,
        roll=int(round(tilt_roll)) if airborne else 0,
        yaw=int(round(float(np.degrees(-wrap_angle(state.yaw[i] - psi0))))),
        vgx=int(round(fwd0 * 10)),
        vgy=int(round(-left0 * 10)),
        vgz=int(round(-vz * 10)),
        tof=int(round(max(10.0, height * 100 + 10))),
        h=int(round(height * 100)),
        bat=int(round(state.battery[i])),
        baro=100.0 + float(state.p[i, 2]),
        time=int(state.motor_time[i]),
        agx=round(1000 * a_fwd / G, 2),
        agy=round(-1000 * a_left / G, 2),
        agz=round(-1000 * (1 + az / G), 2),
    )
