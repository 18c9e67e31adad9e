"""The discrete input set (eq. discretizedInput) and the double-integrator prediction of every candidate.

World frame, planar: accelerations m/s², positions m, velocities m/s, times s.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def magnitude_steps(delta_u: float, u_max: float) -> int:
    """How many magnitudes Δu, 2Δu, … ≤ u_max (+1e-9) a direction has: C = 1 + n_a·magnitude_steps."""
    return int(math.floor(u_max / delta_u + 1e-9))


@functools.lru_cache(maxsize=32)
def candidate_inputs(n_a: int, delta_u: float, u_max: float) -> Array:
    """Candidate accelerations (C, 2): u = 0 first, then for k = 1..n_a the direction e_u(k·2π/n_a) =
    [sin, cos] at magnitudes Δu, 2Δu, … ≤ u_max (+1e-9), direction-major; C = 1 + n_a·⌊u_max/Δu⌋.

    Read-only and cached: Table I (n_a = 6, Δu = 1/6, u_max = 0.7) gives 1 + 6·4 = 25 candidates.
    """
    steps = magnitude_steps(delta_u, u_max)
    magnitudes = delta_u * np.arange(1, steps + 1)
    theta = 2.0 * np.pi * np.arange(1, n_a + 1) / n_a
    directions = np.stack([np.sin(theta), np.cos(theta)], axis=-1)
    u = np.concatenate([np.zeros((1, 2)), (directions[:, None, :] * magnitudes[None, :, None]).reshape(-1, 2)])
    u.setflags(write=False)
    return u


def clip_speed(v: Array, v_max: float, axis: int = -1) -> tuple[Array, Array]:
    """Scale the 2-vectors of v (components along `axis`) down to norm ≤ v_max; returns (clipped v, norm)."""
    x, y = (
        (v[0], v[1]) if axis == 0 else (v[..., 0], v[..., 1]) if axis in (-1, v.ndim - 1) else np.moveaxis(v, axis, 0)
    )
    speed = np.sqrt(x * x + y * y)
    if speed.max(initial=0.0) > v_max:
        over = speed > v_max
        scale = np.where(over, v_max / np.where(over, speed, 1.0), 1.0)
        return v * np.expand_dims(scale, axis), np.minimum(speed, v_max)
    return v, speed


def predict(p: Array, v: Array, u: Array, t: float, v_max: float = math.inf, axis: int = -1) -> tuple[Array, Array]:
    """State after t under constant input u (eq. dynamics); p, v (…, 1, 2) broadcast with u (C, 2) -> (…, C, 2).

    v' = v + u·t clipped to ‖v'‖ ≤ v_max (the speed limit, as the simulator applies it);
    p' = p + ½(v + v')·t, which is p + v·t + ½u·t² whenever the clip is inactive.
    `axis` names the component axis of all three (−1 above; plan() uses component-first arrays, axis 0).
    """
    v_new, _ = clip_speed(v + u * t, v_max, axis)
    return p + 0.5 * t * (v + v_new), v_new
