"""Tabulated lower bounds on the distance of self pairs whose relative pose depends on at most
two joints (on the Panda, link5 and link7 across joints 6 and 7: their boxes overlap in 90% of
states, so without a table every state check runs GJK on them).

For such a pair (bodies a < b, moved relative to each other only by joints j1, j2), the
distance is a function of (q_j1, q_j2) alone. It is sampled once per robot at the centres of a
TABLE_CELLS x TABLE_CELLS grid over the joint limits with the tight convex-hull bound
(armfilter.exact.hulls, pybullet's margins taken off), and each cell stores that bound minus
what the pair's distance can change within the cell: sum_j W_j h_j, with W the pair's motion
weights (armfilter.exact.motion_bound.pair_weights: no point of b moves faster than W_j per
radian of joint j relative to a) and h_j the cell's half width. So a cell's value is never more
than the distance anywhere in the cell (tested against pybullet's closest points), and a state
outside the grid gets no bound (-inf).
"""
from __future__ import annotations

import hashlib
import io

import numba
import numpy as np

from armfilter.exact.broadphase import SELF, body_frames
from armfilter.exact.hulls import pair_bound, place_shapes, scratch
from armfilter.util.io import cache_dir, write_atomic

TABLE_CELLS = 64
"""Cells per joint: a Panda table of 64 x 64 costs ~10 ms to build, and its cells' margins
(link5-link7: ~4-7 mm) stay well below the pair's typical distance (~18 mm, median of uniform
states)."""
TABLE_VERSION = 1
"""Changes when what a stored table means changes (its disk cache key includes it)."""
MAX_JOINTS = 2
"""Pairs moved relative to each other by more joints are not tabulated (the grid grows as
TABLE_CELLS ** joints)."""


@numba.njit(cache=True)
def _tabulate(base, joints, lo, width, n, pair, geometry, kinematics, frame, pos, rot, cs, rs, out):
    """out[i, k]: the tight hull bound of `pair` at the cell centre (i, k) of the grid over
    joints[0], joints[1] (the other joints at `base`)."""
    offsets, terms, tool, n_bodies = kinematics
    q = base.copy()
    work = scratch()
    for i in range(n[0]):
        q[joints[0]] = lo[0] + (i + 0.5) * width[0]
        for k in range(n[1]):
            if n[1] > 1:
                q[joints[1]] = lo[1] + (k + 0.5) * width[1]
            body_frames(q, offsets, terms, tool, n_bodies, pos, rot)
            place_shapes(frame, pos, rot, cs, rs)
            out[i, k] = pair_bound(pair, np.inf, -np.inf, geometry, cs, rs, work)


@numba.njit(cache=True, inline="always")
def table_bound(p, q, tables) -> float:
    """The tabulated lower bound on broadphase pair p's distance at state q, or -inf (no table
    for the pair, or q outside its grid)."""
    pair_table, joints, lo, inv_width, n, values = tables
    t = pair_table[p]
    if t < 0:
        return -np.inf
    i = int(np.floor((q[joints[t, 0]] - lo[t, 0]) * inv_width[t, 0]))
    k = 0
    if n[t, 1] > 1:
        k = int(np.floor((q[joints[t, 1]] - lo[t, 1]) * inv_width[t, 1]))
    if i < 0 or i >= n[t, 0] or k < 0 or k >= n[t, 1]:
        return -np.inf
    return values[t, i, k]


CLEAR_BY = 1e-9
"""Metres: a cell clears a motion (table_clears_motion) only with a value above this, so a
stretch of the motion that rounding in the cell walk might assign to a neighbouring cell
(~1e-16 rad) is still kept apart by that neighbour's value."""


@numba.njit(cache=True)
def table_clears_motion(p, a, b, tables) -> bool:
    """Whether broadphase pair p's table proves it apart along the whole straight motion a -> b:
    every cell that the motion's path through the table's joints (q_j1, q_j2), a straight
    segment, passes through holds a value above CLEAR_BY (each cell's value bounds the pair's
    distance anywhere in the cell). False for a pair without a table or a motion leaving the
    grid. The cells are walked in order along the segment (Amanatides and Woo, 1987); where it
    passes through a cell corner, one side cell is checked before the diagonal one (the other
    touches the segment at that corner only, which both checked cells hold)."""
    pair_table, joints, lo, inv_width, n, values = tables
    t = pair_table[p]
    if t < 0:
        return False
    x0, x1 = (a[joints[t, 0]] - lo[t, 0]) * inv_width[t, 0], (b[joints[t, 0]] - lo[t, 0]) * inv_width[t, 0]
    y0, y1 = 0.0, 0.0
    if n[t, 1] > 1:
        y0, y1 = (a[joints[t, 1]] - lo[t, 1]) * inv_width[t, 1], (b[joints[t, 1]] - lo[t, 1]) * inv_width[t, 1]
    i, k, i_end, k_end = int(np.floor(x0)), int(np.floor(y0)), int(np.floor(x1)), int(np.floor(y1))
    for c, m in ((i, n[t, 0]), (k, n[t, 1]), (i_end, n[t, 0]), (k_end, n[t, 1])):
        if c < 0 or c >= m:
            return False
    di, dk = (1 if i_end > i else -1), (1 if k_end > k else -1)
    # the segment's parameter at its next crossing of a cell border in x and in y
    tx = ((i + (di > 0)) - x0) / (x1 - x0) if i != i_end else np.inf
    ty = ((k + (dk > 0)) - y0) / (y1 - y0) if k != k_end else np.inf
    sx, sy = (abs(1.0 / (x1 - x0)) if i != i_end else 0.0), (abs(1.0 / (y1 - y0)) if k != k_end else 0.0)
    while True:
        if not values[t, i, k] > CLEAR_BY:
            return False
        if i == i_end and k == k_end:
            return True
        if k == k_end or (i != i_end and tx <= ty):  # through a corner: a side cell, then the diagonal one
            i, tx = i + di, tx + sx
        else:
            k, ty = k + dk, ty + sy


class SelfTables:
    """The tables of one robot: pairs[(a, b)] -> table index, for bodies a < b; `for_pairs`
    maps a scene's broadphase pairs to them. Built once per robot, joint range and candidate
    set in a process (`cached`), and kept on disk (armfilter.util.io.cache_dir) under a digest
    of the robot's content fingerprint and everything else the values depend on."""

    _built: dict[str, SelfTables] = {}

    @classmethod
    def cached(cls, robot, lower, upper, candidates: dict, hulls, weights: dict) -> SelfTables:
        """The tables for these arguments (as __init__ takes them) from this process, the disk
        cache, or built now (~0.3 s for the Panda's 7 pairs on a 2-core EPYC) and stored."""
        digest = hashlib.sha256(repr((TABLE_VERSION, TABLE_CELLS, robot.fingerprint, np.asarray(lower).tolist(),
                                      np.asarray(upper).tolist(), sorted(candidates.items()),
                                      sorted((k, np.asarray(w).tolist()) for k, w in weights.items()))).encode()
                                ).hexdigest()[:24]
        if digest in cls._built:
            return cls._built[digest]
        path = None
        try:
            path = cache_dir() / "self_tables" / f"{robot.name}-{digest}.npz"
            tables = cls._read(path, candidates)
        except OSError:
            tables = None
        if tables is None:
            tables = cls(robot, lower, upper, candidates, hulls, weights)
            if path is not None:
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    buffer = io.BytesIO()
                    np.savez(buffer, joints=tables.joints, lo=tables.lo, inv_width=tables.inv_width, n=tables.n,
                             values=tables.values, keys=np.array(list(tables.pairs), dtype=np.int64).reshape(-1, 2))
                    write_atomic(path, buffer.getvalue())
                except OSError:  # a read-only cache: build again next time
                    pass
        cls._built[digest] = tables
        return tables

    @classmethod
    def _read(cls, path, candidates: dict) -> SelfTables | None:
        """The tables stored at path, or None when there are none or they do not match."""
        if not path.is_file():
            return None
        try:
            with np.load(path) as data:
                arrays = {k: data[k] for k in ("joints", "lo", "inv_width", "n", "values", "keys")}
        except (OSError, ValueError, KeyError):
            return None
        keys = [tuple(int(v) for v in k) for k in arrays["keys"]]
        n_tables = len(candidates)
        if (sorted(keys) != sorted(candidates) or arrays["values"].shape != (n_tables, TABLE_CELLS, TABLE_CELLS)
                or any(arrays[k].shape != (n_tables, 2) for k in ("joints", "lo", "inv_width", "n"))):
            return None
        tables = cls.__new__(cls)
        tables.joints, tables.lo, tables.inv_width = arrays["joints"], arrays["lo"], arrays["inv_width"]
        tables.n, tables.values = arrays["n"], arrays["values"]
        tables.pairs = {k: t for t, k in enumerate(keys)}
        return tables

    def __init__(self, robot, lower, upper, candidates: dict, hulls, weights: dict):
        """candidates[(a, b)]: the pair's joints (none, one or two) and its shape pairs in
        `hulls` (a HullBounds of the robot with no obstacles; set_pairs is called here);
        weights[(a, b)]: its motion weights (dof,)."""
        keys = list(candidates)
        hulls.set_pairs([candidates[k][1] for k in keys])
        kinematics = (hulls.offsets, hulls.terms, hulls.tool, hulls.n_bodies)
        frame, cs, rs = hulls.poses
        pos, rot = np.empty((hulls.n_bodies, 3)), np.empty((hulls.n_bodies, 3, 3))
        base = (np.asarray(lower, dtype=np.float64) + np.asarray(upper, dtype=np.float64)) / 2
        n_tables = len(keys)
        self.joints = np.zeros((n_tables, 2), dtype=np.int64)
        self.lo, self.inv_width = np.zeros((n_tables, 2)), np.ones((n_tables, 2))
        self.n = np.ones((n_tables, 2), dtype=np.int64)
        self.values = np.empty((n_tables, TABLE_CELLS, TABLE_CELLS))
        for t, key in enumerate(keys):
            moved = list(candidates[key][0])  # no joint: a constant distance, one cell
            joints = (moved * 2)[:2] if moved else [0, 0]
            cells = [TABLE_CELLS if i < len(moved) else 1 for i in range(2)]
            lo = np.array([lower[j] for j in joints], dtype=np.float64)
            width = np.array([(upper[j] - lower[j]) / c for j, c in zip(joints, cells)], dtype=np.float64)
            values = np.empty((cells[0], cells[1]))
            _tabulate(base, np.array(joints, dtype=np.int64), lo, width, np.array(cells, dtype=np.int64), t,
                      hulls.geometry, kinematics, frame, pos, rot, cs, rs, values)
            w = weights[key]
            margin = sum(w[j] * h / 2 for j, h, c in zip(joints, width, cells) if c > 1)
            self.values[t] = -np.inf
            self.values[t, :cells[0], :cells[1]] = values - margin
            self.joints[t], self.lo[t], self.inv_width[t], self.n[t] = joints, lo, 1.0 / width, cells
        self.pairs = {k: t for t, k in enumerate(keys)}

    def for_pairs(self, pairs) -> tuple:
        """The compiled lookup's arguments (table_bound) for broadphase pairs (kind, first,
        second): self pairs with a table get its index, the others -1."""
        pair_table = np.array([self.pairs.get((a, b), -1) if kind == SELF else -1 for kind, a, b in pairs],
                              dtype=np.int64)
        return pair_table, self.joints, self.lo, self.inv_width, self.n, self.values
