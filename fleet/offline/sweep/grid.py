"""The runs of a sweep: a grid (or a random sample) over GRF parameters, times methods, robot counts and seeds.

`--param NAME=a,b,c` lists values, `--param NAME=lo:hi:n` spaces n values evenly from lo to hi (both included);
a random sample draws each parameter uniformly within its range (or among its listed values). Parameters apply to
GRF only (the baselines run once per robot count and seed, as in `compare`). A run's identity is its content —
the scenario, the method's effective parameters, the robot count, duration, seed and code version — hashed
(`RunSpec.run_id`): a value equal to the preset's names the same run as no value at all.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass

import numpy as np

from planner.errors import InputError
from planner.params import parse_overrides

Value = float | int | None
MAX_RUNS = 1_000_000  # a sweep's runs are listed in memory before the first starts
CONFIRM_RUNS = 10_000  # more than this needs --yes


@dataclass(frozen=True)
class Axis:
    """One swept GRF parameter: its grid values, and for a range lo:hi:n the span a random sample draws from."""

    name: str
    values: tuple[Value, ...]
    span: tuple[float, float] | None = None

    def draw(self, rng: np.random.Generator) -> Value:
        """One value of a random sample: uniform within the span, or one of the listed values."""
        if self.span is None:
            return self.values[int(rng.integers(len(self.values)))]
        return _coerce(self.name, float(rng.uniform(*self.span)), f"{self.name}={self.span[0]}:{self.span[1]}")


def _coerce(name: str, value: float | str, text: str) -> Value:
    """The value as GRFParams takes it (an int field must hold a whole number); InputError names the --param."""
    raw = f"{value:.12g}" if isinstance(value, float) else value  # 0.30000000000000004 → 0.3
    try:
        return parse_overrides([f"{name}={raw}"])[name]
    except InputError as exc:
        raise InputError(f"--param {text!r}: {exc}") from None


def parse_axis(text: str) -> Axis:
    """'NAME=a,b,c' or 'NAME=lo:hi:n' → Axis; an unknown name, no values or n ≤ 0 is an InputError naming it."""
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise InputError(f"--param {text!r} must look like NAME=a,b,c or NAME=lo:hi:n")
    parse_overrides([f"{name}=1"])  # an unknown name: InputError naming the known ones
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) != 3:
            raise InputError(f"--param {text!r}: a range is lo:hi:n")
        try:
            lo, hi = float(parts[0]), float(parts[1])
            n = int(parts[2])
        except ValueError:
            raise InputError(f"--param {text!r}: a range lo:hi:n takes two numbers and a whole number") from None
        if n <= 0:
            raise InputError(f"--param {text!r}: a range lo:hi:n needs n ≥ 1, got n = {n}")
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise InputError(f"--param {text!r}: the range's ends must be finite")
        values = tuple(dict.fromkeys(_coerce(name, float(v), text) for v in np.linspace(lo, hi, n)))
        return Axis(name, values, (min(lo, hi), max(lo, hi)))
    items = [item.strip() for item in spec.split(",") if item.strip()]
    if not items:
        raise InputError(f"--param {text!r} has no values: the grid is empty")
    return Axis(name, tuple(dict.fromkeys(_coerce(name, item, text) for item in items)))


@dataclass(frozen=True)
class Plan:
    """What a sweep runs: `sample` random settings of the axes (None: their whole grid) for GRF, each baseline once,
    at every robot count (None: the scenario's) and seed."""

    scenario: str
    methods: tuple[str, ...]
    robots: tuple[int | None, ...]
    seeds: tuple[int, ...]
    axes: tuple[Axis, ...] = ()
    duration: float | None = None
    preset: str | None = None
    sample: int | None = None
    sample_seed: int = 0

    def __post_init__(self) -> None:
        names = [a.name for a in self.axes]
        for name in names:
            if names.count(name) > 1:
                raise InputError(f"--param {name} is given twice")
        for label, values in (("--methods", self.methods), ("--robots", self.robots), ("--seeds", self.seeds)):
            if not values:
                raise InputError(f"{label} is empty: the grid is empty")
        if self.sample is not None and self.sample <= 0:
            raise InputError(f"--sample must be positive, got {self.sample}")

    def settings(self) -> list[dict[str, Value]]:
        """GRF's parameter settings: the grid of the axes, or `sample` random draws (seeded by sample_seed)."""
        if self.sample is None:
            return [dict(zip((a.name for a in self.axes), combo, strict=True)) for combo in self._grid()]
        rng = np.random.default_rng(self.sample_seed)
        return [{a.name: a.draw(rng) for a in self.axes} for _ in range(self.sample)]

    def _grid(self) -> itertools.product[tuple[Value, ...]]:
        return itertools.product(*(a.values for a in self.axes))

    def count(self) -> int:
        """The number of runs, without listing them."""
        grid = self.sample if self.sample is not None else math.prod(len(a.values) for a in self.axes)
        per_seed = sum(grid if m == "grf" else 1 for m in self.methods)
        return per_seed * len(self.robots) * len(self.seeds)


def as_text(setting: dict[str, Value] | tuple[tuple[str, Value], ...]) -> dict[str, str]:
    """A setting as the NAME=VALUE texts methods take: every float's bits (repr), 'none' for t_eval's None."""
    items = setting.items() if isinstance(setting, dict) else setting
    return {name: "none" if value is None else repr(value) for name, value in items}


@dataclass(frozen=True)
class RunSpec:
    """One run, as a task receives it: the scenario, the method with its preset and overrides, the robot count,
    duration and seed (resolved: never None), the code version the sweep expects, and its content hash."""

    scenario: str
    method: str
    preset: str
    overrides: tuple[tuple[str, Value], ...]
    robots: int
    duration: float
    seed: int
    code_version: str
    run_id: str


def expand(plan: Plan, code_version: str) -> list[RunSpec]:
    """Every run of the plan, each checked (the scenario, the preset, every setting's parameters) before any starts."""
    from sim_backend import methods, scenarios

    if plan.count() > MAX_RUNS:
        raise InputError(f"the sweep has {plan.count():,} runs, more than {MAX_RUNS:,}: sweep fewer values")
    sized = {}
    for robots in plan.robots:
        s = scenarios.build(plan.scenario, robots=robots, seed=0, duration=plan.duration)
        sized[robots] = (s.n, float(s.duration), s)
    probe = next(iter(sized.values()))[2]
    bound: list[tuple[str, str, tuple[tuple[str, Value], ...], str]] = []  # method, preset, overrides, params
    for name in plan.methods:
        for setting in plan.settings() if name == "grf" else [{}]:
            method = methods.for_scenario(name, probe, plan.preset if name == "grf" else None, as_text(setting))
            preset = plan.preset or (f"{probe.grf_preset}-cal" if name == "grf" else "default")
            params = json.dumps(dataclasses.asdict(method.params), sort_keys=True)
            bound.append((name, preset, tuple(sorted(setting.items())), params))
    runs = []
    for robots in plan.robots:
        n, duration, _ = sized[robots]
        for (name, preset, overrides, params), seed in itertools.product(bound, plan.seeds):
            ident = json.dumps([plan.scenario, name, params, n, duration, seed, code_version])
            run_id = hashlib.sha256(ident.encode()).hexdigest()[:16]
            runs.append(RunSpec(plan.scenario, name, preset, overrides, n, duration, seed, code_version, run_id))
    return list({r.run_id: r for r in runs}.values())  # two settings that are one run (k_a=30 and the preset's 30)
