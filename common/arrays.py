"""Arrays as compiled (numba) functions take them."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def compiled_arg(a: npt.ArrayLike, dtype: npt.DTypeLike) -> np.ndarray:
    """a as a C-contiguous, writable array of dtype, copied only if it is not one: numba compiles one
    specialisation per array type, and a read-only or strided array is another type (a compile of tens of
    seconds)."""
    if isinstance(a, np.ndarray):
        flags = a.flags
        if flags.c_contiguous and flags.writeable and a.dtype == dtype:
            return a  # the common case, without np.require's argument handling (a few µs an array)
    return np.require(a, dtype, ("C", "W"))
