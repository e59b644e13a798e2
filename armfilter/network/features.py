"""The network input: per body its reference pose, its patch origin and a local voxel patch.

For a state and body i with patch size S_i: [x, y, z, qx, qy, qz, qw] of the body's reference
point (qw >= 0), [x_g, y_g, z_g] the centre of the patch's first voxel, then the S_i^3 voxel
values of the cube centred on the voxel that holds the reference point, flattened x-major
(x outermost, z innermost); bodies concatenated in the robot's body order. For the Panda and
the xArm7 that is 8 x (7 + 3) + 27 + 3 x 125 + 4 x 343 = 1854 values.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numba
import numpy as np
import torch

from armfilter.errors import ArmfilterError
from armfilter.exact.depth import DEFAULT_CLEARANCE
from armfilter.network.voxels import VoxelGrid, probe_radius_for
from armfilter.robots.model import Robot
from armfilter.scenes.scene import Scene

LAYOUT_VERSION = 1
PATCH_SIZES = (3, 5, 7)
POSE_DIM, ORIGIN_DIM = 7, 3  # _assemble writes these two blocks


class LayoutMismatchError(ArmfilterError):
    """Features, data or a model made for another robot or input layout."""


def require_robot(robot: Robot, made_for: dict | Robot, what: str) -> None:
    """Raise LayoutMismatchError unless `what` (a model, dataset, grid, prefilter) was made for
    `robot`: `made_for` is a Robot or its stored `record` (name, fingerprint, parts). The one
    check every consumer of robot-bound data uses; the error names the parts that differ."""
    record = made_for.record if isinstance(made_for, Robot) else made_for
    differences = robot.differences(record)
    if differences:
        def joints(parts) -> str:
            n = sum(1 for p in parts if p.startswith("limits of "))
            return f" ({n} joints)" if n else ""

        shown = "; ".join(differences[:MISMATCHES_SHOWN])
        more = f"; and {len(differences) - MISMATCHES_SHOWN} more" if len(differences) > MISMATCHES_SHOWN else ""
        raise LayoutMismatchError(f"{what} was made for robot {record.get('name')!r}{joints(record.get('parts') or {})}"
                                  f", not this {robot.name!r}{joints(robot.identity)}: {shown}{more}")


MISMATCHES_SHOWN = 6
"""Differences a robot mismatch names (another arm differs in every part: the first few say so)."""


def default_patch_sizes(robot: Robot) -> tuple[int, ...]:
    """Patch sizes from the bodies' physical size: the diagonal of each body's bounding box.

    The smallest eighth of the bodies get 3, the next three eighths 5, the largest half 7
    (for 8 bodies: one 3, three 5, four 7, the paper's split).
    """
    diag = np.array([np.linalg.norm(b.extent) for b in robot.bodies])
    n = len(diag)
    rank = np.empty(n, dtype=int)
    rank[np.argsort(diag, kind="stable")] = np.arange(n)
    n3, n5 = max(1, round(n / 8)), round(3 * n / 8)
    return tuple(3 if r < n3 else 5 if r < n3 + n5 else 7 for r in rank)


@dataclass(frozen=True)
class FeatureLayout:
    """What an input vector means; stored with datasets and models, compared on load.

    `clearance`: the voxel values' floor (VoxelGrid); layouts stored before it existed have the
    default, which is what they were made with."""

    robot: str
    robot_fingerprint: str
    bodies: tuple[str, ...]
    patch_sizes: tuple[int, ...]
    resolution: float
    probe: str
    probe_radius: float
    max_index: int
    clearance: float = DEFAULT_CLEARANCE
    version: int = LAYOUT_VERSION

    @classmethod
    def for_robot(cls, robot: Robot, resolution: float = 0.04, probe_radius: float | None = None,
                  max_index: int = 75, patch_sizes: tuple[int, ...] | None = None,
                  clearance: float = DEFAULT_CLEARANCE) -> FeatureLayout:
        """The layout for `robot` and a VoxelGrid made with the same parameters (its defaults)."""
        sizes = tuple(patch_sizes) if patch_sizes is not None else default_patch_sizes(robot)
        if len(sizes) != len(robot.bodies) or any(s not in PATCH_SIZES for s in sizes):
            raise ArmfilterError(f"patch_sizes must give one of {PATCH_SIZES} for each of {len(robot.bodies)} bodies, "
                             f"got {sizes}")
        return cls(robot.name, robot.fingerprint, robot.body_names, sizes, float(resolution), "sphere",
                   probe_radius_for(resolution, probe_radius), int(max_index), float(clearance))

    @classmethod
    def for_grid(cls, robot: Robot, grid: VoxelGrid, patch_sizes: tuple[int, ...] | None = None) -> FeatureLayout:
        return cls.for_robot(robot, grid.resolution, grid.probe_radius, grid.max_index, patch_sizes, grid.clearance)

    def grid(self, robot: Robot, scene: Scene = Scene(())) -> VoxelGrid:
        """A VoxelGrid for `robot` with this layout's parameters (`robot` must be the layout's)."""
        require_robot(robot, {"name": self.robot, "fingerprint": self.robot_fingerprint}, "the feature layout")
        return VoxelGrid(robot, scene, resolution=self.resolution, probe_radius=self.probe_radius,
                         max_index=self.max_index, clearance=self.clearance)

    @property
    def body_dims(self) -> tuple[int, ...]:
        return tuple(POSE_DIM + ORIGIN_DIM + s**3 for s in self.patch_sizes)

    @property
    def offsets(self) -> tuple[int, ...]:
        """Where each body's block starts in the input vector."""
        return tuple(int(v) for v in np.concatenate([[0], np.cumsum(self.body_dims)[:-1]]))

    @property
    def dim(self) -> int:
        return sum(self.body_dims)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> FeatureLayout:
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})
        except TypeError as e:
            raise LayoutMismatchError(f"not a feature layout: {e}") from None

    def require(self, other: FeatureLayout, what: str = "data") -> None:
        """Raise LayoutMismatchError naming every field in which `other` differs."""
        diffs = [f"{k}: {getattr(other, k)!r} != expected {getattr(self, k)!r}"
                 for k in asdict(self) if getattr(self, k) != getattr(other, k)]
        if diffs:
            raise LayoutMismatchError(f"{what} was made for another input layout: " + "; ".join(diffs))


class FeatureBuilder:
    """`builder(q)` -> (N, layout.dim) float32 inputs: batched FK, index arithmetic, patch gathers."""

    def __init__(self, robot: Robot, grid: VoxelGrid, patch_sizes: tuple[int, ...] | None = None):
        require_robot(robot, grid.robot, "the voxel grid")
        self.robot, self.grid = robot, grid
        self.layout = FeatureLayout.for_grid(robot, grid, patch_sizes)
        self._sizes, self._offsets = np.array(self.layout.patch_sizes), np.array(self.layout.offsets)

    def prepare(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Validate q, run FK and make sure every voxel of every patch is computed.

        Returns the poses (N, n_bodies, 7) and patch corners (N, n_bodies, 3) as indices into
        `grid.array`.
        """
        qs = self.robot.validate(q)
        poses = self.robot.fk(qs)  # (N, B, 7) float64
        corners = np.empty((len(qs), len(self.layout.patch_sizes), 3), dtype=np.int64)
        for b, size in enumerate(self.layout.patch_sizes):
            corner = self.grid.index_of(poses[:, b, :3]) - (size - 1) // 2
            corners[:, b] = self.grid.prepare_blocks(corner, size)
        return poses, corners

    def __call__(self, q, out: np.ndarray | None = None):
        """numpy q (N, dof) -> numpy; torch q -> torch on q's device. q is validated.

        out: an (N, dim) float32 C-contiguous array to fill (saves allocating ~7 KB a state).
        """
        poses, corners = self.prepare(q)
        layout, grid, n = self.layout, self.grid, len(poses)
        if out is None:
            out = np.empty((n, layout.dim), dtype=np.float32)
        elif out.shape != (n, layout.dim) or out.dtype != np.float32 or not out.flags.c_contiguous:
            raise ArmfilterError(f"out must be a C-contiguous float32 array of shape {(n, layout.dim)}")
        _assemble(poses, corners, grid.array, self._sizes, self._offsets, grid.max_index, grid.resolution, out)
        return torch.from_numpy(out).to(q.device) if torch.is_tensor(q) else out


def _assemble_rows(poses, corners, values, sizes, offsets, max_index, resolution, out):
    """Write each state's row: per body its pose, its patch origin and its patch (x-major)."""
    for k in numba.prange(poses.shape[0]):
        for b in range(sizes.shape[0]):
            s, c = sizes[b], offsets[b]
            for i in range(7):
                out[k, c + i] = poses[k, b, i]
            x0, y0, z0 = corners[k, b, 0], corners[k, b, 1], corners[k, b, 2]
            out[k, c + 7] = (x0 - max_index) * resolution
            out[k, c + 8] = (y0 - max_index) * resolution
            out[k, c + 9] = (z0 - max_index) * resolution
            c += 10
            for i in range(s):
                for j in range(s):
                    for m in range(s):
                        out[k, c] = values[x0 + i, y0 + j, z0 + m]
                        c += 1


_assemble_serial = numba.njit(cache=True)(_assemble_rows)
_assemble_parallel = numba.njit(parallel=True, cache=True)(_assemble_rows)
PARALLEL_FROM = 512
"""Batches of at least this many states are assembled on all cores; smaller ones on one
(waking the thread pool costs more than it saves there)."""


def _assemble(poses, corners, values, sizes, offsets, max_index, resolution, out):
    kernel = _assemble_parallel if len(poses) >= PARALLEL_FROM else _assemble_serial
    kernel(poses, corners, values, sizes, offsets, max_index, resolution, out)
