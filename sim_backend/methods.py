"""Flocking methods by name, all behind one call shape: (Observation, Scene) -> PlanResult."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from planner.errors import InputError
from planner.types import Observation, PlanResult, Scene

METHOD_NAMES = ("grf", "olfati-saber", "vasarhelyi")


@dataclass(frozen=True)
class Method:
    """A flocking method bound to its parameters; `k` is the neighbour count every method is given."""

    name: str
    params: Any
    k: int
    plan: Callable[[Observation, Scene], PlanResult]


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
    """Build a method by name with a named preset and NAME=VALUE overrides (unknown names are errors); kernel:
    the GRF implementation (planner.plan.KERNELS)."""
    overrides = dict(overrides or {})
    if name == "grf":
        from planner.params import preset as grf_preset
        from planner.plan import plan

        params = grf_preset(preset or "sim2-cal").with_overrides(overrides)
        return Method(name, params, params.k_neighbours, lambda obs, scene: plan(obs, scene, params, kernel))
    module: ModuleType  # planner.baselines.olfati_saber or .vasarhelyi: PRESETS and plan alike
    if name == "olfati-saber":
        from planner.baselines import olfati_saber as module
    elif name == "vasarhelyi":
        from planner.baselines import vasarhelyi as module
    else:
        raise InputError(f"unknown method {name!r}; known: {', '.join(METHOD_NAMES)}")
    if preset is not None and preset not in module.PRESETS:
        raise InputError(f"unknown {name} preset {preset!r}; known: {', '.join(module.PRESETS)}")
    base_params = module.PRESETS[preset or "default"].with_overrides(overrides)
    return Method(name, base_params, k, lambda obs, scene: module.plan(obs, scene, base_params))
