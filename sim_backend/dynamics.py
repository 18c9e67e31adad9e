"""Batched robot dynamics for the simulators: the paper's double integrator and a Tello-like velocity tracker.

State arrays are (N, D) in the world frame (D = 2 for the planar batch simulator, 3 or 4 with altitude/yaw).
Each step function is pure: it returns new arrays and never mutates its inputs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from common.arrays import compiled_arg
from planner.limits import clip_norm

Array = npt.NDArray[np.float64]


def double_integrator_step(p: Array, v: Array, u: Array, dt: float, v_max: float, u_max: float) -> tuple[Array, Array]:
    """ṗ = v, v̇ = u (eq. dynamics) over dt with ‖u‖ ≤ u_max and ‖v‖ ≤ v_max; exact for constant u."""
    u = clip_norm(u, u_max)
    v_new = clip_norm(v + u * dt, v_max)
    p_new = p + 0.5 * (v + v_new) * dt
    return p_new, v_new


def first_order_lag_step(v: Array, v_cmd: Array, dt: float, tau: float | Array, a_max: float | Array) -> Array:
    """Velocity tracking v̇ = (v_cmd − v)/τ with ‖v̇‖ ≤ a_max, integrated exactly for the lag then limited."""
    tau_arr = np.asarray(tau, dtype=float)
    if tau_arr.ndim:
        tau_arr = tau_arr[..., None]
    decay = np.exp(-dt / tau_arr)
    dv = (v_cmd - v) * (1.0 - decay)
    dv = clip_norm(dv, np.asarray(a_max, dtype=float) * dt)
    return v + dv


@dataclass(frozen=True)
class DoubleIntegrator:
    """The paper's model (eq. dynamics): the planner's acceleration is applied directly."""

    v_max: float
    u_max: float

    def step(self, p: Array, v: Array, u: Array, v_cmd: Array, dt: float) -> tuple[Array, Array]:
        return double_integrator_step(p, v, u, dt, self.v_max, self.u_max)

    def advance(self, p: Array, v: Array, u: Array, v_cmd: Array, dt: float, substeps: int) -> tuple[Array, Array]:
        """`substeps` steps of dt/substeps, in closed form for the rows whose speed limit never acts.

        ‖v + s·u‖ is convex in s, so the limit is idle on every substep when it is idle on the first and the
        last; those rows move as p + v·dt + ½u·dt², the others are stepped one substep at a time (compiled:
        sim_backend.batch_kernels).
        """
        from sim_backend.batch_kernels import double_integrator_advance

        f64 = np.float64
        p, v, u = compiled_arg(p, f64), compiled_arg(v, f64), compiled_arg(u, f64)
        p_new, v_new = np.empty_like(p), np.empty_like(v)
        double_integrator_advance(p, v, u, dt, substeps, self.v_max, self.u_max, p_new, v_new)
        return p_new, v_new


@dataclass(frozen=True)
class VelocityTracking:
    """What a Tello is: it tracks a velocity command through a first-order lag τ with an acceleration limit.

    The command is clipped to v_max; the planner's acceleration output is ignored (eq. velocity command).
    """

    v_max: float
    tau: float = 0.5  # the simulated Tello's planar lag (sim_backend.tello_model.TelloParams.tau_xy)
    a_max: float = 1.55  # and its planar acceleration limit (TelloParams.a_max_xy)

    def step(self, p: Array, v: Array, u: Array, v_cmd: Array, dt: float) -> tuple[Array, Array]:
        v_new = first_order_lag_step(v, clip_norm(v_cmd, self.v_max), dt, self.tau, self.a_max)
        return p + 0.5 * (v + v_new) * dt, v_new

    def advance(self, p: Array, v: Array, u: Array, v_cmd: Array, dt: float, substeps: int) -> tuple[Array, Array]:
        """`substeps` steps of dt/substeps, in closed form for the rows whose acceleration limit never acts.

        The lag's step shrinks geometrically (by d = e^{−h/τ}), so the limit is idle on every substep when it is
        idle on the first; then v_n = c + (v − c)dⁿ and the substeps' trapezoids sum to
        p + h(n·c + (v − c)·½(1 + d)(1 − dⁿ)/(1 − d)), c the clipped command (compiled: sim_backend.batch_kernels).
        """
        from sim_backend.batch_kernels import velocity_tracking_advance

        d = math.exp(-(dt / substeps) / self.tau)
        f64 = np.float64
        p, v, c = compiled_arg(p, f64), compiled_arg(v, f64), compiled_arg(v_cmd, f64)
        p_new, v_new = np.empty_like(p), np.empty_like(v)
        velocity_tracking_advance(p, v, c, dt, substeps, self.v_max, d, d**substeps, self.a_max, p_new, v_new)
        return p_new, v_new
