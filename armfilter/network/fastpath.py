"""Planner-sized inference: FK, feature gather and the sparse part of the first layer in one
compiled pass.

The first layer (1854 -> 256, no bias) holds most of the network's multiply-adds, and nearly
every voxel input equals the grid's free value f (VoxelGrid.free_value). With x = (pose and origin values p,
voxel values v) and W's columns split the same way,

    W x = W_p p + f * (sum of W's voxel columns) + sum over voxels with v != f of (v - f) W[:, c]

is exact and touches only the columns of non-free voxels. The pass reads the voxel grid's
cache directly; a voxel not yet computed sends the batch's patches once through
VoxelGrid.prepare_blocks, which computes what is missing, and the pass runs again (a patch
outside the grid: FeatureBuilder.prepare raises the error). W_p p, LayerNorm, GELU and an MLP head are compiled loops too (no BLAS: a BLAS thread
pool made planner-sized batches 30x slower on a 2-core machine); a KAN head runs as
FastNet.head.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch

from armfilter.exact.broadphase import body_frames
from armfilter.network.features import FeatureBuilder
from armfilter.network.model import CollisionDepthNet, FastNet

GATHER_BLOCK = 64
"""States the gather handles with one set of scratch arrays (allocated per block, not per state)."""
PARALLEL_FROM = 256
"""Batches of at least this many states run on several threads when the Prefilter has them."""


@numba.njit(cache=True, error_model="numpy")
def _quaternion(r, out, at):
    """Rotation matrix -> (x, y, z, w) with w >= 0 at out[at:at + 4] (Shepperd, as
    armfilter.robots.transforms.matrix_to_quaternion)."""
    t0, t1 = 1 + r[0, 0] - r[1, 1] - r[2, 2], 1 - r[0, 0] + r[1, 1] - r[2, 2]
    t2, t3 = 1 - r[0, 0] - r[1, 1] + r[2, 2], 1 + r[0, 0] + r[1, 1] + r[2, 2]
    d21, d02, d10 = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
    s21, s02, s10 = r[2, 1] + r[1, 2], r[0, 2] + r[2, 0], r[1, 0] + r[0, 1]
    best = 0
    top = t0
    if t1 > top:
        best, top = 1, t1
    if t2 > top:
        best, top = 2, t2
    if t3 > top:
        best, top = 3, t3
    if best == 0:
        x, y, z, w = t0, s10, s02, d21
    elif best == 1:
        x, y, z, w = s10, t1, s21, d02
    elif best == 2:
        x, y, z, w = s02, s21, t2, d10
    else:
        x, y, z, w = d21, d02, d10, t3
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0:
        norm = -norm
    out[at], out[at + 1], out[at + 2], out[at + 3] = x / norm, y / norm, z / norm, w / norm


@numba.njit(cache=True, inline="always", error_model="numpy")
def _erf(x):
    """erf on float32 as a rational function of x clamped to [-4, 4] (where erf is 1 to float32
    precision); error below 4e-7, and no libm call, so loops over it vectorize."""
    x = min(max(x, np.float32(-4.0)), np.float32(4.0))
    x2 = x * x
    p = np.float32(-2.72614225801306e-10)
    p = p * x2 + np.float32(2.77068142495902e-08)
    p = p * x2 + np.float32(-2.10102402082508e-06)
    p = p * x2 + np.float32(-5.69250639462346e-05)
    p = p * x2 + np.float32(-7.34990630326855e-04)
    p = p * x2 + np.float32(-2.95459980854025e-03)
    p = p * x2 + np.float32(-1.60960333262415e-02)
    q = np.float32(-1.45660718464996e-05)
    q = q * x2 + np.float32(-2.13374055278905e-04)
    q = q * x2 + np.float32(-1.68282697438203e-03)
    q = q * x2 + np.float32(-7.37332916720468e-03)
    q = q * x2 + np.float32(-1.42647390514189e-02)
    return x * p / q


@numba.njit(cache=True, error_model="numpy")
def gelu_(z):
    """GELU (the exact, erf form) in place on a 2-D float32 array."""
    for n in range(z.shape[0]):
        row = z[n]
        for i in range(z.shape[1]):
            row[i] = np.float32(0.5) * row[i] * (np.float32(1.0) + _erf(row[i] * np.float32(0.7071067811865476)))


@numba.njit(cache=True, error_model="numpy")
def layer_norm_(z, gamma, beta, eps):
    """LayerNorm over each row of a 2-D float32 array, in place."""
    width = z.shape[1]
    for n in range(z.shape[0]):
        row = z[n]
        mean = np.float32(0.0)
        for i in range(width):
            mean += row[i]
        mean /= width
        var = np.float32(0.0)
        for i in range(width):
            var += (row[i] - mean) ** 2
        inv = np.float32(1.0 / math.sqrt(var / width + eps))
        for i in range(width):
            row[i] = (row[i] - mean) * inv * gamma[i] + beta[i]


@numba.njit(cache=True, inline="always", error_model="numpy")
def _axpy(y, a, x, n):
    for i in range(n):
        y[i] += a * x[i]


@numba.njit(cache=True, error_model="numpy")
def _place(q, offsets, terms, tool, ref, sizes, max_index, resolution, side, pos, rot, corners, pose):
    """One state's pose and origin values into pose (n_bodies * 10,) and its patch corners (as
    indices into the voxel array) into corners (n_bodies, 3). Returns 0, or 2 if a patch
    leaves the grid."""
    n_bodies = ref.shape[0]
    body_frames(q, offsets, terms, tool, n_bodies, pos, rot)
    for b in range(n_bodies):
        p = 10 * b
        for a in range(3):
            pose[p + a] = pos[b, a] + rot[b, a, 0] * ref[b, 0] + rot[b, a, 1] * ref[b, 1] + rot[b, a, 2] * ref[b, 2]
        _quaternion(rot[b], pose, p + 3)
        for a in range(3):
            corners[b, a] = np.int64(np.rint(pose[p + a] / resolution)) - (sizes[b] - 1) // 2 + max_index
            pose[p + 7 + a] = (corners[b, a] - max_index) * resolution
            if corners[b, a] < 0 or corners[b, a] + sizes[b] > side:
                return 2
    return 0


@numba.njit(cache=True, error_model="numpy")
def _not_free(values, not_free, corners, sizes, starts, free, cols, vals):
    """The voxel inputs of one state (patches at `corners`) that differ from the free value:
    their columns among the voxel inputs into cols and their value minus the free one into
    vals. Returns how many, or -1 if a needed voxel is not computed yet."""
    side = values.shape[0]
    count = 0
    for b in range(sizes.shape[0]):
        s, x, y, z = sizes[b], corners[b, 0], corners[b, 1], corners[b, 2]
        for i in range(s):
            for j in range(s):
                at = ((x + i) * side + y + j) * side + z  # flat position of the row
                word, shift = at >> 6, at & 63
                row = not_free[word] >> np.uint64(shift)
                if shift + s > 64:
                    row |= not_free[word + 1] << np.uint64(64 - shift)
                if (row & ((np.uint64(1) << np.uint64(s)) - np.uint64(1))) == 0:
                    continue  # the whole row is known free
                c = starts[b] + (i * s + j) * s
                for m in range(s):
                    v = values[x + i, y + j, z + m]
                    if v != free:
                        if v != v:  # NaN: not computed yet
                            return -1
                        cols[count], vals[count] = c + m, v - free
                        count += 1
    return count


def _gather_rows(qs, offsets, terms, tool, ref, sizes, starts, values, not_free, max_index, resolution, free,
                 w_voxel, pose, corners, out):
    """Per state: pose and corners (_place) and the voxel part of W x added to its row of out
    (the free sum already there). Returns the worst status: 0, 1 (a voxel not computed yet) or
    2 (a patch outside the grid)."""
    n_bodies, n = ref.shape[0], qs.shape[0]
    status = np.zeros(max(n, 1), dtype=np.int64)
    width = out.shape[1]
    for block in numba.prange((n + GATHER_BLOCK - 1) // GATHER_BLOCK):  # scratch space once per block
        pos, rot = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3))
        cols, vals = np.empty(w_voxel.shape[0], dtype=np.int64), np.empty(w_voxel.shape[0], dtype=np.float32)
        for k in range(block * GATHER_BLOCK, min(n, (block + 1) * GATHER_BLOCK)):
            status[k] = _place(qs[k], offsets, terms, tool, ref, sizes, max_index, resolution, values.shape[0], pos,
                               rot, corners[k], pose[k])
            if status[k] == 0:
                count = _not_free(values, not_free, corners[k], sizes, starts, free, cols, vals)
                if count < 0:
                    status[k] = 1
                for e in range(count):
                    _axpy(out[k], vals[e], w_voxel[cols[e]], width)
    return status.max()


@numba.njit(cache=True, error_model="numpy")
def _sparse_rows(qs, offsets, terms, tool, ref, sizes, starts, values, not_free, max_index, resolution, free,
                 pose, counts, cols, vals):
    """Per state n: pose[n], and its counts[n] non-free voxel inputs in cols[n], vals[n].
    Returns the worst status, as _gather_rows."""
    n_bodies = ref.shape[0]
    worst = 0
    pos, rot = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3))
    corners = np.empty((n_bodies, 3), dtype=np.int64)
    for n in range(qs.shape[0]):
        status = _place(qs[n], offsets, terms, tool, ref, sizes, max_index, resolution, values.shape[0], pos, rot,
                        corners, pose[n])
        if status == 0:
            counts[n] = _not_free(values, not_free, corners, sizes, starts, free, cols[n], vals[n])
            if counts[n] < 0:
                status = 1
        worst = max(worst, status)
    return worst


def _matmul_add(a, w, out):
    """out += a @ w for float32 a (N, K), w (K, M): four rows of a and four rows of w at a time,
    so each loaded row of w serves four outputs and each output row is stored once per four
    products (a BLAS-free matmul: no thread pool of its own, within 2x of BLAS at these sizes)."""
    n_rows, depth = a.shape
    n_out = w.shape[1]
    for block in numba.prange((n_rows + 3) // 4):
        n = 4 * block
        if n + 4 <= n_rows:
            o0, o1, o2, o3 = out[n], out[n + 1], out[n + 2], out[n + 3]
            k = 0
            while k + 4 <= depth:
                w0, w1, w2, w3 = w[k], w[k + 1], w[k + 2], w[k + 3]
                a00, a01, a02, a03 = a[n, k], a[n, k + 1], a[n, k + 2], a[n, k + 3]
                a10, a11, a12, a13 = a[n + 1, k], a[n + 1, k + 1], a[n + 1, k + 2], a[n + 1, k + 3]
                a20, a21, a22, a23 = a[n + 2, k], a[n + 2, k + 1], a[n + 2, k + 2], a[n + 2, k + 3]
                a30, a31, a32, a33 = a[n + 3, k], a[n + 3, k + 1], a[n + 3, k + 2], a[n + 3, k + 3]
                for j in range(n_out):
                    v0, v1, v2, v3 = w0[j], w1[j], w2[j], w3[j]
                    o0[j] += a00 * v0 + a01 * v1 + a02 * v2 + a03 * v3
                    o1[j] += a10 * v0 + a11 * v1 + a12 * v2 + a13 * v3
                    o2[j] += a20 * v0 + a21 * v1 + a22 * v2 + a23 * v3
                    o3[j] += a30 * v0 + a31 * v1 + a32 * v2 + a33 * v3
                k += 4
            for k in range(k, depth):
                for r in range(4):
                    _axpy(out[n + r], a[n + r, k], w[k], n_out)
        else:
            for r in range(n, n_rows):
                for k in range(depth):
                    _axpy(out[r], a[r, k], w[k], n_out)


_gather_serial = numba.njit(cache=True, error_model="numpy")(_gather_rows)
_gather_parallel = numba.njit(cache=True, parallel=True, error_model="numpy")(_gather_rows)
_matmul_serial = numba.njit(cache=True, error_model="numpy", fastmath={"contract"})(_matmul_add)
_matmul_parallel = numba.njit(cache=True, parallel=True, error_model="numpy", fastmath={"contract"})(_matmul_add)


@numba.njit(cache=True, error_model="numpy")
def _patch_corners(qs, offsets, terms, tool, ref, sizes, max_index, resolution, side, corners):
    """Every state's patch corners (as _place, into corners (N, n_bodies, 3)); returns the worst
    status (0, or 2 if a patch leaves the grid)."""
    n_bodies = ref.shape[0]
    pos, rot = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3))
    pose = np.empty(10 * n_bodies)
    worst = 0
    for k in range(qs.shape[0]):
        worst = max(worst, _place(qs[k], offsets, terms, tool, ref, sizes, max_index, resolution, side, pos, rot,
                                  corners[k], pose))
    return worst


@numba.njit(cache=True, error_model="numpy")
def _forward_mlp(qs, offsets, terms, tool, ref, sizes, starts, values, not_free, max_index, resolution, free,
                 w_voxel, free_sum, w_pose, gamma, beta, eps, weights, biases, pose, corners):
    """The whole forward pass of an MLP-headed net on one thread, in one compiled call (at
    planner sizes, 8-16 states, the calls between the steps cost as much as the steps). Returns
    (status as _gather_rows, depths (N, n_bodies) float32 when status is 0)."""
    n = qs.shape[0]
    z = np.empty((n, free_sum.shape[0]), dtype=np.float32)
    for k in range(n):
        z[k] = free_sum
    status = _gather_serial(qs, offsets, terms, tool, ref, sizes, starts, values, not_free, max_index, resolution, free,
                            w_voxel, pose, corners, z)
    if status != 0:
        return status, z[:, :0]
    _matmul_serial(pose.astype(np.float32), w_pose, z)
    layer_norm_(z, gamma, beta, eps)
    gelu_(z)
    for i in range(len(weights)):
        h = np.empty((n, weights[i].shape[1]), dtype=np.float32)
        for k in range(n):
            h[k] = biases[i]
        _matmul_serial(z, weights[i], h)
        if i < len(weights) - 1:
            gelu_(h)
        z = h
    return 0, z


class SparsePredictor:
    """`predictor(qs)` -> (N, n_bodies) float32 depths, equal to FeatureBuilder + FastNet
    (float32) within 1e-5. qs: validated (N, dof) float64 states.

    The forward pass, with p the pose and origin values, v the voxel values and f the free value:
        z = W_p p + f * (sum of W's voxel columns) + sum over v != f of (v - f) W[:, c]
        h = GELU(LayerNorm(z)); an MLP head: h = GELU(h @ W_l + b_l) per layer, the last without
        GELU; a KAN head runs as FastNet.head (torch).
    The compiled gather computes p and the sparse sum; the dense products are compiled matmuls.
    """

    def __init__(self, net: CollisionDepthNet, features: FeatureBuilder):
        self.net, self.features = net.eval(), features
        robot, layout = features.robot, features.layout
        self.offsets, self.terms, _, self.tool = robot.kinematic_arrays()
        self.ref = np.array([b.reference_offset for b in robot.bodies], dtype=np.float64)
        self.sizes = np.array(layout.patch_sizes, dtype=np.int64)
        pose_columns, voxel_columns, self.starts = layout_columns(layout)
        with torch.no_grad():
            w = net.project.weight.detach().double().numpy()  # (projection, dim)
            self.w_pose = np.ascontiguousarray(w[:, pose_columns].T, dtype=np.float32)  # (n_bodies * 10, projection)
            self.w_voxel = np.ascontiguousarray(w[:, voxel_columns].T, dtype=np.float32)  # (voxels, projection)
            self.free = features.grid.free_value
            self.free_sum = (w[:, voxel_columns].sum(axis=1) * -features.grid.clearance).astype(np.float32)
            self.norm = tuple(t.detach().float().numpy().copy() for t in (net.norm.weight, net.norm.bias))
            self.eps = np.float32(net.norm.eps)
            self.mlp = ([(layer.weight.detach().float().numpy().T.copy(), layer.bias.detach().float().numpy().copy())
                         for layer in net.head] if net.config.head == "mlp" else None)
        self.kan_head = None if self.mlp else FastNet(net).head
        if self.mlp:  # numba's typed lists, for the one-call serial pass
            self._weights = numba.typed.List([w for w, _ in self.mlp])
            self._biases = numba.typed.List([b for _, b in self.mlp])

    def first_layer(self, qs: np.ndarray, parallel: bool = False) -> np.ndarray:
        """(N, projection) float32: GELU(LayerNorm(W x)) for the states' inputs x; parallel:
        on numba's threads."""
        gather, matmul = (_gather_parallel, _matmul_parallel) if parallel else (_gather_serial, _matmul_serial)
        grid = self.features.grid

        def run(qs, pose, corners):
            z = np.repeat(self.free_sum[None], len(qs), axis=0)
            status = gather(qs, self.offsets, self.terms, self.tool, self.ref, self.sizes, self.starts, grid.array,
                            grid.not_free_bits, grid.max_index, grid.resolution, self.free, self.w_voxel, pose,
                            corners, z)
            if status == 0:
                matmul(pose.astype(np.float32), self.w_pose, z)
                layer_norm_(z, *self.norm, self.eps)
                gelu_(z)
            return status, z

        return self._with_voxels(qs, run)

    def __call__(self, qs: np.ndarray, parallel: bool = False) -> np.ndarray:
        if self.mlp is not None and not parallel:  # the whole pass in one compiled call
            grid = self.features.grid
            return self._with_voxels(qs, lambda qs, pose, corners: _forward_mlp(
                qs, self.offsets, self.terms, self.tool, self.ref, self.sizes, self.starts, grid.array,
                grid.not_free_bits, grid.max_index, grid.resolution, self.free, self.w_voxel, self.free_sum,
                self.w_pose, *self.norm, self.eps, self._weights, self._biases, pose, corners))
        h = self.first_layer(qs, parallel)
        if self.mlp is None:
            return self.kan_head(torch.from_numpy(h)).numpy()
        matmul = _matmul_parallel if parallel else _matmul_serial
        for i, (weight, bias) in enumerate(self.mlp):
            h, z = np.repeat(bias[None], len(h), axis=0), h
            matmul(z, weight, h)
            if i < len(self.mlp) - 1:
                gelu_(h)
        return h

    def _with_voxels(self, qs: np.ndarray, run) -> np.ndarray:
        """run(qs, pose, corners) -> (status, out) on the cached voxels; when voxels were missing
        (status 1) they are computed and run goes again; a patch outside the grid (status 2)
        raises VoxelIndexError naming the voxel."""
        qs = np.ascontiguousarray(qs, dtype=np.float64)
        pose = np.empty((len(qs), len(self.w_pose)), dtype=np.float64)
        corners = np.empty((len(qs), len(self.sizes), 3), dtype=np.int64)
        for _ in range(2):
            status, out = run(qs, pose, corners)
            if status == 0:
                return out
            self._prepare(qs, corners, status)
        raise RuntimeError("voxels still missing after VoxelGrid.prepare_blocks")  # a bug, not bad input

    def patch_box(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lowest, highest) lattice index of any voxel in the states' patches: the box a
        voxel cache must hold for them. VoxelIndexError (via FeatureBuilder.prepare) if a patch
        leaves the grid."""
        qs = np.ascontiguousarray(qs, dtype=np.float64)
        grid = self.features.grid
        corners = np.empty((len(qs), len(self.sizes), 3), dtype=np.int64)
        if _patch_corners(qs, self.offsets, self.terms, self.tool, self.ref, self.sizes, grid.max_index,
                          grid.resolution, grid.side, corners):
            self.features.prepare(qs)
        far = corners + self.sizes[None, :, None] - 1
        return corners.min(axis=(0, 1)) - grid.max_index, far.max(axis=(0, 1)) - grid.max_index

    def _prepare(self, qs: np.ndarray, corners: np.ndarray, status: int) -> None:
        """After a pass that found voxels missing (status 1) or a patch outside the grid (2):
        compute the missing voxels of every patch, or raise VoxelIndexError naming the voxel."""
        grid = self.features.grid
        if status == 2:
            self.features.prepare(qs)
        for size in np.unique(self.sizes):
            grid.prepare_blocks(corners[:, self.sizes == size].reshape(-1, 3) - grid.max_index, int(size))


@dataclass(frozen=True)
class SparseInputs:
    """Network inputs of N states without the free voxels: pose (N, n_bodies * 10) float32 (the
    pose and origin values, body by body), counts (N,) int64, and, state after state, the
    counts[n] voxel inputs that differ from the free value: cols (M,) int64 their columns among
    the voxel inputs, vals (M,) float32 their values (M = counts.sum())."""

    pose: np.ndarray
    counts: np.ndarray
    cols: np.ndarray
    vals: np.ndarray

    def take(self, rows: np.ndarray) -> SparseInputs:
        """The inputs of states `rows`, in that order."""
        ends = np.cumsum(self.counts)
        counts = self.counts[rows]
        first = np.repeat(ends[rows] - counts, counts)
        within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        return SparseInputs(self.pose[rows], counts, self.cols[first + within], self.vals[first + within])

    @staticmethod
    def concatenate(parts: list[SparseInputs]) -> SparseInputs:
        return SparseInputs(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("pose", "counts", "cols", "vals")))


def layout_columns(layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The pose columns (n_bodies * 10,), the voxel columns and each body's first index among the
    voxel columns, for a FeatureLayout."""
    pose = np.zeros(layout.dim, dtype=bool)
    for start in layout.offsets:
        pose[start:start + 10] = True
    starts = np.array(layout.offsets, dtype=np.int64) - 10 * np.arange(len(layout.offsets))
    return np.flatnonzero(pose), np.flatnonzero(~pose), starts


def sparse_inputs(builder: FeatureBuilder, q) -> SparseInputs:
    """SparseInputs of states q from `builder`'s grid, computing missing voxels first."""
    robot, layout, grid = builder.robot, builder.layout, builder.grid
    qs = np.ascontiguousarray(robot.validate(q), dtype=np.float64)
    offsets, terms, _, tool = robot.kinematic_arrays()
    ref = np.array([b.reference_offset for b in robot.bodies], dtype=np.float64)
    sizes = np.array(layout.patch_sizes, dtype=np.int64)
    pose_columns, voxel_columns, starts = layout_columns(layout)
    pose = np.empty((len(qs), len(pose_columns)), dtype=np.float64)
    counts = np.empty(len(qs), dtype=np.int64)
    cols = np.empty((len(qs), len(voxel_columns)), dtype=np.int64)
    vals = np.empty((len(qs), len(voxel_columns)), dtype=np.float32)
    for attempt in range(2):
        status = _sparse_rows(qs, offsets, terms, tool, ref, sizes, starts, grid.array, grid.not_free_bits,
                              grid.max_index, grid.resolution, grid.free_value, pose, counts, cols, vals)
        if status == 0:
            break
        builder.prepare(qs)  # computes missing voxels; raises for a patch outside the grid
    else:
        raise RuntimeError("voxels still missing after FeatureBuilder.prepare")  # a bug, not bad input
    used = np.arange(cols.shape[1])[None, :] < counts[:, None]
    return SparseInputs(pose.astype(np.float32), counts, cols[used], vals[used] + grid.free_value)
