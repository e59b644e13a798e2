"""Point clouds in the exact checker: a structure built once per cloud, shaped for the two
queries the bounds ask of it.

A cloud's point is a ball of the cloud's radius; a body collides with the cloud when one of its
collision hulls meets a ball. The checker sees the cloud as one pair per body (kind CLOUD in
armfilter.exact.broadphase), answered at two levels:

- **A distance field** (the sphere level, one look-up): on a grid of FIELD_CELL cells around the
  cloud, a lower bound on the distance from anywhere in a cell to any ball. The cells that any
  cluster's box (below) reaches are marked; the exact Euclidean distance transform of the marks
  (Felzenszwalb and Huttenlocher, "Distance transforms of sampled functions", 2012, one pass per
  axis) gives each cell the distance D between its centre and the nearest marked cell's centre,
  and D - sqrt(3) FIELD_CELL is a lower bound from any point of the one to any point of the other.
  Outside the grid the bound is the distance to the cloud's box. A body whose bounding sphere the
  field keeps clear of the cloud costs one look-up, however many points there are.
- **Clusters** (the hull level): the points are grouped into small patches, each the convex hull
  of its points with the radius as its margin (a hull shape of armfilter.exact.hulls, whose GJK
  bound is taken less the radius), so a pair's bound is the smallest over the patches near the
  body. A patch holds the points of one cube of CLUSTER_CELL; a cube whose points are not flat
  (thicker than CLUSTER_THICKNESS across their least spread) is split into eight, down to
  CLUSTER_MIN_CELL: a surface patch's hull adds little room between its points, and two surfaces
  are kept apart. The hull of a patch holds every ball's centre, so a body the bound keeps off the
  hull inflated by the radius is clear of every ball: the answer is never less safe than the balls,
  and is conservative only inside a patch's hull.

points_near_robot is the self filter's test; max_cloud_penetration the independent reference
that certified paths are checked against (pybullet's closest points to a probe ball).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numba
import numpy as np


CLUSTER_CELL = 0.1
"""Metres: the side of the cubes that group a cloud's points into patches (the first level)."""
CLUSTER_MIN_CELL = 0.025
"""Metres: the smallest cube a patch is split down to (VAMP's filter keeps points ~2 cm apart)."""
CLUSTER_THICKNESS = 0.025
"""Metres: a cube's points whose spread across their flattest direction exceeds this are split."""
GROUP_CELLS = (0.4, 0.13)
"""Metres: the cubes that group patches for the hull level, coarse to fine: a pair's list of a
hull against the patches visits a group's members only when the group comes near the hull (a
bounding-volume hierarchy of two levels, flattened into the list as skips)."""
FIELD_CELL = 0.03
"""Metres: the distance field's cell. Its bound loses sqrt(3) cells (5.2 cm) against the true
distance; finer cells cost set-up time (the transform is linear in the cells)."""
FIELD_REACH = 0.3
"""Metres: how far the field's grid reaches beyond the cloud's box (farther, the box's distance
is the bound: a Panda body's bounding sphere is at most ~0.2 m)."""
BIG = 1e12
"""The transform's stand-in for an infinite squared distance (cells squared are below 1e7)."""


@numba.njit(cache=True)
def _transform_line(f, n, out, v, z):
    """out[:n]: the 1-D squared distance transform of f[:n] (Felzenszwalb and Huttenlocher): min
    over p of (q - p)^2 + f[p]. v (n,) int and z (n + 1,) are scratch."""
    k = 0
    v[0] = 0
    z[0] = -1e30
    z[1] = 1e30
    for q in range(1, n):
        while True:
            p = v[k]
            s = ((f[q] + q * q) - (f[p] + p * p)) / (2.0 * q - 2.0 * p)
            if s <= z[k] and k > 0:
                k -= 1
                continue
            if s <= z[k]:  # k == 0 and z[0] = -inf: cannot happen, kept for safety
                break
            break
        k += 1
        v[k] = q
        z[k] = s
        z[k + 1] = 1e30
    k = 0
    for q in range(n):
        while z[k + 1] < q:
            k += 1
        out[q] = (q - v[k]) ** 2 + f[v[k]]


@numba.njit(cache=True)
def _mark_and_transform(lo_cells, hi_cells, shape, cell):
    """The field (shape) of lower bounds: cells [lo_cells[c], hi_cells[c]] (inclusive) of each
    cluster marked, then the exact Euclidean distance transform, in metres, less sqrt(3) cells."""
    nx, ny, nz = shape[0], shape[1], shape[2]
    d = np.full((nx, ny, nz), BIG)
    for c in range(lo_cells.shape[0]):
        for i in range(lo_cells[c, 0], hi_cells[c, 0] + 1):
            for j in range(lo_cells[c, 1], hi_cells[c, 1] + 1):
                for k in range(lo_cells[c, 2], hi_cells[c, 2] + 1):
                    d[i, j, k] = 0.0
    m = max(nx, ny, nz)
    f, out, v, z = np.empty(m), np.empty(m), np.empty(m, dtype=np.int64), np.empty(m + 1)
    for j in range(ny):
        for k in range(nz):
            for i in range(nx):
                f[i] = d[i, j, k]
            _transform_line(f, nx, out, v, z)
            for i in range(nx):
                d[i, j, k] = out[i]
    for i in range(nx):
        for k in range(nz):
            for j in range(ny):
                f[j] = d[i, j, k]
            _transform_line(f, ny, out, v, z)
            for j in range(ny):
                d[i, j, k] = out[j]
    loss = math.sqrt(3.0)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                f[k] = d[i, j, k]
            _transform_line(f, nz, out, v, z)
            for k in range(nz):
                d[i, j, k] = max(0.0, (math.sqrt(out[k]) - loss) * cell)
    return d


@numba.njit(cache=True, inline="always")
def field_bound(x, y, z, field, meta) -> float:
    """A lower bound on the distance from point (x, y, z) to any ball of the cloud: the field's cell
    (meta: origin x, y, z, cell, then the balls' box lo x, y, z, hi x, y, z), or outside the grid
    the distance to the balls' box."""
    cell = meta[3]
    i = int(math.floor((x - meta[0]) / cell))
    j = int(math.floor((y - meta[1]) / cell))
    k = int(math.floor((z - meta[2]) / cell))
    if 0 <= i < field.shape[0] and 0 <= j < field.shape[1] and 0 <= k < field.shape[2]:
        return field[i, j, k]
    s = 0.0
    for a, v in ((0, x), (1, y), (2, z)):
        e = max(meta[4 + a] - v, v - meta[7 + a], 0.0)
        s += e * e
    return math.sqrt(s)


@dataclass(frozen=True, eq=False)
class CloudShapes:
    """The clouds of a scene as the checker takes them: patches (each its points about its centre,
    its reach from the centre and its balls' radius) and the distance field."""

    centres: np.ndarray
    """(K, 3) each patch's centre (the middle of its points' box)."""
    points: np.ndarray
    """(M, 3) the patches' points about their centres, patch by patch."""
    starts: np.ndarray
    """(K + 1,) patch k's points are points[starts[k]:starts[k + 1]]."""
    reach: np.ndarray
    """(K,) the farthest of a patch's points from its centre."""
    radius: np.ndarray
    """(K,) the radius of a patch's balls (its cloud's)."""
    field: np.ndarray
    """(nx, ny, nz) field_bound's grid."""
    meta: np.ndarray
    """(10,) field_bound's origin, cell and the balls' box."""
    groups: tuple
    """Per group of patches (GROUP_CELLS): (centre (3,), reach, entries it covers in `order`, level)."""
    order: tuple
    """The patches and groups in the order a hull's list takes them: k >= 0 patch k, k < 0 group
    -k - 1, each group before the entries it covers."""

    @property
    def n_points(self) -> int:
        return len(self.points)

    @property
    def world_points(self) -> np.ndarray:
        """(M, 3) every point in the base frame, patch by patch."""
        return self.points + np.repeat(self.centres, np.diff(self.starts), axis=0)

    @property
    def point_radius(self) -> np.ndarray:
        """(M,) each point's ball radius, as world_points."""
        return np.repeat(self.radius, np.diff(self.starts))


EMPTY_FIELD = (np.zeros((1, 1, 1)), np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
"""The field arguments of a scene without a cloud (no CLOUD pair reads them)."""


def _patches(points: np.ndarray) -> np.ndarray:
    """(N,) each point's patch number (see the module's docstring), patches numbered from 0."""
    label = np.full(len(points), -1, dtype=np.int64)
    pending, size, n_patches = np.arange(len(points)), CLUSTER_CELL, 0
    while len(pending):
        p = points[pending]
        _, group, counts = np.unique(np.floor(p / size).astype(np.int64), axis=0, return_inverse=True,
                                     return_counts=True)
        group = group.ravel()
        order = np.argsort(group, kind="stable")
        bounds = np.concatenate([[0], np.cumsum(counts)])
        sorted_p = p[order]
        n = counts.astype(np.float64)[:, None]
        mean = np.add.reduceat(sorted_p, bounds[:-1], axis=0) / n
        centred = sorted_p - np.repeat(mean, counts, axis=0)
        cov = np.add.reduceat(centred[:, :, None] * centred[:, None, :], bounds[:-1], axis=0) / n[:, :, None]
        normal = np.linalg.eigh(cov)[1][:, :, 0]  # the direction of least spread
        along = np.einsum("ij,ij->i", centred, np.repeat(normal, counts, axis=0))
        thick = np.maximum.reduceat(along, bounds[:-1]) - np.minimum.reduceat(along, bounds[:-1])
        accept = (thick <= CLUSTER_THICKNESS) | (counts <= 3) | (size / 2 < CLUSTER_MIN_CELL - 1e-12)
        number = np.cumsum(accept) - 1 + n_patches
        taken = np.repeat(accept, counts)
        label[pending[order][taken]] = np.repeat(number[accept], counts[accept])
        n_patches += int(accept.sum())
        pending = np.sort(pending[order][~taken])
        size /= 2
    return label


def cloud_shapes(clouds) -> CloudShapes | None:
    """The CloudShapes of a scene's clouds (armfilter.scenes.cloud.PointCloud), None when it has none."""
    if not clouds:
        return None
    pts = np.concatenate([np.asarray(c.points, dtype=np.float64) for c in clouds])
    ball = np.concatenate([np.full(len(c), c.radius) for c in clouds])
    label, offset = np.empty(len(pts), dtype=np.int64), 0
    first = 0
    for c in clouds:  # patches never mix clouds (their radii differ)
        own = _patches(np.asarray(c.points, dtype=np.float64))
        label[first:first + len(c)] = own + offset
        offset += int(own.max()) + 1
        first += len(c)
    order = np.argsort(label, kind="stable")
    pts, ball, label = pts[order], ball[order], label[order]
    counts = np.bincount(label)
    starts = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    lo, hi = np.minimum.reduceat(pts, starts[:-1], axis=0), np.maximum.reduceat(pts, starts[:-1], axis=0)
    centres = (lo + hi) / 2
    rel = pts - np.repeat(centres, counts, axis=0)
    reach = np.maximum.reduceat(np.linalg.norm(rel, axis=1), starts[:-1])
    radius = ball[starts[:-1]]
    lo_all, hi_all = lo - radius[:, None], hi + radius[:, None]
    box_lo, box_hi = lo_all.min(axis=0), hi_all.max(axis=0)
    origin = box_lo - FIELD_REACH
    shape = np.ceil((box_hi + FIELD_REACH - origin) / FIELD_CELL).astype(np.int64) + 1
    lo_cells = np.clip(np.floor((lo_all - origin) / FIELD_CELL).astype(np.int64), 0, shape - 1)
    hi_cells = np.clip(np.floor((hi_all - origin) / FIELD_CELL).astype(np.int64), 0, shape - 1)
    field = _mark_and_transform(lo_cells, hi_cells, shape, FIELD_CELL)
    meta = np.concatenate([origin, [FIELD_CELL], box_lo, box_hi])
    groups, order = _groups(centres, reach)
    return CloudShapes(np.ascontiguousarray(centres), np.ascontiguousarray(rel), starts, reach, radius, field, meta,
                       groups, order)


def _groups(centres: np.ndarray, reach: np.ndarray) -> tuple[tuple, tuple]:
    """CloudShapes.groups and .order: the patches sorted by their cubes of GROUP_CELLS, a group per
    occupied cube of each level before its members (a group of one patch is left out)."""
    keys = [np.floor(centres / size).astype(np.int64) for size in GROUP_CELLS]
    order = np.lexsort(tuple(k[:, a] for k in reversed(keys) for a in (2, 1, 0)))
    groups, entries = [], []

    def emit(members: np.ndarray, level: int) -> None:
        if level == len(GROUP_CELLS) or len(members) == 1:
            entries.extend(int(m) for m in members)
            return
        cells = keys[level][members]
        change = np.flatnonzero((np.diff(cells, axis=0) != 0).any(axis=1)) + 1
        for part in np.split(members, change):
            if len(part) == 1:
                entries.append(int(part[0]))
                continue
            lo, hi = centres[part].min(axis=0), centres[part].max(axis=0)
            centre = (lo + hi) / 2
            g = len(groups)
            groups.append([centre, float((np.linalg.norm(centres[part] - centre, axis=1) + reach[part]).max()), 0, level])
            entries.append(-g - 1)
            before = len(entries)
            emit(part, level + 1)
            groups[g][2] = len(entries) - before

    emit(order, 0)
    return tuple(tuple(g) for g in groups), tuple(entries)


# ---------------------------------------------------------------------- references and filters
@lru_cache(maxsize=8)
def _hull_planes(robot) -> list[tuple[int, np.ndarray]]:
    """(body index or -1 for the base, face equations (F, 4): n . x + d <= 0 inside) per hull."""
    from scipy.spatial import ConvexHull, QhullError

    out = []
    shapes = [(b, hull) for b, body in enumerate(robot.bodies) for hull in body.hulls if len(hull)]
    shapes += [(-1, hull) for hull in robot.base_hulls if len(hull)]
    for b, hull in shapes:
        try:
            out.append((b, ConvexHull(hull).equations))
        except (QhullError, ValueError):  # flat geometry: its bounding box's faces
            lo, hi = hull.min(axis=0) - 1e-6, hull.max(axis=0) + 1e-6
            eye = np.eye(3)
            out.append((b, np.concatenate([np.c_[eye, -hi], np.c_[-eye, lo]])))
    return out


def _placed(robot, q) -> tuple[np.ndarray, np.ndarray]:
    """Each body's frame position (n, 3) and rotation (n, 3, 3) at state q (Robot.fk's frames)."""
    poses = robot.fk(np.asarray(q, dtype=np.float64)[None], reference=False)[0]
    x, y, z, w = poses[:, 3], poses[:, 4], poses[:, 5], poses[:, 6]
    rot = np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
                    np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
                    np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], 1)
    return poses[:, :3], rot


def cloud_depth(robot, q, body: int, cloud: CloudShapes) -> float:
    """Metres: how deep the cloud's balls reach into body `body`'s hulls at state q, by the hulls'
    face planes: the largest radius less signed plane distance over the points (exact for a centre
    inside a hull, never less than the depth for one outside). The depth ExactChecker.depths
    reports for a body whose hull meets a ball (its labels are the network's; a cloud's are not
    trained on)."""
    pos, rot = _placed(robot, q)
    pts, radii = cloud.world_points, cloud.point_radius
    deepest = -np.inf
    for b, planes in _hull_planes(robot):
        if b != body:
            continue
        local = (pts - pos[b]) @ rot[b]
        deepest = max(deepest, float((radii - (local @ planes[:, :3].T + planes[:, 3]).max(axis=1)).max()))
    return deepest


def remove_robot(cloud, robot, q, margin: float = 0.01):
    """The self filter: `cloud` (armfilter.scenes.cloud.PointCloud) less the points within `margin`
    metres of the robot's collision hulls at joint state q, or of its base (points_near_robot): a
    camera that sees the arm would otherwise see it as obstacles."""
    q = robot.validate(np.asarray(q, dtype=np.float64)[None], check_limits=False)[0]
    return cloud.without(points_near_robot(robot, q, cloud.points, margin), f"remove_robot(margin {margin:g} m)")


def points_near_robot(robot, q, points, margin: float) -> np.ndarray:
    """(N,) bool: the points within `margin` metres of a collision hull of the robot at state q or
    of its base, by the hulls' face planes (the largest signed plane distance is never above the
    distance, so every point within margin is found; near a hull's corners a few a little farther
    are too)."""
    pts = np.asarray(points, dtype=np.float64)
    pos, rot = _placed(robot, q)
    near = np.zeros(len(pts), dtype=bool)
    for b, planes in _hull_planes(robot):
        local = pts if b < 0 else (pts - pos[b]) @ rot[b]
        near |= (local @ planes[:, :3].T + planes[:, 3]).max(axis=1) <= margin
    return near


def max_cloud_penetration(robot, qs, points, radius) -> float:
    """Metres: the deepest a ball of the cloud (centres `points` (M, 3), radius a number or (M,))
    reaches into the robot's collision geometry at any of the states qs (N, dof), measured by
    pybullet's closest points to a probe ball (independent of the checker's bounds); <= 0 when no
    ball penetrates. Candidates come from the hulls' face planes (a ball whose centre is farther
    than its radius plus 2 mm from some face's plane cannot touch the hull)."""
    from scipy.spatial import cKDTree

    from armfilter.exact.bullet import PybulletWorld, pb
    from armfilter.scenes.scene import Scene

    pts = np.asarray(points, dtype=np.float64)
    radii = np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(pts),))
    qs = np.atleast_2d(np.asarray(qs, dtype=np.float64))
    tree = cKDTree(pts)
    planes = _hull_planes(robot)
    per_body = [max([float(np.linalg.norm(h, axis=1).max()) for h in body.hulls if len(h)] + [0.0])
                for body in robot.bodies]
    world = PybulletWorld(robot, Scene(()))
    links = [world.link_index[name] for body in robot.bodies for name, hull in zip(body.links, body.hulls) if len(hull)]
    deepest, probes = -np.inf, {}
    try:
        cid = world.client
        for q in qs:
            pos, rot = _placed(robot, q)
            candidates = set()
            for b, eq in planes:
                if b < 0:  # the base: not checked against obstacles (it does not move)
                    continue
                idx = tree.query_ball_point(pos[b], per_body[b] + radii.max() + 0.002)
                if not idx:
                    continue
                idx = np.asarray(idx)
                local = (pts[idx] - pos[b]) @ rot[b]
                inside = (local @ eq[:, :3].T + eq[:, 3]).max(axis=1) <= radii[idx] + 0.002
                candidates.update(int(i) for i in idx[inside])
            if not candidates:
                continue
            world.set_state(q.tolist())
            for i in sorted(candidates):
                r = float(radii[i])
                if r not in probes:
                    shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=cid)
                    probes[r] = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape,
                                                   basePosition=[0, 0, -100], physicsClientId=cid)
                pb.resetBasePositionAndOrientation(probes[r], pts[i].tolist(), [0, 0, 0, 1], physicsClientId=cid)
                for link in links:
                    for c in pb.getClosestPoints(probes[r], world.robot_id, 0.002, linkIndexB=link,
                                                 physicsClientId=cid):
                        deepest = max(deepest, -c[8])
        for body in probes.values():
            pb.removeBody(body, physicsClientId=cid)
    finally:
        world.close()
    return float(deepest) if deepest > -np.inf else -0.002
