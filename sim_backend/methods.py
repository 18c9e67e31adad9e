"""Flocking methods by name, all behind one call shape: (Observation, Scene) -> PlanResult.

`METHODS` maps each name to its factory (a `MethodFactory`): GRF (planner.plan, its presets in planner.params)
and the two baselines (planner.baselines, each a module with PRESETS and plan).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol

from planner.errors import InputError
from planner.types import Observation, PlanResult, Scene

if TYPE_CHECKING:
    from sim_backend.scenarios import Scenario


@dataclass(frozen=True)
class Method:
    """A flocking method bound to its parameters; `k` is the neighbour count every method is given."""

    name: str
    params: Any
    k: int
    plan: Callable[[Observation, Scene], PlanResult]


class MethodFactory(Protocol):
    """Builds a method from a preset name (None: the method's default), NAME=VALUE overrides, the neighbour count
    of the baselines and the GRF kernel's name; unknown names are InputErrors."""

    def __call__(self, preset: str | None, overrides: Mapping[str, str], k: int, kernel: str) -> Method: ...


def _grf(preset: str | None, overrides: Mapping[str, str], k: int, kernel: str) -> Method:
    """GRF: `k` comes from its parameters (k_neighbours), not from the caller."""
    from planner.params import preset as grf_preset
    from planner.plan import plan

    params = grf_preset(preset or "sim2-cal").with_overrides(overrides)
    return Method("grf", params, params.k_neighbours, lambda obs, scene: plan(obs, scene, params, kernel))


def _baseline(name: str, load: Callable[[], ModuleType]) -> MethodFactory:
    """A baseline module's factory: its PRESETS by name ('default' unless given) and its plan."""

    def make(preset: str | None, overrides: Mapping[str, str], k: int, kernel: str) -> Method:
        module = load()
        if preset is not None and preset not in module.PRESETS:
            raise InputError(f"unknown {name} preset {preset!r}; known: {', '.join(module.PRESETS)}")
        params = module.PRESETS[preset or "default"].with_overrides(overrides)
        return Method(name, params, k, lambda obs, scene: module.plan(obs, scene, params))

    return make


def _olfati_saber() -> ModuleType:
    from planner.baselines import olfati_saber

    return olfati_saber


def _vasarhelyi() -> ModuleType:
    from planner.baselines import vasarhelyi

    return vasarhelyi


METHODS: dict[str, MethodFactory] = {
    "grf": _grf,
    "olfati-saber": _baseline("olfati-saber", _olfati_saber),
    "vasarhelyi": _baseline("vasarhelyi", _vasarhelyi),
}
METHOD_NAMES = tuple(METHODS)


def parse_assignments(items: Sequence[str]) -> dict[str, str]:
    """["k_a=0.9", ...] -> {"k_a": "0.9"}; an item without '=' is an error naming it."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"parameter override {item!r} is not of the form NAME=VALUE")
        out[key.strip()] = value.strip()
    return out


def make_method(
    name: str, preset: str | None = None, overrides: Mapping[str, str] | None = None, k: int = 3, kernel: str = "numba"
) -> Method:
    """Build a method by name (METHODS) with a named preset and NAME=VALUE overrides (unknown names are errors);
    kernel: the GRF implementation (planner.plan.KERNELS)."""
    factory = METHODS.get(name)
    if factory is None:
        raise InputError(f"unknown method {name!r}; known: {', '.join(METHODS)}")
    return factory(preset, dict(overrides or {}), k, kernel)


def for_scenario(
    name: str,
    scenario: Scenario,
    preset: str | None = None,
    overrides: Mapping[str, str] | None = None,
    kernel: str = "numba",
) -> Method:
    """make_method as a scenario flies it: GRF's preset defaults to the calibrated reading of the scenario's Table I
    column (`sim2-cal` for butterfly)."""
    if name == "grf" and preset is None:
        preset = f"{scenario.grf_preset}-cal"
    return make_method(name, preset, overrides, kernel=kernel)
