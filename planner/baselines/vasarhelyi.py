"""Vásárhelyi et al. 2018 (Sci. Robot. 3:eaat3536): the evolved flocking model of 30 outdoor drones.

Desired velocity of robot i = self-propulsion + repulsion + friction + shill, capped at v_max:
  self   v_d (obs.v_d at its own magnitude: the mission's cruise speed plays v_flock, and its direction
         replaces the paper's own-heading self-propulsion; equal to v_flock·unit(v_d) when ‖v_d‖ = v_flock)
  rep    Σ_{r_ij < r0_rep} p_rep (r0_rep − r_ij)(r_i − r_j)/r_ij                     (linear repulsion)
  frict  Σ_j C_frict (v_ij − v_ij^max)(v_j − v_i)/v_ij  where v_ij = ‖v_i − v_j‖ > v_ij^max
         = max(v_frict, D(r_ij − r0_frict, a_frict, p_frict))                           (alignment)
  shill  Σ_s (v_is − v_is^max)(v_s − v_i)/v_is  where v_is = ‖v_s − v_i‖ > v_is^max = D(r_is − r0_shill,
         a_shill, p_shill): one shill agent per obstacle at its nearest boundary point, moving at v_shill
         along the outward normal (no C factor); r_is is signed, so a robot inside an obstacle gets D = 0
with the braking curve D(r, a, p) = 0 (r ≤ 0), r·p (0 < r·p < a/p), √(2ar − a²/p²) otherwise.

The sum is cut off at v_max (the paper's and swarmlab's cutoff mode). robotsim's default instead rescales
every output to exactly v_flock; that forbids slowing down, so a robot could neither brake before a wall
nor hold a static shape (v_d = 0), and it is not used. For the double integrator the output is
u = (v_des − v)/τ_acc clipped to u_max (swarmlab limits acceleration the same way, with τ_acc = dt);
a velocity-tracking robot is sent v_cmd = v_des. u_star is (unclipped sum − v)/τ_acc.

Presets. "paper" is the optimised set for v_flock = 6 m/s outdoor drones as given in swarmlab
(lis-epfl/swarmlab parameters/param_swarm/param_vasarhelyi.m: r0_rep = d_ref = 25 m, p_rep = 0.03 1/s,
max_v = 7 m/s, max_a = 10 m/s²); swarmlab's extra attraction beyond r0_rep is not part of the paper and is
left out. "default" is that set under a similarity, lengths × 0.4/25 (spacing 25 m -> 0.4 m) and speeds ×
0.4/7 (max_v 7 m/s -> v_max 0.4 m/s), hence times × 0.28, slopes p × 3.57 and accelerations a × 0.204
(`scaled`): r0_frict 1.36 m, v_frict 0.036 m/s, p_frict 11.4 1/s, a_frict 0.85 m/s², r0_shill 4.8 mm,
v_shill 0.78 m/s, p_shill 12.7 1/s, a_shill 0.62 m/s². Three lab choices on top: u_max = 0.7 m/s² (the
lab's limit), τ_acc = 0.1 s (two 20 Hz control periods: no overshoot under a zero-order hold), and the
repulsion slope of the authors' own robotsim defaults (csviragh/robotsim parameters/flockingparams.dat,
Slope_Rep = 0.4 1/s, so 1.43 1/s scaled) instead of swarmlab's 0.03, which relied on the added attraction:
scaled to 0.107 1/s it lets the route's pull (v_d) squeeze six robots to 4 cm apart in the passage scenario,
while 1.43 1/s keeps them ≥ 0.23 m apart.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner.baselines import Array, Overridable, check_fields, neighbour_offsets, norms, obstacle_frame, result
from planner.limits import clip_norm
from planner.types import Observation, PlanResult, Scene


@dataclass(frozen=True)
class VasarhelyiParams(Overridable):
    """The model's parameters, SI units: r0_* [m], v_* [m/s], p_* slopes [1/s], a_* and u_max [m/s²],
    c_frict (C_frict) dimensionless, tau_acc [s] (velocity error -> acceleration for a double integrator)."""

    r0_rep: float
    p_rep: float
    r0_frict: float
    c_frict: float
    v_frict: float
    p_frict: float
    a_frict: float
    r0_shill: float
    v_shill: float
    p_shill: float
    a_shill: float
    v_max: float
    u_max: float
    tau_acc: float

    def __post_init__(self) -> None:
        check_fields(
            self,
            positive=("r0_rep", "p_frict", "a_frict", "p_shill", "a_shill", "tau_acc"),
            nonnegative=("p_rep", "r0_frict", "c_frict", "v_frict", "r0_shill", "v_shill"),
            limits=("v_max", "u_max"),
        )

    def scaled(self, length: float, speed: float) -> VasarhelyiParams:
        """The same model in other units: lengths × length, speeds × speed, times × length/speed,
        slopes × speed/length, accelerations × speed²/length; C_frict is dimensionless."""
        slope, acc = speed / length, speed * speed / length
        return replace(
            self,
            r0_rep=self.r0_rep * length,
            p_rep=self.p_rep * slope,
            r0_frict=self.r0_frict * length,
            v_frict=self.v_frict * speed,
            p_frict=self.p_frict * slope,
            a_frict=self.a_frict * acc,
            r0_shill=self.r0_shill * length,
            v_shill=self.v_shill * speed,
            p_shill=self.p_shill * slope,
            a_shill=self.a_shill * acc,
            v_max=self.v_max * speed,
            u_max=self.u_max * acc,
            tau_acc=self.tau_acc * length / speed,
        )


_PAPER = VasarhelyiParams(
    r0_rep=25.0,
    p_rep=0.03,
    r0_frict=85.3,
    c_frict=0.05,
    v_frict=0.63,
    p_frict=3.2,
    a_frict=4.16,
    r0_shill=0.3,
    v_shill=13.6,
    p_shill=3.55,
    a_shill=3.02,
    v_max=7.0,
    u_max=10.0,
    tau_acc=0.1,
)
_LAB = replace(replace(_PAPER, p_rep=0.4).scaled(length=0.4 / 25.0, speed=0.4 / 7.0), u_max=0.7, tau_acc=0.1)

PRESETS: dict[str, VasarhelyiParams] = {"paper": _PAPER, "default": _LAB}


def braking_curve(r: Array, a: float, p: float) -> Array:
    """D(r, a, p) [m/s]: 0 for r ≤ 0, r·p while r·p < a/p, then √(2ar − a²/p²) (constant deceleration a)."""
    r = np.asarray(r, dtype=float)
    rp = r * p
    sqrt_part = np.sqrt(np.maximum(2.0 * a * r - (a / p) ** 2, 0.0))
    return np.where(r <= 0, 0.0, np.where(rp < a / p, rp, sqrt_part))


def plan(obs: Observation, scene: Scene, params: VasarhelyiParams = PRESETS["default"]) -> PlanResult:
    """Desired velocities of the M robots of `obs` (see the module docstring); terms are magnitudes [m/s]."""
    q_ij, v_ij, valid = neighbour_offsets(obs)
    r_ij = norms(q_ij)
    close = valid & (r_ij > 0) & (r_ij < params.r0_rep)
    push = np.where(close, params.p_rep * (params.r0_rep - r_ij) / np.where(close, r_ij, 1.0), 0.0)
    rep = -np.einsum("mk,mkd->md", push, q_ij)
    speed_ij = norms(v_ij)
    allowed_ij = np.maximum(params.v_frict, braking_curve(r_ij - params.r0_frict, params.a_frict, params.p_frict))
    sliding = valid & (speed_ij > allowed_ij)
    drag = np.where(sliding, params.c_frict * (speed_ij - allowed_ij) / np.where(sliding, speed_ij, 1.0), 0.0)
    frict = np.einsum("mk,mkd->md", drag, v_ij)
    frame = obstacle_frame(scene.obstacles, obs.p)
    v_is = params.v_shill * frame.normal - obs.v[:, None, :]
    speed_is = norms(v_is)
    allowed_is = braking_curve(frame.signed - params.r0_shill, params.a_shill, params.p_shill)
    over = speed_is > allowed_is
    pull = np.where(over, (speed_is - allowed_is) / np.where(over, speed_is, 1.0), 0.0)
    shill = np.einsum("mb,mbd->md", pull, v_is)
    parts = {"self": obs.v_d, "rep": rep, "frict": frict, "shill": shill}
    v_sum = obs.v_d + rep + frict + shill
    v_des = clip_norm(v_sum, params.v_max)
    u = clip_norm((v_des - obs.v) / params.tau_acc, params.u_max)
    return result((v_sum - obs.v) / params.tau_acc, u, v_des, {name: norms(x) for name, x in parts.items()})
