"""Inner spheres (armfilter.exact.inner) against Delaunay point location: every one lies inside
one of its body's collision hulls. (That the search's state check, which uses them, answers as
the hull bounds do is tested in test_compiled.)"""
import numpy as np
from scipy.spatial import Delaunay

from armfilter.exact.inner import inner_spheres


def test_every_inner_sphere_lies_inside_one_of_its_bodys_hulls(any_robot):
    spheres = inner_spheres(any_robot)
    rng = np.random.default_rng(0)
    directions = rng.normal(size=(300, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    for b, body in enumerate(any_robot.bodies):
        hulls = [Delaunay(h) for h in body.hulls if len(h) >= 4]
        used = spheres[b, :, 3] > 0
        assert used[0] and used[:used.sum()].all(), f"{body.name}: its spheres first, then rows of radius 0"
        for c, r in zip(spheres[b, used, :3], spheres[b, used, 3]):
            surface = c + r * directions
            assert any((h.find_simplex(surface) >= 0).all() for h in hulls), (body.name, c, r)
