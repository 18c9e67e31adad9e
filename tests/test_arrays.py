"""common.arrays.compiled_arg: a kernel argument is passed as it is when numba can take it, else a copy that it can."""

import numpy as np
import pytest

from common.arrays import compiled_arg


def test_a_row_major_writable_array_of_the_dtype_is_passed_as_it_is():
    a = np.arange(6.0).reshape(3, 2)
    assert compiled_arg(a, np.float64) is a


@pytest.mark.parametrize(
    "make",
    [
        lambda a: a.T,  # strided
        lambda a: a[:, :1],  # a column: strided
        lambda a: np.frombuffer(a.tobytes()).reshape(3, 2),  # read-only (a decoded message's view)
        lambda a: a.astype(np.float32),  # another dtype
        lambda a: a.tolist(),  # not an array
    ],
)
def test_anything_else_becomes_a_row_major_writable_copy(make):
    a = np.arange(6.0).reshape(3, 2)
    src = make(a)
    out = compiled_arg(src, np.float64)
    assert out is not src and out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable
    np.testing.assert_array_equal(out, np.asarray(src, dtype=np.float64))
