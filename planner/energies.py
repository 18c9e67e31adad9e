"""The GRF potential energies (paper Sec. IV-A) as pure functions over broadcastable numpy arrays.

Vector arguments are (…, 2) in the world frame (positions m, velocities m/s, accelerations m/s²); scalar
arguments (distances d, z) broadcast freely; every function returns the broadcast shape without the last
axis of its vector arguments. Angles are radians. Energies are dimensionless.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]
ArrayLike = npt.ArrayLike

EPS = 1e-9
"""Speeds and accelerations below EPS count as zero: the angle to such a vector is taken as Δθ = 0."""


def norm(x: ArrayLike) -> Array:
    """Euclidean norm over the last axis: (…, 2) -> (…)."""
    result: Array = np.linalg.norm(np.asarray(x, dtype=float), axis=-1)
    return result


def angle_between(a: ArrayLike, b: ArrayLike) -> Array:
    """Unsigned angle ∈ [0, π] between a (…, 2) and b (…, 2); 0 where either norm is below EPS."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    cross = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    dot = a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]
    defined = (norm(a) > EPS) & (norm(b) > EPS)
    return np.where(defined, np.abs(np.arctan2(cross, dot)), 0.0)


def psi_a(d: ArrayLike, k_a: float, r_a: float, out: Array | None = None) -> Array:
    """Repulsion ψ_a = k_a(1 − sin(π d / 2r_a)) for d < r_a, else 0 (eq. ψ_a); d ≥ 0 [m].

    Keeps float32 input float32 (the inference tables) and may write into `out` (which may be d itself).
    sin(π/2) = 1 makes ψ_a exactly 0 for d ≥ r_a.
    """
    x = np.asarray(np.minimum(_floating(d), r_a, out=out))
    x *= np.pi / (2.0 * r_a)
    np.sin(x, out=x)
    x *= -k_a
    x += k_a
    return x


def psi_align(v_i: ArrayLike, v_j: ArrayLike, k_align: float, k_l: float, t_p: float) -> Array:
    """Alignment ψ_align = k_align·exp(d_i|Δθ_ij|/k_l), d_i = ‖v_i‖ t_p (eq. velocity_alignment)."""
    d_i = norm(v_i) * t_p
    return k_align * np.exp(d_i * angle_between(v_i, v_j) / k_l)


def psi_inter(
    p_i: ArrayLike,
    v_i: ArrayLike,
    p_j: ArrayLike,
    v_j: ArrayLike,
    k_a: float,
    r_a: float,
    k_align: float,
    k_l: float,
    t_p: float,
) -> Array:
    """Interaction ψ_inter(x_i, x_j) = ψ_a + ψ_align at states (p, v) of robots i and j (eq. InteractEnergy)."""
    d = norm(np.asarray(p_i, dtype=float) - np.asarray(p_j, dtype=float))
    return psi_a(d, k_a, r_a) + psi_align(v_i, v_j, k_align, k_l, t_p)


def rho_h(z: ArrayLike, h: float) -> Array:
    """Bump function ρ_h: 1 on [0, h), ½[1 + cos(π(z − h)/(1 − h))] on [h, 1), 0 otherwise (eq. ρ_h)."""
    z = np.asarray(z, dtype=float)
    knee = 0.5 * (1.0 + np.cos(np.pi * (z - h) / (1.0 - h)))
    return np.where((z >= 0.0) & (z < h), 1.0, np.where((z >= h) & (z < 1.0), knee, 0.0))


def sigma(z: ArrayLike) -> Array:
    """σ(z) = z / √(1 + z²) (eq. φ_β)."""
    z = np.asarray(z, dtype=float)
    result: Array = z / np.sqrt(1.0 + z * z)
    return result


def phi_beta(z: ArrayLike, d_beta: float, h: float) -> Array:
    """Obstacle action φ_β(z) = ρ_h(z/d_β)(σ(z − d_β) − 1) ≤ 0, z = distance to the β-agent [m] (eq. φ_β)."""
    z = np.asarray(z, dtype=float)
    return rho_h(z / d_beta, h) * (sigma(z - d_beta) - 1.0)


def phi_beta_range(d_beta: float) -> float:
    """range(φ_β) = 0 − φ_β(0) = 1 + d_β/√(1 + d_β²): φ_β's maximum (0, beyond d_β) minus its minimum (at 0)."""
    return 1.0 + d_beta / math.sqrt(1.0 + d_beta * d_beta)


def psi_o(d: ArrayLike, k_o: float, d_beta: float, h: float) -> Array:
    """Obstacle energy ψ_o = k_o·exp(−φ_β(d_iβ)) at distance d_iβ ≥ 0 [m] to a β-agent (eq. ψ_o)."""
    return k_o * np.exp(-phi_beta(d, d_beta, h))


def w_o(phi: ArrayLike, d_beta: float, h: float) -> Array:
    """Interaction weight w_o = 1 − |φ_β|/range(φ_β) ∈ [0, 1] (eq. w_o); h is unused (range(φ_β) is h-free)."""
    del h
    result: Array = np.clip(1.0 - np.abs(np.asarray(phi, dtype=float)) / phi_beta_range(d_beta), 0.0, 1.0)
    return result


def psi_acc(u: ArrayLike, u_last: ArrayLike, k_acc: float, k_c: float, k_d: float) -> Array:
    """Acceleration cost ψ_acc = k_acc(exp(‖u‖/k_c) + exp(δθ/k_d)), δθ = angle(u, u_last) (eq. acceleration cost)."""
    return k_acc * (np.exp(norm(u) / k_c) + np.exp(angle_between(u, u_last) / k_d))


def psi_vel(v: ArrayLike, v_d: ArrayLike, k_vel: float, k_v: float) -> Array:
    """Velocity cost ψ_vel = k_vel(exp(‖v − v_d‖/k_v) − 1) (eq. velocity cost)."""
    return k_vel * np.expm1(norm(np.asarray(v, dtype=float) - np.asarray(v_d, dtype=float)) / k_v)


def psi_ro(p: ArrayLike, p_target: ArrayLike, k_ro: float, ro_lin: float = math.inf) -> Array:
    """Region attraction ψ_ro = k_ro(exp(‖p − p_target‖) − 1) (eq. ψ_ro); linear (C¹) beyond ro_lin [m]."""
    return psi_ro_at(norm(np.asarray(p, dtype=float) - np.asarray(p_target, dtype=float)), k_ro, ro_lin)


def psi_ro_at(d: Array, k_ro: float, ro_lin: float = math.inf) -> Array:
    """ψ_ro at the distance d = ‖p − p_target‖ ≥ 0 [m] (any shape)."""
    return k_ro * _exp_lin(d, ro_lin)


def psi_ri(p: ArrayLike, p_ms: ArrayLike, k_ri: float) -> Array:
    """Mean-shift exploration ψ_ri = k_ri(exp(‖p − p_ms‖) − 1) (eq. ψ_ri)."""
    return psi_ri_at(norm(np.asarray(p, dtype=float) - np.asarray(p_ms, dtype=float)), k_ri)


def psi_ri_at(d: Array, k_ri: float) -> Array:
    """ψ_ri at the distance d = ‖p − p_ms‖ ≥ 0 [m] (any shape)."""
    return k_ri * np.expm1(d)


def raised_cosine(z: ArrayLike) -> Array:
    """Mean-shift weight f(z): 1 for z ≤ 0, ½[1 + cos(πz)] on (0, 1), 0 for z ≥ 1 (eq. msPOS)."""
    z = np.asarray(z, dtype=float)
    return np.where(z <= 0.0, 1.0, np.where(z < 1.0, 0.5 * (1.0 + np.cos(np.pi * np.clip(z, 0.0, 1.0))), 0.0))


def _floating(x: ArrayLike) -> Array:
    """x as a floating array, keeping float32 (the inference tables) and promoting anything else to float64."""
    arr = np.asarray(x)
    return arr if arr.dtype in (np.float32, np.float64) else arr.astype(float)


def _exp_lin(d: Array, d_lin: float) -> Array:
    """exp(d) − 1 up to d_lin, then its tangent line: e^{d_lin}(1 + d − d_lin) − 1."""
    if math.isinf(d_lin):
        return np.expm1(d)
    return np.where(d <= d_lin, np.expm1(np.minimum(d, d_lin)), math.exp(d_lin) * (1.0 + d - d_lin) - 1.0)
