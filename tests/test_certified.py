"""The fast exact primitives against independent references: box bounds vs pybullet's closest
points, the motion bound vs brute-force point displacements, yes/no answers vs depths."""
import numpy as np
import pybullet as pb
import pytest

from armfilter.exact import ExactChecker
from armfilter.motion_bound import body_joint, joint_radii
from armfilter.scene import Scene
from conftest import mbm_dir


def scenes(robot):
    out = [Scene.random(3), Scene.random(8)]
    root = mbm_dir()
    if root is not None:
        out.append(Scene.from_moveit(root / "bookshelf_tall" / "scene0001.yaml"))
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
