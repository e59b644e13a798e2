"""A distance field of lower bounds, for the sphere level of a body against a point cloud.

On a grid of cells, the cells that any of the cloud's patches' boxes reach are marked; the exact
Euclidean distance transform of the marks (Felzenszwalb and Huttenlocher, "Distance transforms
of sampled functions", 2012: one pass of the 1-D transform per axis) gives each cell the
distance D between its centre and the nearest marked cell's centre, and D - sqrt(3) cells is a
lower bound on the distance from any point of the one to any point of the other. Outside the
grid the bound is the distance to the box around every ball (field_bound). The cloud's
structure is built in armfilter.exact.cloud; the broadphase reads this one look-up.
"""
from __future__ import annotations

import math

import numba
import numpy as np

BIG = 1e12
"""The transform's stand-in for an infinite squared distance (squared cell counts stay below 1e7)."""

EMPTY_FIELD = (np.zeros((1, 1, 1)), np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
"""The field arguments of a scene without a cloud (no CLOUD pair reads them)."""


@numba.njit(cache=True)
def _transform_line(f, n, out, v, z):
    """out[:n]: the 1-D squared distance transform of f[:n], min over p of (q - p)^2 + f[p]: the
    lower envelope of the parabolas rooted at each p (v holds their roots, z the envelope's
    breaks). v (n,) int and z (n + 1,) are scratch."""
    k = 0
    v[0], z[0], z[1] = 0, -math.inf, math.inf
    for q in range(1, n):
        s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        while s <= z[k]:  # the parabola at v[k] is hidden: drop it (z[0] = -inf ends the loop)
            k -= 1
            s = ((f[q] + q * q) - (f[v[k]] + v[k] * v[k])) / (2.0 * (q - v[k]))
        k += 1
        v[k], z[k], z[k + 1] = q, s, math.inf
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        out[q] = (q - v[k]) ** 2 + f[v[k]]


@numba.njit(cache=True)
def _transform_axis(d, f, out, v, z):
    """The 1-D transform along the first axis of the 3-D array d (a view: the caller transposes),
    in place."""
    n = d.shape[0]
    for j in range(d.shape[1]):
        for k in range(d.shape[2]):
            for i in range(n):
                f[i] = d[i, j, k]
            _transform_line(f, n, out, v, z)
            for i in range(n):
                d[i, j, k] = out[i]


@numba.njit(cache=True)
def marked_field(lo_cells, hi_cells, shape, cell):
    """The field (shape) of lower bounds in metres: the cells [lo_cells[c], hi_cells[c]]
    (inclusive) of each box c marked, their exact Euclidean distance transform, less sqrt(3)
    cells, at least 0."""
    d = np.full((shape[0], shape[1], shape[2]), BIG)
    for c in range(lo_cells.shape[0]):
        d[lo_cells[c, 0]:hi_cells[c, 0] + 1, lo_cells[c, 1]:hi_cells[c, 1] + 1, lo_cells[c, 2]:hi_cells[c, 2] + 1] = 0.0
    m = max(shape[0], shape[1], shape[2])
    f, out, v, z = np.empty(m), np.empty(m), np.empty(m, dtype=np.int64), np.empty(m + 1)
    _transform_axis(d, f, out, v, z)
    _transform_axis(d.transpose(1, 0, 2), f, out, v, z)
    _transform_axis(d.transpose(2, 1, 0), f, out, v, z)
    loss = math.sqrt(3.0)
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            for k in range(d.shape[2]):
                d[i, j, k] = max(0.0, (math.sqrt(d[i, j, k]) - loss) * cell)
    return d


@numba.njit(cache=True, inline="always")
def field_bound(x, y, z, field, meta) -> float:
    """A lower bound on the distance from point (x, y, z) to any ball of the cloud: the field's
    cell (meta: origin x, y, z, cell, then the balls' box lo x, y, z, hi x, y, z), or outside the
    grid the distance to the balls' box."""
    cell = meta[3]
    i = int(math.floor((x - meta[0]) / cell))
    j = int(math.floor((y - meta[1]) / cell))
    k = int(math.floor((z - meta[2]) / cell))
    if 0 <= i < field.shape[0] and 0 <= j < field.shape[1] and 0 <= k < field.shape[2]:
        return field[i, j, k]
    ex = max(meta[4] - x, x - meta[7], 0.0)
    ey = max(meta[5] - y, y - meta[8], 0.0)
    ez = max(meta[6] - z, z - meta[9], 0.0)
    return math.sqrt(ex * ex + ey * ey + ez * ez)
