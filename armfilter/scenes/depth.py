"""Depth images: the space a pinhole depth camera could not see.

A depth pixel says two things: a surface at its depth, and free space in front of it. Behind the
surface the camera saw nothing: that space is unknown, not free. `DepthView`
(armfilter.scenes.cloud) holds one image with its intrinsics and pose; `depth_clouds` turns views
into the scene parts a certificate needs:

- the measured points (each a ball of `radius`, as any PointCloud), and
- unknown space: every cube of a grid (side `cell`) that lies in some camera's view and that no
  camera saw free, as a ball at the cube's centre that holds the whole cube (radius cell * sqrt(3) / 2),
  so a body kept off the balls is kept off the cubes, certified like any other cloud.

A cube is seen free by a view when all of it lies in front of every depth measured over the
pixels it projects onto (its footprint widened by FOOTPRINT_MARGIN pixels; the minimum over them
read from a sparse table of square windows that tile the footprint exactly). Pixels without a
return (0, NaN) saw nothing: they count as outside the view (as `outside_view` says); pixels
beyond max_depth saw space free up to max_depth. Several views
carve it: a cube any view saw free is free. Space outside every view is the user's call
(`outside_view`): "free" (the default: a camera at the cell's side sees only part of the arm's
reach) or "unknown". Pixels a self filter removed (the arm itself) are see-through: their shadow
is not an obstacle (armfilter.exact.cloud.remove_robot_from_view).
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from armfilter.scenes.cloud import MAX_CLOUD_DISTANCE, NO_RETURN_FREE, POINT_RADIUS, CloudError, DepthView, PointCloud
from armfilter.util.numbers import is_real

UNKNOWN_CELL = 0.02
"""Metres: the side of unknown space's cubes. Each becomes a ball of radius cell * sqrt(3) / 2
(17 mm) holding the cube, so the unknown region grows by at most 7 mm beyond the cubes; a 1 cm
cell grows it less and costs 8x the cubes (the checker's set-up is ~2 us a point)."""

FOOTPRINT_MARGIN = 1
"""Pixels added on each side of a cube's footprint before it is compared with the depths there: a
depth is one sample of its pixel, and the surface between two pixel centres may lie nearer."""

OUTSIDE_VIEW = ("free", "unknown")
"""What space outside every camera's view is (depth_clouds' outside_view)."""


def _window_mins(image: np.ndarray) -> list[np.ndarray]:
    """Level k (k = 0, 1, ...): at each pixel (v, u), the minimum over the 2^k x 2^k window whose
    first pixel it is (+inf past the image's edges): a sparse table of square windows."""
    levels = [image]
    h, w = image.shape
    while 2 ** len(levels) <= min(h, w):
        a, step = levels[-1], 2 ** (len(levels) - 1)
        padded = np.full((h + step, w + step), np.inf)
        padded[:h, :w] = a
        levels.append(np.minimum(np.minimum(padded[:h, :w], padded[step:, :w]),
                                 np.minimum(padded[:h, step:], padded[step:, step:])))
    return levels


def _footprint_min(levels: list[np.ndarray], u0, u1, v0, v1) -> np.ndarray:
    """The exact minimum over pixels [u0, u1] x [v0, v1] (inclusive, inside the image): the rectangle
    tiled by windows of the largest power of two no wider than its shorter side (overlapping at
    the far edges, never past them)."""
    w, h = u1 - u0 + 1, v1 - v0 + 1
    k = np.minimum(np.floor(np.log2(np.minimum(w, h))).astype(np.int64), len(levels) - 1)
    out = np.full(len(u0), np.inf)
    for level in np.unique(k):
        at = np.flatnonzero(k == level)
        grid, step = levels[level], 2 ** int(level)
        a0, a1, b0, b1 = u0[at], u1[at], v0[at], v1[at]
        nx, ny = -(-(a1 - a0 + 1) // step), -(-(b1 - b0 + 1) // step)
        best = np.full(len(at), np.inf)
        for i in range(int(nx.max())):
            u = np.minimum(a0 + i * step, a1 - step + 1)
            for j in range(int(ny.max())):
                v = np.minimum(b0 + j * step, b1 - step + 1)
                best = np.minimum(best, grid[v, u])
        out[at] = best
    return out


_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


def _classify(view: DepthView, windows: list[np.ndarray], centres: np.ndarray, half: float,
              clip: bool) -> tuple[np.ndarray, np.ndarray]:
    """(in_view, free) per cube: whether any of it lies in the view (in front of the camera, within
    range, projecting into the image), and whether the view saw all of it free (with clip, only
    the part inside the image is asked about: the rest is outside the view). windows: the view's
    free depths as _window_mins (made once per view, not per call)."""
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
        seen = _footprint_min(windows, np.clip(u0[at], 0, w - 1), np.clip(u1[at], 0, w - 1),
                              np.clip(v0[at], 0, h - 1), np.clip(v1[at], 0, h - 1))
        free[at] = np.minimum(zmax[at], view.max_depth) < seen
    return in_view, free


UNKNOWN_LEVELS = 4
"""Coarser levels of unknown space: blocks of 2, 4, 8 and 16 cubes a side, each one ball, where the
block and a ring around it are all unknown. A ball bulges past its block by (sqrt(3) - 1) / 2 of
the block's side, so the ring (that many cubes, rounded up) keeps every bulge inside unknown
cubes: the union of the balls holds every unknown cube and lies inside the union of the
one-cube balls (never less safe, never larger). The demo shelf's table seen from the front left
1.1 M unknown cubes under it; the levels hold them in ~1/20 of the balls."""


BALL_SLACK = 1e-7
"""Metres added to each ball's radius so that a block's corners, at the radius exactly, lie inside
it after rounding."""


def _box_sums(grid: np.ndarray) -> np.ndarray:
    """The summed volume table of a boolean grid (one larger on each axis, zeros first)."""
    table = np.zeros(tuple(d + 1 for d in grid.shape), dtype=np.int32)
    table[1:, 1:, 1:] = grid.astype(np.int32).cumsum(0).cumsum(1).cumsum(2)
    return table


def _all_in_boxes(table: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether every cell of each box [lo, hi) (K, 3) of the grid behind `table` is true."""
    def at(x, y, z):
        return table[x, y, z].astype(np.int64)
    (x0, y0, z0), (x1, y1, z1) = lo.T, hi.T
    total = (at(x1, y1, z1) - at(x0, y1, z1) - at(x1, y0, z1) - at(x1, y1, z0) + at(x0, y0, z1) + at(x0, y1, z0)
             + at(x1, y0, z0) - at(x0, y0, z0))
    return total == np.prod(hi - lo, axis=1)


def _levels(unknown: np.ndarray, origin: np.ndarray, cell: float, name: str, note: str) -> list[PointCloud]:
    """Unknown cubes (a boolean grid whose cell (0, 0, 0) has its lower corner at `origin`) as clouds
    of balls, coarsest first (UNKNOWN_LEVELS), each ball holding its block."""
    table, covered, out = _box_sums(unknown), np.zeros_like(unknown), []
    shape = np.array(unknown.shape)
    for level in range(UNKNOWN_LEVELS, -1, -1):
        m = 2 ** level
        ring = math.ceil((math.sqrt(3) - 1) / 2 * m) if level else 0
        starts = np.stack(np.meshgrid(*(np.arange(0, d - m + 1, m) for d in shape), indexing="ij"), -1).reshape(-1, 3)
        if not len(starts):
            continue
        lo, hi = starts - ring, starts + m + ring
        inside = (lo >= 0).all(axis=1) & (hi <= shape).all(axis=1)
        starts, lo, hi = starts[inside], lo[inside], hi[inside]
        ok = _all_in_boxes(table, lo, hi) if level else unknown[tuple(starts.T)]
        ok &= ~covered[tuple(starts.T)]  # a block inside a coarser one chosen already
        chosen = starts[ok]
        if not len(chosen):
            continue
        for offset in np.stack(np.meshgrid(*([np.arange(m)] * 3), indexing="ij"), -1).reshape(-1, 3):
            covered[tuple((chosen + offset).T)] = True
        side = m * cell
        centres = origin + (chosen + m / 2) * cell
        out.append(PointCloud(centres, side * math.sqrt(3) / 2 + BALL_SLACK, f"{name}" + (f" ({m}x{m}x{m})" if level else ""),
                              (note + f"; {len(chosen):,} blocks of {side * 100:g} cm, each a ball of "
                                      f"{side * math.sqrt(3) / 2 * 1000:.1f} mm",), kind="unknown"))
    assert covered[unknown].all(), "every unknown cube is in a block"
    return out


def unknown_space(views, centre, reach: float, cell: float = UNKNOWN_CELL, outside_view: str = "free",
                  name: str = "unknown space") -> tuple[PointCloud, ...]:
    """The cubes (side `cell`) within `reach` metres of `centre` that no view saw free, as clouds of
    balls holding them (blocks of them, _levels: one cloud a level, coarsest first), or () where
    every cube was seen free. With outside_view "free" only cubes inside some view count;
    "unknown": every cube no view saw free."""
    views = list(views) if not isinstance(views, DepthView) else [views]
    if not views or not all(isinstance(v, DepthView) for v in views):
        raise CloudError(f"unknown_space: views must be DepthView objects, got {views!r:.80}")
    if outside_view not in OUTSIDE_VIEW:
        raise CloudError(f"unknown_space: outside_view must be one of {OUTSIDE_VIEW}, got {outside_view!r}")
    if not is_real(cell) or not (0.002 <= cell <= 0.2):
        raise CloudError(f"unknown_space: cell must be a length in [0.002, 0.2] m, got {cell!r}")
    if not is_real(reach) or not (0 < reach <= MAX_CLOUD_DISTANCE):
        raise CloudError(f"unknown_space: reach must be a length in (0, {MAX_CLOUD_DISTANCE:g}] m, got {reach!r}")
    centre = np.asarray(centre, dtype=np.float64)
    cell, half = float(cell), float(cell) / 2
    n = math.ceil(reach / cell)
    if (2 * n) ** 3 > 40_000_000:
        raise CloudError(f"unknown_space: {(2 * n) ** 3:,} cubes of {cell:g} m over a reach of {reach:g} m; use a "
                         f"larger cell")
    axis = (np.arange(-n, n) + 0.5) * cell
    ball = cell * math.sqrt(3) / 2
    unknown = np.zeros((2 * n,) * 3, dtype=bool)
    clip = outside_view == "free"
    windows = [_window_mins(view.free_depths(np.inf if clip else 0.0)) for view in views]
    yy, zz = np.meshgrid(axis, axis, indexing="ij")
    within = (yy ** 2 + zz ** 2).ravel()
    for ix, x in enumerate(axis):  # a slab at a time: memory stays (2n)^2 cubes
        near = np.flatnonzero(x * x + within <= (reach + ball) ** 2)
        if not len(near):
            continue
        slab = np.stack([np.full(len(near), x), yy.ravel()[near], zz.ravel()[near]], axis=1) + centre
        seen_free, in_some = np.zeros(len(slab), dtype=bool), np.zeros(len(slab), dtype=bool)
        for view, table in zip(views, windows):
            in_view, free = _classify(view, table, slab, half, clip)
            in_some |= in_view
            seen_free |= free & in_view if clip else free
        unknown[ix][np.unravel_index(near, yy.shape)] = ~seen_free & (in_some if clip else True)
    count = int(unknown.sum())
    if not count:
        return ()
    note = (f"unknown space of {len(views)} view(s): {count:,} cubes of {cell * 100:g} cm no view saw free "
            f"within {reach:.2f} m (a cube's ball: {ball * 1000:.1f} mm); outside every view: {outside_view}")
    return tuple(_levels(unknown, centre - n * cell, cell, name, note))


def _no_return(view: DepthView) -> np.ndarray:
    """(H, W) bool: the pixels that saw nothing (0 or not a number), not seen through."""
    with np.errstate(invalid="ignore"):
        none = ~np.isfinite(view.depth) | (view.depth <= 0)
    return none if view.see_through is None else none & ~view.see_through


def depth_clouds(views, radius: float = POINT_RADIUS, unknown: str = "obstacle", cell: float = UNKNOWN_CELL,
                 outside_view: str = "free", centre=(0.0, 0.0, 0.0), reach: float = 1.5) -> tuple[PointCloud, ...]:
    """The scene parts of depth views: one cloud of measured points per view and, with unknown
    "obstacle" (the default), the unknown space within `reach` of `centre` (unknown_space); with
    unknown "free", none, and each cloud's notes say its shadow was taken as free."""
    views = [views] if isinstance(views, DepthView) else list(views)
    if unknown not in ("obstacle", "free"):
        raise CloudError(f"depth_clouds: unknown must be 'obstacle' or 'free', got {unknown!r}")
    clouds = [v.cloud(radius) for v in views]
    if unknown == "obstacle" and outside_view == "free":  # say so where a pixel saw nothing and counts as free
        clouds = [replace(c, notes=c.notes + (NO_RETURN_FREE,)) if _no_return(v).any() else c
                  for c, v in zip(clouds, views)]
    if unknown == "free":
        return tuple(replace(c, notes=c.notes + ("the space behind these points was taken as free (unknown='free')",))
                     for c in clouds)
    return tuple(clouds) + unknown_space(views, centre, reach, cell, outside_view)
