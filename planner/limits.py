"""The paper's limits ‖v‖ ≤ v_max and ‖u‖ ≤ u_max, for any method and simulator."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.float64]


def clip_norm(x: Array, limit: float | Array) -> Array:
    """Scale each row of x (…, D) down so that its Euclidean norm is at most `limit` (a scalar or one per row)."""
    norm = np.sqrt(np.einsum("...d,...d->...", x, x))[..., None]
    lim = np.asarray(limit, dtype=float)
    if lim.ndim:
        lim = lim[..., None]
    scale = np.minimum(1.0, lim / np.maximum(norm, 1e-12))
    result: Array = x * scale
    return result
