import numpy as np
import pytest

# pybullet's penetration estimate (EPA) for two meshes depends on their argument order by up
# to ~0.1 mm (seen with the xArm7's detailed hulls); the reference measures both orders.
DEPTH_TOLERANCE = 2e-4

from conftest import closest_point_depths

from armfilter import InvalidStateError
from armfilter.exact.checker import FREE_DEPTH, ExactChecker
from armfilter.scenes import Obstacle, Scene


def states_near_obstacles(robot, scene, n, seed):
    """Random states plus states nudged towards contact, so near misses are well represented."""
    rng = np.random.default_rng(seed)
    q = robot.sample(n, rng)
    with ExactChecker(robot, scene) as checker:
        d = checker.depths(q)
    # Small steps away from colliding states land in and around the near-miss band.
    colliding = q[d.max(axis=1) > 0][: n // 2]
    steps = np.clip(colliding + rng.normal(scale=0.05, size=colliding.shape), robot.lower, robot.upper)
    return np.concatenate([q, steps])


@pytest.mark.parametrize("seed", [0, 1])
def test_depths_equal_pairwise_closest_points(any_robot, seed):
    robot = any_robot
    scene = Scene.random(seed)
    q = states_near_obstacles(robot, scene, 150, seed)
    with ExactChecker(robot, scene) as checker:
        ours = checker.depths(q)
        reference = closest_point_depths(checker.world, robot, q)
    assert ours.dtype == np.float32 and ours.shape == (len(q), len(robot.bodies))
    assert np.abs(ours - reference).max() < DEPTH_TOLERANCE
    near_miss = (reference > FREE_DEPTH) & (reference <= 0)
    assert near_miss.sum() >= 5, "the sample must exercise the near-miss band"
    assert (reference > 0).sum() >= 20


def test_self_collision_depths_equal_pairwise_closest_points(any_robot):
    robot = any_robot
    empty = Scene(())
    q = robot.sample(400, 11)
    with ExactChecker(robot, empty) as checker:
        ours = checker.depths(q)
        reference = closest_point_depths(checker.world, robot, q)
    assert np.abs(ours - reference).max() < DEPTH_TOLERANCE
    assert (reference > 0).any(axis=1).sum() >= 5, "some uniform states self-collide"


def test_free_convention_and_validity(panda):
    far = Scene((Obstacle("sphere", (0.1,), (5.0, 5.0, 5.0)),))
    q = panda.sample(300, 4)
    with ExactChecker(panda, far) as checker:
        d = checker.depths(q)
        valid = checker.is_valid(q)
    assert (d >= FREE_DEPTH).all()
    free = d.max(axis=1) <= 0
    assert np.array_equal(valid, free)
    assert (d[valid] <= 0).all()


def test_single_state_path_agrees_with_batch(panda):
    scene = Scene.random(2)
    rng = np.random.default_rng(5)
    q = panda.sample(300, rng)
    # A dense segment too: consecutive nearby states are how a motion validator calls it.
    segment = np.linspace(q[0], q[1], 200)
    q = np.concatenate([q, segment])
    with ExactChecker(panda, scene) as checker:
        batch = checker.is_valid(q)
        single = np.array([checker.state_is_valid(s) for s in q.tolist()])
    assert np.array_equal(batch, single)
    assert 0.1 < batch.mean() < 0.95


def test_hand_placed_obstacle_makes_a_state_invalid(panda):
    q = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    tool = panda.fk(q[None])[0, -1, :3]
    with ExactChecker(panda, Scene((Obstacle("sphere", (0.03,), tuple(tool)),))) as checker:
        assert not checker.is_valid(q)[0]
        assert checker.depths(q)[0, -1] > 0.02
        assert not checker.state_is_valid(q.tolist())
    with ExactChecker(panda, Scene((Obstacle("sphere", (0.03,), tuple(tool + [0, 0, 0.5])),))) as checker:
        assert checker.is_valid(q)[0]


def test_several_checkers_in_one_process(panda):
    q = panda.sample(200, 6)
    a, b = ExactChecker(panda, Scene.random(0)), ExactChecker(panda, Scene.random(1))
    da, db = a.depths(q), b.depths(q)
    assert not np.array_equal(da, db)
    assert np.array_equal(a.depths(q), da)  # b's calls did not disturb a
    a.close()
    assert np.array_equal(b.depths(q), db)
    b.close()


@pytest.mark.parametrize(
    "q, message",
    [
        (np.zeros(6), "shape"),
        (np.full(7, np.nan), "non-finite"),
        (np.array([0, 0, 0, 0.5, 0, 1, 0]), "panda_joint4 = 0.5 is outside"),
    ],
)
def test_bad_states_are_rejected(panda, q, message):
    with ExactChecker(panda, Scene(())) as checker:
        with pytest.raises(InvalidStateError, match=message):
            checker.depths(q)


def test_switching_scenes_equals_fresh_checkers(panda):
    q = panda.sample(300, 8)
    acm = Scene(Scene.random(3).obstacles, allowed_pairs=frozenset({frozenset(("panda_link5", "panda_link7"))}))
    scenes = [Scene.random(2), acm, Scene(()), Scene.random(2)]
    with ExactChecker(panda, scenes[0]) as reused:
        for scene in scenes:
            reused.scene = scene
            with ExactChecker(panda, scene) as fresh:
                assert np.array_equal(reused.depths(q), fresh.depths(q))
                assert [reused.state_is_valid(s) for s in q[:50].tolist()] == [fresh.state_is_valid(s) for s in q[:50].tolist()]


def test_a_closed_checkers_client_serves_the_next_as_a_new_one_would(panda, monkeypatch):
    """A closed checker's pybullet client (robot loaded) is kept for the next checker of the same
    robot (armfilter.exact.bullet.IDLE_CLIENTS); the scene it held leaves nothing behind: not its
    obstacles, not the pairs it allowed (panda_link5-panda_link7 here). Answers equal those of a
    checker on a client made for it."""
    from armfilter.exact import bullet

    acm = Scene(Scene.random(3).obstacles, allowed_pairs=frozenset({frozenset(("panda_link5", "panda_link7"))}))
    q = panda.sample(4000, 12)
    with ExactChecker(panda, Scene(())) as plain, ExactChecker(panda, Scene((), allowed_pairs=acm.allowed_pairs)) as allowing:
        touching = (plain.depths(q) != allowing.depths(q)).any(axis=1)  # link5 and link7 in contact
    q = np.concatenate([q[touching], q[:200]])
    assert touching.sum() >= 3
    first = ExactChecker(panda, acm)
    client = first.world.client
    first.close()
    later = [Scene(()), Scene.random(4)]
    pooled = []
    for scene in later:
        with ExactChecker(panda, scene) as checker:
            pooled.append((checker.world.client, checker.depths(q)))
    assert pooled[0][0] == client  # the kept client, not a new one
    monkeypatch.setattr(bullet, "IDLE_CLIENTS", 0)
    monkeypatch.setattr(bullet, "_idle", {})
    for scene, (used, depths) in zip(later, pooled):
        with ExactChecker(panda, scene) as fresh:
            assert fresh.world.client != client
            assert np.array_equal(depths, fresh.depths(q))


def test_the_deciding_level_agrees_with_the_answers(panda):
    """Spheres and boxes only ever decide free states (pybullet's depths agree); every colliding
    state is decided by intersecting hulls or by pybullet; each state gets one level."""
    from armfilter.exact.certifier import LEVELS

    scene = Scene.random(5)
    q = states_near_obstacles(panda, scene, 1500, 3)
    with ExactChecker(panda, scene) as checker:
        levels = checker.deciding_level(q)
        valid, depths = checker.is_valid(q), checker.depths(q)
    assert set(levels) <= set(LEVELS) and len(set(levels)) >= 3
    cheap = np.isin(levels, ["spheres", "boxes"])
    assert cheap.sum() > 20 and valid[cheap].all() and (depths[cheap] <= 0).all()
    assert np.isin(levels[~valid], ["hulls", "pybullet"]).all() and (~valid).sum() > 50
