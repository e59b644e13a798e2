import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import mbm_dir

from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.exact.paths import check_path, densify, segment_states
from armfilter.network import LayoutMismatchError, Prefilter
from armfilter.scenes import Scene, read_request, read_scene
from planners import PlanningInputError, make_setup, plan
from planners import ompl_compat as oc
from planners.config import MODES, SamplerConfig, SearchConfig
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START
from planners.motion import StepMotionValidator
from planners.sampler import PrefilterSampler
from planners.setup import repair

MBM = mbm_dir()
needs_mbm = pytest.mark.skipif(MBM is None, reason="MotionBenchMaker problems not found")
FAMILIES = sorted(p.name for p in MBM.iterdir() if p.is_dir()) if MBM else []


def problem(panda, family, i):
    scene = read_scene(MBM / family / f"scene{i:04d}.yaml")
    request = read_request(MBM / family / f"request{i:04d}.yaml", panda.joint_names)
    return scene, request.start, request.goal


@pytest.fixture(scope="module")
def prefilter(panda):
    return Prefilter.load("panda", robot=panda)


class LinearPredictor:
    """A stand-in network for sampler bookkeeping tests: depth = q[0] - 0.5 for every body."""

    threshold = 0.0

    def __init__(self):
        self.calls = []

    def predict(self, q):
        self.calls.append(len(q))
        return np.repeat((np.asarray(q)[:, :1] - 0.5), 8, axis=1).astype(np.float32)


def sampler_for(panda, predictor, goal, seed=0, **options):
    space = oc.make_space(panda.lower, panda.upper)
    return PrefilterSampler(space, predictor, goal, panda.lower, panda.upper, SamplerConfig(**options), seed), space


def test_refill_prunes_scores_and_orders(panda):
    predictor = LinearPredictor()
    goal = np.zeros(7)
    goal[0] = 2.5
    sampler, space = sampler_for(panda, predictor, goal, batch=200, keep=10, segment_points=4,
                                 uniform_fraction=0.0, record=True)
    sampler.refill()
    assert predictor.calls[0] == 200  # one batched prediction of the whole batch
    survivors = predictor.calls[1] // 4
    assert sampler.stats.pruned == 200 - survivors and len(sampler.queue) == 10
    assert all(q[0] <= 0.5 for q in sampler.queue)
    # Score: the positive predicted depth along the segment to the goal (q[0] rising to 2.5);
    # with this predictor it grows with the start's q[0], so the queue pops the smallest first.
    popped = [sampler.queue[-1 - i][0] for i in range(10)]
    assert popped == sorted(popped)
    state = oc.ob.State(space)
    for _ in range(25):  # 10 queued, then a second refill
        sampler.sampleUniform(state)
    assert sampler.stats.refills == 3 and sampler.stats.served == 25
    assert all(source == "queue" and q[0] <= 0.5 for q, source in sampler.stats.served_states)


class SlabPredictor:
    """A free slab |q0| <= 1 between two colliding regions: depth |q0| - 1 for every body."""

    threshold = 0.0

    def __init__(self):
        self.calls = []

    def predict(self, q):
        self.calls.append(len(q))
        return np.repeat(np.abs(np.asarray(q)[:, :1]) - 1.0, 8, axis=1).astype(np.float32)


@pytest.mark.parametrize("strategy, spread", [("bridge", 2.0), ("gaussian", 0.1)])
def test_narrow_passage_strategies_find_free_samples_by_the_rule_in_one_call(panda, strategy, spread):
    """bridge: midpoints of two predicted-colliding states, themselves predicted free; gaussian:
    the free state of a pair that straddles the boundary; either way one batched prediction per
    refill, and every queued sample predicted free."""
    predictor = SlabPredictor()
    sampler, _ = sampler_for(panda, predictor, np.zeros(7), batch=300, keep=1000, strategy=strategy, spread=spread)
    sampler.refill()
    assert predictor.calls == [300]  # 100 pairs and their midpoints
    queue = np.array(sampler.queue)
    assert len(queue) > 0 and (np.abs(queue[:, 0]) <= 1.0).all()
    found = queue[::-1][: sampler.stats.passage]  # pop order: the passage samples first
    assert sampler.stats.passage > 0
    if strategy == "gaussian":  # within a few spreads of the boundary |q0| = 1
        assert (np.abs(found[:, 0]) > 1.0 - 4 * spread).all()


def test_sampler_config_refuses_unknown_strategies_and_spreads():
    with pytest.raises(ValueError, match="strategy must be one of"):
        SamplerConfig(strategy="obstacle")
    with pytest.raises(ValueError, match="spread must be a positive number"):
        SamplerConfig(spread=0.0)


def test_uniform_fraction_is_honoured(panda):
    sampler, space = sampler_for(panda, LinearPredictor(), np.zeros(7), batch=64, keep=8,
                                 uniform_fraction=0.3, seed=1)
    state = oc.ob.State(space)
    for _ in range(2000):
        sampler.sampleUniform(state)
    assert 0.25 < sampler.stats.served_uniform / 2000 < 0.35


@pytest.mark.parametrize("strategy", ["prune", "bridge", "gaussian"])
def test_every_sampler_reaches_every_region_of_the_joint_box(panda, strategy):
    """Probabilistic completeness: whatever the network predicts, every strategy's samples reach
    every quarter of every joint's range, the quarters the network calls colliding too (here
    joint1 > 0.5 rad; reached through the uniform fraction, about as often as it promises)."""
    sampler, space = sampler_for(panda, LinearPredictor(), np.zeros(7), strategy=strategy, seed=3)
    state = oc.ob.State(space)
    served = []
    for _ in range(4000):
        sampler.sampleUniform(state)
        served.append(oc.read_state(state, 7))
    served = np.array(served)
    quarters = np.floor((served - panda.lower) / (panda.upper - panda.lower) * 4).clip(0, 3)
    for joint in range(7):
        assert set(quarters[:, joint].tolist()) == {0, 1, 2, 3}, (strategy, joint)
    flagged = np.mean(served[:, 0] > 0.5)  # predicted colliding: only the uniform fraction goes there
    share = (panda.upper[0] - 0.5) / (panda.upper[0] - panda.lower[0])
    assert 0.5 * 0.05 * share < flagged < 2 * 0.05 * share


@needs_mbm
def test_rrtconnect_draws_from_the_prefilter_sampler(panda, prefilter):
    scene, start, goal = problem(panda, "box", 1)
    result = plan(panda, scene, start, goal, mode="prefilter", prefilter=prefilter, timeout=20, search=SearchConfig(network_after=0, sampler=SamplerConfig(record=True)))  # the sampler from the start
    assert result.solved and result.dense_check.valid
    assert result.pruned > 0 and result.network_states > 0


@needs_mbm
def test_served_states_were_predicted_free(panda, prefilter):
    scene, start, goal = problem(panda, "table_pick", 2)
    setup = make_setup(panda, scene, start, goal, mode="prefilter", prefilter=prefilter, search=SearchConfig(sampler=SamplerConfig(record=True)))
    setup.solve(20.0)
    sampler = setup.armfilter.samplers[0]
    served = sampler.stats.served_states
    assert sampler.stats.served > 0 and len(served) == sampler.stats.served
    queued = np.array([q for q, source in served if source == "queue"])
    assert len(queued) > 0
    assert (prefilter.predict(queued).max(axis=1) <= prefilter.threshold).all()


def random_motions(panda, n, rng, checker):
    """Pairs (a, b) with a valid and b up to 0.6 rad away per joint."""
    a = panda.sample(4 * n, rng)
    a = a[checker.is_valid(a)][:n]
    b = np.clip(a + rng.uniform(-0.6, 0.6, size=a.shape), panda.lower, panda.upper)
    return a, b


def test_batch_motion_check_gives_ompls_answers(panda):
    """search_check="batch": the states OMPL's DiscreteMotionValidator checks, in one call; the
    answer to every motion is the one OMPL's own validator gives with the exact checker."""
    from ompl import base as ob

    scene = Scene.random(5)
    checker = ExactChecker(panda, scene)
    a, b = random_motions(panda, 120, np.random.default_rng(1), checker)
    setup = make_setup(panda, scene, a[0], a[1], "exact", checker=checker, search=SearchConfig(search_check="batch"))
    assert isinstance(setup.armfilter.motion, StepMotionValidator)
    setup.setup()  # the space's resolution
    si, space = setup.getSpaceInformation(), setup.getStateSpace()
    theirs = ob.DiscreteMotionValidator(si)
    starts, ends = [oc.new_state(space, x) for x in a], [oc.new_state(space, y) for y in b]  # kept alive
    answers = [[v.checkMotion(x(), y()) for x, y in zip(starts, ends)] for v in (setup.armfilter.motion, theirs)]
    assert answers[0] == answers[1]
    assert 10 <= sum(answers[0]) <= len(a) - 10, "the sample must hold both free and colliding motions"


@pytest.mark.parametrize("scene_name", ["random", "mbm"])
def test_certified_motions_never_collide_on_a_very_dense_check(panda, scene_name):
    """Every motion the certificate accepts passes an exact check at 0.001 rad; the certificate
    rejects every motion that the dense check finds in collision."""
    if scene_name == "mbm" and MBM is None:
        pytest.skip("no MBM problems")
    scene = Scene.random(5) if scene_name == "random" else problem(panda, "bookshelf_small", 3)[0]
    checker = ExactChecker(panda, scene)
    a, b = random_motions(panda, 150, np.random.default_rng(0), checker)
    certified = [checker.certify_motion(x, y).valid for x, y in zip(a, b)]
    dense = [checker.first_collision(segment_states(x, y, 0.001), check_limits=False) < 0 for x, y in zip(a, b)]
    assert not any(c and not d for c, d in zip(certified, dense))
    assert 10 <= sum(certified) <= len(a) - 10, "the sample must hold both free and colliding motions"
    # The (state, fraction) form: the certified prefix ends before any colliding state.
    for x, y, c in list(zip(a, b, certified))[:40]:
        f = checker.certified_fraction(x, y)
        assert (f == 1.0) == c
        prefix = segment_states(x, x + f * (y - x), 0.001) if f > 0 else x[None]
        assert checker.first_collision(prefix, check_limits=False) < 0

@needs_mbm
@pytest.mark.parametrize("planner", ["RRTConnect", "PRM", "BITstar", "KPIECE1"])
def test_drop_in_checker_with_other_planners(panda, planner):
    scene, start, goal = problem(panda, "table_under_pick", 1)
    timeout = 3.0 if planner == "BITstar" else 30.0
    result = plan(panda, scene, start, goal, mode="exact", timeout=timeout, search=SearchConfig(planner=planner))
    assert result.solved, planner
    assert result.dense_check.valid and result.exact_checks > 0


@needs_mbm
@pytest.mark.parametrize("family", FAMILIES)
def test_every_returned_path_is_densely_valid(panda, prefilter, family):
    checker = ExactChecker(panda, Scene(()))
    for i, mode in [(1, "exact"), (2, "prefilter"), (3, "lazy"), (4, "lazy+prefilter")]:
        if (family, i) == ("table_under_pick", 3):  # its goal lies past Franka's joint 4 limit (refused)
            i = 5
        scene, start, goal = problem(panda, family, i)
        result = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=checker, timeout=20, search=SearchConfig(seed=i, network_after=0))  # lazy modes: the network decides from the start
        if result.solved:
            assert result.dense_check.valid, (family, i, mode, result.dense_check)
            assert np.allclose(result.path[0], start) and np.allclose(result.path[-1], goal)


def test_bad_inputs_fail_before_planning(panda, xarm7):
    scene = Scene.random(0)
    checker = ExactChecker(panda, scene)
    free = panda.sample(200, 3)
    free = free[checker.is_valid(free)]
    colliding = panda.sample(200, 4)
    colliding = colliding[~checker.is_valid(colliding)]
    with pytest.raises(PlanningInputError, match=r"start: joint states must have shape \(N, 7\)"):
        make_setup(panda, scene, free[0][:6], free[1], checker=checker)
    with pytest.raises(PlanningInputError, match="goal: joint state 0: panda_joint4 = 0.5 is outside"):
        make_setup(panda, scene, free[0], np.array([0, 0, 0, 0.5, 0, 1, 0]), checker=checker)
    with pytest.raises(PlanningInputError, match="start is in collision"):
        make_setup(panda, scene, colliding[0], free[1], checker=checker)
    with pytest.raises(LayoutMismatchError, match="was made for robot 'panda'"):
        Prefilter.load("panda", robot=xarm7)
    with pytest.raises(ValueError, match="mode must be one of"):
        make_setup(panda, scene, free[0], free[1], mode="fast", checker=checker)


def test_plain_ompl_script_with_the_plugin_exits_cleanly(tmp_path):
    """The README's snippet: plain OMPL code with our checker and sampler, its own exit code."""
    script = tmp_path / "user.py"
    script.write_text('''
import sys
import planners
from ompl import base as ob, geometric as og
from armfilter import Robot
from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.network import Prefilter
from armfilter.scenes import Scene
from planners import ExactValidityChecker, PrefilterSampler, StepMotionValidator

robot, scene = Robot.load("panda"), Scene.random(1)
checker, prefilter = ExactChecker(robot, scene), Prefilter.load("panda")
prefilter.set_scene(scene)
space = ob.RealVectorStateSpace(7)
bounds = ob.RealVectorBounds(7)
for i in range(7):
    bounds.setLow(i, robot.lower[i]); bounds.setHigh(i, robot.upper[i])
space.setBounds(bounds)
q = robot.sample(400, 0)
q = q[checker.is_valid(q)]
samplers = []
space.setStateSamplerAllocator(ob.StateSamplerAllocator(
    lambda s: samplers.append(PrefilterSampler(s, prefilter, q[1], robot.lower, robot.upper)) or samplers[-1]))
setup = og.SimpleSetup(space)
si = setup.getSpaceInformation()
validity = ExactValidityChecker(si, checker)
setup.setStateValidityChecker(validity)
motion = StepMotionValidator(si, checker, max_step=0.01)
si.setMotionValidator(motion)
start, goal = ob.State(space), ob.State(space)
for i in range(7):
    start[i], goal[i] = q[0][i], q[1][i]
setup.setStartAndGoalStates(start, goal)
setup.setPlanner(og.RRTConnect(si))
solved = setup.solve(30.0)
print("solved", bool(solved), "samples from armfilter", samplers[0].stats.served if samplers else 0)
sys.exit(4)
''')
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 4, out.stderr[-3000:]
    assert "solved True" in out.stdout and "samples from armfilter 0" not in out.stdout


def test_demo_problem_is_valid_and_the_demo_runs(panda, tmp_path):
    from planners.demo import DEMO_GOAL, DEMO_MODES, DEMO_SCENE, DEMO_START

    with ExactChecker(panda, DEMO_SCENE) as checker:
        assert checker.is_valid(np.stack([DEMO_START, DEMO_GOAL])).all()
    out = subprocess.run([sys.executable, "-m", "armfilter.cli", "demo", "--seeds", "1", "--out", str(tmp_path / "d.png")],
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    for mode in DEMO_MODES:
        assert f"\n{mode} " in out.stdout
    assert f"({len(DEMO_MODES)} modes)" in out.stdout  # each mode's path drawn
    assert (tmp_path / "d.png").stat().st_size > 20_000


def test_the_demo_finds_a_problem_for_your_own_arm(tmp_path):
    """`armfilter demo --urdf`: a problem found for that arm in the demo scene; without a model
    for it, the exact modes only, each path certified."""
    import pybullet_data

    kuka = str(Path(pybullet_data.getDataPath()) / "kuka_iiwa" / "model.urdf")
    out = subprocess.run([sys.executable, "-m", "armfilter.cli", "demo", "--urdf", kuka, "--seeds", "1", "--out",
                          str(tmp_path / "k.png")], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "lbr_iiwa, scene 'demo-shelf'" in out.stdout and "the exact modes only" in out.stdout
    assert "\nexact " in out.stdout and "\nexact-default " in out.stdout and "\nlazy " not in out.stdout
    assert "1/1 valid" in out.stdout.split("\nexact ")[1].splitlines()[0]
    assert (tmp_path / "k.png").stat().st_size > 20_000


def test_the_demo_of_a_built_in_robot_runs_every_mode_with_its_shipped_model(tmp_path):
    """`armfilter demo --robot kuka_iiwa`: the KUKA's shipped model drives the network modes,
    on a problem found for it in the demo scene; every path certified."""
    from planners.demo import DEMO_MODES

    out = subprocess.run([sys.executable, "-m", "armfilter.cli", "demo", "--robot", "kuka_iiwa", "--seeds", "1",
                          "--out", str(tmp_path / "k.png")], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "kuka_iiwa, scene 'demo-shelf'" in out.stdout and "no model" not in out.stdout
    for mode in DEMO_MODES:
        row = out.stdout.split(f"\n{mode} ")[1].splitlines()[0]
        assert "1/1 valid" in row, mode
        states, motions, predicted = (float(v) for v in row.split()[2:5])
        assert states > 2, row  # the search worked: not a straight line
        if MODES[mode].network:
            assert predicted > 0, row  # and the network modes used the network
    assert f"({len(DEMO_MODES)} modes)" in out.stdout


def test_the_demo_problem_of_every_robot_needs_a_search(any_robot):
    """demo_problem's start and goal are free and the straight motion between them collides (the
    farthest pair alone was a straight line for the KUKA and the xArm7)."""
    from planners.demo import DEMO_SCENE, demo_problem

    with ExactChecker(any_robot, DEMO_SCENE) as checker:
        start, goal = demo_problem(any_robot, DEMO_SCENE, checker)
        assert checker.is_valid(np.stack([start, goal])).all()
        assert checker.first_collision(segment_states(start, goal, 0.01), check_limits=False) >= 0


@needs_mbm
def test_runs_are_paired_and_independent_of_what_ran_before(panda):
    """A seed fixes the search's samples whatever ran earlier in the process (OMPL's own
    generator is seeded once per process); so plain OMPL and the safe mode, with the same seed,
    grow the same tree, and the safe mode's extra checks are its gate's and repair's only."""
    scene, start, goal = problem(panda, "box", 2)  # seed 4: a plain path that passes the gate, so no repair
    checker = ExactChecker(panda, scene)
    first = plan(panda, scene, start, goal, mode="exact-default", checker=checker, search=SearchConfig(seed=4))
    plan(panda, scene, start, goal, mode="exact-default", checker=checker, search=SearchConfig(seed=5))  # moves OMPL's generator
    again = plan(panda, scene, start, goal, mode="exact-default", checker=checker, search=SearchConfig(seed=4))
    other = plan(panda, scene, start, goal, mode="exact-default", checker=checker, search=SearchConfig(seed=5))
    assert np.array_equal(first.path, again.path) and first.exact_checks == again.exact_checks
    assert not np.array_equal(first.path, other.path)
    # A new checker: certificates the report-only check of `first` left in the cache would hide the gate's cost.
    safe = plan(panda, scene, start, goal, mode="exact", checker=ExactChecker(panda, scene),
                search=SearchConfig(seed=4, search_check="batch"), shorten=False)
    assert safe.repaired_segments == 0 and safe.dense_check.states_checked > 0
    assert np.array_equal(safe.path, first.path)
    assert safe.exact_checks - first.exact_checks == safe.dense_check.states_checked  # the gate's, nothing else


def test_search_bounds_are_validated_and_honoured(panda):
    scene = Scene.random(0)
    checker = ExactChecker(panda, scene)
    free = panda.sample(200, 3)
    free = free[checker.is_valid(free)]
    a = free[0]
    near = np.clip(a + np.random.default_rng(0).uniform(-0.4, 0.4, (50, 7)), panda.lower, panda.upper)
    b = near[checker.is_valid(near)][0]
    lo, hi = np.minimum(a, b) - 0.2, np.maximum(a, b) + 0.2
    lo, hi = np.maximum(lo, panda.lower), np.minimum(hi, panda.upper)
    with pytest.raises(ValueError, match="bounds must be two arrays of 7"):
        make_setup(panda, scene, a, b, checker=checker, search=SearchConfig(bounds=(lo[:6], hi[:6])))
    with pytest.raises(ValueError, match="bounds must be two sequences of the same length"):
        SearchConfig(bounds=(lo[:6], hi))
    with pytest.raises(ValueError, match="lower < upper"):
        make_setup(panda, scene, a, b, checker=checker, search=SearchConfig(bounds=(hi, lo)))
    with pytest.raises(ValueError, match="inside the joint limits"):
        make_setup(panda, scene, a, b, checker=checker, search=SearchConfig(bounds=(panda.lower - 1, panda.upper)))
    for check in ("compiled", "batch"):  # the compiled search samples the space's bounds itself
        setup = make_setup(panda, scene, a, b, checker=checker, search=SearchConfig(bounds=(lo, hi), search_check=check))
        assert setup.solve(10.0)
        states = np.array(oc.path_states(setup.getSolutionPath(), 7))
        assert ((states >= lo - 1e-12) & (states <= hi + 1e-12)).all()
    assert setup.armfilter.samplers  # the seeded uniform sampler was allocated for OMPL's search
    # The network's sampler keeps to the box too, from the start (network_after=0) and after.
    setup = make_setup(panda, scene, a, b, mode="prefilter", checker=checker,
                       search=SearchConfig(bounds=(lo, hi), network_after=0, sampler=SamplerConfig(record=True)))
    assert setup.solve(10.0)
    served = np.array([v for sampler in setup.armfilter.samplers for v, _ in sampler.stats.served_states])
    assert len(served) and ((served >= lo - 1e-12) & (served <= hi + 1e-12)).all()
    states = np.array(oc.path_states(setup.getSolutionPath(), 7))
    assert ((states >= lo - 1e-12) & (states <= hi + 1e-12)).all()


def test_repair_replaces_colliding_segments_with_certified_detours(panda):
    """A straight path through obstacles comes back certified, with the same ends, and an
    independent dense check (0.001 rad, depths) finds no penetration on it."""
    scene = Scene.random(5)
    checker = ExactChecker(panda, scene)
    rng = np.random.default_rng(2)
    a, b = random_motions(panda, 200, rng, checker)
    blocked = [(x, y) for x, y in zip(a, b) if checker.first_collision(y[None]) < 0
               and not checker.certify_motion(x, y).valid][:3]
    assert len(blocked) == 3
    for x, y in blocked:
        path, repaired, check = repair(np.stack([x, y]), panda, scene, checker, time.perf_counter() + 20, seed=0)
        assert path is not None and repaired >= 1 and check.valid
        assert np.array_equal(path[0], x) and np.array_equal(path[-1], y)
        assert checker.depths(densify(path, 0.001), check_limits=False).max() <= 0


def test_the_last_pass_of_repairs_is_checked_too(panda, monkeypatch):
    """A path the last pass of repairs made valid is returned, not given up: with one pass
    allowed, a blocked motion re-planned once comes back certified."""
    import planners.setup as setup_module

    scene = Scene.random(5)
    checker = ExactChecker(panda, scene)
    a, b = random_motions(panda, 200, np.random.default_rng(2), checker)
    x, y = next((x, y) for x, y in zip(a, b) if checker.first_collision(y[None]) < 0
                and not checker.certify_motion(x, y).valid)
    monkeypatch.setattr(setup_module, "REPAIR_PASSES", 1)
    path, repaired, check = repair(np.stack([x, y]), panda, scene, checker, time.perf_counter() + 20, seed=0)
    assert path is not None and repaired >= 1 and check.valid
    assert checker.depths(densify(path, 0.001), check_limits=False).max() <= 0


def test_a_repair_that_fails_the_gate_is_searched_again_certified(panda, monkeypatch):
    """The first pass re-plans with the exact mode's discrete search; a detour that still fails
    the gate is re-planned with motions certified during the search, whose path passes."""
    import planners.setup as setup_module

    scene = Scene.random(5)
    checker = ExactChecker(panda, scene)
    a, b = random_motions(panda, 200, np.random.default_rng(2), checker)
    x, y = next((x, y) for x, y in zip(a, b) if checker.first_collision(y[None]) < 0
                and not checker.certify_motion(x, y).valid)
    replan, checks = setup_module._replan_segment, []

    def first_detour_still_blocked(a, b, *args):
        checks.append(args[-1])
        return np.stack([a, b]) if len(checks) == 1 else replan(a, b, *args)

    monkeypatch.setattr(setup_module, "_replan_segment", first_detour_still_blocked)
    path, repaired, check = repair(np.stack([x, y]), panda, scene, checker, time.perf_counter() + 20, seed=0)
    assert checks[:2] == ["compiled", "compiled-certified"] and repaired == len(checks)
    assert path is not None and check.valid and checker.depths(densify(path, 0.001), check_limits=False).max() <= 0


def test_repair_bridges_a_waypoint_at_contact(panda):
    """RRT-Connect's extensions stop on obstacles' surfaces: a waypoint a hair from contact,
    from which no motion certifies, is bridged over (re-planned from the waypoint before it), so
    the repair returns a certified path instead of failing until its deadline."""
    checker = ExactChecker(panda, DEMO_SCENE)
    start, goal = DEMO_START, DEMO_GOAL
    lo, hi = 0.0, checker.certified_fraction(start, goal) + 0.05  # bisect to the first contact on the way
    assert checker.first_collision((start + hi * (goal - start))[None]) >= 0
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if checker.first_collision((start + mid * (goal - start))[None]) < 0 else (lo, mid)
    touching = start + lo * (goal - start)
    assert -1e-5 < checker.depths(touching[None]).max() <= 0  # valid, at contact
    assert checker.certified_fraction(touching, goal) == 0.0  # nothing certifies from there
    path, repaired, check = repair(np.stack([start, touching, goal]), panda, DEMO_SCENE, checker,
                                   time.perf_counter() + 20, seed=0)
    assert path is not None and check.valid and repaired >= 1
    assert not any(np.array_equal(w, touching) for w in path)
    assert checker.depths(densify(path, 0.001), check_limits=False).max() <= 0


def blind(prefilter, depth: float):
    """The prefilter with its network replaced by a constant prediction (a network that sees
    nothing, depth -0.01, or that flags everything, depth > 0)."""
    prefilter.sparse = lambda qs, parallel=False: np.full((len(qs), 8), depth, dtype=np.float32)
    return prefilter


def thin_plate_problem(panda):
    """A 3 mm plate between two valid states whose straight motion crosses it."""
    from armfilter.scenes import Obstacle

    scene = Scene((Obstacle("box", (0.6, 0.6, 0.003), (0.45, 0.0, 0.45), name="plate"),))
    checker = ExactChecker(panda, scene)
    rng = np.random.default_rng(7)
    q = panda.sample(3000, rng)
    q = q[checker.is_valid(q)]
    for a, b in zip(q[::2], q[1::2]):
        if not checker.certify_motion(a, b).valid and np.abs(b - a).max() < 2.0:
            return scene, checker, a, b
    raise AssertionError("no crossing motion found")


@pytest.mark.parametrize("depth", [-0.01, 0.05])
def test_lazy_mode_is_safe_with_a_network_that_is_always_wrong(panda, depth):
    """A network that misses every obstacle (the thin plate it cannot see) or flags every state:
    the lazy mode still returns only paths that pass the exact gate and a dense depth check."""
    scene, checker, start, goal = thin_plate_problem(panda)
    prefilter = blind(Prefilter.load("panda", robot=panda), depth)
    for seed in range(3):
        result = plan(panda, scene, start, goal, mode="lazy", prefilter=prefilter, checker=checker, timeout=20, search=SearchConfig(seed=seed, network_after=0))  # the network decides from the start
        assert result.solved
        assert result.dense_check.valid and check_path(ExactChecker(panda, scene), result.path).valid
        assert checker.depths(densify(result.path, 0.002), check_limits=False).max() <= 0
    # The straight motion through the plate: a blind network accepts it (the gate is what
    # protects the result); one that flags everything has each state confirmed exactly.
    setup = make_setup(panda, scene, start, goal, mode="lazy", prefilter=prefilter, checker=checker)
    space, motion = setup.getStateSpace(), setup.armfilter.motion
    accepted = motion.checkMotion(oc.new_state(space, start), oc.new_state(space, goal))
    assert accepted == (depth < 0)
    assert (motion.confirmations > 0) == (depth > 0)
    assert motion.threshold == prefilter.threshold  # the model's, chosen on validation data
    above = make_setup(panda, scene, start, goal, mode="lazy", prefilter=prefilter, checker=checker, search=SearchConfig(lazy_threshold=0.1))
    motion = above.armfilter.motion  # a threshold above every prediction: nothing flagged, nothing confirmed
    assert motion.checkMotion(oc.new_state(space, start), oc.new_state(space, goal)) and motion.confirmations == 0


def test_lazy_mode_with_the_shipped_model_on_a_thin_plate(panda):
    scene, checker, start, goal = thin_plate_problem(panda)
    prefilter = Prefilter.load("panda", robot=panda)
    for seed in range(3):
        result = plan(panda, scene, start, goal, mode="lazy", prefilter=prefilter, checker=checker, timeout=20, search=SearchConfig(seed=seed, network_after=0))  # the network decides from the start
        assert result.solved and result.dense_check.valid
        assert checker.depths(densify(result.path, 0.002), check_limits=False).max() <= 0


@needs_mbm
@pytest.mark.parametrize("mode", ["lazy", "prefilter", "lazy+prefilter"])
def test_network_modes_hand_over_to_the_network_only_when_the_exact_search_is_slow(panda, prefilter, mode):
    """An easy problem solved in the first phase: a network mode returns exact's path (the same
    samples, the same motion checks, so the same tree) and makes no prediction; with
    network_after=0 the network takes part from the start."""
    scene, start, goal = problem(panda, "table_pick", 1)
    exact = plan(panda, scene, start, goal, mode="exact", checker=ExactChecker(panda, scene), search=SearchConfig(seed=0))
    assert exact.solved and exact.planning_seconds < 1.0
    long_exact_phase = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=ExactChecker(panda, scene), search=SearchConfig(seed=0, network_after=100_000))
    assert np.array_equal(long_exact_phase.path, exact.path) and long_exact_phase.network_states == 0
    # plan runs the first phase as the exact mode's own search, without OMPL's objects: the same checks
    assert long_exact_phase.exact_checks == exact.exact_checks and long_exact_phase.network_choice is None
    # With OMPL's planner in both phases (search_check "batch"), the same tree as the exact mode's batch search.
    batch = plan(panda, scene, start, goal, mode="exact", checker=ExactChecker(panda, scene),
                 search=SearchConfig(seed=0, search_check="batch"))
    same = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=ExactChecker(panda, scene),
                search=SearchConfig(seed=0, network_after=100_000, search_check="batch"))
    assert np.array_equal(same.path, batch.path) and same.exact_checks == batch.exact_checks
    network = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=ExactChecker(panda, scene), search=SearchConfig(seed=0, network_after=0))
    assert network.solved and network.dense_check.valid and network.network_states > 0


def test_search_stats_count_the_same_tree_the_same_way(panda):
    """A prefilter run that never hands over to the network grows exact's tree: the same samples,
    motion and state checks and tree; the time split adds up to the search's time."""
    checker = ExactChecker(panda, DEMO_SCENE)
    exact = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="exact", checker=checker,
                 search=SearchConfig(seed=1, search_check="batch"))
    late = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="prefilter", checker=ExactChecker(panda, DEMO_SCENE),
                search=SearchConfig(seed=1, network_after=10**9, search_check="batch"))
    a, b = exact.search, late.search
    assert (a.samples, a.motions, a.states, a.tree_vertices) == (b.samples, b.motions, b.states, b.tree_vertices)
    assert a.motions > 0 and a.tree_vertices >= 2 and a.predictions == 0 and b.predictions == 0
    parts = a.seconds
    assert parts["motions"] + parts["states"] + parts["samples"] + parts["ompl"] == pytest.approx(parts["search"])
    assert parts["setup"] > 0 and parts["search"] > 0 and parts["gate"] > 0
    assert parts["setup"] + parts["search"] + parts["gate"] + exact.shorten_seconds == pytest.approx(
        exact.planning_seconds, rel=0.02)  # the split, with the shortening, is the planning time
    # By default both run the compiled search: the prefilter mode's first phase is the exact mode's.
    compiled = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="exact", checker=ExactChecker(panda, DEMO_SCENE),
                    search=SearchConfig(seed=1), shorten=False)  # shortened, its raw path is not proven in the search
    first_phase = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="prefilter",
                       checker=ExactChecker(panda, DEMO_SCENE), search=SearchConfig(seed=1, network_after=10**9),
                       shorten=False)
    a, b = compiled.search, first_phase.search
    assert (a.samples, a.motions, a.states, a.tree_vertices) == (b.samples, b.motions, b.states, b.tree_vertices)
    assert a.motions > 0 and a.samples == 0 and np.array_equal(compiled.path, first_phase.path)


def test_planners_whose_planner_data_crashes_ompl_are_not_asked_for_it(tmp_path):
    """BIT* and its kin make ompl 1.7.0's process crash at exit after getPlannerData: plan()
    leaves their tree size out, and the process exits with its own status."""
    script = tmp_path / "bit.py"
    script.write_text("""
import sys
import planners
from armfilter import Robot
from planners import SearchConfig, plan
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START
r = plan(Robot.load("panda"), DEMO_SCENE, DEMO_START, DEMO_GOAL, timeout=3.0, search=SearchConfig(planner="BITstar"))
print(r.search.tree_vertices)
sys.exit(3)
""")
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300)
    assert out.returncode == 3, out.stderr[-2000:]
    assert out.stdout.strip() == "None"


def test_path_length_is_the_sum_of_the_waypoints_distances(panda):
    """path_length (a compiled loop) against the distances summed one by one; a single waypoint
    has length 0, and a list of waypoints is taken as an array."""
    from armfilter.exact.paths import path_length

    path = panda.sample(13, np.random.default_rng(5))
    expected = sum(float(np.sqrt(((b - a) ** 2).sum())) for a, b in zip(path[:-1], path[1:]))
    assert path_length(path) == pytest.approx(expected, rel=1e-12)
    assert path_length(path.tolist()) == path_length(path) and path_length(path[:1]) == 0.0


def test_the_first_plan_of_a_process_finds_its_kernels_compiled(tmp_path):
    """load_kernels (which plan and make_setup run before their clocks start) compiles every
    kernel a plan uses, with the argument types a real scene gives them: in a new process with an
    empty numba cache (a fresh install), after it, planning the demo problem, the demo shelf as a
    point cloud (and, where present, MotionBenchMaker box 1 and bookshelf_tall 2, whose tree
    outgrows its first allocation: 5.3 s of compiling inside that plan once) compiles nothing more, and after its network part neither do the lazy and prefilter modes using the network
    from the start, so numba's compilation never eats into a timeout (on a fresh install the
    README's plan(timeout=10) used to come back unsolved)."""
    script = tmp_path / "kernels.py"
    script.write_text(f"""
import importlib, pkgutil, sys
import planners
import armfilter
from numba.core.registry import CPUDispatcher
from armfilter import Robot
from planners import SearchConfig, load_kernels, plan
from planners.demo import DEMO_GOAL, DEMO_SCENE, DEMO_START

def kernels():
    out = {{}}
    for package in (armfilter, planners):
        for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
            module = importlib.import_module(info.name)
            for name, value in vars(module).items():
                if isinstance(value, CPUDispatcher) and value.__module__ == module.__name__:
                    out[module.__name__ + "." + name] = len(value.signatures)
    return out

robot = Robot.load("panda")
assert load_kernels(robot) > 0 and load_kernels(robot) == 0.0
loaded = kernels()
assert loaded["armfilter.planning.rrt_connect.connect"] == 1, loaded
problems = [(DEMO_SCENE, DEMO_START, DEMO_GOAL)]
mbm = {str(mbm_dir())!r}
if mbm != "None":
    from pathlib import Path
    from armfilter.scenes import read_request, read_scene
    request = read_request(Path(mbm) / "box" / "request0001.yaml", robot.joint_names)
    problems.append((read_scene(Path(mbm) / "box" / "scene0001.yaml"), request.start, request.goal))
    request = read_request(Path(mbm) / "bookshelf_tall" / "request0002.yaml", robot.joint_names)
    scene = read_scene(Path(mbm) / "bookshelf_tall" / "scene0002.yaml")
    outgrown = plan(robot, scene, request.start, request.goal, mode="exact", timeout=60)  # seed 0: ~3,800 nodes
    assert outgrown.solved and outgrown.search.tree_vertices > 1024, outgrown.search  # past the first allocation
import numpy as np, trimesh
from armfilter import PointCloud, Scene
boxes = [trimesh.creation.box(ob.size, trimesh.transformations.translation_matrix(ob.position))
         for ob in DEMO_SCENE.obstacles if ob.kind == "box"]
points = np.concatenate([trimesh.sample.sample_surface(box, 2000, seed=0)[0] for box in boxes])
cloud_scene = Scene((), clouds=(PointCloud(points, radius=0.0005),), name="demo-cloud")  # the shelf as points
problems.append((cloud_scene, DEMO_START, DEMO_GOAL))
for scene, start, goal in problems:
    assert plan(robot, scene, start, goal, mode="exact", timeout=60).solved
after = kernels()
grew = {{k: (loaded.get(k, 0), v) for k, v in after.items() if v > loaded.get(k, 0)}}
assert not grew, grew
assert load_kernels(robot, network=True) > 0 and load_kernels(robot, network=True) == 0.0
loaded = kernels()
for mode in ("lazy", "prefilter"):
    for scene in (DEMO_SCENE, cloud_scene):
        assert plan(robot, scene, DEMO_START, DEMO_GOAL, mode=mode, timeout=60,
                    search=SearchConfig(seed=0, network_after=0)).solved
grew = {{k: (loaded.get(k, 0), v) for k, v in kernels().items() if v > loaded.get(k, 0)}}
assert not grew, grew
print("kernels", sum(v > 0 for v in loaded.values()))
""")
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}  # empty: a fresh install's first process
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=1200, env=env)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "kernels" in done.stdout


@needs_mbm
def test_network_modes_measure_both_costs_and_keep_the_cheaper(panda, prefilter):
    """Past the hand-over, with network_probe > 0, the network modes probe the network phase for
    that many motions and compare its cost per motion with the exact search's, measured in the
    same plan: the path comes from the one kept (PlanResult.network_choice), certified either
    way; with network_choice="always" no choice is made, the network phase runs on, and a seeded
    run gives the same path and counts twice. bookshelf_tall 2
    (seed 0) needs thousands of motions, so every mode reaches the hand-over."""
    scene, start, goal = problem(panda, "bookshelf_tall", 2)
    checker = ExactChecker(panda, scene)
    for mode in ("lazy", "prefilter"):
        chosen = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=checker, timeout=30,
                      search=SearchConfig(seed=0, network_probe=20))
        assert chosen.solved and chosen.dense_check.valid and chosen.network_choice in ("exact", "network")
        assert chosen.network_states > 0  # the probe used the network
        costs = chosen.network_costs  # the choice follows the two costs it measured (None: the probe solved)
        assert costs is not None or chosen.network_choice == "network"
        if costs is not None:
            assert costs["exact_s_per_motion"] > 0 and costs["network_s_per_motion"] > 0
            assert (chosen.network_choice == "exact") == (costs["network_s_per_motion"] > costs["exact_s_per_motion"])
        checker.forget()
        always = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=checker, timeout=30,
                      search=SearchConfig(seed=0, network_choice="always"))  # no choice: the network phase runs on
        assert always.solved and always.dense_check.valid and always.network_choice is None
        assert always.network_costs is None
        checker.forget()
        again = plan(panda, scene, start, goal, mode=mode, prefilter=prefilter, checker=checker, timeout=30,
                     search=SearchConfig(seed=0, network_choice="always"))  # a seeded run repeats exactly
        assert np.array_equal(again.path, always.path) and again.network_states == always.network_states
        assert (again.search.motions, again.search.states) == (always.search.motions, always.search.states)
        if chosen.network_choice == "exact":  # the network phase stopped after its probe
            assert chosen.network_states < always.network_states
        checker.forget()
    late = plan(panda, DEMO_SCENE, DEMO_START, DEMO_GOAL, mode="lazy", prefilter=prefilter,
                search=SearchConfig(network_after=10**6))
    assert late.network_choice is None and late.network_states == 0  # solved before the hand-over
    with pytest.raises(ArmfilterError, match="network_probe must be a number of motions >= 0"):
        SearchConfig(network_probe=-1)
