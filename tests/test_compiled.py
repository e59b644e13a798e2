"""The compiled RRT-Connect (armfilter.planning, planners.compiled) against independent
references: pybullet's closest points for its states, OMPL's DiscreteMotionValidator for its
motions, the exact gate and a 0.001 rad re-check for its paths."""
import numpy as np
import pytest
from conftest import closest_point_depths, mbm_dir

from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker, certifier
from armfilter.exact.paths import densify
from armfilter.planning import ConnectSearch
from armfilter.planning.rrt_connect import motion_certified, motion_free, state_free, state_scratch
from armfilter.scenes import Obstacle, Scene, read_request, read_scene
from planners import MODES, ExactValidityChecker, make_setup, plan
from planners import ompl_compat as oc
from planners.compiled import ITERATIONS_PER_CALL, PROOF_CUTS, CompiledRRTConnect, longest_valid_segment
from planners.config import SearchConfig
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

MBM = mbm_dir()
FAMILIES = sorted(p.name for p in MBM.iterdir() if p.is_dir()) if MBM else []


def family_problem(robot, family, number):
    """A MotionBenchMaker problem's scene, start and goal ("random": the demo problem)."""
    if family == "random":
        return DEMO_SCENE, DEMO_START, DEMO_GOAL
    request = read_request(MBM / family / f"request{number:04d}.yaml", robot.joint_names)
    return read_scene(MBM / family / f"scene{number:04d}.yaml"), request.start, request.goal


def mixed_scene() -> Scene:
    """A box, a tilted cylinder and a ball where the arms reach them."""
    tilted = tuple(np.array([0.2, 0.3, 0.1, 0.927]) / np.linalg.norm([0.2, 0.3, 0.1, 0.927]))
    return Scene((Obstacle("box", (0.5, 0.12, 0.6), (0.45, 0.0, 0.45), name="box"),
                  Obstacle("cylinder", (0.1, 0.6), (-0.1, 0.45, 0.5), tilted, name="cylinder"),
                  Obstacle("sphere", (0.15,), (0.0, -0.45, 0.6), name="ball")), name="mixed")


def scenes(robot):
    out = [Scene.random(3), mixed_scene()]
    if MBM is not None:
        out.append(read_scene(MBM / "bookshelf_small" / "scene0002.yaml"))
    return out


def test_a_state_the_search_accepts_is_free_for_pybullet(any_robot):
    """Conservative: no state the bounds call free penetrates by pybullet's closest points;
    and the states it gives up (within a fraction of a millimetre of contact) are few."""
    rng = np.random.default_rng(4)
    for scene in scenes(any_robot):
        checker = ExactChecker(any_robot, scene)
        q = any_robot.sample(400, rng)
        hint, tmp = np.zeros(1, dtype=np.int64), state_scratch()
        free = np.array([state_free(x, checker.state_bounds, hint, tmp) for x in q])
        reference = closest_point_depths(checker.world, any_robot, q).max(axis=1) <= 0
        assert not (free & ~reference).any()
        assert 0.2 * len(q) < free.sum() and free.sum() >= 0.95 * reference.sum()
        many = any_robot.sample(3000, rng)
        valid = checker.is_valid(many)
        free = np.array([state_free(x, checker.state_bounds, hint, tmp) for x in many])
        assert not (free & ~valid).any() and free.sum() >= 0.98 * valid.sum()
        touching = np.array([certifier.touching(x, *checker.state_bounds) == 0 for x in many])
        assert np.array_equal(free, touching), "pair by pair, with the hint and inner spheres: touching's answers"


def test_the_search_s_sphere_signs_are_the_sphere_bounds_signs(any_robot):
    """sphere_gaps(signs=True), which the search's state check reads, is positive exactly where
    the sphere bounds are (self pairs, boxes, a tilted cylinder, a ball, the base), on states
    where many pairs come close."""
    from armfilter.exact.broadphase import place_bodies, sphere_gaps

    rng = np.random.default_rng(11)
    for scene in scenes(any_robot):
        checker = ExactChecker(any_robot, scene)
        geometry, work = checker.state_bounds[0], checker.state_bounds[4]
        pos, rot, centre = work[6], work[7], work[8]
        exact, signs = np.empty(len(checker.broadphase.pairs)), np.empty(len(checker.broadphase.pairs))
        crossed = 0
        for q in any_robot.sample(500, rng):
            place_bodies(q, geometry, pos, rot, centre)
            sphere_gaps(geometry, centre, exact)
            sphere_gaps(geometry, centre, signs, True)
            assert np.array_equal(exact > 0, signs > 0)
            crossed += int((exact <= 0).sum())
        assert crossed > 500  # the bounds were not all positive


def test_motion_checks_agree_with_ompls_discrete_validator(panda):
    """The compiled motion check tests OMPL's states: a motion it accepts, OMPL's own
    DiscreteMotionValidator with the exact checker accepts too, and they rarely differ."""
    from ompl import base as ob

    scene = Scene.random(5)
    checker = ExactChecker(panda, scene)
    rng = np.random.default_rng(2)
    a = panda.sample(600, rng)
    a = a[checker.is_valid(a)][:150]
    b = np.clip(a + rng.uniform(-0.8, 0.8, size=a.shape), panda.lower, panda.upper)
    setup = make_setup(panda, scene, a[0], a[1], "exact", checker=checker, search=SearchConfig(search_check="batch"))
    si, space = setup.getSpaceInformation(), setup.getStateSpace()
    theirs = ob.DiscreteMotionValidator(si)
    segment = space.getLongestValidSegmentLength()
    counters, hint, scratch = np.zeros(4, dtype=np.int64), np.zeros(1, dtype=np.int64), np.empty(panda.dof)
    tmp = state_scratch()
    ours = [motion_free(x, y, segment, counters, checker.state_bounds, hint, tmp, scratch) for x, y in zip(a, b)]
    starts, ends = [oc.new_state(space, x) for x in a], [oc.new_state(space, y) for y in b]  # kept alive
    ompl = [theirs.checkMotion(x(), y()) for x, y in zip(starts, ends)]
    assert not any(o and not t for o, t in zip(ours, ompl))
    assert sum(o == t for o, t in zip(ours, ompl)) >= 0.95 * len(a)
    assert 10 <= sum(ompl) <= len(a) - 10, "the sample must hold both free and colliding motions"
    small = [motion_free(x, y, segment, counters, checker.state_bounds, np.zeros(1, dtype=np.int64),
                         state_scratch(1), scratch) for x, y in zip(a, b)]  # queues outgrow their scratch
    hint[0] = 0
    again = [motion_free(x, y, segment, counters, checker.state_bounds, hint, tmp, scratch) for x, y in zip(a, b)]
    assert small == again


def test_plan_runs_the_search_ompl_runs_without_its_objects(panda):
    """plan() runs the compiled search without OMPL's objects (planners.compiled.search_path):
    the path, the search's counts and tree equal those of make_setup's SimpleSetup solved by
    OMPL (CompiledRRTConnect), before the gate, for seeds and bounds; the segment OMPL derives
    from a space's bounds equals longest_valid_segment's, bit for bit."""
    from planners.compiled import longest_valid_segment, search_path

    rng = np.random.default_rng(3)
    for _ in range(20):
        lower = rng.uniform(-3, 0, size=panda.dof)
        upper = lower + rng.uniform(0.01, 3, size=panda.dof)
        space = oc.make_space(lower, upper)
        space.setup()
        assert longest_valid_segment(lower, upper) == space.getLongestValidSegmentLength()
    checker = ExactChecker(panda, DEMO_SCENE)
    box = (np.minimum(DEMO_START, DEMO_GOAL) - 1.6, np.maximum(DEMO_START, DEMO_GOAL) + 1.6)
    box = (np.maximum(box[0], panda.lower), np.minimum(box[1], panda.upper))
    for seed, bounds, check in ((0, None, None), (3, None, None), (1, box, None), (2, box, "compiled-certified")):
        search = SearchConfig(seed=seed, bounds=bounds, search_check=check)
        setup = make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, "exact", search, checker=checker)
        checker.forget()
        assert oc.solve(setup, 300.0)  # a fresh clone compiles the search in its first call (~40 s)
        theirs, planner = np.array(oc.path_states(setup.getSolutionPath(), panda.dof)), setup.armfilter.planner.search
        lower, upper = (panda.lower, panda.upper) if bounds is None else bounds
        checker.forget()
        ours, found = search_path(checker, DEMO_START, DEMO_GOAL, np.asarray(lower), np.asarray(upper), search.range,
                                  seed, float("inf"), certified=check is not None, cuts=0 if check else PROOF_CUTS)
        assert np.array_equal(ours, theirs), seed
        assert ((found.motions, found.states, found.vertices, found.paths_cut)
                == (planner.motions, planner.states, planner.vertices, planner.paths_cut))
    outside = panda.lower + 0.1, np.minimum(DEMO_START - 0.01, panda.upper)  # the start lies above the bounds
    assert search_path(checker, DEMO_START, DEMO_GOAL, *outside, 1.0, 0, float("inf")) == (None, None)


def test_the_search_resumes_and_repeats(panda):
    """Run in steps of one iteration or in one call, a seed grows the same trees; another seed
    grows others."""
    checker = ExactChecker(panda, DEMO_SCENE)
    space = oc.make_space(panda.lower, panda.upper)
    space.setup()
    segment = space.getLongestValidSegmentLength()

    def search(seed, step):
        s = ConnectSearch(DEMO_START, DEMO_GOAL, panda.lower, panda.upper, 1.0, segment, seed, capacity=4)
        while not s.run(step, checker):
            pass
        return s

    one, steps, other = search(1, 10**6), search(1, 1), search(2, 10**6)
    assert np.array_equal(one.path(), steps.path()) and one.motions == steps.motions and one.states == steps.states
    assert not np.array_equal(one.path(), other.path())
    path = one.path()
    assert np.array_equal(path[0], DEMO_START) and np.array_equal(path[-1], DEMO_GOAL)
    assert (np.linalg.norm(np.diff(path, axis=0), axis=1) <= 1.0 + 1e-9).all()  # the range
    assert one.vertices > 4, "the trees outgrew their first capacity"


@pytest.mark.parametrize("family", FAMILIES or ["random"])
def test_compiled_plans_pass_ompls_validator_the_gate_and_a_dense_recheck(panda, family):
    """The exact mode's default search: its path before the gate passes OMPL's own motion
    validator (with the exact checker); plan's path is certified, and no state on it 0.001 rad
    apart penetrates (depths: pybullet's closest points)."""
    from ompl import base as ob

    # table_under_pick 3's goal lies past Franka's joint 4 limit (refused): its problem 5 instead
    scene, start, goal = family_problem(panda, family, 5 if family == "table_under_pick" else 3)
    checker = ExactChecker(panda, scene)
    setup = make_setup(panda, scene, start, goal, "exact", checker=checker, search=SearchConfig(seed=2))
    assert isinstance(setup.armfilter.planner, CompiledRRTConnect)
    assert oc.solve(setup, 20.0)
    si = setup.getSpaceInformation()
    validator = ob.DiscreteMotionValidator(si)
    path = setup.getSolutionPath()
    assert all(validator.checkMotion(path.getState(i), path.getState(i + 1)) for i in range(path.getStateCount() - 1))
    result = plan(panda, scene, start, goal, mode="exact", checker=checker, search=SearchConfig(seed=2), timeout=20)
    assert result.solved and result.dense_check.valid and result.dense_check.guarantee == "continuous"
    assert np.allclose(result.path[0], start) and np.allclose(result.path[-1], goal)
    assert checker.depths(densify(result.path, 0.001), check_limits=False).max() <= 0
    stats = result.search
    assert stats.motions > 0 and stats.states >= stats.motions and stats.samples == 0
    assert stats.tree_vertices >= 2


@pytest.mark.parametrize("family", FAMILIES[:3] or ["random"])
def test_a_certified_search_needs_no_gate_repair(panda, family):
    """search_check "compiled-certified" (what the gate's repairs search with): every motion of
    its path passes the continuous gate as it is, and no state 0.001 rad apart on it penetrates
    (depths: pybullet's closest points); the motions it rejects include ones the discrete
    search takes."""
    scene, start, goal = family_problem(panda, family, 4)
    checker = ExactChecker(panda, scene)
    setup = make_setup(panda, scene, start, goal, "exact", checker=checker,
                       search=SearchConfig(seed=1, search_check="compiled-certified"))
    assert setup.armfilter.planner.certified
    assert oc.solve(setup, 20.0)
    path = np.array(oc.path_states(setup.getSolutionPath(), panda.dof))
    checker.forget()
    assert all(checker.certify_motion(a, b, check_limits=False).valid for a, b in zip(path[:-1], path[1:]))
    assert checker.depths(densify(path, 0.001), check_limits=False).max() <= 0
    space = oc.make_space(panda.lower, panda.upper)
    space.setup()
    rng = np.random.default_rng(0)
    a, b = panda.sample(300, rng), panda.sample(300, rng)
    b = a + (b - a) * 0.3
    counters, tmp, scratch = np.zeros(4, dtype=np.int64), state_scratch(), np.empty(panda.dof)
    hint = np.zeros(1, dtype=np.int64)
    segment = space.getLongestValidSegmentLength()
    took = [motion_free(x, y, segment, counters, checker.state_bounds, hint, tmp, scratch) for x, y in zip(a, b)]
    proven = [motion_certified(x, y, counters, checker.certify_bounds) for x, y in zip(a, b)]
    gate = [checker.certify_motion(x, y).valid for x, y in zip(a, b)]
    assert not any(p and not g for p, g in zip(proven, gate))  # never takes what the gate refuses
    assert not any(p and not t for p, t in zip(proven, took))
    assert sum(proven) >= 0.9 * sum(gate) and sum(took) > sum(proven)


def test_a_search_that_proves_its_path_cuts_what_fails_and_searches_on(panda):
    """ConnectSearch(cuts=K) proves its path when the trees meet: with its discrete checks spaced
    twice the space's segment apart, so that paths graze between them, it cuts the paths whose proof
    fails and searches on to one whose every motion the gate certifies afresh (pybullet near
    contact), with no state penetrating at 0.001 rad; a cut node is never extended again (every
    node below a cut one is cut); with cuts=0 the path comes back unproven."""
    checker = ExactChecker(panda, DEMO_SCENE)
    segment = 2 * longest_valid_segment(panda.lower, panda.upper)
    cut = 0
    for seed in range(3):
        s = ConnectSearch(DEMO_START, DEMO_GOAL, panda.lower, panda.upper, 1.0, segment, seed, cuts=50)
        while not s.run(64, checker):
            pass
        assert s.proven_path, seed
        path = s.path()
        checker.forget()
        assert all(checker.certify_motion(a, b, check_limits=False).valid for a, b in zip(path[:-1], path[1:]))
        assert checker.depths(densify(path, 0.001), check_limits=False).max() <= 0
        for t in range(2):
            below_cut = s.cut[t, s.parent[t, 1:s.size[t]]]
            assert not (below_cut & ~s.cut[t, 1:s.size[t]]).any(), "a node grew from a cut one"
        cut += s.paths_cut
    assert cut > 0, "the spacing left no path to cut"
    plain = ConnectSearch(DEMO_START, DEMO_GOAL, panda.lower, panda.upper, 1.0, segment, 0)
    while not plain.run(64, checker):
        pass
    assert not plain.proven_path and plain.paths_cut == 0


def test_the_paths_motions_are_proven_on_the_bounds_and_the_gate_finds_them(panda):
    """motions_proven (what CompiledRRTConnect does with the path it found): a motion it proves
    is one the gate certifies afresh (pybullet near contact); where the discrete search's path
    grazes an obstacle between its checked states (seed 1 on the demo problem, in Franka's limits)
    it proves the other motions, and plan()'s search, which proves its path itself, cuts that one
    and searches on; where the path passes (seed 3), plan() finds the proven motions in the checker's cache
    and the gate certifies the rest (pybullet near contact), for less than half the states a
    fresh gate spends."""
    from armfilter.exact.paths import check_path
    from armfilter.planning.rrt_connect import motions_proven

    checker = ExactChecker(panda, DEMO_SCENE)
    space = oc.make_space(panda.lower, panda.upper)
    space.setup()
    for seed, grazes in ((1, True), (3, False)):  # (seed, 0): the planner's first search of that seed
        s = ConnectSearch(DEMO_START, DEMO_GOAL, panda.lower, panda.upper, 1.0, space.getLongestValidSegmentLength(),
                          (seed, 0))
        while not s.run(64, checker):
            pass
        path = s.path()
        proven = np.zeros(len(path) - 1, dtype=bool)
        assert motions_proven(path, checker.certify_bounds, proven) > len(path) - 1
        checker.forget()
        gate = [checker.certify_motion(a, b, check_limits=False).valid for a, b in zip(path[:-1], path[1:])]
        assert not any(p and not g for p, g in zip(proven, gate))
        assert (not all(gate)) == grazes and proven.sum() >= len(path) - 2  # near contact the bounds may not prove
        checker.forget()
        result = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="exact", checker=checker,
                      search=SearchConfig(seed=seed), shorten=False)  # the raw path, proven by the search
        assert result.solved and result.dense_check.valid and (result.search.paths_cut > 0) == grazes
        checker.forget()
        fresh = check_path(checker, result.path)
        assert fresh.valid
        if not grazes:  # the gate certified only what the bounds could not prove
            assert result.dense_check.states_checked < fresh.states_checked / 2


def test_a_cleared_planner_searches_anew_and_the_sequence_repeats(panda):
    """OMPL's Benchmark clears the planner between runs: each run is another search, and a new
    setup with the same seed repeats the same runs."""
    def runs():
        setup = make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, "exact", search=SearchConfig(seed=3))
        out = []
        for _ in range(2):
            assert oc.solve(setup, 10.0)
            out.append(np.array(oc.path_states(setup.getSolutionPath(), panda.dof)))
            setup.clear()
        return out

    first, again = runs(), runs()
    assert not np.array_equal(first[0], first[1])
    assert all(np.array_equal(x, y) for x, y in zip(first, again))


def test_a_stop_condition_ends_the_search(panda):
    """solve_until's condition is asked between compiled calls of a few iterations each."""
    scene, start, goal = DEMO_SCENE, DEMO_START, DEMO_GOAL
    if MBM is not None:  # a long search (thousands of iterations)
        scene = read_scene(MBM / "bookshelf_tall" / "scene0002.yaml")
        request = read_request(MBM / "bookshelf_tall" / "request0002.yaml", panda.joint_names)
        start, goal = request.start, request.goal
    setup = make_setup(panda, scene, start, goal, "exact", search=SearchConfig(seed=1))
    planner = setup.armfilter.planner
    solved = oc.solve_until(setup, lambda: planner.search is not None and planner.search.iterations >= 5)
    if not solved:
        assert 5 <= planner.search.iterations < 5 + ITERATIONS_PER_CALL
    assert setup.armfilter.clock.calls["motions"] == planner.search.motions


def test_an_invalid_start_is_answered_as_ompls_planners_answer_it(panda):
    from ompl import base as ob

    checker = ExactChecker(panda, DEMO_SCENE)
    inside_the_table = np.zeros(panda.dof)
    assert not checker.state_is_valid(list(inside_the_table))
    space = oc.make_space(panda.lower, panda.upper)
    setup = oc.og.SimpleSetup(space)
    setup.setStateValidityChecker(ExactValidityChecker(setup.getSpaceInformation(), checker))
    setup.setStartAndGoalStates(oc.new_state(space, inside_the_table), oc.new_state(space, DEMO_GOAL))
    setup.setPlanner(CompiledRRTConnect(setup.getSpaceInformation(), checker))
    oc.ou.setLogLevel(oc.ou.LOG_NONE)
    status = setup.solve(1.0)
    oc.quiet()
    assert status.getStatus() == ob.PlannerStatus.INVALID_START and not setup.haveSolutionPath()


@pytest.mark.parametrize("check", ["compiled", "compiled-certified"])
def test_compiled_is_refused_where_it_cannot_run(panda, check):
    for search, mode in [(SearchConfig(search_check=check, planner="PRM"), "exact"),
                         (SearchConfig(search_check=check), "lazy"),
                         (SearchConfig(search_check=check), "exact-default")]:
        with pytest.raises(ArmfilterError, match=f"search_check '{check}'"):
            make_setup(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode, search=search)
    assert SearchConfig().motion_check(MODES["exact"]) == "compiled"
    assert SearchConfig(planner="PRM").motion_check(MODES["exact"]) == "batch"
    assert SearchConfig().motion_check(MODES["prefilter"]) == "batch"
