"""The mission as data: steps, compiled into a timeline of phases; `phase_at(t)` says what the swarm does at t.

Mission time t [s] starts (t = 0) when the take-off is done. Phases follow the steps: the take-off for t < 0,
then each timed step in turn, then the landing from `duration` on. A Form phase lasts its trajectory's
duration plus hold_s (the region moves, then stays); a FollowRoute phase lasts its route's duration; a Hold
keeps the previous phase's final region or target (nothing, right after the take-off) for its seconds.
World frame, planar (x forward, y left), metres, seconds, radians. Pure: no clocks; image files are read once,
when a plan is compiled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.shapes import RegionView, Shape, region_at
from planner.trajectory import Route, Trajectory

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class TakeOff:
    """Take off and climb to `height` [m] before the planner takes over."""

    height: float

    def __post_init__(self) -> None:
        _check("height", self.height, self.height > 0, "must be a positive number of metres")


@dataclass(frozen=True, eq=False)
class ShapeSource:
    """A region shape from `text` (Pillow's default font) or an `image` file (dark pixels), `size` [m] across.

    cell_size [m] of the grid, or None for 100 cells across the largest extent (planner.shapes).
    """

    size: float
    text: str | None = None
    image: Path | None = None
    cell_size: float | None = None

    def __post_init__(self) -> None:
        if (self.text is None) == (self.image is None):
            raise InputError("a shape needs exactly one of text or image")

    @cached_property
    def shape(self) -> Shape:
        """The rendered shape (built once)."""
        if self.text is not None:
            return Shape.from_text(self.text, self.size, cell_size=self.cell_size)
        return Shape.from_image(self.image, self.size, cell_size=self.cell_size)  # type: ignore[arg-type]

    def __repr__(self) -> str:
        what = f"text={self.text!r}" if self.text is not None else f"image={str(self.image)!r}"
        return f"ShapeSource({what}, size={self.size})"


@dataclass(frozen=True, eq=False)
class Form:
    """Form `shape` posed by `trajectory` (pose at its t = 0: centre, heading), then hold it for hold_s [s]."""

    shape: ShapeSource
    trajectory: Trajectory
    hold_s: float
    obstacles: Obstacles = field(default_factory=Obstacles.empty)

    def __post_init__(self) -> None:
        _check("hold_s", self.hold_s, self.hold_s >= 0, "must be zero or more seconds")


@dataclass(frozen=True)
class Hold:
    """Keep the previous phase's final region or target for `seconds` [s]."""

    seconds: float

    def __post_init__(self) -> None:
        _check("seconds", self.seconds, self.seconds > 0, "must be a positive number of seconds")


@dataclass(frozen=True, eq=False)
class FollowRoute:
    """Flock along `route` (the navigation target moves along it at its speed) among `obstacles`."""

    route: Route
    obstacles: Obstacles = field(default_factory=Obstacles.empty)


@dataclass(frozen=True)
class Land:
    """Land every drone."""


def _check(name: str, value: float, ok: bool, why: str) -> None:
    """InputError '<name> <why>, got <value>' unless value is a finite number and ok."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or not ok:
        raise InputError(f"{name} {why}, got {value!r}")


Step = TakeOff | Form | Hold | FollowRoute | Land


def step_kind(step: Step) -> str:
    """The step's name in the lab config: takeoff, form, hold, route, land."""
    return _KINDS[type(step)]


_KINDS: dict[type, str] = {TakeOff: "takeoff", Form: "form", Hold: "hold", FollowRoute: "route", Land: "land"}


@dataclass(frozen=True, eq=False)
class Phase:
    """What the swarm does at one instant.

    index        : the step's index in the mission; kind its name (step_kind)
    start, end   : the phase's mission times [s] (−inf for the take-off, +inf for the landing)
    region       : the shape at its pose at that instant (Form, or a Hold after one), else None
    target       : the navigation target (γ-agent) (2,) [m] (FollowRoute, or a Hold after one), else None
    velocity     : (2,) desired velocity of the region or target [m/s] (zero when holding)
    obstacles    : the phase's obstacles
    route_step   : index of the FollowRoute step whose route leads (that step, or a Hold after it), else None;
                   t_route : how long its leader has followed the route [s] (≥ its duration in the Hold)
    """

    index: int
    kind: str
    start: float
    end: float
    region: RegionView | None
    target: Array | None
    velocity: Array
    obstacles: Obstacles
    route_step: int | None = None
    t_route: float = 0.0


def _duration(trajectory: Trajectory) -> float:
    """How long a trajectory moves [s]: a Route's duration, 0 for one that stays (Static)."""
    return float(getattr(trajectory, "duration", 0.0))


@dataclass(frozen=True, eq=False)
class MissionPlan:
    """Steps (first TakeOff, last Land, neither in between) and their phase times.

    starts, ends : (S,) mission times [s] of each step's phase; the take-off ends and the landing starts
    at the ends of the timed steps between them.
    """

    steps: tuple[Step, ...]
    starts: Array
    ends: Array

    @classmethod
    def compile(cls, steps: tuple[Step, ...] | list[Step]) -> MissionPlan:
        """Check the order of the steps, render the shapes and lay out the timeline; InputError names the step."""
        steps = tuple(steps)
        if len(steps) < 2 or not isinstance(steps[0], TakeOff) or not isinstance(steps[-1], Land):
            raise InputError(f"a mission starts with takeoff and ends with land, got {[step_kind(s) for s in steps]}")
        for i, step in enumerate(steps[1:-1], start=1):
            if isinstance(step, (TakeOff, Land)):
                raise InputError(f"mission step {i} ({step_kind(step)}): takeoff and land only come first and last")
            if not _step_seconds(step) > 0:
                raise InputError(f"mission step {i} ({step_kind(step)}) lasts no time")
            if isinstance(step, Form):
                try:
                    step.shape.shape  # noqa: B018 - render now, so that a bad shape fails here
                except InputError as exc:
                    raise InputError(f"mission step {i} (form): {exc}") from None
        ends_mid = np.cumsum([_step_seconds(s) for s in steps[1:-1]], dtype=float)
        starts = np.concatenate([[-math.inf, 0.0], ends_mid])
        ends = np.concatenate([[0.0], ends_mid, [math.inf]])
        return cls(steps, starts, ends)

    @property
    def duration(self) -> float:
        """Mission time [s] from the take-off done to the start of the landing."""
        return float(self.ends[-2])

    def timeline(self) -> list[tuple[int, str, float, float]]:
        """(index, kind, start, end) of every phase, in order."""
        return [
            (i, step_kind(s), float(a), float(b))
            for i, (s, a, b) in enumerate(zip(self.steps, self.starts, self.ends, strict=True))
        ]

    def index_at(self, t: float) -> int:
        """Index of the step whose phase contains mission time t [s] (phases are [start, end))."""
        if not math.isfinite(t):
            raise InputError(f"mission time must be finite, got {t!r}")
        return int(np.searchsorted(self.ends, t, side="right"))

    def phase_at(self, t: float) -> Phase:
        """The phase at mission time t [s]: its step, times, region or target, desired velocity and obstacles."""
        i = self.index_at(t)
        start, end = float(self.starts[i]), float(self.ends[i])
        step = self.steps[i]
        j = i
        if isinstance(step, Hold):
            # the most recent moving step before it, frozen at its end (none after a take-off)
            j = next((k for k in range(i - 1, 0, -1) if not isinstance(self.steps[k], Hold)), 0)
            region, target, _, obstacles = _what(self.steps[j], float(self.ends[j] - self.starts[j]))
            velocity = np.zeros(2)
        else:
            region, target, velocity, obstacles = _what(step, t - start)
        on_route = isinstance(self.steps[j], FollowRoute)
        return Phase(
            i,
            step_kind(step),
            start,
            end,
            region,
            target,
            velocity,
            obstacles,
            j if on_route else None,
            t - float(self.starts[j]) if on_route else 0.0,
        )


def _step_seconds(step: Step) -> float:
    if isinstance(step, Form):
        return _duration(step.trajectory) + step.hold_s
    if isinstance(step, Hold):
        return step.seconds
    return step.route.duration  # type: ignore[union-attr]


def _what(step: Step, s: float) -> tuple[RegionView | None, Array | None, Array, Obstacles]:
    """Region, target, velocity and obstacles of a step at s [s] into its phase."""
    if isinstance(step, Form):
        region = region_at(step.shape.shape, step.trajectory, s)
        return region, None, np.array(region.velocity), step.obstacles
    if isinstance(step, FollowRoute):
        centre, _, velocity = step.route.pose(s)
        return None, centre, velocity, step.obstacles
    return None, None, np.zeros(2), Obstacles.empty()
