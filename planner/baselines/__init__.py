"""The GRF paper's two comparison methods, behind the same call shape as `planner.plan.plan`.

- `olfati_saber`: Olfati-Saber 2006, Algorithm 3 (α-lattice, β-agents on obstacles, γ navigation agent);
- `vasarhelyi`:   Vásárhelyi et al. 2018 (self-propulsion, repulsion, friction, shill agents).

Each module has a frozen params dataclass (named `PRESETS`, `with_overrides`) and
`plan(obs, scene, params) -> PlanResult`, vectorised over the M robots and their k neighbours. This file
holds what both share: parameter checks, neighbour and obstacle geometry, and the result record.
Everything is planar, world frame, metres and seconds.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from numbers import Real
from typing import Self

import numpy as np
import numpy.typing as npt

from planner.errors import InputError
from planner.obstacles import Obstacles
from planner.types import Observation, PlanResult

Array = npt.NDArray[np.float64]


class Overridable:
    """Mixin for frozen float-valued params dataclasses: `with_overrides` by field name."""

    def with_overrides(self, mapping: Mapping[str, object]) -> Self:
        """A copy with the named fields replaced (strings are parsed as numbers); unknown names are errors."""
        cls = type(self).__name__
        known = [f.name for f in dataclasses.fields(self)]  # type: ignore[arg-type]
        unknown = sorted(set(mapping) - set(known))
        if unknown:
            raise InputError(f"unknown {cls} parameter(s) {', '.join(unknown)}; known: {', '.join(known)}")
        values: dict[str, object] = {}
        for name, value in mapping.items():
            try:
                values[name] = float(value) if isinstance(value, str) else value
            except ValueError:
                raise InputError(f"{cls}.{name} must be a number, got {value!r}") from None
        return dataclasses.replace(self, **values)  # type: ignore[type-var]


def check_fields(
    params: object,
    *,
    positive: Iterable[str] = (),
    nonnegative: Iterable[str] = (),
    fraction: Iterable[str] = (),
    limits: Iterable[str] = (),
) -> None:
    """Raise InputError naming the first field out of range: positive and nonnegative are finite (> 0, ≥ 0),
    fraction is in (0, 1), limits are > 0 and may be +inf (no limit)."""
    cls = type(params).__name__
    rules: list[tuple[Iterable[str], Callable[[float], bool], str]] = [
        (positive, lambda x: math.isfinite(x) and x > 0, "a finite number > 0"),
        (nonnegative, lambda x: math.isfinite(x) and x >= 0, "a finite number >= 0"),
        (fraction, lambda x: 0 < x < 1, "a number in (0, 1)"),
        (limits, lambda x: x > 0, "a number > 0 (inf for none)"),
    ]
    for names, ok, what in rules:
        for name in names:
            value = getattr(params, name)
            if isinstance(value, bool) or not isinstance(value, Real) or not ok(float(value)):
                raise InputError(f"{cls}.{name} must be {what}, got {value!r}")


def neighbour_offsets(obs: Observation) -> tuple[Array, Array, npt.NDArray[np.bool_]]:
    """q_ij = q_j − q_i [m] and p_ij = p_j − p_i [m/s], both (M, k, 2) and zero where padded; valid (M, k)."""
    valid = obs.nbr_valid
    q_ij = np.where(valid[..., None], obs.nbr_p - obs.p[:, None, :], 0.0)
    p_ij = np.where(valid[..., None], obs.nbr_v - obs.v[:, None, :], 0.0)
    return q_ij, p_ij, valid


@dataclass(frozen=True)
class ObstacleFrame:
    """Every obstacle's nearest boundary point q̂ seen from each of M robots (B = obstacle count).

    signed : (M, B) distance from the robot to q̂ [m], negative inside a circle or closed polygon
    normal : (M, B, 2) unit outward normal at q̂ (towards the robot's side of a wall; zero on the boundary)
    mu     : (M, B) R / ‖q_i − y‖ for a circle of radius R and centre y, 1 for polygons and walls
    """

    signed: Array
    normal: Array
    mu: Array


def obstacle_frame(obstacles: Obstacles, p: Array) -> ObstacleFrame:
    """Nearest boundary points of `obstacles` (via `Obstacles.nearest`) to positions p (M, 2) [m]."""
    q_hat, signed = obstacles.nearest(p)
    dist = np.abs(signed)
    # q_i − q̂ points out of the obstacle when the robot is outside (signed > 0) and into it when inside.
    normal = np.sign(signed)[..., None] * (p[:, None, :] - q_hat) / np.where(dist > 0, dist, 1.0)[..., None]
    mu = np.ones_like(dist)
    n_c = len(obstacles.radii)
    if n_c:
        mu[:, :n_c] = obstacles.radii[None] / np.maximum(obstacles.radii[None] + signed[:, :n_c], 1e-12)
    return ObstacleFrame(signed, normal, mu)


def norms(x: Array) -> Array:
    """Euclidean norm over the last axis: (…, 2) -> (…)."""
    result: Array = np.linalg.norm(x, axis=-1)
    return result


def result(u_star: Array, u: Array, v_cmd: Array, terms: dict[str, Array]) -> PlanResult:
    """A PlanResult for a method without candidates or inference (choice = −1, sweeps = 0)."""
    m = len(u)
    return PlanResult(u, v_cmd, u_star, np.full(m, -1, dtype=np.int64), np.zeros(m, dtype=np.int64), terms)
