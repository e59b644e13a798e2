"""Point clouds in the exact checker: a structure built once per cloud, shaped for the two
queries the bounds ask of it.

A cloud's point is a ball of the cloud's radius; a body collides with the cloud when one of its
collision hulls meets a ball. The checker sees the cloud as one pair per body (kind CLOUD in
armfilter.exact.broadphase), answered at two levels:

- **A distance field** (the sphere level, one look-up: armfilter.exact.field) on a grid of
  FIELD_CELL cells around the cloud: a lower bound on the distance from anywhere in a cell to any
  ball. A body whose bounding sphere the field keeps clear of the cloud costs one look-up, however
  many points there are.
- **Clusters** (the hull level): the points are grouped into small patches, each the convex hull
  of its points with the radius as its margin (a hull shape of armfilter.exact.hulls, whose GJK
  bound is taken less the radius), so a pair's bound is the smallest over the patches near the
  body. A patch holds the points of one cube of CLUSTER_CELL; a cube whose points are not flat
  (thicker than CLUSTER_THICKNESS across their least spread) is split into eight, down to
  CLUSTER_MIN_CELL: a surface patch's hull adds little room between its points, and two surfaces
  are kept apart. The hull of a patch holds every ball's centre, so a body the bound keeps off the
  hull inflated by the radius is clear of every ball: the answer is never less safe than the balls,
  and is conservative only inside a patch's hull.

A patch's hull meeting a body's is not a collision with a ball: the hull bound there is only a
lower bound (never -inf, as intersecting primitives give), and the checker measures such a pair
with pybullet ball by ball (BallProbe), as it measures primitives' close pairs.
points_near_robot is the self filter's test; max_cloud_penetration the reference certified paths
are re-checked against (BallProbe at every state given, not the bounds).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np

from armfilter.exact.broadphase import body_frames
from armfilter.exact.field import marked_field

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

    @cached_property
    def world_points(self) -> np.ndarray:
        """(M, 3) every point in the base frame, patch by patch."""
        return self.points + np.repeat(self.centres, np.diff(self.starts), axis=0)

    @cached_property
    def point_radius(self) -> np.ndarray:
        """(M,) each point's ball radius, as world_points."""
        return np.repeat(self.radius, np.diff(self.starts))


def _cell_keys(points: np.ndarray, size: float) -> np.ndarray:
    """(N,) int64: one number per cube of side `size` holding each point (the cubes' indices
    packed in 21 bits each: points lie within MAX_CLOUD_DISTANCE, 100 m, of the base)."""
    cells = np.floor(points / size).astype(np.int64) + (1 << 20)
    return (cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2]


def _patches(points: np.ndarray) -> np.ndarray:
    """(N,) each point's patch number (see the module's docstring), patches numbered from 0."""
    label = np.full(len(points), -1, dtype=np.int64)
    pending, size, n_patches = np.arange(len(points)), CLUSTER_CELL, 0
    while len(pending):
        p = points[pending]
        _, group, counts = np.unique(_cell_keys(p, size), return_inverse=True, return_counts=True)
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
    """The CloudShapes of a scene's clouds (armfilter.scenes.cloud.PointCloud, immutable), None when
    it has none; remembered for the last few (a benchmark or a planner that switches a checker
    between scenes builds each cloud's structure once)."""
    return _cloud_shapes(tuple(clouds)) if clouds else None


@lru_cache(maxsize=4)
def _cloud_shapes(clouds: tuple) -> CloudShapes:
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
    field = marked_field(lo_cells, hi_cells, shape, FIELD_CELL)
    meta = np.concatenate([origin, [FIELD_CELL], box_lo, box_hi])
    groups, order = _groups(centres, reach)
    return CloudShapes(np.ascontiguousarray(centres), np.ascontiguousarray(rel), starts, reach, radius, field, meta,
                       groups, order)


def _runs(keys: np.ndarray) -> np.ndarray:
    """The starts of the runs of equal keys (sorted), and their end."""
    return np.concatenate([[0], np.flatnonzero(np.diff(keys)) + 1, [len(keys)]])


def _spheres(centres: np.ndarray, reach: np.ndarray, starts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per run of patches [starts[i], starts[i + 1]): the middle of their centres' box and the
    radius of the sphere there that holds every patch."""
    lo, hi = np.minimum.reduceat(centres, starts[:-1], axis=0), np.maximum.reduceat(centres, starts[:-1], axis=0)
    middle = (lo + hi) / 2
    counts = np.diff(starts)
    far = np.linalg.norm(centres - np.repeat(middle, counts, axis=0), axis=1) + reach
    return middle, np.maximum.reduceat(far, starts[:-1])


def _groups(centres: np.ndarray, reach: np.ndarray) -> tuple[tuple, tuple]:
    """CloudShapes.groups and .order: the patches sorted by their cubes of GROUP_CELLS (coarse,
    then fine), a group before the members of each occupied cube that holds more than one patch."""
    coarse, fine = (_cell_keys(centres, size) for size in GROUP_CELLS)
    order = np.lexsort((fine, coarse))
    c, r = centres[order], reach[order]
    outer, inner = _runs(coarse[order]), _runs(np.unique(np.c_[coarse[order], fine[order]], axis=0,
                                                          return_inverse=True)[1].ravel())
    spheres = [_spheres(c, r, outer), _spheres(c, r, inner)]
    groups, entries, patches = [], [], order.tolist()
    j = 0  # the next inner run
    for i in range(len(outer) - 1):
        if outer[i + 1] - outer[i] > 1:
            entries.append(-len(groups) - 1)
            groups.append([spheres[0][0][i], float(spheres[0][1][i]), 0, 0])
        first = len(entries)
        while j < len(inner) - 1 and inner[j] < outer[i + 1]:
            lo, hi = inner[j], inner[j + 1]
            if hi - lo > 1:
                entries.append(-len(groups) - 1)
                groups.append([spheres[1][0][j], float(spheres[1][1][j]), hi - lo, 1])
            entries += patches[lo:hi]
            j += 1
        if outer[i + 1] - outer[i] > 1:
            groups[-entries[first - 1] - 1][2] = len(entries) - first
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
    """Each body's frame position (n, 3) and rotation (n, 3, 3) at state q."""
    offsets, terms, _, tool = robot.kinematic_arrays()
    n = len(robot.bodies)
    pos, rot = np.empty((n, 3)), np.empty((n, 3, 3))
    body_frames(np.ascontiguousarray(q, dtype=np.float64), offsets, terms, tool, n, pos, rot)
    return pos, rot


def remove_robot(cloud, robot, q, margin: float = 0.01):
    """The self filter: `cloud` (armfilter.scenes.cloud.PointCloud) less the points within `margin`
    metres of the robot's collision hulls at joint state q, or of its base (points_near_robot): a
    camera that sees the arm would otherwise see it as obstacles."""
    margin = _margin(margin)
    q = robot.validate(np.asarray(q, dtype=np.float64)[None], check_limits=False)[0]
    return cloud.without(points_near_robot(robot, q, cloud.points, margin), f"remove_robot(margin {margin:g} m)")


MAX_SELF_MARGIN = 0.2
"""Metres: the largest self-filter margin (a wider one removes what stands near the arm, not the arm)."""


def _margin(margin) -> float:
    from armfilter.scenes.cloud import CloudError
    from armfilter.util.numbers import is_real

    if not is_real(margin) or not 0 <= margin <= MAX_SELF_MARGIN:
        raise CloudError(f"remove_robot: margin must be a length in [0, {MAX_SELF_MARGIN:g}] m, got {margin!r}")
    return float(margin)


def remove_robot_from_view(view, robot, q, margin: float = 0.01):
    """The self filter on a depth view (armfilter.scenes.depth.DepthView): its pixels whose points lie
    within `margin` of the robot at state q become see-through, so neither the arm's points nor the
    shadow it casts are obstacles (the space behind the arm is not known free: documented)."""
    margin = _margin(margin)
    q = robot.validate(np.asarray(q, dtype=np.float64)[None], check_limits=False)[0]
    measured = view.measured()
    near = points_near_robot(robot, q, view.pixel_points(measured), margin)
    mask = np.zeros(view.shape, dtype=bool)
    mask[measured] = near
    return view.with_see_through(mask, f"remove_robot(margin {margin:g} m): {int(near.sum()):,} pixels on the robot "
                                       f"seen through")


_THINNEST: dict[str, tuple[str, float]] = {}
"""thinnest_body's answers by robot fingerprint (the hulls' geometry is part of it)."""


def thinnest_body(robot) -> tuple[str, float]:
    """(body name, metres): the robot's thinnest collision hull, by its width across its face normals
    (an upper bound on its least width): a gap wider than it may let that part through."""
    if robot.fingerprint not in _THINNEST:
        _THINNEST[robot.fingerprint] = _thinnest(robot)
    return _THINNEST[robot.fingerprint]


def _thinnest(robot) -> tuple[str, float]:
    from scipy.spatial import ConvexHull, QhullError

    best = ("", float("inf"))
    for body in robot.bodies:
        for hull in body.hulls:
            if len(hull) < 4:
                continue
            try:
                normals = ConvexHull(hull).equations[:, :3]
            except QhullError:  # a flat hull: no width at all
                return body.name, 0.0
            proj = np.asarray(hull) @ normals.T
            width = float((proj.max(axis=0) - proj.min(axis=0)).min())
            if width < best[1]:
                best = (body.name, width)
    return best


def gap_warnings(scene, robot) -> list[str]:
    """One line per cloud whose filters may have opened a gap wider than the robot's thinnest body
    (PointCloud.gap against thinnest_body): a body could pass where the sensed surface had none."""
    if not any(c.gap > 0 for c in scene.clouds):
        return []
    name, width = thinnest_body(robot)
    return [f"cloud {c.name!r}: its filters may have opened gaps up to {c.gap * 1000:.1f} mm between balls, wider than "
            f"{robot.name}'s thinnest body ({name}, {width * 1000:.1f} mm): a path may pass where the surface was; "
            f"use a smaller voxel" for c in scene.clouds if c.gap > width]


def certified_against(robot, scene) -> dict:
    """Scene.describe with the warnings of what may be less than the cell (each also a
    GeometryWarning): a filter's gaps wider than the robot's thinnest body, a depth image's points
    without the unknown space behind them."""
    import warnings

    from armfilter.errors import GeometryWarning

    out = scene.describe()
    out["warnings"] = out["warnings"] + gap_warnings(scene, robot)
    for line in out["warnings"]:
        warnings.warn(line, GeometryWarning, stacklevel=3)
    return out


QUERY_FLOOR = 0.005
"""Metres: the least distance asked of pybullet's getClosestPoints. Asked within 0 (or 0.1 mm) it
returned no points for a ball 0.4 mm inside the Panda's panda_link6 (tests/test_cloud.py's
depths test, a state drawn in Franka's limits), so is_valid took a penetrating state as free;
asked within 1 mm it returned the penetration. Distances above the cap asked for are read as the
cap, as before."""


CANDIDATE_GAP = 0.002
"""Metres: max_cloud_penetration measures the balls that may come this near a body (more than
pybullet's 1 mm collision margin on URDF meshes)."""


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


class BallProbe:
    """pybullet's distances from the robot's bodies to a cloud's balls, in a pybullet world that
    holds the robot: a probe ball of each radius is placed at each ball near the body (those whose
    centre lies within their radius plus the distance asked about of every face plane of one of the
    body's hulls: the largest plane distance is never above the distance to the hull) and its
    closest points to the body's links are measured. The checker measures a cloud's close pairs
    with it (the hull bound of a patch bounds its points' hull, not its balls); `close` removes the
    probes from the world."""

    def __init__(self, world, robot, points: np.ndarray, radii: np.ndarray):
        from scipy.spatial import cKDTree

        from armfilter.exact.bullet import pb

        self.world, self.points, self.radii = world, np.asarray(points, dtype=np.float64), np.asarray(radii, float)
        self.tree, self.robot = cKDTree(self.points), robot
        self.hulls = [(b, planes) for b, planes in _hull_planes(robot) if b >= 0]  # the base does not move
        self.reach = [max([float(np.linalg.norm(h, axis=1).max()) for h in body.hulls if len(h)] + [0.0])
                      for body in robot.bodies]
        self.links = [[world.link_index[name] for name, hull in zip(body.links, body.hulls) if len(hull)]
                      for body in robot.bodies]
        cid = world.client
        self.probes = {}
        for r in np.unique(self.radii).tolist():
            shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=r, physicsClientId=cid)
            self.probes[r] = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, basePosition=[0, 0, -100],
                                                physicsClientId=cid)

    def near(self, pos, rot, body: int, gap: float) -> np.ndarray:
        """The balls that may come within `gap` of the body placed at pos, rot (body frames)."""
        idx = np.asarray(self.tree.query_ball_point(pos[body], self.reach[body] + self.radii.max() + gap), dtype=np.int64)
        keep = np.zeros(len(idx), dtype=bool)
        if len(idx):
            local = (self.points[idx] - pos[body]) @ rot[body]
            for b, planes in self.hulls:
                if b == body:
                    keep |= (local @ planes[:, :3].T + planes[:, 3]).max(axis=1) <= self.radii[idx] + gap
        return idx[keep]

    def distance(self, q: np.ndarray, body: int, cap: float) -> float:
        """pybullet's distance from body `body` to the nearest ball at state q (the world's robot
        must be at q), or `cap` when it is at least that; negative: the deepest penetration."""
        from armfilter.exact.bullet import pb

        pos, rot = _placed(self.robot, q)
        cid, rid, best = self.world.client, self.world.robot_id, cap
        for i in self.near(pos, rot, body, max(cap, CANDIDATE_GAP)).tolist():  # pybullet's margin: see CANDIDATE_GAP
            probe = self.probes[float(self.radii[i])]
            pb.resetBasePositionAndOrientation(probe, self.points[i].tolist(), [0, 0, 0, 1], physicsClientId=cid)
            for link in self.links[body]:  # asked within QUERY_FLOOR at least: pybullet misses shallow contacts
                for c in pb.getClosestPoints(probe, rid, max(best, QUERY_FLOOR), linkIndexB=link, physicsClientId=cid):
                    best = min(best, c[8])
        return best

    def close(self) -> None:
        from armfilter.exact.bullet import pb

        if self.world.client is not None:
            for body in self.probes.values():
                pb.removeBody(body, physicsClientId=self.world.client)
        self.probes = {}


def max_cloud_penetration(robot, qs, points, radius) -> float:
    """Metres: the deepest a ball of the cloud (centres `points` (M, 3), radius a number or (M,))
    reaches into the robot's bodies at any of the states qs (N, dof), by pybullet's closest points
    to a probe ball (BallProbe, in a world of its own), independent of the checker's bounds; <= 0
    when no ball penetrates (-CANDIDATE_GAP when none comes that near)."""
    from armfilter.exact.bullet import PybulletWorld
    from armfilter.scenes.scene import Scene

    pts = np.asarray(points, dtype=np.float64)
    world = PybulletWorld(robot, Scene(()))
    probe = BallProbe(world, robot, pts, np.broadcast_to(np.asarray(radius, dtype=np.float64), (len(pts),)))
    deepest = -CANDIDATE_GAP
    try:
        for q in np.atleast_2d(np.asarray(qs, dtype=np.float64)):
            world.set_state(q.tolist())
            for body in range(len(robot.bodies)):
                deepest = max(deepest, -probe.distance(q, body, CANDIDATE_GAP))
    finally:
        probe.close()
        world.close()
    return float(deepest)
