"""Random starts of the batch simulator's scenarios: uniform in their square, kept apart, refused when they do not
fit."""

from __future__ import annotations

import numpy as np
import pytest

from planner.errors import InputError
from sim_backend.scenarios import random_starts


def _reference(n: int, half_width: float, min_sep: float, rng: np.random.Generator, centre: np.ndarray) -> np.ndarray:
    """Rejection sampling as written out point by point: each draw against each placed point in turn."""
    pts: list[np.ndarray] = []
    for _ in range(200 * n):
        cand = centre + rng.uniform(-half_width, half_width, 2)
        if all(np.hypot(*(cand - q)) >= min_sep for q in pts):
            pts.append(cand)
            if len(pts) == n:
                break
    return np.array(pts)


@pytest.mark.parametrize(("n", "half", "sep", "seed"), [(1, 1.0, 0.5, 0), (50, 3.0, 0.5, 3), (400, 6.0, 0.4, 11)])
def test_starts_are_the_point_by_point_draws_and_keep_apart(n, half, sep, seed):
    centre = np.array([1.5, -2.0])
    got = random_starts(n, half, sep, np.random.default_rng(seed), centre)
    want = _reference(n, half, sep, np.random.default_rng(seed), centre)
    assert got.shape == (n, 2)
    assert (got.view(np.uint64) == want.view(np.uint64)).all()  # the same draws kept, to the bit
    assert (np.abs(got - centre) <= half).all()
    gap = np.hypot(*(got[:, None, :] - got[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(gap, np.inf)
    assert gap.min() >= sep


def test_starts_that_cannot_fit_are_refused_naming_the_numbers():
    # 30 points 1 m apart cannot fit in a 2 m square (at most 9 do)
    with pytest.raises(InputError, match=r"cannot place 30 robots 1\.0 m apart in a 2\.0 m square"):
        random_starts(30, 1.0, 1.0, np.random.default_rng(0), np.zeros(2))
