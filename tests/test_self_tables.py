"""Self tables (armfilter.exact.self_tables) against pybullet's closest points, and their disk
cache."""
import numpy as np

from armfilter.exact import ExactChecker
from armfilter.exact.bullet import pb
from armfilter.exact.self_tables import CLEAR_BY, TABLE_CELLS, SelfTables, table_bound, table_clears_motion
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


def _cells_crossed(x0, y0, x1, y1, two_joints: bool) -> set:
    """Brute force for table_clears_motion: the cells a segment in cell coordinates passes
    through, from the sorted parameters of its crossings of cell borders (the cell of each
    stretch between two crossings is the cell of its midpoint)."""
    ts = [0.0, 1.0]
    for u0, u1 in ((x0, x1), (y0, y1)) if two_joints else ((x0, x1),):
        lo, hi = sorted((u0, u1))
        ts += [(m - u0) / (u1 - u0) for m in range(int(np.floor(lo)) + 1, int(np.floor(hi)) + 1)]
    ts = sorted(ts)
    cells = set()
    for ta, tb in zip(ts[:-1], ts[1:]):
        t = (ta + tb) / 2
        cells.add((int(np.floor(x0 + t * (x1 - x0))), int(np.floor(y0 + t * (y1 - y0))) if two_joints else 0))
    return cells


def test_a_table_clears_a_motion_exactly_when_every_cell_it_crosses_is_positive(any_robot):
    """table_clears_motion against the cells found by sorting the motion's border crossings, on
    random motions of every length through the tables' joints, and off the grid."""
    checker = ExactChecker(any_robot, Scene(()))
    tables = checker.state_bounds[3]
    pair_table, joints, lo, inv_width, n, values = tables
    rng = np.random.default_rng(3)
    holed = np.where(rng.random(values.shape) < 0.02, -1.0, values)  # some cells not apart, in every table
    outcomes = set()
    for p in np.nonzero(pair_table >= 0)[0]:
        t = pair_table[p]
        two = n[t, 1] > 1
        for scale in (0.02, 0.3, 1.0, 3.0) * 3:
            a = any_robot.sample(1, rng)[0]
            b = np.clip(a + rng.normal(0, scale, any_robot.dof), any_robot.lower, any_robot.upper - 1e-9)
            x = [(q[joints[t, 0]] - lo[t, 0]) * inv_width[t, 0] for q in (a, b)]
            y = [(q[joints[t, 1]] - lo[t, 1]) * inv_width[t, 1] if two else 0.0 for q in (a, b)]
            cells = _cells_crossed(x[0], y[0], x[1], y[1], two)
            for grid in (values, holed):
                expected = all(grid[t, i, k] > CLEAR_BY for i, k in cells)
                for u, v in ((a, b), (b, a)):
                    got = table_clears_motion(p, u, v, (pair_table, joints, lo, inv_width, n, grid))
                    assert got == expected, (any_robot.name, p, u, v)
                outcomes.add(expected)
        off = any_robot.upper + 0.1
        assert not table_clears_motion(p, any_robot.sample(1, rng)[0], off, tables)
    assert outcomes == {True, False}
    assert not any(table_clears_motion(p, a, b, tables) for p in np.nonzero(pair_table < 0)[0])


def test_a_motion_a_table_clears_stays_apart_for_pybullet(panda):
    """Along motions table_clears_motion settles, pybullet's closest points stay positive at
    states 0.01 rad apart."""
    checker = ExactChecker(panda, Scene(()))
    tables = checker.state_bounds[3]
    pairs = checker.broadphase.pairs
    rng = np.random.default_rng(11)
    settled = 0
    for _ in range(40):
        a = panda.sample(1, rng)[0]
        b = np.clip(a + rng.normal(0, 0.6, panda.dof), panda.lower, panda.upper - 1e-9)
        cleared = [p for p in np.nonzero(tables[0] >= 0)[0] if table_clears_motion(p, a, b, tables)]
        if not cleared:
            continue
        for s in np.linspace(0.0, 1.0, int(np.abs(b - a).max() / 0.01) + 2):
            checker.world.set_state((a + s * (b - a)).tolist())
            for p in cleared:
                _, first, second = pairs[p]
                assert pybullet_distance(checker, first, second) > 0, (a, b, s, p)
        settled += len(cleared)
    assert settled > 20
