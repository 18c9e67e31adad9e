"""The shared simulated world: N Tellos' true state, stepped at a fixed physics rate, and a mocap `PoseSource`.

Time is passed in (`step_to(t)`, seconds on the caller's clock), so a real-time server and a test with a
simulated clock share this code. Drones may answer their sticks unlike each other (one TelloParams each) and late:
an accepted rc acts on each channel only its dead time after it arrived (`delay_xy`, `delay_z`, `delay_yaw`); a
`stop`, `land`, `emergency`, `takeoff` or move command drops the sticks still waiting. One thread writes (steps and
commands); readers (`sample`, the fake Motive server's thread) see whole states because each step publishes a new
immutable `TelloState`.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from sim_backend import tello_model
from sim_backend.tello_model import Await, Response, TelloParams, TelloState
from tello import response
from tello.sdk import Command, StateReport

Array = npt.NDArray[np.float64]


def line_start(n: int, spacing: float = 0.5) -> Array:
    """Start positions (n, 3): a line along world +y with the given spacing [m], on the floor, centred on x = 0."""
    if n <= 0 or not spacing > 0:
        raise InputError(f"line_start needs n > 0 and spacing > 0, got n={n}, spacing={spacing}")
    return np.column_stack([np.zeros(n), np.arange(n) * spacing, np.zeros(n)])


_STICKS = (slice(0, 2), slice(2, 3), slice(3, 4))  # the rc columns of the planar, vertical and yaw channels
_KEEPS_STICKS = {"rc", "command", "keepalive", "speed", "flip"}  # and the reads: commands that leave the sticks be


class World:
    """N simulated Tellos, physics at `physics_hz`, mocap rigid-body ids 1..N named after the drones; drone i drifts
    by drift[i] (N, 3) [m/s, world] while off the floor from world time drift_after[i] [s] on (`tello_model.step`).
    params: one TelloParams for every drone, or one each (they may differ only in tello.response.KEYS)."""

    def __init__(
        self,
        names: Sequence[str],
        p0: Array,
        yaw0: float | Array = 0.0,
        params: TelloParams | Sequence[TelloParams] = TelloParams(),  # noqa: B008 - frozen dataclass
        battery: npt.ArrayLike | None = None,
        physics_hz: float = 200.0,
        drift: npt.ArrayLike | None = None,
        drift_after: npt.ArrayLike | None = None,
        bodies: Sequence[tuple[int, str]] | None = None,
    ) -> None:
        if len(set(names)) != len(names) or not names:
            raise InputError(f"drone names must be unique and not empty, got {list(names)}")
        if not 10.0 <= physics_hz <= 10_000.0:
            raise InputError(f"physics_hz must be within 10..10000, got {physics_hz}")
        self.names = tuple(names)
        each = (params,) * len(self.names) if isinstance(params, TelloParams) else tuple(params)
        if len(each) != len(self.names):
            raise InputError(f"{len(self.names)} drones but {len(each)} TelloParams")
        shared = {replace(p, **{k: getattr(each[0], k) for k in response.KEYS}) for p in each}
        if len(shared) != 1:
            raise InputError(f"drones may differ only in {', '.join(response.KEYS)}")
        self.params = each[0]
        self.each = tuple(each)
        self._response = Response.of(each) if len(set(each)) > 1 else None
        self._delays = Response.of(each).delays  # (N, 3) [s]
        self._waiting: list[deque[tuple[float, npt.NDArray[np.int64]]]] = [deque() for _ in self.names]
        self.dt = 1.0 / physics_hz
        self._steps = 0
        self._state = TelloState.on_ground(np.asarray(p0, float), yaw0, self.params, battery)
        if self._state.n != len(self.names):
            raise InputError(f"{len(self.names)} names but {self._state.n} start positions")
        bodies = bodies or [(k + 1, name) for k, name in enumerate(self.names)]
        if len(bodies) != len(self.names) or len({i for i, _ in bodies}) != len(bodies):
            raise InputError(f"bodies must be one (unique id, name) per drone, got {list(bodies)}")
        self._ids = np.array([int(i) for i, _ in bodies], dtype=np.int64)
        self._body_names = tuple(str(name) for _, name in bodies)
        n = len(self.names)
        self._drift = np.zeros((n, 3)) if drift is None else np.asarray(drift, float)
        self._drift_after = np.zeros(n) if drift_after is None else np.asarray(drift_after, float)
        if self._drift.shape != (n, 3) or self._drift_after.shape != (n,) or not np.isfinite(self._drift).all():
            raise InputError(
                f"drift must be finite (N, 3) and drift_after (N,) for N = {n}, got "
                f"{self._drift.shape}, {self._drift_after.shape}"
            )
        self._drifts = bool(self._drift.any())  # no drift: the physics steps skip it

    @property
    def t(self) -> float:
        """World time [s]."""
        return self._steps * self.dt

    @property
    def state(self) -> TelloState:
        return self._state

    def step_to(self, t: float) -> int:
        """Run the fixed-rate physics up to time t (never backwards); returns the number of steps taken."""
        n = max(0, math.floor((t - self.t) / self.dt + 1e-9))
        for _ in range(n):
            if any(self._waiting):
                self._act(self.t)
            self._steps += 1
            drift = np.where((self.t >= self._drift_after)[:, None], self._drift, 0.0) if self._drifts else None
            self._state = tello_model.step(self._state, self.params, self.dt, self.t, drift, self._response)
        return n

    def command(self, i: int, cmd: Command) -> str | Await | None:
        """Execute a parsed SDK command on drone i at the current world time; the reply (see `tello_model.apply`).
        Accepted sticks of a drone with a dead time wait for it (`_act`)."""
        before = self._state
        self._state, reply = tello_model.apply(before, self.params, i, cmd, self.t, self.serial(i))
        if cmd.word == "rc" and reply is None and self._delays[i].any():
            self._waiting[i].append((self.t, self._state.rc[i].copy()))
            rc = self._state.rc.copy()
            for cols, delay in zip(_STICKS, self._delays[i], strict=True):
                if delay > 0:  # the sticks acting now, until the dead time has passed
                    rc[i, cols] = before.rc[i, cols]
            self._state = replace(self._state, rc=rc)
        elif cmd.word not in _KEEPS_STICKS and not cmd.word.endswith("?"):
            self._waiting[i].clear()
        return reply

    def _act(self, t: float) -> None:
        """Put the waiting sticks whose dead time has passed at time t [s] into the state, channel by channel."""
        rc = self._state.rc.copy()
        flying = self._state.mode == tello_model.Mode.FLYING
        for i, waiting in enumerate(self._waiting):
            if not waiting:
                continue
            for cols, delay in zip(_STICKS, self._delays[i].tolist(), strict=True):
                due = [sticks for t_rc, sticks in waiting if t_rc + delay <= t + 1e-9]
                if due and flying[i]:
                    rc[i, cols] = due[-1][cols]
            longest = float(self._delays[i].max())
            while waiting and waiting[0][0] + longest <= t + 1e-9:  # acted on every channel
                waiting.popleft()
        self._state = replace(self._state, rc=rc)

    def settle(self, i: int, waiting: Await) -> str | None:
        return tello_model.settle(self._state, i, waiting)

    def report(self, i: int) -> StateReport:
        return tello_model.report(self._state, i)

    def serial(self, i: int) -> str:
        """Drone i's serial number, as `sn?` answers (14 characters like a real Tello's)."""
        return f"0TQZSIM{i + 1:07d}"

    def pose(self, i: int) -> tuple[Array, float]:
        """Drone i's true position (3,) [m, world Z-up] and yaw ψ [rad, CCW+]."""
        state = self._state
        return state.p[i].copy(), float(state.yaw[i])

    # --- PoseSource (read by the fake Motive server) ---
    def bodies(self) -> list[tuple[int, str]]:
        """Mocap rigid bodies: (streaming id, name), one per drone."""
        return [(int(i), name) for i, name in zip(self._ids, self._body_names, strict=True)]

    def sample(self, t: float) -> tuple[npt.NDArray[np.int64], Array, Array, npt.NDArray[np.bool_]]:
        """The poses of the latest physics step (at most one physics period old in a real-time server); t [s] on
        the caller's clock is not used — the world's own time runs on its writer's clock.

        Returns ids (n,), positions (n, 3) [m, world Z-up], quaternions (n, 4) x y z w (yaw only; the simulated
        Tello does not tilt its body) and tracked (n,) — always True.
        """
        state = self._state
        half = 0.5 * state.yaw
        quats = np.column_stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)])
        return self._ids.copy(), state.p.copy(), quats, np.ones(len(self._ids), dtype=bool)


def lab_bodies(refs: Sequence[str | int]) -> list[tuple[int, str]]:
    """Mocap bodies standing for a lab's `[[drones]] body` refs: a streaming id keeps its id, a name gets the
    smallest id no other body has."""
    taken = {r for r in refs if isinstance(r, int)}
    free = (k for k in range(1, 10_000) if k not in taken)
    return [(r, f"body{r}") if isinstance(r, int) else (next(free), r) for r in refs]
