"""A sweep's rows as a study: settings (rows grouped by everything but the seed), the swept axes and their
reference values, the metrics, the Pareto objectives and the named objectives a best setting is chosen by.

A swept parameter (an axis) is a column of the identity or of GRF's parameters that takes more than one value in
the rows. Against one axis, the other axes are held at their reference: the value most rows have (of values as
common, the middle one) — the centre of a one-at-a-time study, the middle of a grid.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from common.errors import InputError
from fleet.offline.sweep.task import IDENTITY, TIMING
from planner.params import GRFParams

AXIS_COLUMNS = ("method", "preset", "robots", "duration_s", "code_version") + tuple(
    f.name for f in dataclasses.fields(GRFParams)
)
HEADLINE = ("entering_rate_final", "coverage_rate_final", "d_min", "rms_jerk", "collisions", "phase0_time_to_enter_s")
Row = dict[str, Any]


@dataclass(frozen=True)
class Setting:
    """The runs of one point of the sweep (every seed of it): the axes' values and each metric's values."""

    key: tuple[Any, ...]
    rows: tuple[Row, ...]

    def values(self, metric: str) -> np.ndarray:
        vals = [r.get(metric) for r in self.rows]
        return np.array([v for v in vals if isinstance(v, (int, float)) and v is not None], dtype=float)

    def mean(self, metric: str) -> float:
        v = self.values(metric)
        return float(np.nanmean(v)) if len(v) and not np.all(np.isnan(v)) else math.nan

    def std(self, metric: str) -> float:
        v = self.values(metric)
        return float(np.nanstd(v)) if len(v) and not np.all(np.isnan(v)) else math.nan


@dataclass(frozen=True)
class Objective:
    """A named 'best': its description and a score (higher is better; None: the setting does not qualify)."""

    text: str
    score: Callable[[Setting], float | None]


def _collision_free(s: Setting, value: float) -> float | None:
    return value if s.mean("collisions") == 0 and math.isfinite(value) else None


OBJECTIVES: dict[str, Objective] = {
    "balanced": Objective(
        "highest entering + coverage rate (mean, last 10 %) with no collision in any seed",
        lambda s: _collision_free(s, s.mean("entering_rate_final") + s.mean("coverage_rate_final")),
    ),
    "coverage": Objective(
        "highest coverage rate, no collision", lambda s: _collision_free(s, s.mean("coverage_rate_final"))
    ),
    "entering": Objective(
        "highest entering rate, no collision", lambda s: _collision_free(s, s.mean("entering_rate_final"))
    ),
    "separation": Objective(
        "largest d_min (mean over seeds)", lambda s: s.mean("d_min") if math.isfinite(s.mean("d_min")) else None
    ),
    "smooth": Objective(
        "lowest RMS jerk with entering ≥ 0.9 and no collision",
        lambda s: _collision_free(s, -s.mean("rms_jerk")) if s.mean("entering_rate_final") >= 0.9 else None,
    ),
    "fast": Objective(
        "shortest time to 90 % inside, no collision",
        lambda s: _collision_free(s, -s.mean("phase0_time_to_enter_s")),
    ),
}


@dataclass(frozen=True)
class Study:
    """A sweep's rows as settings: the axes (name → sorted distinct values), the settings, the metric columns."""

    rows: tuple[Row, ...]
    axes: dict[str, list[Any]]
    settings: tuple[Setting, ...]
    metrics: tuple[str, ...]

    def reference(self, axis: str) -> Any:
        """The value most rows have on the axis (of values as common, the middle one)."""
        counts = [sum(1 for r in self.rows if r.get(axis) == v) for v in self.axes[axis]]
        best = [v for v, c in zip(self.axes[axis], counts, strict=True) if c == max(counts)]
        return best[(len(best) - 1) // 2]

    def along(self, *held_free: str) -> list[Setting]:
        """The settings whose axes other than `held_free` are at their reference values."""
        fixed = {a: self.reference(a) for a in self.axes if a not in held_free}
        return [s for s in self.settings if all(s.rows[0].get(a) == v for a, v in fixed.items())]

    def label(self, s: Setting) -> str:
        return ", ".join(f"{a}={fmt(s.rows[0].get(a))}" for a in self.axes) or "all runs"


def study(rows: Sequence[Row]) -> Study:
    """Group rows into settings; InputError when there are none."""
    if not rows:
        raise InputError("no rows: the directory holds no runs.parquet or runs.csv of a sweep")
    axes = {}
    for col in AXIS_COLUMNS:
        distinct = list(dict.fromkeys(r.get(col) for r in rows))
        if len(distinct) > 1:
            axes[col] = sorted(distinct, key=_order)
    groups: dict[tuple[Any, ...], list[Row]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(a) for a in axes), []).append(r)
    settings = tuple(Setting(k, tuple(v)) for k, v in sorted(groups.items(), key=lambda kv: [_order(x) for x in kv[0]]))
    return Study(tuple(rows), axes, settings, _metrics(rows))


def _metrics(rows: Sequence[Row]) -> tuple[str, ...]:
    """The numeric summary columns that vary between rows (not identity, parameters, series or timings)."""
    skip = set(IDENTITY) | set(TIMING) | set(AXIS_COLUMNS) | {"series_dt_s"}
    out = []
    for col in dict.fromkeys(k for r in rows for k in r):
        if col in skip or col.endswith(("_series", "_label", "_t_start", "_t_end")):
            continue
        vals = [r.get(col) for r in rows if isinstance(r.get(col), (int, float)) and not isinstance(r.get(col), bool)]
        if vals and len(set(map(repr, vals))) > 1:
            out.append(col)
    return tuple(sorted(out, key=lambda c: (c not in HEADLINE, HEADLINE.index(c) if c in HEADLINE else 0)))


def _order(v: Any) -> tuple[int, Any]:
    return (0, v) if isinstance(v, (int, float)) else (1, str(v))


def fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def pareto(points: np.ndarray) -> np.ndarray:
    """Mask of the non-dominated rows of points (n, d), every column maximised (NaN rows never are)."""
    ok = ~np.isnan(points).any(axis=1)
    front = np.zeros(len(points), dtype=bool)
    for i in np.flatnonzero(ok):
        others = points[ok]
        dominated = np.any(np.all(others >= points[i], axis=1) & np.any(others > points[i], axis=1))
        front[i] = not dominated
    return front


def objective_points(settings: Sequence[Setting]) -> np.ndarray:
    """Each setting's entering, coverage, d_min and −jerk (means): the Pareto objectives, all maximised."""
    return np.array(
        [
            [s.mean("entering_rate_final"), s.mean("coverage_rate_final"), s.mean("d_min"), -s.mean("rms_jerk")]
            for s in settings
        ]
    ).reshape(-1, 4)


def best(st: Study, objective: str) -> Setting | None:
    scored = [(score, i) for i, s in enumerate(st.settings) if (score := OBJECTIVES[objective].score(s)) is not None]
    return st.settings[max(scored)[1]] if scored else None


def cell(s: Setting, metric: str) -> str:
    """'mean ± std' over the setting's seeds, '—' for none."""
    m, sd = s.mean(metric), s.std(metric)
    return "—" if math.isnan(m) else f"{m:.3g} ± {sd:.2g}"
