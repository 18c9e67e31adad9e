"""Olfati-Saber 2006 (IEEE TAC 51(3)), Algorithm 3: flocking with obstacle avoidance and a γ navigation agent.

u_i = u^α_i + u^β_i + u^γ_i, with
  u^α = c1α Σ_j φ_α(‖q_j − q_i‖_σ) n_ij + c2α Σ_j a_ij (p_j − p_i)            (α-agents: the k neighbours)
  u^β = c1β Σ_k φ_β(‖q̂_ik − q_i‖_σ) n̂_ik + c2β Σ_k b_ik (p̂_ik − p_i)       (β-agents: obstacle projections)
  u^γ = −c1γ σ1(q_i − q_r) − c2γ (p_i − p_r)                                  (γ-agent: obs.goal, obs.v_d)
with c2 = 2√c1 for each of α, β, γ. The β-agent of obstacle k is its nearest boundary point q̂_ik with
velocity p̂_ik = μ P p_i, P = I − a aᵀ (a the unit outward normal at q̂; μ = R/‖q_i − y‖ for a circle of
radius R and centre y, μ = 1 for walls and polygon edges); only obstacles with ‖q̂_ik − q_i‖ < r′ count.

Lab scaling. ε, a, b and σ1 are dimensionless numbers of the paper's simulations, where d = 7. Read in
metres with d = 0.4 m, ε = 0.1 m⁻² puts every σ-norm in its quadratic regime (‖z‖_σ ≈ ‖z‖²/2) and φ in its
linear one: the α repulsion then peaks at 0.062·c1α m/s² while the γ pull reaches c1γ m/s², so the paper's
c1α < c1γ would let the γ-agent crush the lattice. Instead lengths enter σ-norms, φ, φ_β and σ1 in the
paper's units: one unit is d / d_units metres (d_units = 7), velocities are divided by the same unit and the
acceleration is multiplied back by it (time stays in seconds). The controller is then exactly the paper's
one shrunk by 0.4/7 (the α repulsion peaks at ≈ 0.75·c1α m/s², the γ pull at 0.057·c1γ m/s²): the ratios
r = 1.2 d, d′ = 0.6 d, r′ = 1.2 d′, ε = 0.1, a = b = 5, h_α = 0.2, h_β = 0.9 and the gain ordering hold as
published. d_units = d gives the literal metric reading.

Gains (s⁻², in paper units): c1α = 2 < c1γ = 3 < c1β = 10. Calibrated, not published: in the passage
scenario (6 and 12 robots, both dynamics) they keep robots ≥ 0.18 m apart and ≥ 0.1 m from obstacles,
while (1, 2, 5) lets 8 or more robots collapse onto the γ-agent and (3, 4, 20) or stiffer brings robots
closer than 0.15 m or into obstacle contact at the 20 Hz control rate.

Limits: u = u* clipped to u_max; the velocity command for a velocity-tracking robot is v_cmd = v + u·dt_cmd
clipped to v_max. dt_cmd = 0.35 s is the Tello-like tracker's lag τ (`VelocityTracking`): a first-order
tracker accelerates at (v_cmd − v)/τ, so dt_cmd = τ realises u (the GRF uses its t_p here; set dt_cmd to it
for an identical command rule).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from planner.baselines import Array, Overridable, check_fields, neighbour_offsets, norms, obstacle_frame, result
from planner.errors import InputError
from planner.limits import clip_norm
from planner.types import Observation, PlanResult, Scene


@dataclass(frozen=True)
class OlfatiSaberParams(Overridable):
    """Algorithm 3's parameters; lengths in metres except where marked, gains c1 in s⁻² (c2 = 2√c1, s⁻¹).

    d [m], d_units: lattice spacing, in metres and in the paper's units (one unit = d/d_units m);
    r_ratio = r/d, d_prime_ratio = d′/d, r_prime_ratio = r′/d′; eps (σ-norm), a, b (φ), h_alpha, h_beta (ρ_h);
    c1_alpha, c1_gamma, c1_beta (the paper orders them α < γ < β); u_max [m/s²], v_max [m/s] (inf: none);
    dt_cmd [s] for v_cmd = v + u·dt_cmd.
    """

    d: float = 0.4
    d_units: float = 7.0
    r_ratio: float = 1.2
    d_prime_ratio: float = 0.6
    r_prime_ratio: float = 1.2
    eps: float = 0.1
    a: float = 5.0
    b: float = 5.0
    h_alpha: float = 0.2
    h_beta: float = 0.9
    c1_alpha: float = 2.0
    c1_gamma: float = 3.0
    c1_beta: float = 10.0
    u_max: float = 0.7
    v_max: float = 0.4
    dt_cmd: float = 0.35

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("d", "d_units", "r_ratio", "d_prime_ratio", "r_prime_ratio", "eps", "a", "b", "dt_cmd"),
            nonnegative=("c1_alpha", "c1_gamma", "c1_beta"),
            fraction=("h_alpha", "h_beta"),
            limits=("u_max", "v_max"),
        )
        if self.a > self.b:
            raise InputError(f"OlfatiSaberParams.a must not exceed b = {self.b} (φ needs 0 < a ≤ b), got {self.a!r}")

    @property
    def unit(self) -> float:
        """Length of one paper unit [m]."""
        return self.d / self.d_units

    @property
    def r_alpha(self) -> float:
        """r_α = ‖r‖_σ, the α interaction range as a σ-norm (paper units)."""
        return float(sigma_norm(np.array([self.r_ratio * self.d_units, 0.0]), self.eps))

    @property
    def d_alpha(self) -> float:
        """d_α = ‖d‖_σ, the lattice spacing as a σ-norm (paper units)."""
        return float(sigma_norm(np.array([self.d_units, 0.0]), self.eps))

    @property
    def d_beta(self) -> float:
        """d_β = ‖d′‖_σ, the obstacle distance as a σ-norm (paper units)."""
        return float(sigma_norm(np.array([self.d_prime_ratio * self.d_units, 0.0]), self.eps))

    @property
    def r_prime(self) -> float:
        """r′ = r_prime_ratio · d′ [m]: obstacles farther than this are not perceived."""
        return self.r_prime_ratio * self.d_prime_ratio * self.d


PRESETS: dict[str, OlfatiSaberParams] = {
    # Lab: 0.4 m spacing, the lab's limits; gains in paper units with the paper's ordering c1α < c1γ < c1β.
    "default": OlfatiSaberParams(),
    # Sec. VIII as published: d = 7 m (one unit = 1 m), no acceleration or speed limit.
    "paper": replace(OlfatiSaberParams(), d=7.0, u_max=math.inf, v_max=math.inf),
}


def sigma_norm(z: Array, eps: float) -> Array:
    """‖z‖_σ = (√(1 + ε‖z‖²) − 1)/ε over the last axis: (…, 2) -> (…)."""
    result: Array = (np.sqrt(1.0 + eps * np.einsum("...k,...k->...", z, z)) - 1.0) / eps
    return result


def sigma_grad(z: Array, eps: float) -> Array:
    """σ_ε(z) = z/√(1 + ε‖z‖²), the gradient of the σ-norm: (…, 2) -> (…, 2)."""
    result: Array = z / np.sqrt(1.0 + eps * np.einsum("...k,...k->...", z, z))[..., None]
    return result


def sigma_1(z: Array) -> Array:
    """σ1(z) = z/√(1 + z²), elementwise on scalars."""
    return z / np.sqrt(1.0 + z * z)


def rho_h(z: Array, h: float) -> Array:
    """Bump function ρ_h(z): 1 on [0, h), ½[1 + cos(π(z − h)/(1 − h))] on [h, 1], 0 otherwise."""
    z = np.asarray(z, dtype=float)
    ramp = 0.5 * (1.0 + np.cos(np.pi * (z - h) / (1.0 - h)))
    return np.where((z >= 0) & (z < h), 1.0, np.where((z >= h) & (z <= 1.0), ramp, 0.0))


def phi(z: Array, a: float, b: float) -> Array:
    """φ(z) = ½[(a + b)σ1(z + c) + (a − b)], c = |a − b|/√(4ab): the uneven sigmoid, φ(0) = 0."""
    c = abs(a - b) / math.sqrt(4.0 * a * b)
    return 0.5 * ((a + b) * sigma_1(z + c) + (a - b))


def phi_alpha(z: Array, params: OlfatiSaberParams) -> Array:
    """φ_α(z) = ρ_h(z/r_α) φ(z − d_α): α-pair action; < 0 (repulsive) below d_α, > 0 up to r_α, 0 beyond."""
    return rho_h(z / params.r_alpha, params.h_alpha) * phi(z - params.d_alpha, params.a, params.b)


def phi_beta(z: Array, params: OlfatiSaberParams) -> Array:
    """φ_β(z) = ρ_h(z/d_β)(σ1(z − d_β) − 1): obstacle action, repulsive (< 0) below d_β, 0 beyond."""
    return rho_h(z / params.d_beta, params.h_beta) * (sigma_1(z - params.d_beta) - 1.0)


def plan(obs: Observation, scene: Scene, params: OlfatiSaberParams = PRESETS["default"]) -> PlanResult:
    """Algorithm 3 for the M robots of `obs` (see the module docstring); terms are magnitudes [m/s²]."""
    unit, eps = params.unit, params.eps
    # α: the k neighbours, in paper units.
    q_ij, p_ij, valid = neighbour_offsets(obs)
    q_ij, p_ij = q_ij / unit, p_ij / unit
    z = sigma_norm(q_ij, eps)
    a_ij = rho_h(z / params.r_alpha, params.h_alpha) * valid
    alpha_grad = params.c1_alpha * np.einsum("mk,mkd->md", phi_alpha(z, params) * valid, sigma_grad(q_ij, eps))
    alpha_cons = 2.0 * math.sqrt(params.c1_alpha) * np.einsum("mk,mkd->md", a_ij, p_ij)
    # β: one agent per perceived obstacle. n̂ = σ_ε(q̂ − q_i) = −a·σ_ε(‖q̂ − q_i‖); taking it along −a also
    # inside an obstacle (where the paper's law is undefined) pushes a robot out rather than deeper in.
    frame = obstacle_frame(scene.obstacles, obs.p)
    dist = np.abs(frame.signed)[..., None] / unit
    seen = np.abs(frame.signed) < params.r_prime
    z_b = sigma_norm(dist, eps)
    n_hat = -frame.normal * sigma_grad(dist, eps)
    v = obs.v / unit
    v_tan = v[:, None, :] - frame.normal * np.einsum("mbd,md->mb", frame.normal, v)[..., None]
    p_hat = frame.mu[..., None] * v_tan
    b_ik = rho_h(z_b / params.d_beta, params.h_beta) * seen
    beta = params.c1_beta * np.einsum("mb,mbd->md", phi_beta(z_b, params) * seen, n_hat)
    beta += 2.0 * math.sqrt(params.c1_beta) * np.einsum("mb,mbd->md", b_ik, p_hat - v[:, None, :])
    # γ: the navigation agent at obs.goal moving with obs.v_d.
    q_rel = (obs.p - obs.goal) / unit
    gamma = -params.c1_gamma * q_rel / np.sqrt(1.0 + np.einsum("md,md->m", q_rel, q_rel))[:, None]
    gamma -= 2.0 * math.sqrt(params.c1_gamma) * (v - obs.v_d / unit)
    parts = {"alpha_grad": alpha_grad, "alpha_cons": alpha_cons, "beta": beta, "gamma": gamma}
    u_star = unit * (alpha_grad + alpha_cons + beta + gamma)
    u = clip_norm(u_star, params.u_max)
    v_cmd = clip_norm(obs.v + u * params.dt_cmd, params.v_max)
    return result(u_star, u, v_cmd, {name: unit * norms(x) for name, x in parts.items()})
