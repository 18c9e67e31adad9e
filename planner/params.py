"""GRF planner parameters: the paper's symbols (Table I) as one frozen dataclass, its presets and overrides.

Units: metres, seconds, m/s, m/s²; energies are dimensionless. Table I's r_f is read as r_a (the text uses
r_a for both repulsion and cell occupancy and never uses r_f).

Two documented readings beyond the paper (both equal to the paper in the Table I presets):
- t_eval: the horizon [s] at which candidates' predicted states are judged by the energies. None means t_p
  (the paper). The velocity command v* = v + u*·t_p always uses t_p.
- ro_lin: distance [m] beyond which the region attraction ψ_ro continues linearly (C¹) instead of
  exponentially. inf means the paper's pure exponential.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from planner.candidates import magnitude_steps
from planner.errors import InputError

MAX_CANDIDATES = 400  # candidate inputs C of a plan (Table I: 25); its pair tables and sweeps cost grows as C²
MAX_SWEEPS = 1000  # mean-field sweeps a plan may run (Table I: 10; one is ≈ 1 µs a clique at C = 25)
_INT_FIELDS = frozenset({"n_a", "k_neighbours", "max_sweeps"})
_POSITIVE = (
    "k_a",
    "k_o",
    "k_l",
    "k_c",
    "k_d",
    "k_v",
    "k_align",
    "k_acc",
    "k_vel",
    "k_ro",
    "k_ri",
    "d_beta",
    "delta_u",
    "t_p",
    "alpha",
    "r_a",
    "r_sen",
    "u_max",
    "v_max",
    "tol",
    "ro_lin",
)


@dataclass(frozen=True)
class GRFParams:
    """Coefficients of the GRF energies (Sec. IV-A), candidate set (eq. discretizedInput) and inference.

    k_*: energy gains and length/angle scales as in the paper; h: bump-function knee in [0, 1);
    d_beta: obstacle perception radius [m]; n_a directions × magnitudes delta_u, 2·delta_u, … ≤ u_max;
    t_p: prediction step of the velocity command [s]; alpha: low-pass weight of the new input (eq. filter);
    r_a: repulsion / occupancy radius [m]; r_sen: mean-shift sensing radius [m]; u_max [m/s²], v_max [m/s];
    k_neighbours: k of the k-nearest-neighbour graph; tol, max_sweeps: mean-field stopping rule.
    """

    k_a: float
    k_o: float
    k_l: float
    k_c: float
    k_d: float
    k_v: float
    k_align: float
    k_acc: float
    k_vel: float
    k_ro: float
    k_ri: float
    h: float
    d_beta: float
    n_a: int
    delta_u: float
    t_p: float
    alpha: float
    r_a: float
    r_sen: float
    u_max: float = 0.7
    v_max: float = 0.4
    k_neighbours: int = 3
    tol: float = 1e-3
    max_sweeps: int = 10
    t_eval: float | None = None
    ro_lin: float = math.inf

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if value is None and f.name == "t_eval":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"GRF parameter '{f.name}' must be a number, got {value!r}")
            if math.isnan(value) or (math.isinf(value) and f.name != "ro_lin"):
                raise InputError(f"GRF parameter '{f.name}' must be finite, got {value!r}")
            if f.name in _INT_FIELDS:
                if value != int(value):
                    raise InputError(f"GRF parameter '{f.name}' must be an integer, got {value!r}")
                object.__setattr__(self, f.name, int(value))
        for name in _POSITIVE:
            if getattr(self, name) <= 0:
                raise InputError(f"GRF parameter '{name}' must be positive, got {getattr(self, name)!r}")
        checks = (
            ("h", 0.0 <= self.h < 1.0, "must lie in [0, 1)"),
            ("alpha", self.alpha <= 1.0, "must lie in (0, 1]"),
            ("n_a", self.n_a >= 1, "must be at least 1"),
            ("delta_u", self.delta_u <= self.u_max + 1e-9, f"must not exceed u_max = {self.u_max}"),
            ("k_neighbours", self.k_neighbours >= 0, "must be non-negative"),
            ("max_sweeps", 1 <= self.max_sweeps <= MAX_SWEEPS, f"must be within 1..{MAX_SWEEPS}"),
            ("t_eval", self.t_eval is None or self.t_eval > 0, "must be positive (or none for t_p)"),
        )
        for name, ok, why in checks:
            if not ok:
                raise InputError(f"GRF parameter '{name}' {why}, got {getattr(self, name)!r}")
        candidates = 1 + self.n_a * magnitude_steps(self.delta_u, self.u_max)
        if candidates > MAX_CANDIDATES:
            raise InputError(
                f"GRF parameters n_a = {self.n_a}, delta_u = {self.delta_u!r} and u_max = {self.u_max!r} give "
                f"{candidates} candidate inputs, more than {MAX_CANDIDATES} (a clique's tables hold C × k·C pairs)"
            )

    @property
    def horizon(self) -> float:
        """Horizon [s] at which the energies judge predicted states: t_eval, or t_p when t_eval is None."""
        return self.t_p if self.t_eval is None else float(self.t_eval)

    def with_overrides(self, overrides: Mapping[str, object]) -> GRFParams:
        """A copy with fields replaced; values may be numbers or strings ('0.9', 'inf', 'none' for t_eval)."""
        known = {f.name for f in dataclasses.fields(self)}
        changes: dict[str, Any] = {}  # each value checked by _coerce, the whole by __post_init__
        for name, raw in overrides.items():
            if name not in known:
                raise InputError(f"unknown GRF parameter {name!r}; known: {', '.join(sorted(known))}")
            changes[name] = _coerce(name, raw)
        return dataclasses.replace(self, **changes)


def _coerce(name: str, raw: object) -> float | int | None:
    """Turn an override value into the field's type, raising InputError naming the field."""
    if isinstance(raw, str):
        text = raw.strip()
        if name == "t_eval" and text.lower() in ("none", "t_p", ""):
            return None
        try:
            return int(text) if name in _INT_FIELDS else float(text)
        except ValueError:
            raise InputError(f"GRF parameter {name!r}: cannot read {raw!r} as a number") from None
    if raw is None and name == "t_eval":
        return None
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise InputError(f"GRF parameter {name!r}: expected a number, got {raw!r}")
    return raw


def parse_overrides(items: Iterable[str]) -> dict[str, float | int | None]:
    """Parse ["k_a=0.9", "n_a=8", …] into a mapping, checking names and values (InputError names the culprit)."""
    known = {f.name for f in dataclasses.fields(GRFParams)}
    out: dict[str, float | int | None] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep:
            raise InputError(f"GRF override {item!r} must look like name=value")
        if name not in known:
            raise InputError(f"unknown GRF parameter {name!r}; known: {', '.join(sorted(known))}")
        out[name] = _coerce(name, value)
    return out


_SIM1 = GRFParams(
    k_a=0.8,
    k_o=1.0,
    k_l=4.0,
    k_c=7.0,
    k_d=15.0,
    k_v=2.0,
    k_align=0.2,
    k_acc=10.0,
    k_vel=0.07,
    k_ro=5.0,
    k_ri=10.0,
    h=1 / 3,
    d_beta=0.2,
    n_a=6,
    delta_u=1 / 6,
    t_p=0.15,
    alpha=0.9,
    r_a=0.3,
    r_sen=0.5,
)
_SIM2 = dataclasses.replace(_SIM1, k_a=0.7, k_ro=25.0)

PRESETS: dict[str, GRFParams] = {
    "sim1": _SIM1,
    "sim2": _SIM2,
    "real": dataclasses.replace(_SIM2, t_p=0.2, r_a=0.4),
    # A documented reading, not the paper: Table I's Sim 2 judged at a 0.5 s look-ahead, so that candidates'
    # predicted positions differ by up to ½·u_max·0.5² ≈ 9 cm instead of 8 mm; repulsion ×10 so it can
    # outweigh the region attraction; the acceleration cost ÷10 so that the position energies can compete;
    # ψ_vel ×14 so that a lone robot picks up v_d (with k_vel = 0.07 no candidate's gain pays its ψ_acc);
    # region attraction linear beyond 1 m so that far robots do not arrive fast and crowd the boundary.
    # A first guess (paper_notes "A warning"); to be tuned with the batch simulator.
}


def calibrated(base: GRFParams) -> GRFParams:
    """The calibrated reading of a Table I column: energies judged 0.5 s ahead instead of t_p, so that the
    position energies can tell candidates apart (over t_p = 0.15 s they differ by ≤ 8 mm, and u = 0 always
    wins); repulsion strong enough to outweigh the shape's pull (k_a 30) and smoothness rescaled to match
    (k_acc 1, k_vel 1); region attraction softened (k_ro 8) and linear beyond 1 m, so far robots do not
    arrive at full speed and crowd the boundary; obstacles perceived from 0.3 m instead of 0.2 m (at 0.2 m a
    robot braking at u_max from v_max stops only ≈ 0.11 m later). Measured in the batch simulator (README)."""
    return dataclasses.replace(base, t_eval=0.5, k_a=30.0, k_acc=1.0, k_vel=1.0, k_ro=8.0, ro_lin=1.0, d_beta=0.3)


PRESETS.update({f"{name}-cal": calibrated(PRESETS[name]) for name in ("sim1", "sim2", "real")})
# Route following (Simulation 1) also needs a stronger pull towards v_d (k_vel 3): at k_vel 1 a robot whose
# v_d points past an obstacle settles where ψ_vel's gain no longer pays for ψ_o's rise (a local minimum).
PRESETS["sim1-cal"] = dataclasses.replace(PRESETS["sim1-cal"], k_vel=3.0)


def preset(name: str) -> GRFParams:
    """The named preset ("sim1", "sim2", "real" = Table I; "sim1-cal", "sim2-cal", "real-cal").

    InputError names the known ones.
    """
    try:
        return PRESETS[name]
    except KeyError:
        raise InputError(f"unknown GRF preset {name!r}; known: {', '.join(PRESETS)}") from None
