"""Why a planner chose what it chose: every candidate's energy terms and its final Q_i, for one plan() call.

The numpy reference of planner.plan run once more with its intermediate tables kept (a diagnostic, not the hot
path): the terms are those of PlanResult.terms (planner.plan's module docstring) for every candidate instead of
the chosen one only; the pairwise ones are expectations over the neighbours' final marginals Q_j.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from planner.inference import Scratch
from planner.params import GRFParams
from planner.plan import TERMS, infer
from planner.types import Observation, Scene

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Explanation:
    """u (C, 2) the candidates [m/s²]; terms name -> (C, M) in TERMS order; q (C, M) the final Q_i; choice (M,)
    its MAP; sweeps (M,); w_o (M,) the robot's obstacle weight on the pairwise terms."""

    u: Array
    terms: dict[str, Array]
    q: Array
    choice: npt.NDArray[np.int64]
    sweeps: npt.NDArray[np.int64]
    w_o: Array


def explain(obs: Observation, scene: Scene, params: GRFParams) -> Explanation:
    """Every candidate's terms and Q_i for the M robots of obs (the same inference as planner.plan.plan)."""
    const, un, tables, field = infer(obs, scene, params, Scratch())
    q_j = field.q_j.astype(float)
    pair = np.einsum("jabm,jbm->am", tables.psi_i.astype(float), q_j)
    c, m = pair.shape
    rep = np.zeros((c, m))
    if tables.cols.size:
        rep[:, tables.cols] = np.einsum("jabr,jbr->ar", tables.rep.astype(float), q_j[..., tables.cols])
    zero = np.zeros((c, m))
    terms = {
        "repulsion": rep,
        "alignment": pair - rep,
        "obstacle": zero if un.obstacle is None else un.obstacle[0],
        "acc": un.acc[0],
        "vel": un.vel[0],
        "region_out": zero if un.region_out is None else un.region_out[0],
        "region_in": zero if un.region_in is None else un.region_in[0],
    }
    terms["total"] = un.w[0] * pair + sum(terms[name] for name in TERMS[2:-1])
    q = field.q_i.astype(float)
    return Explanation(
        const.u,
        {n: np.asarray(terms[n], float) for n in TERMS},
        q,
        np.argmax(q, axis=0).astype(np.int64),
        field.sweeps,
        un.w[0].copy(),
    )
