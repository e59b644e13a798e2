"""Planner-sized inference: FK, feature gather and the first layer in one compiled pass.

The first layer (1854 -> 256, no bias) holds most of the network's multiply-adds, and nearly
every voxel input equals the free value f = FREE_DEPTH. With x = (pose and origin values p,
voxel values v) and W's columns split the same way,

    W x = W_p p + f * (sum of W's voxel columns) + sum over voxels with v != f of (v - f) W[:, c]

is exact and touches only the columns of non-free voxels. The pass reads the voxel grid's
cache directly; a voxel not yet computed (or a patch outside the grid) sends the batch once
through FeatureBuilder.prepare, which computes what is missing (or raises), and the pass runs
again. LayerNorm and GELU follow in the same pass; the head (MLP, or the KAN's fused
layers) runs as FastNet.head.
"""
from __future__ import annotations

import math

import numba
import numpy as np
import torch

from .broadphase import _frames
from .exact import FREE_DEPTH
from .features import FeatureBuilder
from .model import CollisionDepthNet, FastNet

PARALLEL_FROM = 256
"""Batches of at least this many states run on all of numba's threads."""


@numba.njit(cache=True)
def _quaternion(r, out, at):
    """Rotation matrix -> (x, y, z, w) with w >= 0 at out[at:at + 4] (Shepperd, as
    armfilter.transforms.matrix_to_quaternion)."""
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


@numba.njit(cache=True)
def _first_layer_row(q, offsets, terms, tool, ref, sizes, starts, values, max_index, resolution, free,
                     w_t, free_sum, gamma, beta, eps, pos, rot, pose, corner, out):
    """One state's first-layer output, LayerNorm and GELU into out (256,).
    Returns 0, 1 if a needed voxel is not computed yet, 2 if a patch leaves the grid."""
    n_bodies = ref.shape[0]
    _frames(q, offsets, terms, tool, n_bodies, pos, rot)
    width = out.shape[0]
    for i in range(width):
        out[i] = free_sum[i]
    side = values.shape[0]
    for b in range(n_bodies):
        for a in range(3):
            pose[a] = pos[b, a] + rot[b, a, 0] * ref[b, 0] + rot[b, a, 1] * ref[b, 1] + rot[b, a, 2] * ref[b, 2]
        _quaternion(rot[b], pose, 3)
        s = sizes[b]
        half = (s - 1) // 2
        c = starts[b]
        for a in range(3):
            corner[a] = np.int64(np.rint(pose[a] / resolution)) - half + max_index
            pose[7 + a] = (corner[a] - max_index) * resolution
            if corner[a] < 0 or corner[a] + s > side:
                return 2
        for k in range(10):
            v = pose[k]
            row = w_t[c + k]
            for i in range(width):
                out[i] += v * row[i]
        c += 10
        for i in range(s):
            for j in range(s):
                for m in range(s):
                    v = values[corner[0] + i, corner[1] + j, corner[2] + m]
                    if v != free:
                        if v != v:  # NaN: not computed yet
                            return 1
                        dv = np.float64(v) - np.float64(free)
                        row = w_t[c]
                        for t in range(width):
                            out[t] += dv * row[t]
                    c += 1
    mean = 0.0
    for i in range(width):
        mean += out[i]
    mean /= width
    var = 0.0
    for i in range(width):
        var += (out[i] - mean) ** 2
    inv = 1.0 / math.sqrt(var / width + eps)
    for i in range(width):
        h = (out[i] - mean) * inv * gamma[i] + beta[i]
        out[i] = 0.5 * h * (1.0 + math.erf(h / math.sqrt(2.0)))
    return 0


def _first_layer_rows(qs, offsets, terms, tool, ref, sizes, starts, values, max_index, resolution, free,
                      w_t, free_sum, gamma, beta, eps, out):
    n_bodies = ref.shape[0]
    status = np.zeros(max(qs.shape[0], 1), dtype=np.int64)
    for n in numba.prange(qs.shape[0]):
        pos, rot, pose = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3)), np.empty(10)
        corner = np.empty(3, dtype=np.int64)
        status[n] = _first_layer_row(qs[n], offsets, terms, tool, ref, sizes, starts, values, max_index,
                                     resolution, free, w_t, free_sum, gamma, beta, eps, pos, rot, pose, corner,
                                     out[n])
    return status.max()


_rows_serial = numba.njit(cache=True)(_first_layer_rows)
_rows_parallel = numba.njit(cache=True, parallel=True)(_first_layer_rows)


class SparsePredictor:
    """`predictor(qs)` -> (N, n_bodies) float32 depths, equal to FeatureBuilder + FastNet
    (float32) within rounding. qs: validated (N, dof) float64 states."""

    def __init__(self, net: CollisionDepthNet, features: FeatureBuilder):
        self.net, self.features = net.eval(), features
        robot, layout = features.robot, features.layout
        self.offsets, self.terms, _, self.tool = robot.kinematic_arrays()
        self.ref = np.array([b.reference_offset for b in robot.bodies], dtype=np.float64)
        self.sizes = np.array(layout.patch_sizes, dtype=np.int64)
        self.starts = np.array(layout.offsets, dtype=np.int64)
        with torch.no_grad():
            w = net.project.weight.detach().double().numpy()  # (256, dim)
        voxel = np.ones(layout.dim, dtype=bool)
        for start in layout.offsets:
            voxel[start:start + 10] = False
        self.w_t = np.ascontiguousarray(w.T, dtype=np.float32)
        self.free = np.float32(FREE_DEPTH)
        self.free_sum = w[:, voxel].sum(axis=1) * np.float64(self.free)
        self.gamma = net.norm.weight.detach().double().numpy()
        self.beta = net.norm.bias.detach().double().numpy()
        self.eps = float(net.norm.eps)
        self.head = FastNet(net).head

    def first_layer(self, qs: np.ndarray) -> np.ndarray:
        """(N, projection) float32: GELU(LayerNorm(W x)) for the states' inputs x."""
        qs = np.ascontiguousarray(qs, dtype=np.float64)
        out = np.empty((len(qs), len(self.gamma)), dtype=np.float32)
        kernel = _rows_parallel if len(qs) >= PARALLEL_FROM else _rows_serial
        grid = self.features.grid
        for attempt in range(2):
            status = kernel(qs, self.offsets, self.terms, self.tool, self.ref, self.sizes, self.starts, grid.array,
                            grid.max_index, grid.resolution, self.free, self.w_t, self.free_sum, self.gamma,
                            self.beta, self.eps, out)
            if status == 0:
                return out
            self.features.prepare(qs)  # computes missing voxels; raises for a patch outside the grid
        raise RuntimeError("voxels still missing after FeatureBuilder.prepare")  # a bug, not bad input

    def __call__(self, qs: np.ndarray) -> np.ndarray:
        return self.head(torch.from_numpy(self.first_layer(qs))).numpy()
