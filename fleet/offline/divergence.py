"""What a what-if changed: per drone, how far the replanned velocity commands and sticks are from the recorded
ones (`replay --replan --param …`; a batch run's too, fleet.offline.batch_replay)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from fleet.wire.messages import PlannerDiag

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Divergence:
    """Per drone: flight times t (T,) [s], ‖Δv_cmd‖ (T,) [m/s] and max |Δrc| (T,) of the replanned commands."""

    names: tuple[str, ...]
    t: list[Array]
    dv: list[Array]
    drc: list[npt.NDArray[np.int64]]
    v_rec: list[Array]
    v_new: list[Array]
    ticks: list[list[PlannerDiag]]

    def summary(self, top: int = 5) -> dict[str, Any]:
        out: dict[str, Any] = {"drones": {}, "largest": []}
        rows = []
        for i, name in enumerate(self.names):
            dv = self.dv[i]
            if not len(dv):
                continue
            k = int(np.argmax(dv))
            out["drones"][name] = {
                "ticks": len(dv),
                "mean_dv": float(dv.mean()),
                "max_dv": float(dv[k]),
                "at_s": float(self.t[i][k]),
                "changed_rc_pct": float(100 * np.mean(self.drc[i] > 0)),
                "max_drc": int(self.drc[i].max()),
            }
            rows += [(float(dv[j]), name, float(self.t[i][j]), int(self.ticks[i][j].seq)) for j in range(len(dv))]
        rows.sort(reverse=True)
        out["largest"] = [{"drone": n, "t_s": t, "tick": s, "dv": v} for v, n, t, s in rows[:top]]
        return out
