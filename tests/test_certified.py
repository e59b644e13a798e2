"""The fast exact primitives against independent references: box bounds vs pybullet's closest
points, the motion bound vs brute-force point displacements, yes/no answers vs depths."""
import numpy as np
import pybullet as pb
import pytest
import torch
from conftest import mbm_dir

from armfilter.exact import ExactChecker
from armfilter.exact.motion_bound import body_joint, joint_radii
from armfilter.robots.model import InvalidStateError
from armfilter.scenes import Scene, read_scene


def scenes(robot):
    out = [Scene.random(3), Scene.random(8)]
    root = mbm_dir()
    if root is not None:
        out.append(read_scene(root / "bookshelf_tall" / "scene0001.yaml"))
    return out


def surface_points(checker, b):
    """World points of body b's pybullet collision shapes at the current state: the vertices
    pybullet reports for its meshes, the corners of its boxes."""
    world, pts = checker.world, []
    for link in checker._body_links[b]:
        state = pb.getLinkState(world.robot_id, link, physicsClientId=world.client) if link >= 0 else None
        pos, orn = (state[4], state[5]) if state else pb.getBasePositionAndOrientation(world.robot_id,
                                                                                     physicsClientId=world.client)
        for shape in pb.getCollisionShapeData(world.robot_id, link, physicsClientId=world.client):
            local_pos, local_orn = shape[5], shape[6]
            if shape[2] == pb.GEOM_MESH:
                mesh = pb.getMeshData(world.robot_id, link, physicsClientId=world.client)
                verts = np.array(mesh[1])
            else:
                half = np.array(shape[3]) / 2
                verts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half
                verts = _apply(local_pos, local_orn, verts)
            pts.append(_apply(pos, orn, verts))
    return np.concatenate(pts)


def _apply(pos, orn, pts):
    rot = np.array(pb.getMatrixFromQuaternion(orn)).reshape(3, 3)
    return pts @ rot.T + np.asarray(pos)


def test_box_bounds_never_exceed_pybullet_distances(panda):
    for scene in scenes(panda):
        with ExactChecker(panda, scene) as checker:
            q = panda.sample(150, 2)
            gaps = checker.broadphase.gaps_batch(q)
            measured = 0
            for k, state in enumerate(q):
                checker.world.set_state(state.tolist())
                for p in np.flatnonzero(gaps[k] > 0):
                    d = checker._distance(p, 0.5)
                    if d < 0.5:
                        assert d >= gaps[k, p] - 1e-9, (checker.broadphase.pairs[p], d, gaps[k, p])
                        measured += 1
            assert measured > 100


def test_sphere_bounds_never_exceed_pybullet_distances(any_robot):
    """The cheapest level alone (each body's bounding sphere to the other body's sphere, or to
    an obstacle's or the base's box) against pybullet's closest points, in random scenes and a
    MotionBenchMaker one: never farther apart than pybullet measures."""
    robot = any_robot
    for scene in scenes(robot):
        with ExactChecker(robot, scene) as checker:
            n_pairs = len(checker.broadphase.pairs)
            spheres_only, gaps = np.full(n_pairs, -np.inf), np.empty(n_pairs)
            measured = 0
            for state in robot.sample(80, 4):
                checker.broadphase.gaps(state, gaps, enough=spheres_only)
                checker.world.set_state(state.tolist())
                for p in np.flatnonzero((gaps > 0) & (gaps < 0.3)):
                    d = checker._distance(p, 0.3)
                    assert d >= gaps[p] - 1e-9, (checker.broadphase.pairs[p], d, gaps[p])
                    measured += 1
            assert measured > 50


@pytest.mark.parametrize("seed", [0, 1])
def test_hull_bounds_never_exceed_pybullet_distances_and_are_tight(any_robot, seed):
    """The convex-hull bound of every pair (armfilter.exact.hulls), refined fully, against pybullet's
    closest points between the same shapes: never above them, and within a millimetre of them
    (pybullet's 1 mm hull margin is taken off exactly, so the slack is GJK's and the tolerance)."""
    robot = any_robot
    for scene in scenes(robot)[seed:seed + 2]:
        with ExactChecker(robot, scene) as checker:
            n_pairs = len(checker.broadphase.pairs)
            everything, lowest = np.arange(n_pairs), np.full(n_pairs, -np.inf)
            slack = []
            for state in robot.sample(60, seed):
                bound = checker.hulls.bounds(state, everything, np.full(n_pairs, np.inf), lowest)
                checker.world.set_state(state.tolist())
                for p in range(n_pairs):
                    d = checker._distance(p, 0.3)
                    if d < 0.3:
                        assert bound[p] <= d, (checker.broadphase.pairs[p], bound[p], d)
                        if d > 0:
                            slack.append(d - bound[p])
            assert len(slack) > 200
            assert np.median(slack) < 1e-3 and np.percentile(slack, 90) < 2e-3


def test_hull_bounds_decide_at_the_threshold_asked(panda):
    """With stop_at, a bound is refined only as far as the answer needs: at least stop_at means
    pybullet measures at least that too; below it, the pair may be close."""
    scene = Scene.random(3)
    with ExactChecker(panda, scene) as checker:
        n_pairs = len(checker.broadphase.pairs)
        everything = np.arange(n_pairs)
        decided = 0
        for state in panda.sample(40, 5):
            for threshold in (0.0, 0.01, 0.05):
                bound = checker.hulls.bounds(state, everything, np.full(n_pairs, threshold))
                checker.world.set_state(state.tolist())
                for p in np.flatnonzero(bound >= threshold):
                    assert checker._distance(p, threshold) >= threshold
                    decided += 1
        assert decided > 1000


def test_forget_leaves_no_search_state_behind(panda):
    """After forget(), a checker that has worked bounds out the way a fresh one does, bit for
    bit (the warm starts of the hull searches are reset), and certifies motions afresh."""
    scene = Scene.random(4)
    states = panda.sample(30, 9)
    with ExactChecker(panda, scene) as used, ExactChecker(panda, scene) as fresh:
        everything = np.arange(len(used.broadphase.pairs))
        loose = np.full(len(everything), 0.01)
        for state in panda.sample(200, 8):  # leaves warm starts behind
            used.hulls.bounds(state, everything, loose)
        a, b = states[0], states[1]
        used.certify_motion(a, b)
        used.forget()
        assert not used._certified
        for state in states:
            assert np.array_equal(used.hulls.bounds(state, everything, loose), fresh.hulls.bounds(state, everything, loose))


def test_certification_does_not_depend_on_its_queue_size(panda):
    """The compiled walk hands back a full queue and resumes once it has grown: a checker that
    starts with room for two stretches certifies exactly what a roomy one does, state for state."""
    scene = Scene.random(3)
    roomy, tight = ExactChecker(panda, scene), ExactChecker(panda, scene)
    rng = np.random.default_rng(4)
    q = panda.sample(300, rng)
    a = q[roomy.is_valid(q)][:40]
    b = np.clip(a + rng.uniform(-0.8, 0.8, a.shape), panda.lower, panda.upper)
    grown = 0
    for x, y in zip(a, b):
        tight._work.queue = np.empty((2, 3))
        one, other = roomy.certify_motion(x, y), tight.certify_motion(x, y)
        assert (one.valid, one.states_checked) == (other.valid, other.states_checked)
        # the same states; where a motion collides, the resumed walk's parameter may differ in its
        # last bit (seen once: 0.4238589672072522 against ...247)
        assert (one.collision_at is None) == (other.collision_at is None)
        if one.collision_at is not None:
            assert one.collision_at == pytest.approx(other.collision_at, rel=1e-12, abs=1e-15)
        grown += len(tight._work.queue) > 2
    assert grown >= 5


def test_a_path_is_certified_as_its_motions_are(panda):
    """certify_path answers each motion as certify_motion does on a fresh checker, in both
    directions, with the cache cold and warm; note_certified puts exactly the motions it is
    told into the cache; a bad waypoint is refused before any work."""
    scene = Scene.random(3)
    rng = np.random.default_rng(11)
    with ExactChecker(panda, scene) as checker, ExactChecker(panda, scene) as fresh:
        q = panda.sample(200, rng)
        far = q[checker.is_valid(q)][:6]  # free states far apart (their motions mostly collide), each
        near = np.clip(far + rng.uniform(-0.05, 0.05, far.shape), panda.lower, panda.upper)  # with one close by
        path = np.stack([far, near], axis=1).reshape(-1, panda.dof)
        path = path[checker.is_valid(path)]
        path = np.concatenate([path, path[::-1][1:]])  # every motion again, backwards
        expected = np.array([fresh.certify_motion(a, b).valid for a, b in zip(path[:-1], path[1:])])
        assert expected.any() and not expected.all()
        assert np.array_equal(checker.certify_path(path), expected)
        checks = checker.checks
        assert np.array_equal(checker.certify_path(path), expected)  # the valid ones from the cache
        assert checker.checks - checks == sum(fresh.certify_motion(a, b).states_checked
                                              for a, b, ok in zip(path[:-1], path[1:], expected) if not ok)
        with ExactChecker(panda, scene) as told:
            forward = path[:12]
            noted = np.arange(len(forward) - 1) % 2 == 0
            told.note_certified(forward, noted)  # told, not checked: the cache takes the caller's word
            for a, b, ok in zip(forward[:-1], forward[1:], noted):
                checked = told.certify_motion(b, a).states_checked  # either direction
                assert (checked == 0) == ok
        bad = path.copy()
        bad[3, 2] = np.nan
        with pytest.raises(InvalidStateError, match="joint state 3"):
            checker.certify_path(bad)


def test_motion_bound_covers_brute_force_displacements(any_robot):
    robot = any_robot
    rng = np.random.default_rng(1)
    radii = joint_radii(robot)
    with ExactChecker(robot, Scene(())) as checker:
        for _ in range(25):
            a = robot.sample(1, rng)[0]
            b = np.clip(a + rng.uniform(-0.8, 0.8, size=robot.dof), robot.lower, robot.upper)
            bound = np.abs(b - a) @ radii  # per body
            checker.world.set_state(a.tolist())
            start = [surface_points(checker, body) for body in range(len(robot.bodies))]
            for t in np.linspace(0, 1, 21)[1:]:
                checker.world.set_state((a + t * (b - a)).tolist())
                for body in range(len(robot.bodies)):
                    moved = np.linalg.norm(surface_points(checker, body) - start[body], axis=1).max()
                    assert moved <= bound[body] + 1e-9, (body, t, moved, bound[body])
    assert all(radii[body_joint(robot, b) + 1:, b].sum() == 0 for b in range(len(robot.bodies)))


def box_points(robot, q, rng_points):
    """World positions, by torch FK (robot.frames), of points given in each body's box
    coordinates (-1..1 per axis: corners and interior points)."""
    pos, rot = (x[0].numpy() for x in robot.frames(torch.as_tensor(np.asarray(q)[None])))
    out = []
    for b, body in enumerate(robot.bodies):
        local = body.reference_offset + rng_points * np.asarray(body.extent) / 2
        out.append(local @ rot[b].T + pos[b])
    return out, pos, rot


def test_configuration_bound_covers_brute_force_displacements(any_robot):
    """The bounds at a checked state (motion_bound.local_rates' two tables, for the bodies asked
    only, growth_terms and corner_growth) against brute force: no point of a body's box moves farther from its place
    at q(t0), within |t - t0| <= tau, than A tau + B tau^2 / 2, nor than A' tau + B' tau^2 / 2;
    for two bodies a < b, relative to a's frame, with the joints after a's. (That the boxes hold
    the collision geometry is the box-bound test.)"""
    from armfilter.exact.motion_bound import corner_growth, growth_terms, local_rates

    robot = any_robot
    rng = np.random.default_rng(2)
    radii = joint_radii(robot)
    joint_of = np.array([body_joint(robot, b) for b in range(len(robot.bodies))])
    axes = robot.kinematic_arrays()[2]
    n = len(robot.bodies)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
    points = np.concatenate([signs, rng.uniform(-1, 1, size=(40, 3))])
    tight = tighter = 0
    with ExactChecker(robot, Scene(())) as checker:
        bp = checker.broadphase
        for _ in range(40):
            a = robot.sample(1, rng)[0]
            b = np.clip(a + rng.uniform(-1.0, 1.0, size=robot.dof), robot.lower, robot.upper)
            abs_delta = np.abs(b - a)
            t0 = rng.uniform(0, 1)
            bp.gaps(a + t0 * (b - a), np.empty(len(bp.pairs)))  # leaves the frames at q(t0) in bp
            rates = np.full((robot.dof + 1, n), np.nan)
            corner = np.full((robot.dof + 1, n), np.nan)
            bodies = rng.uniform(size=n) < 0.7  # the rates of only these bodies are asked for
            local_rates(*bp.frames, bp.half, axes, radii, joint_of, b - a, bodies, rates, corner)
            assert np.isnan(rates[:, ~bodies]).all() and np.isnan(corner[:, ~bodies]).all()
            growth = growth_terms(radii, joint_of, abs_delta)
            corner_rise = corner_growth(radii, joint_of, abs_delta)
            start, pos0, rot0 = box_points(robot, a + t0 * (b - a), points)
            for tau in (0.01, 0.05, 0.2, 0.5):
                for t in (t0 - tau, t0 + tau):
                    if not 0 <= t <= 1:
                        continue
                    now, pos, rot = box_points(robot, a + t * (b - a), points)
                    for body in np.flatnonzero(bodies):
                        moved = np.linalg.norm(now[body] - start[body], axis=1).max()
                        static = radii[:, body] @ abs_delta * tau
                        bound = min(rates[0, body] * tau + growth[0, body] * tau ** 2 / 2, static)
                        by_corners = corner[0, body] * tau + corner_rise[0, body] * tau ** 2 / 2
                        assert moved <= min(bound, by_corners) + 1e-9, (body, tau, moved, bound, by_corners)
                        tight += bound < 0.8 * static
                        tighter += by_corners < 0.8 * bound
                        for first in range(body):  # relative to an earlier body's frame
                            s = body_joint(robot, first) + 1
                            rel0 = (start[body] - pos0[first]) @ rot0[first]
                            rel = (now[body] - pos[first]) @ rot[first]
                            moved = np.linalg.norm(rel - rel0, axis=1).max()
                            bound = rates[s, body] * tau + growth[s, body] * tau ** 2 / 2
                            by_corners = corner[s, body] * tau + corner_rise[s, body] * tau ** 2 / 2
                            assert moved <= min(bound, by_corners) + 1e-9, (first, body, tau, moved, bound, by_corners)
    assert tight > 100  # the configuration bound is much tighter in many cases
    assert tighter > 100  # and the corner speeds' tighter still in many


def test_yes_no_answers_equal_depths(panda):
    for scene in scenes(panda):
        with ExactChecker(panda, scene) as checker:
            q = panda.sample(600, 4)
            reference = checker.depths(q).max(axis=1) <= 0
            assert np.array_equal(checker.is_valid(q), reference)
            assert [checker.state_is_valid(s) for s in q.tolist()] == reference.tolist()
            first = checker.first_collision(q)
            assert (first < 0) == reference.all() and (first < 0 or not reference[first])
            assert checker.first_collision(q[reference]) == -1


def test_state_is_valid_rejects_what_is_not_a_state(panda):
    with ExactChecker(panda, Scene(())) as checker:
        assert checker.state_is_valid([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
        assert not checker.state_is_valid([float("nan")] * 7)
        assert not checker.state_is_valid([0.0, float("inf"), 0, -1.5, 0, 1.5, 0])
        assert not checker.state_is_valid([0, 0, 0, 0.5, 0, 1, 0])  # joint 4 above its limit 0
        for wrong in ([0.0] * 6, [0.0] * 8):
            with pytest.raises(ValueError, match="has 7 joint values, got"):
                checker.state_is_valid(wrong)


def test_state_is_valid_ignores_other_clients_contact_threshold(panda):
    scene = Scene.random(0)
    with ExactChecker(panda, scene) as checker:
        q = panda.sample(800, 6)
        reference = checker.depths(q).max(axis=1) <= 0
        other = pb.connect(pb.DIRECT)
        try:
            pb.setPhysicsEngineParameter(contactBreakingThreshold=0.0, physicsClientId=other)
            assert [checker.state_is_valid(s) for s in q.tolist()] == reference.tolist()
        finally:
            pb.disconnect(other)


def _nearest_point_by_faces(points, newest=False):
    """The point of conv(points) nearest the origin, by trying the affine hull of every face
    (numpy least squares) and keeping the nearest projection that lies in its face; newest: of
    the faces that hold the last point only."""
    from itertools import combinations
    best = None
    for m in range(1, len(points) + 1):
        for face in combinations(range(len(points)), m):
            if newest and len(points) - 1 not in face:
                continue
            face = np.array([points[i] for i in face])
            if m == 1:
                x = face[0]
            else:
                e = (face[1:] - face[0]).T
                lam, *_ = np.linalg.lstsq(e, -face[0], rcond=None)
                if (lam < -1e-12).any() or lam.sum() > 1 + 1e-12:
                    continue
                x = face[0] + e @ lam
            if best is None or x @ x < best @ best:
                best = x
    return best


def test_closest_point_on_a_simplex_matches_the_faces_brute_force():
    """GJK's sub-step (armfilter.exact.hulls._closest_on_simplex: closed forms for segments and
    triangles) against every face's projection, on random simplices near and around the origin
    (for a tetrahedron, of the faces that hold the newest point, as its contract says); the
    simplex it keeps holds its point."""
    from armfilter.exact.hulls import _closest_on_simplex, scratch
    rng = np.random.default_rng(3)
    w_, v, _, _, g, rhs, lam, idx = scratch()
    checked = 0
    for trial in range(3000):
        n = 2 + trial % 3
        pts = rng.normal(size=(n, 3)) * rng.choice([1e-3, 1.0]) + rng.normal(size=3) * rng.choice([0.0, 0.5, 2.0])
        w_[:n] = pts
        k = _closest_on_simplex(w_, n, v, g, rhs, lam, idx)
        if k == 4:  # the origin inside the tetrahedron
            assert np.linalg.norm(_nearest_point_by_faces(pts)) < 1e-9
            continue
        ref = _nearest_point_by_faces(pts, newest=n == 4)
        assert abs(np.linalg.norm(v) - np.linalg.norm(ref)) <= 1e-9 * max(1.0, np.linalg.norm(ref)), (pts, v, ref)
        assert np.linalg.norm(_nearest_point_by_faces(w_[:k]) - v) <= 1e-9 * max(1.0, np.linalg.norm(ref))
        assert all(any(np.array_equal(row, p) for p in pts) for row in w_[:k])
        checked += 1
    assert checked > 2500
