"""Tight lower bounds on the distance between the robot's links and everything they can hit.

Shapes: each link's convex hull (`Body.hulls`, pybullet's geometry for a mesh), each base link's
hull, and each obstacle primitive (box, sphere, cylinder). The distance of two convex shapes A
and B is found by GJK (Gilbert, Johnson and Keerthi 1988; van den Bergen, "Collision Detection
in Interactive 3D Environments", 4.3) on the Minkowski difference A - B, and what is returned is
never more than the distance, whatever the iteration reached: for any unit direction n,

    dist(A, B) >= min over z in A - B of n . z = -(h_A(-n) + h_B(n)),

with h the exact support functions (a maximum over hull vertices, closed forms for primitives).
GJK's iterate only chooses good directions n; the bound is the best such plane seen.
pybullet inflates each convex hull it makes of a URDF mesh by a collision margin
(`URDF_MESH_MARGIN`) and reports distances between the inflated shapes (its primitives are not
inflated); the bound takes each hull's margin off, and `HULL_TOLERANCE` more for the rounding
of both computations. Tested against pybullet's closest points on every built-in robot.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numba
import numpy as np

from armfilter.exact.broadphase import body_frames

HULL, BOX, BALL, CYLINDER, POINTS, GROUP = 0, 1, 2, 3, 4, 5
"""Shape kinds: vertex hull, box (half sizes), sphere (radius), cylinder (radius, half height; axis
z), a cloud's patch (the hull of its points, scanned). Every shape's params[3:6] is the centre of
a sphere around it in its own frame and params[6] that sphere's radius, and a hull's params[:3] the
half sizes of its box about that centre (its frame's axes): a hull-patch pair whose spheres, or
the hull's box and the patch's sphere, are farther apart than the bound asked for is answered
without GJK. A group of patches
(GROUP: params[1] how many shape pairs after it it covers) is not a shape but a skip in a pair's
list: far from the hull, every pair it covers is passed over."""

PATCH_MET = 1.0
"""Metres: the bound of a hull that meets a patch's hull, a lower bound on the distance to its
balls (no ball reaches a metre into a link), not -inf: the hulls meeting proves nothing about the
balls, so the pair is measured (the checker's pybullet probes), not taken as colliding."""

SPHERE_COLUMNS = 7
"""params' columns: a primitive's three sizes, then the bounding sphere's centre and radius."""

URDF_MESH_MARGIN = 0.001
"""Metres: pybullet's collision margin of the convex hull of a URDF mesh (its URDF importer's
default), by which it inflates the hull; taken off per robot hull, primitives or not."""

HULL_TOLERANCE = 0.0002
"""Metres taken off every bound on top of the margins."""

MAX_ITERATIONS = 64
TOLERANCE = 1e-5
"""GJK stops when its upper bound (the iterate's length) is within this (metres, plus 1e-3 of
the distance) of its lower bound."""


@numba.njit(cache=True, inline="always")
def _support(s, kinds, verts, starts, ends, nbr_start, nbr, warm, slot, params, cs, rs, dx, dy, dz, out):
    """out: the point of shape s (world pose cs[s], rs[s]) farthest along direction d. A hull is
    searched by hill climbing on its edge graph from warm[slot], the last answer for the same
    shape pair and side (on a convex polytope a vertex no neighbour improves on is the farthest),
    or scanned when it has none. A slot per shape pair, not per shape: the directions one pair
    asks for change little from state to state, those of the pairs sharing a shape do not.
    (Whole arrays and an index, not row views: a view per call costs more than the search.)"""
    kind, start, end = kinds[s], starts[s], ends[s]
    lx = rs[s, 0, 0] * dx + rs[s, 1, 0] * dy + rs[s, 2, 0] * dz
    ly = rs[s, 0, 1] * dx + rs[s, 1, 1] * dy + rs[s, 2, 1] * dz
    lz = rs[s, 0, 2] * dx + rs[s, 1, 2] * dy + rs[s, 2, 2] * dz
    if kind == HULL or kind == POINTS:
        k = warm[slot]
        best = verts[k, 0] * lx + verts[k, 1] * ly + verts[k, 2] * lz
        if nbr_start[start] == nbr_start[end]:  # no edge graph: every vertex
            for i in range(start, end):
                v = verts[i, 0] * lx + verts[i, 1] * ly + verts[i, 2] * lz
                if v > best:
                    best, k = v, i
        else:
            moved = True
            while moved:
                moved, here = False, k
                for e in range(nbr_start[here], nbr_start[here + 1]):
                    i = nbr[e]
                    v = verts[i, 0] * lx + verts[i, 1] * ly + verts[i, 2] * lz
                    if v > best:
                        best, k, moved = v, i, True
        warm[slot] = k
        x, y, z = verts[k, 0], verts[k, 1], verts[k, 2]
    elif kind == BOX:
        x = params[s, 0] if lx >= 0 else -params[s, 0]
        y = params[s, 1] if ly >= 0 else -params[s, 1]
        z = params[s, 2] if lz >= 0 else -params[s, 2]
    elif kind == BALL:
        norm, radius = math.sqrt(lx * lx + ly * ly + lz * lz), params[s, 0]
        x, y, z = (radius * lx / norm, radius * ly / norm, radius * lz / norm) if norm > 0 else (0.0, 0.0, 0.0)
    else:
        radial, radius = math.sqrt(lx * lx + ly * ly), params[s, 0]
        x, y = (radius * lx / radial, radius * ly / radial) if radial > 0 else (0.0, 0.0)
        z = params[s, 1] if lz >= 0 else -params[s, 1]
    for a in range(3):
        out[a] = cs[s, a] + rs[s, a, 0] * x + rs[s, a, 1] * y + rs[s, a, 2] * z


@numba.njit(cache=True)
def _solve(g, rhs, m):
    """Solves the m x m system g x = rhs in place (rhs becomes x); False when singular."""
    for col in range(m):
        piv = col
        for row in range(col + 1, m):
            if abs(g[row, col]) > abs(g[piv, col]):
                piv = row
        if abs(g[piv, col]) < 1e-14:
            return False
        if piv != col:
            for k in range(m):
                g[col, k], g[piv, k] = g[piv, k], g[col, k]
            rhs[col], rhs[piv] = rhs[piv], rhs[col]
        for row in range(col + 1, m):
            f = g[row, col] / g[col, col]
            for k in range(col, m):
                g[row, k] -= f * g[col, k]
            rhs[row] -= f * rhs[col]
    for col in range(m - 1, -1, -1):
        s = rhs[col]
        for k in range(col + 1, m):
            s -= g[col, k] * rhs[k]
        rhs[col] = s / g[col, col]
    return True


@numba.njit(cache=True, inline="always")
def _holds_origin(w) -> bool:
    """Whether the tetrahedron w[:4] holds the origin (its barycentric coordinates by Cramer's
    rule, all >= 0): the usual end of GJK on intersecting shapes, decided without the face
    search of _closest_on_simplex (which costs about ten times more). False when w is flat."""
    ax, ay, az = w[1, 0] - w[0, 0], w[1, 1] - w[0, 1], w[1, 2] - w[0, 2]
    bx, by, bz = w[2, 0] - w[0, 0], w[2, 1] - w[0, 1], w[2, 2] - w[0, 2]
    cx, cy, cz = w[3, 0] - w[0, 0], w[3, 1] - w[0, 1], w[3, 2] - w[0, 2]
    px, py, pz = -w[0, 0], -w[0, 1], -w[0, 2]
    det = ax * (by * cz - bz * cy) - ay * (bx * cz - bz * cx) + az * (bx * cy - by * cx)
    if abs(det) < 1e-18:
        return False
    l1 = (px * (by * cz - bz * cy) - py * (bx * cz - bz * cx) + pz * (bx * cy - by * cx)) / det
    l2 = (ax * (py * cz - pz * cy) - ay * (px * cz - pz * cx) + az * (px * cy - py * cx)) / det
    l3 = (ax * (by * pz - bz * py) - ay * (bx * pz - bz * px) + az * (bx * py - by * px)) / det
    return l1 >= 0.0 and l2 >= 0.0 and l3 >= 0.0 and l1 + l2 + l3 <= 1.0


@numba.njit(cache=True, inline="always")
def _keep(w, i, j) -> int:
    """Reduces the simplex to its row i, and j after it if j > i (j < 0: row i alone); returns
    how many rows it keeps."""
    for a in range(3):
        w[0, a] = w[i, a]
        if j > i:
            w[1, a] = w[j, a]
    return 2 if j > i else 1


@numba.njit(cache=True, inline="always")
def _closest_on_segment(w, v) -> int:
    """_closest_on_simplex for n = 2, in closed form."""
    ex, ey, ez = w[1, 0] - w[0, 0], w[1, 1] - w[0, 1], w[1, 2] - w[0, 2]
    ee = ex * ex + ey * ey + ez * ez
    t = -(w[0, 0] * ex + w[0, 1] * ey + w[0, 2] * ez) / ee if ee > 0.0 else 1.0
    if t >= 1.0:
        v[0], v[1], v[2] = w[1, 0], w[1, 1], w[1, 2]
        return _keep(w, 1, -1)
    if t <= 0.0:
        v[0], v[1], v[2] = w[0, 0], w[0, 1], w[0, 2]
        return 1
    v[0], v[1], v[2] = w[0, 0] + t * ex, w[0, 1] + t * ey, w[0, 2] + t * ez
    return 2


@numba.njit(cache=True, inline="always")
def _toward_origin(abx, aby, abz, acx, acy, acz, px, py, pz):
    """The edges AB and AC dotted with the vector from P to the origin: (-AB.P, -AC.P)."""
    return -(abx * px + aby * py + abz * pz), -(acx * px + acy * py + acz * pz)


@numba.njit(cache=True, inline="always")
def _closest_on_triangle(w, v) -> int:
    """_closest_on_simplex for n = 3, in closed form: the Voronoi regions of the triangle's
    vertices, edges and face (Ericson, Real-Time Collision Detection, 5.1.5), for the origin."""
    ax, ay, az = w[0, 0], w[0, 1], w[0, 2]
    bx, by, bz = w[1, 0], w[1, 1], w[1, 2]
    cx, cy, cz = w[2, 0], w[2, 1], w[2, 2]
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    d1, d2 = _toward_origin(abx, aby, abz, acx, acy, acz, ax, ay, az)
    if d1 <= 0.0 and d2 <= 0.0:
        v[0], v[1], v[2] = ax, ay, az
        return 1
    d3, d4 = _toward_origin(abx, aby, abz, acx, acy, acz, bx, by, bz)
    if d3 >= 0.0 and d4 <= d3:
        v[0], v[1], v[2] = bx, by, bz
        return _keep(w, 1, -1)
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        v[0], v[1], v[2] = ax + t * abx, ay + t * aby, az + t * abz
        return 2
    d5, d6 = _toward_origin(abx, aby, abz, acx, acy, acz, cx, cy, cz)
    if d6 >= 0.0 and d5 <= d6:
        v[0], v[1], v[2] = cx, cy, cz
        return _keep(w, 2, -1)
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        v[0], v[1], v[2] = ax + t * acx, ay + t * acy, az + t * acz
        return _keep(w, 0, 2)
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v[0], v[1], v[2] = bx + t * (cx - bx), by + t * (cy - by), bz + t * (cz - bz)
        return _keep(w, 1, 2)
    total = va + vb + vc
    if total <= 0.0:  # a degenerate (flat) triangle: the newest point
        v[0], v[1], v[2] = cx, cy, cz
        return _keep(w, 2, -1)
    s, t = vb / total, vc / total
    v[0], v[1], v[2] = ax + s * abx + t * acx, ay + s * aby + t * acy, az + s * abz + t * acz
    return 3


@numba.njit(cache=True)
def _closest_on_simplex(w, n, v, g, rhs, lam, idx):
    """The point v of the simplex w[:n] (n <= 4) nearest the origin; w is reduced to the
    smallest face that holds it: in closed form for a segment or a triangle (Voronoi regions),
    for a tetrahedron by Johnson's sub-algorithm, where only the faces that hold the newest
    point w[n - 1] are tried: the previous simplex's nearest point was nearest among the others,
    so the new nearest face holds the new point (van den Bergen, 4.3.3). Returns the new n.
    g (3, 3), rhs (3,), lam (4,) and idx (4,) int are scratch."""
    if n == 1:
        v[0], v[1], v[2] = w[0, 0], w[0, 1], w[0, 2]
        return 1
    if n == 2:
        return _closest_on_segment(w, v)
    if n == 3:
        return _closest_on_triangle(w, v)
    if _holds_origin(w):
        v[0] = v[1] = v[2] = 0.0
        return 4
    best, best_mask = 1e300, 0
    bx, by, bz = 0.0, 0.0, 0.0
    for mask in range(1 << (n - 1), 1 << n):
        m = 0
        for i in range(n):
            if mask >> i & 1:
                idx[m] = i
                m += 1
        o = idx[0]
        ok = True
        if m == 1:
            lam[0] = 1.0
        else:
            for i in range(m - 1):
                ei = idx[i + 1]
                rhs[i] = -((w[ei, 0] - w[o, 0]) * w[o, 0] + (w[ei, 1] - w[o, 1]) * w[o, 1]
                           + (w[ei, 2] - w[o, 2]) * w[o, 2])
                for j in range(m - 1):
                    ej = idx[j + 1]
                    g[i, j] = ((w[ei, 0] - w[o, 0]) * (w[ej, 0] - w[o, 0]) + (w[ei, 1] - w[o, 1]) * (w[ej, 1] - w[o, 1])
                               + (w[ei, 2] - w[o, 2]) * (w[ej, 2] - w[o, 2]))
            if not _solve(g, rhs, m - 1):
                continue
            lam[0] = 1.0
            for i in range(m - 1):
                lam[i + 1] = rhs[i]
                lam[0] -= rhs[i]
            for i in range(m):
                if lam[i] < 0.0:
                    ok = False
        if not ok:
            continue
        x = y = z = 0.0
        for i in range(m):
            x += lam[i] * w[idx[i], 0]
            y += lam[i] * w[idx[i], 1]
            z += lam[i] * w[idx[i], 2]
        norm = x * x + y * y + z * z
        if norm < best:
            best, best_mask, bx, by, bz = norm, mask, x, y, z
    if best_mask == 0:  # numerically degenerate: keep the newest point
        best_mask = 1 << (n - 1)
        bx, by, bz = w[n - 1, 0], w[n - 1, 1], w[n - 1, 2]
    k = 0
    for i in range(n):
        if best_mask >> i & 1:
            for a in range(3):
                w[k, a] = w[i, a]
            k += 1
    v[0], v[1], v[2] = bx, by, bz
    return k


@numba.njit(cache=True)
def _shape_bound(a, b, kinds, verts, starts, ends, nbr_start, nbr, warm, slot, params, cs, rs, stop_at, floor,
                 direction, w, v, pa, pb_, g, rhs, lam, idx):
    """A lower bound on the distance between shapes a and b at poses cs, rs, -inf when GJK proves
    that they intersect; GJK stops as soon as the bound reaches stop_at, or the distance is
    known to be below floor (the caller then measures it otherwise). It starts from `direction` (this shape pair's last iterate, zero at
    first: then the centres' difference) and leaves its last iterate there; slot: the shape pair's
    index (its supports start from warm[2 slot], warm[2 slot + 1]). w (4, 3), v, pa,
    pb_ (3,) and the rest are scratch."""
    for i in range(3):
        v[i] = direction[i]
    if v[0] * v[0] + v[1] * v[1] + v[2] * v[2] <= 1e-24:
        for i in range(3):
            v[i] = cs[a, i] - cs[b, i] + 1e-9
    n, bound = 0, -1e300
    for it in range(MAX_ITERATIONS):
        vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
        if vv <= 1e-24:  # the origin is in A - B: the shapes touch
            bound = -math.inf
            break
        vn = math.sqrt(vv)
        _support(a, kinds, verts, starts, ends, nbr_start, nbr, warm, 2 * slot, params, cs, rs, -v[0], -v[1], -v[2],
                 pa)
        _support(b, kinds, verts, starts, ends, nbr_start, nbr, warm, 2 * slot + 1, params, cs, rs, v[0], v[1], v[2],
                 pb_)
        plane = (v[0] * (pa[0] - pb_[0]) + v[1] * (pa[1] - pb_[1]) + v[2] * (pa[2] - pb_[2])) / vn
        bound = max(bound, plane)
        if bound >= stop_at:
            break
        # |v| bounds the distance from above once v is a point of A - B (from the second step on)
        if it > 0 and (vn <= floor or vn - bound <= TOLERANCE + 1e-3 * vn):
            break
        for i in range(3):
            w[n, i] = pa[i] - pb_[i]
        n = _closest_on_simplex(w, n + 1, v, g, rhs, lam, idx)
        if n == 4:  # the origin is inside the tetrahedron
            bound = -math.inf
            break
    for i in range(3):
        direction[i] = v[i]
    return bound


@numba.njit(cache=True)
def place_shapes(frame, pos, rot, cs, rs):
    """World poses cs, rs of the shapes that ride on a body (frame >= 0; the others keep theirs),
    from the body frames pos, rot."""
    for s in range(frame.shape[0]):
        f = frame[s]
        if f >= 0:
            for a in range(3):
                cs[s, a] = pos[f, a]
                for b in range(3):
                    rs[s, a, b] = rot[f, a, b]


@numba.njit(cache=True)
def scratch():
    """Work space of pair_bound."""
    return (np.empty((4, 3)), np.empty(3), np.empty(3), np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(4),
            np.empty(4, dtype=np.int64))


@numba.njit(cache=True, inline="always")
def pair_bound(p, stop_at, floor, geometry, cs, rs, work):
    """A lower bound (pybullet's margins taken off) on pair p's distance, the smallest over its
    shape pairs; refined only until it reaches stop_at, and only while the distance may be
    above floor. -inf: two of its hulls intersect, so the pair collides for pybullet too (it
    inflates hulls by their margin, so its distance is then at most minus that margin); a cloud's
    patch met gives -PATCH_MET instead. geometry: HullBounds.geometry; cs, rs: the shapes' poses; work: scratch()."""
    sub_start, subs, sub_margin, dirs, kinds, verts, starts, ends, nbr_start, nbr, warm, params = geometry
    w, v, pa, pb_, g, rhs, lam, idx = work
    best = 1e300
    k, end = sub_start[p], sub_start[p + 1]
    placed, cx, cy, cz = -1, 0.0, 0.0, 0.0  # the hull whose sphere centre (cx, cy, cz) is placed
    while k < end:
        m = sub_margin[k] + HULL_TOLERANCE
        a, b = subs[k, 0], subs[k, 1]
        kind = kinds[b]
        limit = stop_at
        if kind == POINTS or kind == GROUP:  # a cloud's patch or group: bounding spheres first
            # the pair's bound is the smallest over its patches: one no nearer than the smallest so
            # far need not be refined past it
            limit = min(stop_at, best)
            if a != placed:  # once per hull: a pair's list runs through one hull's patches at a time
                ox, oy, oz = params[a, 3], params[a, 4], params[a, 5]
                cx = cs[a, 0] + rs[a, 0, 0] * ox + rs[a, 0, 1] * oy + rs[a, 0, 2] * oz
                cy = cs[a, 1] + rs[a, 1, 0] * ox + rs[a, 1, 1] * oy + rs[a, 1, 2] * oz
                cz = cs[a, 2] + rs[a, 2, 0] * ox + rs[a, 2, 1] * oy + rs[a, 2, 2] * oz
                placed = a
            far = params[a, 6] + params[b, 6] + m + max(limit, 0.0)
            dx, dy, dz = cs[b, 0] - cx, cs[b, 1] - cy, cs[b, 2] - cz
            squared = dx * dx + dy * dy + dz * dz
            if squared >= far * far:
                best = min(best, math.sqrt(squared) - params[a, 6] - params[b, 6] - m)
                k += 1 + (int(params[b, 1]) if kind == GROUP else 0)
                continue
            # then the hull's box (its frame's axes) against the patch's or group's sphere
            ex = max(abs(rs[a, 0, 0] * dx + rs[a, 1, 0] * dy + rs[a, 2, 0] * dz) - params[a, 0], 0.0)
            ey = max(abs(rs[a, 0, 1] * dx + rs[a, 1, 1] * dy + rs[a, 2, 1] * dz) - params[a, 1], 0.0)
            ez = max(abs(rs[a, 0, 2] * dx + rs[a, 1, 2] * dy + rs[a, 2, 2] * dz) - params[a, 2], 0.0)
            far = params[b, 6] + m + max(limit, 0.0)
            squared = ex * ex + ey * ey + ez * ez
            if squared >= far * far:
                best = min(best, math.sqrt(squared) - params[b, 6] - m)
                k += 1 + (int(params[b, 1]) if kind == GROUP else 0)
                continue
            if kind == GROUP:  # near: into its members
                k += 1
                continue
        d = _shape_bound(a, b, kinds, verts, starts, ends, nbr_start, nbr, warm, k, params, cs, rs,
                         limit + m, floor + m, dirs[k], w, v, pa, pb_, g, rhs, lam, idx) - m
        if d == -np.inf and kind == POINTS:  # a patch's hull met: its balls may not be; to be measured
            d = -PATCH_MET
        best = min(best, d)
        if best == -np.inf:  # intersecting hulls: the other shape pairs cannot change the answer
            break
        k += 1
    return best


@numba.njit(cache=True)
def _pair_bounds(q, pairs, stop_at, floor, geometry, kinematics, frame, pos, rot, cs, rs, out):
    offsets, terms, tool, n_bodies = kinematics
    body_frames(q, offsets, terms, tool, n_bodies, pos, rot)
    place_shapes(frame, pos, rot, cs, rs)
    work = scratch()
    for i in range(pairs.shape[0]):
        out[i] = pair_bound(pairs[i], stop_at[i], floor[i], geometry, cs, rs, work)


def hull_edges(verts: np.ndarray) -> list[list[int]]:
    """Per vertex of a convex hull's vertex set, its neighbours along the hull's triangulated
    facets (edges inside a facet included: a superset of the polytope's edges keeps hill
    climbing exact); no neighbours at all where qhull finds no hull (flat geometry)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        triangles = ConvexHull(verts).simplices
    except (QhullError, ValueError):
        return [[] for _ in verts]
    neighbours = [set() for _ in verts]
    for tri in triangles:
        for i in tri:
            neighbours[i].update(int(j) for j in tri if j != i)
    if any(not n for n in neighbours):  # a point qhull left inside: scan instead
        return [[] for _ in verts]
    return [sorted(n) for n in neighbours]


@lru_cache(maxsize=8)
def _robot_hulls(robot) -> tuple:
    """The robot's hull shapes, worked out once per robot (not per checker or scene): per shape
    its link and body (-1: a base link), each shape's first vertex (one more at the end), all
    vertices stacked, and the hulls' edge graph in compressed rows over those vertices."""
    shapes = [(name, b, hull) for b, body in enumerate(robot.bodies) for name, hull in zip(body.links, body.hulls)
              if len(hull)]
    shapes += [(name, -1, hull) for name, hull in zip(robot.base_links, robot.base_hulls) if len(hull)]
    starts = np.cumsum([0] + [len(hull) for _, _, hull in shapes]).astype(np.int64)
    rows = [[int(j + first) for j in row] for first, (_, _, hull) in zip(starts, shapes) for row in hull_edges(hull)]
    nbr_start = np.cumsum([0] + [len(row) for row in rows]).astype(np.int64)
    nbr = np.array([j for row in rows for j in row], dtype=np.int64)
    verts = np.ascontiguousarray(np.concatenate([hull for _, _, hull in shapes] + [np.zeros((1, 3))]))
    return [(name, b) for name, b, _ in shapes], starts, verts, nbr_start, nbr


class HullBounds:
    """Lower bounds on the distance of checked pairs, one robot in one scene.

    The robot's hulls are shapes from the start (`link` finds a link's); `set_obstacles` adds a
    scene's, `set_pairs` says which shape pairs make up each checked pair (its distance is their
    smallest); `bounds` answers for one state, the compiled callers take `geometry` and `poses`.
    """

    def __init__(self, robot):
        self.offsets, self.terms, _, self.tool = robot.kinematic_arrays()
        self.n_bodies = len(robot.bodies)
        shapes, starts, self.verts, self.nbr_start, self.nbr = _robot_hulls(robot)
        self._links = {name: s for s, (name, _) in enumerate(shapes)}
        spheres = []
        for a, b in zip(starts[:-1], starts[1:]):
            v = self.verts[a:b]
            c = (v.min(axis=0) + v.max(axis=0)) / 2
            half, reach = (v.max(axis=0) - v.min(axis=0)) / 2, float(np.linalg.norm(v - c, axis=1).max())
            spheres.append(np.array([*half, *c, reach]))
        self._kinds, self._params = [HULL] * len(shapes), spheres
        self._frame = [b for _, b in shapes]
        self._starts, self._ends = list(starts[:-1]), list(starts[1:])
        self._fixed_c, self._fixed_r = [np.zeros(3)] * len(shapes), [np.eye(3)] * len(shapes)
        self._robot_shapes = len(shapes)
        self._robot_verts, self._robot_nbr_start = self.verts, self.nbr_start
        self._margins = [URDF_MESH_MARGIN] * len(shapes)

    def link(self, name: str) -> int:
        """The shape index of a link (a body link or a base link) with geometry."""
        return self._links[name]

    def set_obstacles(self, obstacles, cloud=None) -> list[int]:
        """Replace the obstacles; returns their shape indices (as `obstacles`). An obstacle is a
        primitive: no vertices. A cloud's patches (armfilter.exact.cloud.CloudShapes) follow them
        as POINTS shapes, their points appended to the vertex arrays, then their groups (GROUP);
        `patches` holds both in the order a hull's list of shape pairs takes them
        (CloudShapes.order)."""
        for lst in (self._kinds, self._params, self._frame, self._starts, self._ends, self._fixed_c, self._fixed_r,
                    self._margins):
            del lst[self._robot_shapes:]
        kinds = {"box": BOX, "sphere": BALL, "cylinder": CYLINDER}
        robot_verts = len(self._robot_verts) - 1  # the last row is the primitives' (no vertices)
        extra = 0 if cloud is None else cloud.n_points
        no_vertices = robot_verts + extra
        for o in obstacles:
            kind = kinds[o.kind]
            self._kinds.append(kind)
            size = (o.half_extents() if kind == BOX else np.array([o.size[0], 0.0, 0.0]) if kind == BALL
                    else np.array([o.size[0], o.size[1] / 2, 0.0]))
            self._params.append(np.array([*size, 0.0, 0.0, 0.0, float(np.linalg.norm(o.half_extents()))]))
            self._frame.append(-1)
            self._starts.append(no_vertices)
            self._ends.append(no_vertices)
            self._fixed_c.append(np.asarray(o.position, dtype=np.float64))
            self._fixed_r.append(o.rotation())
            self._margins.append(0.0)
        obstacle_shapes = list(range(self._robot_shapes, len(self._kinds)))
        self.patches = np.zeros(0, dtype=np.int64)
        self._cloud = None
        if cloud is None:
            self.verts, self.nbr_start = self._robot_verts, self._robot_nbr_start
            return obstacle_shapes
        self.verts = np.ascontiguousarray(np.concatenate([self._robot_verts[:-1], cloud.points, np.zeros((1, 3))]))
        # no edge graph for a patch's points: their supports are a scan
        self.nbr_start = np.concatenate([self._robot_nbr_start,
                                         np.full(extra + 1, self._robot_nbr_start[-1], dtype=np.int64)])
        # the patches, then their groups (each a skip over what it covers in `patches`), as arrays
        n, g = len(cloud.centres), len(cloud.groups)
        first, groups = len(self._kinds), len(self._kinds) + n
        params = np.zeros((n + g, SPHERE_COLUMNS))
        params[:n, 6] = cloud.reach
        if g:
            params[n:, 1] = [count for _, _, count, _ in cloud.groups]
            params[n:, 6] = [reach for _, reach, _, _ in cloud.groups]
        centres = np.concatenate([cloud.centres, np.array([c for c, _, _, _ in cloud.groups]).reshape(-1, 3)])
        self._cloud = (np.r_[np.full(n, POINTS), np.full(g, GROUP)], params, np.full(n + g, -1),
                       np.r_[robot_verts + cloud.starts[:-1], np.full(g, no_vertices)],
                       np.r_[robot_verts + cloud.starts[1:], np.full(g, no_vertices)], centres,
                       np.broadcast_to(np.eye(3), (n + g, 3, 3)), np.r_[cloud.radius, np.full(g, cloud.radius.max())])
        order = np.asarray(cloud.order, dtype=np.int64)
        self.patches = np.where(order >= 0, first + order, groups - order - 1)
        return obstacle_shapes

    def set_pairs(self, pairs: list[list[tuple[int, int]]]) -> None:
        """pairs[p]: the shape pairs (a, b) of pair p (a list, or a (k, 2) array); its distance is their
        smallest."""
        listed = (self._kinds, self._params, self._frame, self._starts, self._ends, self._fixed_c, self._fixed_r,
                  self._margins)
        shapes = [np.array(lst) for lst in listed]  # the robot's and the obstacles' shapes, then the cloud's
        if self._cloud is not None:
            shapes = [np.concatenate([own, block]) for own, block in zip(shapes, self._cloud)]
        kinds, params, frame, starts, ends, fixed_c, fixed_r, margin = shapes
        self.starts, self.ends = starts.astype(np.int64), ends.astype(np.int64)
        self.kinds, self.frame = kinds.astype(np.int64), frame.astype(np.int64)
        self.params = np.ascontiguousarray(params.reshape(-1, SPHERE_COLUMNS), dtype=np.float64)
        subs = [np.asarray(s, dtype=np.int64).reshape(-1, 2) for s in pairs]  # lists, or (k, 2) arrays
        self.sub_start = np.concatenate([[0], np.cumsum([len(s) for s in subs])]).astype(np.int64)
        self.subs = np.concatenate(subs) if subs else np.zeros((0, 2), dtype=np.int64)
        self._warm = np.ascontiguousarray(self.starts[self.subs].ravel())  # per shape pair: each side's last support
        margin = margin.astype(np.float64)  # a robot hull's mesh margin, a patch's ball radius
        self.sub_margin = margin[self.subs].sum(axis=1) if len(self.subs) else np.zeros(0)
        self._pos, self._rot = np.empty((self.n_bodies, 3)), np.empty((self.n_bodies, 3, 3))
        self._cs = np.ascontiguousarray(fixed_c.reshape(-1, 3), dtype=np.float64)  # shapes on bodies: set per state
        self._rs = np.ascontiguousarray(fixed_r.reshape(-1, 3, 3), dtype=np.float64)
        self._dirs = np.zeros((len(self.subs), 3))  # each shape pair's last GJK iterate

    def forget_warm_starts(self) -> None:
        """Start every support search and GJK iteration afresh (in place: the compiled calls'
        cached argument tuples hold these arrays)."""
        self._warm[:] = self.starts[self.subs].ravel()
        self._dirs[:] = 0.0

    @property
    def geometry(self) -> tuple:
        """The shape pairs and shapes, as the compiled functions take them."""
        return (self.sub_start, self.subs, self.sub_margin, self._dirs, self.kinds, self.verts, self.starts, self.ends, self.nbr_start,
                self.nbr, self._warm, self.params)

    @property
    def poses(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per shape: the body it rides on (-1: fixed), and its world position and rotation
        (the fixed ones' are set, the others' are written by place_shapes)."""
        return self.frame, self._cs, self._rs

    def bounds(self, q: np.ndarray, pairs: np.ndarray, stop_at: np.ndarray, floor: np.ndarray | None = None) -> np.ndarray:
        """Lower bounds (metres) on the distances of `pairs` (indices) at state q (dof,)
        float64, as far as they decide whether each pair is at least stop_at away (per pair);
        a bound is refined below stop_at only while the distance may be above floor (default:
        stop_at; floor -inf and stop_at inf give the tightest bound)."""
        pairs = np.asarray(pairs, dtype=np.int64)
        stop_at = np.asarray(stop_at, dtype=np.float64)
        out = np.empty(len(pairs))
        floor = stop_at if floor is None else np.asarray(floor, dtype=np.float64)
        kinematics = (self.offsets, self.terms, self.tool, self.n_bodies)
        _pair_bounds(np.asarray(q, dtype=np.float64), pairs, stop_at, floor, self.geometry, kinematics, self.frame,
                     self._pos, self._rot, self._cs, self._rs, out)
        return out
