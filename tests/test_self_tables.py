"""Self tables (armfilter.exact.self_tables) against pybullet's closest points, and their disk
cache."""
import numpy as np

from armfilter.exact import ExactChecker
from armfilter.exact.bullet import pb
from armfilter.exact.self_tables import TABLE_CELLS, SelfTables, table_bound
from armfilter.scenes import Scene


def pybullet_distance(checker, a, b, cap=1.0) -> float:
    """The smallest closest-point distance between the checked links of bodies a and b."""
    world, robot = checker.world, checker.robot
    allowed = robot.allowed_pairs
    d = cap
    for la in robot.bodies[a].links:
        for lb in robot.bodies[b].links:
            if frozenset((la, lb)) in allowed:
                continue
            for c in pb.getClosestPoints(world.robot_id, world.robot_id, cap, linkIndexA=world.link_index[la],
                                         linkIndexB=world.link_index[lb], physicsClientId=world.client):
                d = min(d, c[8])
    return d


def test_a_table_never_says_a_pair_is_farther_apart_than_pybullet(any_robot):
    checker = ExactChecker(any_robot, Scene(()))
    tables = checker.state_bounds[3]
    tabled = [(k, a, b) for k, (kind, a, b) in enumerate(checker.broadphase.pairs) if tables[0][k] >= 0]
    assert tabled, "every arm has self pairs moved by two joints or fewer"
    rng = np.random.default_rng(7)
    q = any_robot.sample(300, rng)
    decided = 0
    for state in q:
        checker.world.set_state(state.tolist())
        for k, a, b in tabled:
            bound = table_bound(k, state, tables)
            if bound > 0:
                decided += 1
                assert bound <= pybullet_distance(checker, a, b), (any_robot.name, a, b, state)
    assert decided > 0.3 * len(q), "the tables decide pairs"
    outside = any_robot.upper + 1.0  # off the grid: no bound
    assert all(table_bound(k, outside, tables) == -np.inf for k, _, _ in tabled)


def test_tables_come_back_from_the_disk_cache_and_a_damaged_file_is_rebuilt(panda, tmp_path, monkeypatch):
    monkeypatch.setenv("ARMFILTER_CACHE", str(tmp_path))
    monkeypatch.setattr(SelfTables, "_built", {})
    first = ExactChecker(panda, Scene(()))._self_tables
    files = list((tmp_path / "self_tables").glob("panda-*.npz"))
    assert len(files) == 1
    monkeypatch.setattr(SelfTables, "_built", {})
    again = ExactChecker(panda, Scene(()))._self_tables
    assert again is not first and np.array_equal(again.values, first.values) and again.pairs == first.pairs
    files[0].write_bytes(b"not a table")
    monkeypatch.setattr(SelfTables, "_built", {})
    rebuilt = ExactChecker(panda, Scene(()))._self_tables
    assert np.array_equal(rebuilt.values, first.values)
    assert rebuilt.values.shape[1:] == (TABLE_CELLS, TABLE_CELLS)
    with np.load(files[0]) as data:  # the damaged file was replaced by a whole one
        assert np.array_equal(data["values"], first.values)


def test_states_decided_by_tables_are_counted_as_a_level(panda):
    checker = ExactChecker(panda, Scene.random(2))
    levels = checker.deciding_level(panda.sample(500, np.random.default_rng(0)))
    assert (levels == "tables").mean() > 0.05  # 10.6% measured: the others have obstacle or base pairs to clear
