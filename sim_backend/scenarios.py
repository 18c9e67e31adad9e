"""The paper's scenarios for the batch simulator: `passage` (Sim 1), `butterfly` (Sim 2), `letters` (the lab run).

A scenario is data: start states, obstacles, a navigation route and a sequence of shape phases. Geometry
(metres, world frame x forward, y left):

- passage: 6 robots in three rows (0.9 m wide, random initial headings at 0.15 m/s) follow a virtual leader
  along a route through two round obstacles and a 0.9 m wide gap between two blocks (≈ 2 robot spacings
  of 0.45 m; a robot is ≈ 0.2 m across), then a bend.
- butterfly: 50 robots at random starts (minimum separation 0.5 m) in a 6 m square; a 4.4 m butterfly of
  ≈ 9752 cells moves along an S-curve at 0.12 m/s.
- letters: 10 Tello-like (velocity-tracking) robots on a line with 0.5 m spacing form S, Y, S, U in turn,
  each letter 2.4 m tall and held 25 s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from planner.navigation import PathFollowing, follow_route
from planner.obstacles import Obstacles
from planner.shapes import RegionView, Shape, region_at
from planner.trajectory import Route, SCurve, Static, Trajectory

Array = npt.NDArray[np.float64]

SCENARIO_NAMES = ("passage", "butterfly", "letters")
LETTER_SIZE = 2.4  # largest extent of each letter [m], as in the lab config's default mission


@dataclass(frozen=True)
class ShapePhase:
    """A shape held from t_start to t_end while its pose follows `trajectory` (time measured from t_start)."""

    label: str
    shape: Shape
    trajectory: Trajectory
    t_start: float
    t_end: float


@dataclass(frozen=True)
class Scenario:
    """Everything the batch simulator needs to run one scenario (deterministic given its seed)."""

    name: str
    seed: int
    p0: Array  # (N, 2) start positions [m]
    duration: float  # [s]
    model: str  # "double_integrator" (the paper's) or "velocity_tracking" (Tello-like)
    obstacles: Obstacles
    route: Route | None  # virtual leader for navigation; None -> the active shape leads
    phases: tuple[ShapePhase, ...]
    grf_preset: str
    nav: PathFollowing = PathFollowing()  # gains of the path following along the route
    dt: float = 0.05  # control period [s] (20 Hz, the lab's rate)
    substeps: int = 10  # physics steps per control step (200 Hz)
    r_coll: float = 0.2  # two centres closer than this collide [m]
    r_body: float = 0.1  # a centre closer than this to an obstacle is a contact [m]
    v0: Array | None = None  # (N, 2) start velocities [m/s]; None = at rest
    mean_shift: bool = True  # False: the paper's ablation without the mean-shift exploration energy

    @property
    def n(self) -> int:
        return int(self.p0.shape[0])

    def phase_index(self, t: float) -> int:
        """Index of the shape phase active at t, −1 for none."""
        for i, phase in enumerate(self.phases):
            if phase.t_start <= t < phase.t_end:
                return i
        return -1

    def region(self, t: float) -> RegionView | None:
        i = self.phase_index(t)
        if i < 0:
            return None
        phase = self.phases[i]
        return region_at(phase.shape, phase.trajectory, t - phase.t_start)

    def navigation(self, t: float, p: Array, region: RegionView | None, v_max: float) -> tuple[Array, Array]:
        """Per-robot navigation target (γ-agent) and desired velocity v_d, both (N, 2).

        Along a route: planner.navigation.follow_route (path following with the virtual leader, the law the
        planner process flies too); the goal is the leader. With a shape: the shape's centre and its velocity
        (the paper's moving-shape v_d).
        """
        if region is not None:
            goal, v_d = np.empty_like(p, dtype=float), np.empty_like(p, dtype=float)
            goal[:], v_d[:] = region.centre, region.velocity  # every row (4× faster than broadcast_to + copy)
            return goal, v_d
        if self.route is None:
            return p.copy(), np.zeros_like(p)
        leader, _, _ = self.route.pose(t)
        return np.broadcast_to(leader, p.shape).copy(), follow_route(self.route, t, p, v_max, self.nav)


def _grid_start(n: int, spacing: float, rows: int, origin: tuple[float, float]) -> Array:
    cols = int(np.ceil(n / rows))
    x = origin[0] - spacing * np.arange(cols)
    y = origin[1] + spacing * (np.arange(rows) - (rows - 1) / 2)
    grid = np.array([(xi, yi) for xi in x for yi in y])
    return grid[:n]


def random_starts(n: int, half_width: float, min_sep: float, rng: np.random.Generator, centre: Array) -> Array:
    """n points uniform in a square of half-width `half_width`, no two closer than `min_sep` (rejection).

    Each draw is tested against every point placed so far in one array operation (np.hypot of the same
    differences: the same decisions as a test point by point, O(n) in C per draw)."""
    pts = np.empty((n, 2))
    placed = 0
    for _ in range(200 * n):
        cand = centre + rng.uniform(-half_width, half_width, 2)
        d = cand - pts[:placed]
        if (np.hypot(d[:, 0], d[:, 1]) >= min_sep).all():
            pts[placed] = cand
            placed += 1
            if placed == n:
                return pts
    raise InputError(f"cannot place {n} robots {min_sep} m apart in a {2 * half_width:.1f} m square; use fewer robots")


def load_shape(spec: str, size: float) -> Shape:
    """`--shape` value: a path to an image file (if it looks like one) or text to render."""
    if Path(spec).suffix.lower() in {".png", ".jpg", ".jpeg", ".bmp", ".gif", ".tif", ".tiff", ".webp"}:
        return Shape.from_image(spec, size)
    return Shape.from_text(spec, size)


def passage(robots: int | None, seed: int, duration: float | None, shape: str | None) -> Scenario:
    n = robots or 6
    waypoints = [(0.6, 0.0), (3.0, 0.0), (7.0, 0.0), (8.8, 1.5), (10.8, 1.5)]
    route = Route(np.array(waypoints), speed=0.3)
    obstacles = Obstacles.build(
        circles=[(2.3, 0.45, 0.2), (2.6, -0.5, 0.2)],
        polygons=[
            [(4.5, 0.45), (6.0, 0.45), (6.0, 2.0), (4.5, 2.0)],
            [(4.5, -0.45), (6.0, -0.45), (6.0, -2.0), (4.5, -2.0)],
        ],
    )
    rng = np.random.default_rng(seed)
    p0 = _grid_start(n, 0.45, rows=3, origin=(0.0, 0.0)) + rng.normal(0.0, 0.03, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    v0 = 0.15 * np.column_stack([np.cos(heading), np.sin(heading)])
    total = duration or route.duration
    phases: tuple[ShapePhase, ...] = ()
    if shape is not None:
        s = load_shape(shape, 1.0).sized_for(n, 0.45)
        t_arrive = route.duration + 5.0
        total = duration or t_arrive + 30.0
        phases = (ShapePhase(shape, s, Static(np.array(waypoints[-1]) + (1.0 + s.size / 2, 0.0)), t_arrive, np.inf),)
    return Scenario("passage", seed, p0, total, "double_integrator", obstacles, route, phases, "sim1", v0=v0)


def butterfly(robots: int | None, seed: int, duration: float | None, shape: str | None) -> Scenario:
    n = robots or 50
    base = load_shape(shape, 4.4) if shape is not None else Shape.butterfly(4.4, 9752)
    s = base if n == 50 else base.sized_for(n, spacing=np.sqrt(base.area / (50 * np.pi / 4)))
    half = 3.0 * np.sqrt(n / 50)
    rng = np.random.default_rng(seed)
    p0 = random_starts(n, half, 0.5, rng, np.zeros(2))
    traj = SCurve(start=(0.0, 0.0), end=(6.0 * np.sqrt(n / 50), 0.0), speed=0.12, amplitude=1.0 * np.sqrt(n / 50))
    total = duration or 60.0
    phase = ShapePhase(shape or "butterfly", s, traj, 0.0, np.inf)
    return Scenario("butterfly", seed, p0, total, "double_integrator", Obstacles.empty(), None, (phase,), "sim2")


def letters(robots: int | None, seed: int, duration: float | None, shape: str | None, hold: float = 25.0) -> Scenario:
    n = robots or 10
    labels = list(shape.replace(" ", "")) if shape and not Path(shape).suffix else None
    if shape and labels is None:
        shapes = [(shape, load_shape(shape, LETTER_SIZE))]
    else:
        shapes = [(c, Shape.from_text(c, LETTER_SIZE)) for c in (labels or ["S", "Y", "S", "U"])]
    if not shapes:
        raise InputError(f"--shape {shape!r} has no letters to form")
    rng = np.random.default_rng(seed)
    p0 = np.column_stack([np.zeros(n), 0.5 * (np.arange(n) - (n - 1) / 2)]) + rng.normal(0.0, 0.01, (n, 2))
    centre = np.array([2.0, 0.0])
    phases = tuple(
        ShapePhase(label, s.sized_for(n, 0.5) if n != 10 else s, Static(centre), i * hold, (i + 1) * hold)
        for i, (label, s) in enumerate(shapes)
    )
    total = duration or hold * len(phases)
    return Scenario("letters", seed, p0, total, "velocity_tracking", Obstacles.empty(), None, phases, "real")


BUILDERS: dict[str, Callable[[int | None, int, float | None, str | None], Scenario]] = {
    "passage": passage,
    "butterfly": butterfly,
    "letters": letters,
}


def build(
    name: str, *, robots: int | None = None, seed: int = 0, duration: float | None = None, shape: str | None = None
) -> Scenario:
    """Build a scenario by name; unknown names, counts or durations out of range are InputErrors."""
    if name not in BUILDERS:
        raise InputError(f"unknown scenario {name!r}; known: {', '.join(SCENARIO_NAMES)}")
    if robots is not None and not 0 < robots <= MAX_ROBOTS:
        raise InputError(f"--robots must be within 1..{MAX_ROBOTS}, got {robots}")
    if duration is not None and not 0 < duration < math.inf:
        raise InputError(f"--duration must be positive and finite, got {duration}")
    if robots is not None and duration is not None and robots * round(duration / Scenario.dt) > MAX_ROBOT_STEPS:
        raise _too_long(robots, duration)  # before a large swarm is placed
    scenario = BUILDERS[name](robots, seed, duration, shape)
    n = len(scenario.p0)
    if n * round(scenario.duration / scenario.dt) > MAX_ROBOT_STEPS:
        raise _too_long(n, scenario.duration)
    return scenario


MAX_ROBOTS = 10_000
MAX_ROBOT_STEPS = 25_000_000  # robots × control steps of one run: its trace alone holds ≈ 80 bytes each (2 GB)


def _too_long(robots: int, duration: float) -> InputError:
    return InputError(
        f"--robots {robots} for --duration {duration:g} s is more than {MAX_ROBOT_STEPS:,} robot-steps "
        "(the run's trace alone holds ≈ 80 bytes each): fewer robots or a shorter run"
    )
