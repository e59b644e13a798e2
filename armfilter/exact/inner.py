"""Spheres inside each body's collision hulls: cheap proofs that a state collides.

A sphere wholly inside one of a body's convex hulls that meets an obstacle means the hull meets
it too, so the pair collides for the hull bound (armfilter.exact.hulls: its lower bound is then
at most 0) and for pybullet, whose shapes hold the hulls. The search's state check
(armfilter.planning.rrt_connect.motion_free) tries them before GJK on a body-obstacle pair its
boxes cannot clear: GJK on intersecting hulls is its dearest step (~2.1 us a call, against ~0.2
us for a pair it clears, in MotionBenchMaker searches, 2-core EPYC), and in a prototype the
spheres found ~80% of those pairs colliding. They decide nothing else (a pair they miss goes on to GJK), so the
check's answers are the hull bounds'. The test itself is written out in motion_free's loop over
pairs: an inlined helper taking the arrays costs their reference counts per call (with one, the
state check took twice as long).
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np

INNER_SPHERES = 8
"""Spheres per hull: the largest that fits, then each next the largest whose centre lies outside
the ones chosen (so they spread along an elongated link). Eight per hull found 80% of the
body-obstacle pairs that GJK found intersecting in MotionBenchMaker searches (Panda, problems
1-25 x 2 seeds; measured with cylinders taken as their boxes)."""

BODY_SPHERES = 16
"""At most this many per body, the largest (a body made of many small hulls, as the xArm7's
links, would otherwise test dozens of small spheres before each GJK call)."""

CANDIDATES = 4000
"""About how many grid points inside a hull's bounding box are tried as centres."""


def _hull_spheres(vertices: np.ndarray) -> list[tuple[np.ndarray, float]]:
    """Up to INNER_SPHERES (centre, radius) inside the convex hull of `vertices` (none where
    qhull finds no volume)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        facets = ConvexHull(vertices).equations  # unit normal n, offset d: n . x + d <= 0 inside
    except (QhullError, ValueError):
        return []
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    step = float(np.prod(hi - lo) / CANDIDATES) ** (1 / 3)
    axes = [np.arange(lo[i] + step / 2, hi[i], step) for i in range(3)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    radii = -(points @ facets[:, :3].T + facets[:, 3]).max(axis=1)  # distance to the nearest facet
    points, radii = points[radii > 0], radii[radii > 0]
    chosen: list[tuple[np.ndarray, float]] = []
    open_ = np.ones(len(points), dtype=bool)
    while len(chosen) < INNER_SPHERES and open_.any():
        i = int(np.argmax(np.where(open_, radii, -1.0)))
        chosen.append((points[i], float(radii[i])))
        open_ &= np.linalg.norm(points - points[i], axis=1) > radii[i]
    return chosen


@lru_cache(maxsize=8)
def inner_spheres(robot) -> np.ndarray:
    """(n_bodies, K, 4): per body its spheres inside its collision hulls, centre (in the body's
    frame) and radius, followed by rows of radius 0 (none); worked out once per robot (~0.1 s
    for the Panda)."""
    per_body = [sorted((s for hull in body.hulls if len(hull) >= 4 for s in _hull_spheres(np.asarray(hull))),
                       key=lambda s: -s[1])[:BODY_SPHERES] for body in robot.bodies]
    out = np.zeros((len(per_body), max([len(s) for s in per_body] + [1]), 4))
    for b, spheres in enumerate(per_body):
        for k, (c, r) in enumerate(spheres):
            out[b, k, :3], out[b, k, 3] = c, r
    return out


BOX_SHAPE, CYLINDER_SHAPE, SPHERE_SHAPE = 0, 1, 2
"""An obstacle's true shape, for the inner-sphere test (the broadphase keeps each one's bounding
box): a cylinder has radius half_extents[0] and half length half_extents[2] along its z, a ball
radius half_extents[0]."""
