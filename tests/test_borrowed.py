"""armfilter.util.borrowed: the same arrays inside a compiled call, without reference counts."""
import sys

import numba
import numpy as np

from armfilter.util.borrowed import borrowed


@numba.njit
def _write_through(args):
    """Writes through borrowed views of a nested tuple, reads a strided view, passes scalars."""
    (a, (b, scale)), c = borrowed(args)
    for i in range(a.shape[0]):
        a[i] += scale
    b[1, 2] = -1.0
    total = 0.0
    for i in range(c.shape[0]):
        total += c[i]
    return total, a.shape[0], b.shape[0], b.shape[1], c.strides[0]


@numba.njit
def _slices(x):
    """A view sliced from a borrowed array (itself not counted) reads the same values."""
    y = borrowed(x)
    row = y[1]
    return row[0] + row[-1]


def test_borrowed_views_share_data_shapes_and_strides():
    a = np.arange(5.0)
    b = np.zeros((3, 4))
    c = np.arange(12.0)[::3]  # a strided (non-contiguous) view
    total, na, b0, b1, stride = _write_through(((a, (b, 0.5)), c))
    assert np.array_equal(a, np.arange(5.0) + 0.5)
    assert b[1, 2] == -1.0 and np.count_nonzero(b) == 1
    assert total == c.sum() and (na, b0, b1) == (5, 3, 4) and stride == c.strides[0]
    x = np.arange(12.0).reshape(3, 4)
    assert _slices(x) == x[1, 0] + x[1, -1]


def test_borrowed_leaves_the_owners_alone():
    """Many calls neither free nor leak the caller's arrays: their Python reference counts are
    what they were, and their data is intact."""
    a, b, c = np.arange(5.0), np.zeros((3, 4)), np.arange(12.0)[::3]
    args = ((a, (b, 0.0)), c)
    _write_through(args)
    counts = [sys.getrefcount(v) for v in (a, b, c)]
    for _ in range(1000):
        _write_through(args)
    assert [sys.getrefcount(v) for v in (a, b, c)] == counts
    assert np.array_equal(a, np.arange(5.0)) and b[1, 2] == -1.0
