"""Cheap lower bounds on the distance of every checked pair, from boxes around the bodies.

Each body's collision geometry lies in its bounding box (`Body.extent` around
`Body.reference_offset`, in the body's frame link). At a joint state, compiled forward
kinematics places these oriented boxes; the distance between two boxes bounds the distance
between what they contain from below. The bound is the largest gap along the 15 axes of the
separating-axis test (Ericson, Real-Time Collision Detection, 4.4.1), or the exact point-to-box
distance for spheres. Cheaper still, and tried first: each box's bounding sphere against the other
body's sphere, or against an obstacle's or the base's box (point-to-box distance less the
radius). `SHAPE_MARGIN` is subtracted so the bound also holds for the distances pybullet reports
(its convex shapes carry a small collision margin). A pair whose bound is positive cannot
collide; only the others need pybullet. The geometry also carries each body's inner spheres
(armfilter.exact.inner), which the search's state check uses the other way round, to prove a
body-obstacle pair in collision.

Pairs: every (body, obstacle), every body near the robot's base (as one box), and every pair of
bodies with links that may collide (not allowed by the robot or the scene).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from armfilter.exact.field import EMPTY_FIELD, field_bound
from armfilter.exact.inner import BOX_SHAPE, CYLINDER_SHAPE, SPHERE_SHAPE, inner_spheres

SHAPE_MARGIN = 0.005
"""Metres subtracted from every box bound: more than pybullet's collision margins (0.001 m
for URDF meshes), tested against pybullet's closest points."""

OBSTACLE, SPHERE, BASE, SELF, CLOUD = 0, 1, 2, 3, 4
"""Pair kinds: body vs box-like obstacle (box, cylinder), body vs sphere, vs base, vs body, vs the
scene's point clouds (armfilter.exact.cloud: its distance field bounds the body's sphere; it has no
box bound of its own, its patches' hulls are the hull level's)."""


@numba.njit(cache=True)
def body_frames(q, offsets, terms, tool, n_frames, pos, rot):
    """Frame-link positions (n_frames, 3) and rotations (n_frames, 3, 3), as Robot.frames."""
    dof = offsets.shape[0]
    r = np.eye(3)
    p = np.zeros(3)
    local = np.empty((3, 3))
    for i in range(dof):
        for a in range(3):
            p[a] += r[a, 0] * offsets[i, 0] + r[a, 1] * offsets[i, 1] + r[a, 2] * offsets[i, 2]
        c, s = math.cos(q[i]), math.sin(q[i])
        for a in range(3):
            for b in range(3):
                local[a, b] = c * terms[i, 0, a, b] + s * terms[i, 1, a, b] + (1.0 - c) * terms[i, 2, a, b]
        for a in range(3):
            r0, r1, r2 = r[a, 0], r[a, 1], r[a, 2]
            for b in range(3):
                rot[i, a, b] = r0 * local[0, b] + r1 * local[1, b] + r2 * local[2, b]
        r[:, :] = rot[i]
        pos[i] = p
    if n_frames > dof:
        for a in range(3):
            pos[dof, a] = p[a] + r[a, 0] * tool[0, 3] + r[a, 1] * tool[1, 3] + r[a, 2] * tool[2, 3]
            for b in range(3):
                rot[dof, a, b] = r[a, 0] * tool[0, b] + r[a, 1] * tool[1, b] + r[a, 2] * tool[2, b]


@numba.njit(cache=True)
def _box_gap(ca, ra, ha, cb, rb, hb, rel, absr, t):
    """A lower bound on the distance between oriented boxes (<= 0 when they may overlap).
    rel, absr (3, 3) and t (3,) are scratch space."""
    for i in range(3):
        t[i] = ra[0, i] * (cb[0] - ca[0]) + ra[1, i] * (cb[1] - ca[1]) + ra[2, i] * (cb[2] - ca[2])
        for j in range(3):
            rel[i, j] = ra[0, i] * rb[0, j] + ra[1, i] * rb[1, j] + ra[2, i] * rb[2, j]
            absr[i, j] = abs(rel[i, j]) + 1e-9
    best = -1e9
    for i in range(3):
        g = abs(t[i]) - ha[i] - (hb[0] * absr[i, 0] + hb[1] * absr[i, 1] + hb[2] * absr[i, 2])
        best = max(best, g)
    for j in range(3):
        g = (abs(t[0] * rel[0, j] + t[1] * rel[1, j] + t[2] * rel[2, j])
             - (ha[0] * absr[0, j] + ha[1] * absr[1, j] + ha[2] * absr[2, j]) - hb[j])
        best = max(best, g)
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            norm = math.sqrt(rel[i1, j] ** 2 + rel[i2, j] ** 2)
            if norm < 1e-6:
                continue
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            r_a = ha[i1] * absr[i2, j] + ha[i2] * absr[i1, j]
            r_b = hb[j1] * absr[i, j2] + hb[j2] * absr[i, j1]
            g = (abs(t[i2] * rel[i1, j] - t[i1] * rel[i2, j]) - r_a - r_b) / norm
            best = max(best, g)
    return best


@numba.njit(cache=True)
def _point_box_squared(p, c, r, h):
    """The squared distance from point p to the box of centre c, rotation r, half sizes h."""
    s = 0.0
    for i in range(3):
        local = r[0, i] * (p[0] - c[0]) + r[1, i] * (p[1] - c[1]) + r[2, i] * (p[2] - c[2])
        e = abs(local) - h[i]
        if e > 0:
            s += e * e
    return s


@numba.njit(cache=True)
def _point_box_distance(p, c, r, h):
    return math.sqrt(_point_box_squared(p, c, r, h))


@numba.njit(cache=True)
def place_bodies(q, geometry, pos, rot, centre):
    """Body frames pos (n, 3), rot (n, 3, 3) and box centres (n, 3) at state q."""
    offsets, terms, tool, ref = geometry[0], geometry[1], geometry[2], geometry[3]
    n_bodies = ref.shape[0]
    body_frames(q, offsets, terms, tool, n_bodies, pos, rot)
    for b in range(n_bodies):
        for a in range(3):
            centre[b, a] = pos[b, a] + rot[b, a, 0] * ref[b, 0] + rot[b, a, 1] * ref[b, 1] + rot[b, a, 2] * ref[b, 2]


@numba.njit(cache=True)
def sphere_gaps(geometry, centre, out, signs=False):
    """out[k]: pair k's bound from the body's bounding sphere (cheapest, loosest) with the bodies
    placed: to the other body's bounding sphere, and to an obstacle's or the base's box itself
    (the exact point-to-box distance less the radius: a table's bounding sphere would reach
    every link). One loop with scalars: a compiled call per pair costs more than the bound.

    signs=True: out[k] is positive exactly where the bound is (squared distances less squared
    reaches, without square roots; an obstacle whose own bounding sphere is out of reach is not
    projected onto its box), for the discrete state check, which asks only that: the search's
    square roots were ~a tenth of its time (perf, MBM 1-25 x 2, 2-core EPYC)."""
    radius, kinds, first, second, ob_c, ob_r, ob_h, ob_radius = geometry[5:13]
    base_c, base_r, base_h, margin = geometry[13], geometry[14], geometry[15], geometry[17]
    for k in range(out.shape[0]):
        b, m, kind = first[k], second[k], kinds[k]
        if kind == CLOUD:  # the field's bound at the body's centre, less its reach (signs too)
            out[k] = field_bound(centre[b, 0], centre[b, 1], centre[b, 2], geometry[20], geometry[21]) - radius[b] - margin
            continue
        if kind == SELF:
            reach = radius[b] + radius[m] + margin
            squared = ((centre[b, 0] - centre[m, 0]) ** 2 + (centre[b, 1] - centre[m, 1]) ** 2
                       + (centre[b, 2] - centre[m, 2]) ** 2)
            out[k] = squared - reach * reach if signs else math.sqrt(squared) - reach
            continue
        if kind == SPHERE:
            reach = radius[b] + ob_radius[m] + margin
            squared = ((centre[b, 0] - ob_c[m, 0]) ** 2 + (centre[b, 1] - ob_c[m, 1]) ** 2
                       + (centre[b, 2] - ob_c[m, 2]) ** 2)
            out[k] = squared - reach * reach if signs else math.sqrt(squared) - reach
            continue
        reach = radius[b] + margin
        if kind == OBSTACLE:
            if signs:
                around = reach + ob_radius[m]  # the obstacle's bounding sphere first
                squared = ((centre[b, 0] - ob_c[m, 0]) ** 2 + (centre[b, 1] - ob_c[m, 1]) ** 2
                           + (centre[b, 2] - ob_c[m, 2]) ** 2)
                if squared > around * around:
                    out[k] = squared - around * around
                    continue
            squared = _point_box_squared(centre[b], ob_c[m], ob_r[m], ob_h[m])
        else:  # the base
            squared = _point_box_squared(centre[b], base_c, base_r, base_h)
        out[k] = squared - reach * reach if signs else math.sqrt(squared) - reach


@numba.njit(cache=True, inline="always")
def box_gap(k, geometry, rot, centre, rel, absr, t):
    """Pair k's box bound (box-box or sphere-box) with the bodies placed; rel, absr (3, 3) and
    t (3,) are scratch."""
    half, kinds, first, second, ob_c, ob_r, ob_h = geometry[4], geometry[6], geometry[7], geometry[8], geometry[9], \
        geometry[10], geometry[11]
    base_c, base_r, base_h, margin = geometry[13], geometry[14], geometry[15], geometry[17]
    b, m, kind = first[k], second[k], kinds[k]
    if kind == CLOUD:  # no box bound: the patches' hulls are the next level
        return -math.inf
    if kind == OBSTACLE:
        return _box_gap(centre[b], rot[b], half[b], ob_c[m], ob_r[m], ob_h[m], rel, absr, t) - margin
    if kind == SPHERE:
        return _point_box_distance(ob_c[m], centre[b], rot[b], half[b]) - ob_h[m, 0] - margin
    if kind == BASE:
        return _box_gap(centre[b], rot[b], half[b], base_c, base_r, base_h, rel, absr, t) - margin
    return _box_gap(centre[b], rot[b], half[b], centre[m], rot[m], half[m], rel, absr, t) - margin


@numba.njit(cache=True)
def state_gaps(q, geometry, enough, pos, rot, centre, out):
    """out[k]: a lower bound on pair k's distance; the cheap bounding-sphere bound where it
    already reaches enough[k], else the larger of it and the box bound."""
    rel, absr, t = np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    place_bodies(q, geometry, pos, rot, centre)
    sphere_gaps(geometry, centre, out)
    for k in range(out.shape[0]):
        if out[k] < enough[k]:
            out[k] = max(out[k], box_gap(k, geometry, rot, centre, rel, absr, t))


@numba.njit(cache=True)
def _gaps_batch(qs, geometry, enough, out):
    n_bodies = geometry[3].shape[0]
    pos, rot, centre = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3)), np.empty((n_bodies, 3))
    for n in range(qs.shape[0]):
        state_gaps(qs[n], geometry, enough, pos, rot, centre, out[n])


class Broadphase:
    """Box lower bounds on the distance of each checked pair, for one robot in one scene.

    pairs: (kind, first, second) per pair; first is a body index, second an obstacle index
    (OBSTACLE, SPHERE), 0 (BASE, CLOUD) or a later body's index (SELF). cloud: the scene's
    armfilter.exact.cloud.CloudShapes (None: no cloud); cloud_bodies the bodies checked against it.
    """

    def __init__(self, robot, obstacles, self_pairs: list[tuple[int, int]], base_bodies: list[int], cloud=None,
                 cloud_bodies: list[int] = ()):
        self.offsets, self.terms, _, self.tool = robot.kinematic_arrays()
        self.ref = np.array([b.reference_offset for b in robot.bodies], dtype=np.float64)
        self.half = np.array([b.extent for b in robot.bodies], dtype=np.float64) / 2
        n_bodies = len(robot.bodies)
        pairs = [(SPHERE if o.kind == "sphere" else OBSTACLE, b, m)
                 for b in range(n_bodies) for m, o in enumerate(obstacles)]
        pairs += [(CLOUD, b, 0) for b in (cloud_bodies if cloud is not None else ())]
        pairs += [(BASE, b, 0) for b in base_bodies]
        pairs += [(SELF, a, b) for a, b in self_pairs]
        self.pairs = pairs
        arr = np.array(pairs, dtype=np.int64).reshape(-1, 3)
        self.kinds, self.first, self.second = (np.ascontiguousarray(arr[:, i]) for i in range(3))
        self.ob_c = np.array([o.position for o in obstacles], dtype=np.float64).reshape(-1, 3)
        self.ob_r = np.array([o.rotation() for o in obstacles], dtype=np.float64).reshape(-1, 3, 3)
        self.ob_h = np.array([o.half_extents() if o.kind != "sphere" else (o.size[0],) * 3 for o in obstacles],
                             dtype=np.float64).reshape(-1, 3)
        lo, hi = robot.base_box if robot.base_box is not None else (np.zeros(3), np.zeros(3))
        self.base_c, self.base_h, self.base_r = (lo + hi) / 2, (hi - lo) / 2, np.eye(3)
        self.radius = np.linalg.norm(self.half, axis=1)  # bounding spheres of the boxes
        self.ob_radius = np.array([o.size[0] if o.kind == "sphere" else np.linalg.norm(h)
                                   for o, h in zip(obstacles, self.ob_h)], dtype=np.float64)
        self.base_radius = float(np.linalg.norm(self.base_h))
        self.inner = inner_spheres(robot)
        shapes = {"box": BOX_SHAPE, "cylinder": CYLINDER_SHAPE, "sphere": SPHERE_SHAPE}
        self.ob_shape = np.array([shapes[o.kind] for o in obstacles], dtype=np.int64)
        self.field, self.field_meta = EMPTY_FIELD if cloud is None else (cloud.field, cloud.meta)
        self._zero = np.zeros(len(pairs))
        self._pos, self._rot = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3))
        self._centre = np.empty((n_bodies, 3))

    @property
    def geometry(self) -> tuple:
        """The robot's kinematics, boxes and the pairs, then the bodies' inner spheres and the
        obstacles' shapes (armfilter.exact.inner), then the clouds' distance field and its meta
        (armfilter.exact.cloud.field_bound), as the compiled functions take them."""
        return (self.offsets, self.terms, self.tool, self.ref, self.half, self.radius, self.kinds, self.first,
                self.second, self.ob_c, self.ob_r, self.ob_h, self.ob_radius, self.base_c, self.base_r, self.base_h,
                self.base_radius, SHAPE_MARGIN, self.inner, self.ob_shape, self.field, self.field_meta)

    def gaps(self, q: np.ndarray, out: np.ndarray, enough: np.ndarray | None = None) -> np.ndarray:
        """(P,) lower bounds (metres) on each pair's distance at one state q (dof,) float64,
        written to `out`. Where a cheap bound already reaches enough[p] (default 0: the pair
        cannot collide), the tighter one is not computed."""
        state_gaps(q, self.geometry, self._zero if enough is None else enough, self._pos, self._rot, self._centre, out)
        return out

    @property
    def frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Body frame positions, rotations and box centres at the state of the last `gaps` call
        (views, overwritten by the next one)."""
        return self._pos, self._rot, self._centre

    def gaps_batch(self, qs: np.ndarray) -> np.ndarray:
        """(N, P) lower bounds for states qs (N, dof) float64 (enough = 0)."""
        out = np.empty((len(qs), len(self.pairs)))
        _gaps_batch(np.ascontiguousarray(qs, dtype=np.float64), self.geometry, self._zero, out)
        return out
