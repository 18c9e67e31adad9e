"""What a planner sees and what it returns: batched over the M robots being planned (M = 1 in a drone's process).

Everything is in the world frame, planar (x forward, y left), metres, seconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from planner.obstacles import Obstacles

if TYPE_CHECKING:
    from planner.shapes import RegionView

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Observation:
    """The M robots to plan for and the k neighbours each perceives.

    p, v, u_last, v_d, goal : (M, 2)  position [m], velocity [m/s], last applied acceleration [m/s²],
                                       desired flocking velocity [m/s], navigation target (γ-agent) [m]
    nbr_p, nbr_v, nbr_u     : (M, k, 2) neighbours' position, velocity and last acceleration (zeros if unknown)
    nbr_valid               : (M, k) bool; False pads a robot that sees fewer than k neighbours
    nbr_row                 : (M, k) int or None: which of the M rows each neighbour is (−1: none of them), when the
                              neighbours are among the robots planned (the batch simulator); a hint that lets the
                              compiled kernel predict each robot's candidates once, not once per clique it is in
    """

    p: Array
    v: Array
    u_last: Array
    v_d: Array
    goal: Array
    nbr_p: Array
    nbr_v: Array
    nbr_u: Array
    nbr_valid: npt.NDArray[np.bool_]
    nbr_row: npt.NDArray[np.int64] | None = None

    def __post_init__(self) -> None:
        m = self.p.shape[0]
        k = self.nbr_valid.shape[1] if self.nbr_valid.ndim == 2 else -1
        shapes = (self.p.shape, self.v.shape, self.u_last.shape, self.v_d.shape, self.goal.shape, self.nbr_valid.shape)
        nbr = (self.nbr_p.shape, self.nbr_v.shape, self.nbr_u.shape)
        if (
            shapes != ((m, 2),) * 5 + ((m, k),)
            or nbr != ((m, k, 2),) * 3
            or (self.nbr_row is not None and self.nbr_row.shape != (m, k))
        ):  # one compare on the common path (an Observation is built every step); below, which field is wrong
            self._name_the_wrong_shape(m, k)

    def _name_the_wrong_shape(self, m: int, k: int) -> None:
        for name in ("p", "v", "u_last", "v_d", "goal"):
            if getattr(self, name).shape != (m, 2):
                raise ValueError(f"Observation.{name} must have shape ({m}, 2), got {getattr(self, name).shape}")
        if self.nbr_valid.shape != (m, k):
            raise ValueError(f"Observation.nbr_valid must have shape ({m}, k), got {self.nbr_valid.shape}")
        for name in ("nbr_p", "nbr_v", "nbr_u"):
            if getattr(self, name).shape != (m, k, 2):
                raise ValueError(f"Observation.{name} must have shape ({m}, {k}, 2), got {getattr(self, name).shape}")
        if self.nbr_row is not None and self.nbr_row.shape != (m, k):
            raise ValueError(f"Observation.nbr_row must have shape ({m}, {k}), got {self.nbr_row.shape}")

    @property
    def m(self) -> int:
        return int(self.p.shape[0])

    @property
    def k(self) -> int:
        return int(self.nbr_valid.shape[1])


@dataclass(frozen=True)
class Scene:
    """The environment every robot shares at one instant: obstacles and (optionally) the shape region."""

    obstacles: Obstacles = field(default_factory=Obstacles.empty)
    region: RegionView | None = None
    mean_shift: bool = True


@dataclass(frozen=True)
class PlanResult:
    """Commands and per-robot diagnostics for the M planned robots.

    u      : (M, 2) acceleration to apply this step (after MAP, low-pass and limits) [m/s²]
    v_cmd  : (M, 2) velocity command v + u·t_p, clipped to v_max (what a Tello is sent) [m/s]
    u_star : (M, 2) the chosen (MAP) candidate before filtering [m/s²]
    choice : (M,) index of the chosen candidate (-1 for methods without candidates)
    sweeps : (M,) mean-field sweeps run (0 for methods without inference)
    terms  : energy (or control) terms of the chosen candidate, name -> (M,)
    q_peak : (M,) max_a Q_i(a), the chosen candidate's probability (None for methods without inference)
    """

    u: Array
    v_cmd: Array
    u_star: Array
    choice: npt.NDArray[np.int64]
    sweeps: npt.NDArray[np.int64]
    terms: dict[str, Array]
    q_peak: Array | None = None
