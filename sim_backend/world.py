"""The shared simulated world: N Tellos' true state, stepped at a fixed physics rate, and a mocap `PoseSource`.

Time is passed in (`step_to(t)`, seconds on the caller's clock), so a real-time server and a test with a
simulated clock share this code. One thread writes (steps and commands); readers (`sample`, the fake Motive
server's thread) see whole states because each step publishes a new immutable `TelloState`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from sim_backend import tello_model
from sim_backend.tello_model import Await, TelloParams, TelloState
from tello.sdk import Command, StateReport

Array = npt.NDArray[np.float64]


def line_start(n: int, spacing: float = 0.5) -> Array:
    """Start positions (n, 3): a line along world +y with the given spacing [m], on the floor, centred on x = 0."""
    if n <= 0 or not spacing > 0:
        raise InputError(f"line_start needs n > 0 and spacing > 0, got n={n}, spacing={spacing}")
    return np.column_stack([np.zeros(n), np.arange(n) * spacing, np.zeros(n)])


class World:
    """N simulated Tellos, physics at `physics_hz`, mocap rigid-body ids 1..N named after the drones; drone i drifts
    by drift[i] (N, 3) [m/s, world] while off the floor from world time drift_after[i] [s] on (`tello_model.step`)."""

    def __init__(
        self,
        names: Sequence[str],
        p0: Array,
        yaw0: float | Array = 0.0,
        params: TelloParams = TelloParams(),  # noqa: B008 - frozen dataclass
        battery: npt.ArrayLike | None = None,
        physics_hz: float = 200.0,
        drift: npt.ArrayLike | None = None,
        drift_after: npt.ArrayLike | None = None,
    ) -> None:
        if len(set(names)) != len(names) or not names:
            raise InputError(f"drone names must be unique and not empty, got {list(names)}")
        if not 10.0 <= physics_hz <= 10_000.0:
            raise InputError(f"physics_hz must be within 10..10000, got {physics_hz}")
        self.names = tuple(names)
        self.params = params
        self.dt = 1.0 / physics_hz
        self._steps = 0
        self._state = TelloState.on_ground(np.asarray(p0, float), yaw0, params, battery)
        if self._state.n != len(self.names):
            raise InputError(f"{len(self.names)} names but {self._state.n} start positions")
        self._ids = np.arange(1, len(self.names) + 1, dtype=np.int64)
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
        state = self._state
        for _ in range(n):
            self._steps += 1
            drift = np.where((self.t >= self._drift_after)[:, None], self._drift, 0.0) if self._drifts else None
            state = tello_model.step(state, self.params, self.dt, self.t, drift)
            self._state = state
        return n

    def command(self, i: int, cmd: Command) -> str | Await | None:
        """Execute a parsed SDK command on drone i at the current world time; the reply (see `tello_model.apply`)."""
        self._state, reply = tello_model.apply(self._state, self.params, i, cmd, self.t, self.serial(i))
        return reply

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
        return [(int(i), name) for i, name in zip(self._ids, self.names, strict=True)]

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
