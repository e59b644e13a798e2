"""Depth images: what a pinhole depth camera measured, and the space it could not see.

A depth pixel says two things: a surface at its depth, and free space in front of it. Behind the
surface the camera saw nothing: that space is unknown, not free. `DepthView` holds one image with
its intrinsics and pose; `depth_clouds` turns views into the scene parts a certificate needs:

- the measured points (each a ball of `radius`, as any PointCloud), and
- unknown space: every cube of a grid (side `cell`) that lies in some camera's view and that no
  camera saw free, as a ball at the cube's centre that holds the whole cube (radius cell * sqrt(3) / 2),
  so a body kept off the balls is kept off the cubes, certified like any other cloud.

A cube is seen free by a view when all of it lies in front of every depth measured over the
pixels it projects onto (its footprint widened by FOOTPRINT_MARGIN pixels; the minimum over them
read from a min-pyramid, over a superset of the footprint: never less safe). Pixels without a
return (0, NaN) saw nothing: they count as outside the view (as `outside_view` says); pixels
beyond max_depth saw space free up to max_depth. Several views
carve it: a cube any view saw free is free. Space outside every view is the user's call
(`outside_view`): "free" (the default: a camera at the cell's side sees only part of the arm's
reach) or "unknown". Pixels a self filter removed (the arm itself) are see-through: their shadow
is not an obstacle (armfilter.exact.cloud.remove_robot_from_view).
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field, replace

import numpy as np

from armfilter.scenes.cloud import MAX_CLOUD_DISTANCE, POINT_RADIUS, CloudError, PointCloud, read_depth_image

UNKNOWN_CELL = 0.02
"""Metres: the side of unknown space's cubes. Each becomes a ball of radius cell * sqrt(3) / 2
(17 mm) holding the cube, so the unknown region grows by at most 7 mm beyond the cubes; a 1 cm
cell grows it less and costs 8x the cubes (the checker's set-up is ~2 us a point)."""

FOOTPRINT_MARGIN = 1
"""Pixels added on each side of a cube's footprint before it is compared with the depths there: a
depth is one sample of its pixel, and the surface between two pixel centres may lie nearer."""

OUTSIDE_VIEW = ("free", "unknown")
"""What space outside every camera's view is (depth_clouds' outside_view)."""


def _positive(label: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not (
            math.isfinite(v) and v > 0):
        raise CloudError(f"depth image: {label} must be a positive number, got {float(v) if _real(v) else v!r}")
    return float(v)


def _real(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


@dataclass(frozen=True, eq=False)
class DepthView:
    """One depth image in metres along the optical axis (H, W; 0 or NaN: no return), pinhole
    intrinsics in pixels, the camera's pose (OpenCV frame: x right, y down, z forward) in the
    robot's base frame, the range beyond which nothing is measured, and the pixels to see through."""

    depth: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    pose: np.ndarray
    max_depth: float = 10.0
    name: str = "depth"
    see_through: np.ndarray | None = None
    """(H, W) bool: pixels whose surface and shadow are not obstacles (what a self filter removed)."""
    notes: tuple[str, ...] = field(default=())

    @classmethod
    def from_image(cls, depth, fx: float, fy: float, cx: float, cy: float, camera_pose=None,
                   depth_scale: float = 1.0, max_depth: float = 10.0, name: str = "depth") -> DepthView:
        """A view from an image in units of depth_scale metres (a 16-bit PNG in millimetres: 0.001)
        or a `.npy` / 16-bit `.png` file; every input checked, nothing read in part: a negative
        depth is refused (no camera measures one; a signed image is a wrong format or scale)."""
        from armfilter.scenes.cloud import real_array

        if isinstance(depth, (str, os.PathLike)):
            depth = read_depth_image(depth)
        d = real_array(depth, "depth image", "depths")
        if d.ndim != 2 or d.shape[0] < 1 or d.shape[1] < 1:
            raise CloudError(f"depth image: must be a 2-D array of numbers (H, W), got shape {d.shape}")
        fx, fy, scale, max_depth = (_positive(k, v) for k, v in (("fx", fx), ("fy", fy), ("depth_scale", depth_scale),
                                                                  ("max_depth", max_depth)))
        for label, v in (("cx", cx), ("cy", cy)):
            if not _real(v) or not math.isfinite(v):
                raise CloudError(f"depth image: {label} must be a finite number, got {float(v) if _real(v) else v!r}")
        try:
            pose = np.eye(4) if camera_pose is None else real_array(camera_pose, "depth image", "camera_pose")
        except CloudError:
            raise CloudError(f"depth image: camera_pose must be a 4x4 matrix of numbers, got "
                             f"{type(camera_pose).__name__}") from None
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise CloudError(f"depth image: camera_pose must be a finite 4x4 matrix, got shape {pose.shape}")
        r = pose[:3, :3]
        rigid = np.allclose(r @ r.T, np.eye(3), atol=1e-6) and np.linalg.det(r) > 0
        if not rigid or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise CloudError("depth image: camera_pose must be a rigid transform (a rotation and a translation)")
        if np.abs(pose[:3, 3]).max() > MAX_CLOUD_DISTANCE:
            raise CloudError(f"depth image: the camera lies farther than {MAX_CLOUD_DISTANCE:g} m from the base")
        negative = d < 0
        if negative.any():
            v, u = np.argwhere(negative)[0]
            raise CloudError(f"depth image: {int(negative.sum()):,} of {d.size:,} pixels have a negative depth (the "
                             f"first at row {v}, column {u}: {d[v, u]:g}); a depth camera measures none: is the "
                             f"image signed, or in another format?")
        z = d * scale
        return cls(z, fx, fy, float(cx), float(cy), pose, max_depth, name)

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    def measured(self) -> np.ndarray:
        """(H, W) bool: the pixels with a surface in (0, max_depth], not seen through."""
        z = self.depth
        with np.errstate(invalid="ignore"):
            seen = np.isfinite(z) & (z > 0) & (z <= self.max_depth)
        return seen if self.see_through is None else seen & ~self.see_through

    def pixel_points(self, mask: np.ndarray | None = None) -> np.ndarray:
        """(N, 3) base-frame points of the pixels in `mask` (default: the measured ones), row by row."""
        v, u = np.nonzero(self.measured() if mask is None else mask)
        zs = self.depth[v, u]
        camera = np.stack([(u - self.cx) * zs / self.fx, (v - self.cy) * zs / self.fy, zs], axis=1)
        return camera @ self.pose[:3, :3].T + self.pose[:3, 3]

    def cloud(self, radius: float = POINT_RADIUS) -> PointCloud:
        """The measured points, each a ball of `radius`; the notes say how many pixels saw nothing."""
        seen = self.measured()
        if not seen.any():
            raise CloudError(f"depth image {self.name!r}: no pixel of {self.shape[0]}x{self.shape[1]} has a depth "
                             f"in (0, {self.max_depth:g}] m")
        with np.errstate(invalid="ignore"):
            beyond = int((np.isfinite(self.depth) & (self.depth > self.max_depth)).sum())
        through = 0 if self.see_through is None else int(self.see_through.sum())
        none = int((~seen).sum()) - beyond - through
        note = (f"from a {self.shape[1]}x{self.shape[0]} depth image: {int(seen.sum()):,} pixels measured, {none:,} "
                f"without a return, {beyond:,} beyond {self.max_depth:g} m" + (f", {through:,} seen through" if through
                                                                               else ""))
        return PointCloud(self.pixel_points(seen), radius, self.name, self.notes + (note,))

    def with_see_through(self, mask: np.ndarray, note: str) -> DepthView:
        """This view with the pixels in `mask` (H, W) seen through as well (their shadow freed)."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.shape:
            raise CloudError(f"with_see_through: expected a {self.shape} mask, got {mask.shape}")
        through = mask if self.see_through is None else mask | self.see_through
        return replace(self, see_through=through, notes=self.notes + (note,))

    def free_depths(self, no_return: float = 0.0) -> np.ndarray:
        """(H, W): how far along the optical axis each pixel saw free space: its depth; +inf where
        seen through or beyond max_depth (nothing within range); `no_return` where there was no
        return (0: nothing seen free; +inf: no constraint, the pixel outside the view)."""
        z = np.where(np.isfinite(self.depth), self.depth, 0.0)
        free = np.where(z > self.max_depth, np.inf, np.where(z > 0, z, no_return))
        if self.see_through is not None:
            free[self.see_through] = np.inf
        return free


def _min_pyramid(image: np.ndarray) -> list[np.ndarray]:
    """Level k: the minimum over each aligned 2^k x 2^k block (padded with +inf)."""
    levels = [image]
    while max(levels[-1].shape) > 1:
        a = levels[-1]
        h, w = a.shape
        padded = np.full((h + h % 2, w + w % 2), np.inf)
        padded[:h, :w] = a
        levels.append(padded.reshape(padded.shape[0] // 2, 2, padded.shape[1] // 2, 2).min(axis=(1, 3)))
    return levels


def _footprint_min(levels: list[np.ndarray], u0, u1, v0, v1) -> np.ndarray:
    """The minimum over pixels [u0, u1] x [v0, v1] (inclusive, inside the image), or over a superset
    of them: at the level whose blocks are at least as wide as the footprint, at most 2 x 2 blocks."""
    span = np.maximum(u1 - u0, v1 - v0) + 1
    k = np.minimum(np.ceil(np.log2(span)).astype(np.int64), len(levels) - 1)
    out = np.full(len(u0), np.inf)
    for level in np.unique(k):
        at = np.flatnonzero(k == level)
        grid = levels[level]
        bu0, bu1, bv0, bv1 = (x[at] >> level for x in (u0, u1, v0, v1))
        bu1, bv1 = np.minimum(bu1, grid.shape[1] - 1), np.minimum(bv1, grid.shape[0] - 1)
        out[at] = np.minimum(np.minimum(grid[bv0, bu0], grid[bv0, bu1]), np.minimum(grid[bv1, bu0], grid[bv1, bu1]))
    return out


_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


def _classify(view: DepthView, centres: np.ndarray, half: float, clip: bool) -> tuple[np.ndarray, np.ndarray]:
    """(in_view, free) per cube: whether any of it lies in the view (in front of the camera, within
    range, projecting into the image), and whether the view saw all of it free (with clip, only
    the part inside the image is asked about: the rest is outside the view)."""
    r, t = view.pose[:3, :3], view.pose[:3, 3]
    local = (centres - t) @ r  # camera frame
    corners = local[:, None, :] + (half * _CORNERS) @ r  # (N, 8, 3): a base-frame cube's corners
    z = corners[:, :, 2]
    zmin, zmax = z.min(axis=1), z.max(axis=1)
    h, w = view.shape
    ahead = zmin > 1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(ahead[:, None], view.fx * corners[:, :, 0] / z + view.cx, 0.0)
        v = np.where(ahead[:, None], view.fy * corners[:, :, 1] / z + view.cy, 0.0)
    # pixels touched: pixel i covers [i - 0.5, i + 0.5]; widened by FOOTPRINT_MARGIN
    u0 = np.floor(u.min(axis=1) + 0.5).astype(np.int64) - FOOTPRINT_MARGIN
    u1 = np.floor(u.max(axis=1) + 0.5).astype(np.int64) + FOOTPRINT_MARGIN
    v0 = np.floor(v.min(axis=1) + 0.5).astype(np.int64) - FOOTPRINT_MARGIN
    v1 = np.floor(v.max(axis=1) + 0.5).astype(np.int64) + FOOTPRINT_MARGIN
    overlaps = (u1 >= 0) & (u0 <= w - 1) & (v1 >= 0) & (v0 <= h - 1)
    # a cube straddling the camera's plane is in view where any part is ahead of it
    in_view = (zmax > 0) & (zmin < view.max_depth) & (overlaps | ~ahead)
    inside = (u0 >= 0) & (u1 <= w - 1) & (v0 >= 0) & (v1 <= h - 1)
    ask = ahead & overlaps & (inside | clip)
    free = np.zeros(len(centres), dtype=bool)
    at = np.flatnonzero(ask)
    if len(at):
        levels = _min_pyramid(view.free_depths(np.inf if clip else 0.0))
        seen = _footprint_min(levels, np.clip(u0[at], 0, w - 1), np.clip(u1[at], 0, w - 1),
                              np.clip(v0[at], 0, h - 1), np.clip(v1[at], 0, h - 1))
        free[at] = np.minimum(zmax[at], view.max_depth) < seen
    return in_view, free


def unknown_space(views, centre, reach: float, cell: float = UNKNOWN_CELL, outside_view: str = "free",
                  name: str = "unknown space") -> PointCloud | None:
    """The cubes (side `cell`) within `reach` metres of `centre` that no view saw free, as balls
    holding them (radius cell * sqrt(3) / 2), or None where every cube was seen free. With
    outside_view "free" only cubes inside some view count; "unknown": every cube no view saw free."""
    views = list(views) if not isinstance(views, DepthView) else [views]
    if not views or not all(isinstance(v, DepthView) for v in views):
        raise CloudError(f"unknown_space: views must be DepthView objects, got {views!r:.80}")
    if outside_view not in OUTSIDE_VIEW:
        raise CloudError(f"unknown_space: outside_view must be one of {OUTSIDE_VIEW}, got {outside_view!r}")
    if not _real(cell) or not (0.002 <= cell <= 0.2):
        raise CloudError(f"unknown_space: cell must be a length in [0.002, 0.2] m, got {cell!r}")
    if not _real(reach) or not (0 < reach <= MAX_CLOUD_DISTANCE):
        raise CloudError(f"unknown_space: reach must be a length in (0, {MAX_CLOUD_DISTANCE:g}] m, got {reach!r}")
    centre = np.asarray(centre, dtype=np.float64)
    cell, half = float(cell), float(cell) / 2
    n = int(math.ceil(reach / cell))
    if (2 * n) ** 3 > 40_000_000:
        raise CloudError(f"unknown_space: {(2 * n) ** 3:,} cubes of {cell:g} m over a reach of {reach:g} m; use a "
                         f"larger cell")
    axis = (np.arange(-n, n) + 0.5) * cell
    ball = cell * math.sqrt(3) / 2
    keep = []
    yy, zz = np.meshgrid(axis, axis, indexing="ij")
    for x in axis:  # a slab at a time: memory stays (2n)^2 cubes
        slab = np.stack([np.full(yy.size, x), yy.ravel(), zz.ravel()], axis=1)
        slab = slab[np.linalg.norm(slab, axis=1) <= reach + ball] + centre
        if not len(slab):
            continue
        seen_free, in_some = np.zeros(len(slab), dtype=bool), np.zeros(len(slab), dtype=bool)
        for view in views:
            in_view, free = _classify(view, slab, half, clip=outside_view == "free")
            in_some |= in_view
            seen_free |= free & in_view if outside_view == "free" else free
        unknown = ~seen_free & (in_some if outside_view == "free" else True)
        keep.append(slab[unknown])
    points = np.concatenate(keep) if keep else np.zeros((0, 3))
    if not len(points):
        return None
    note = (f"unknown space of {len(views)} view(s): {len(points):,} cubes of {cell * 100:g} cm no view saw free "
            f"within {reach:.2f} m, each a ball of {ball * 1000:.1f} mm; outside every view: {outside_view}")
    return PointCloud(points, ball, name, (note,), kind="unknown")


def depth_clouds(views, radius: float = POINT_RADIUS, unknown: str = "obstacle", cell: float = UNKNOWN_CELL,
                 outside_view: str = "free", centre=(0.0, 0.0, 0.0), reach: float = 1.5) -> tuple[PointCloud, ...]:
    """The scene parts of depth views: one cloud of measured points per view and, with unknown
    "obstacle" (the default), the unknown space within `reach` of `centre` (unknown_space); with
    unknown "free", none, and each cloud's notes say its shadow was taken as free."""
    views = [views] if isinstance(views, DepthView) else list(views)
    if unknown not in ("obstacle", "free"):
        raise CloudError(f"depth_clouds: unknown must be 'obstacle' or 'free', got {unknown!r}")
    clouds = [v.cloud(radius) for v in views]
    if unknown == "free":
        return tuple(replace(c, notes=c.notes + ("the space behind these points was taken as free (unknown='free')",))
                     for c in clouds)
    space = unknown_space(views, centre, reach, cell, outside_view)
    return tuple(clouds) + ((space,) if space is not None else ())
