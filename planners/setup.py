"""make_setup and plan: a ready OMPL problem for an arm in a scene, in one call."""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.exact.checker import check_robot_and_scene
from armfilter.exact.cloud import certified_against, cloud_shapes, points_near_robot
from armfilter.exact.motion_bound import pair_stretch, pair_travel
from armfilter.exact.paths import DENSE_STEP, PathCheck, check_path, path_length
from armfilter.network import Prefilter
from armfilter.network.features import require_robot
from armfilter.planning.shortcut import shorten as shorten_path
from armfilter.robots.model import LIMIT_TOLERANCE, InvalidStateError, Robot
from armfilter.scenes import PointCloud, Scene
from armfilter.trajectory import Trajectory, TrajectoryConfig, time_path

from . import ompl_compat as oc
from .clock import KINDS, SearchClock
from .compiled import PROOF_CUTS, CompiledRRTConnect, longest_valid_segment, note_proven, resume_search, search_path
from .config import COMPILED_CHECKS, COMPILED_PLANNERS, MODES, Mode, SamplerConfig, SearchConfig, check_timeout
from .config import mode as find_mode
from .motion import CertifiedMotionValidator, NetworkMotionValidator, StepMotionValidator
from .sampler import PrefilterSampler, Switch, UniformSampler
from .validity import ExactValidityChecker

LAZY_SEARCH_SHARE = 0.5
"""The share of `plan`'s timeout the lazy modes' network-decided search may use before an exact
search takes over with the rest (so a misleading network costs time, never completeness); a
safety net behind LAZY_SEARCH_MOTIONS, which binds first on the problems measured."""
LAZY_SEARCH_MOTIONS = 5_000
"""Motions the lazy modes' network-decided search may check before the exact search takes over
(as LAZY_SEARCH_SHARE of the time, whichever comes first): the hand-over is by work done, so a
seeded run is the same on any machine unless its timeout binds. The demo problem's lazy searches
that solved checked 762-5,171 motions (3 seeds each, lazy and lazy+prefilter); lazy+prefilter
checked about 2,000 motions a second there (2-core Xeon), so 5,000 end before the clock's share
of a 10 s timeout."""
GATE_RESERVE = 0.25
"""The share of `plan`'s timeout the search leaves to the exact gate and its repairs: an anytime
planner (BIT*, RRT*) searches until its time is up, and would leave them none."""
SEARCH_STEP = 0.05
"""Radians per joint between the states a motion is checked at by search_check="step"."""
LAZY_STEP = 0.1
"""Radians per joint between the states the lazy modes predict on a motion (on MotionBenchMaker
problems 0.1 planned faster than 0.05: fewer predictions, and the gate catches what falls between)."""
REPAIR_MARGINS = (0.4, 1.6, None)
"""Radians added on each side of a failing segment's joint-space bounding box for the repair's
successive searches (None: the joint limits)."""
REPAIR_LOCAL_SHARE = 0.1
"""The share of the time left that a repair search in a box around the segment may use."""
REPAIR_PASSES = 10
"""Passes of repairs over a path (each re-plans every segment that fails and checks the result)
before `repair` gives up: a pass's detours can graze what the next pass re-plans."""
REPAIR_CLEARANCE = 0.001
"""Metres: a failing segment's interior end closer than this to contact is not re-planned from;
the repair bridges over it to the next waypoint. RRT-Connect's extensions stop at the last valid
state, on an obstacle's surface, and from a state at contact no motion certifies (MotionBenchMaker
box problem 38, seed 1: a waypoint 0.45 um from contact made every mode's repair fail for the
whole 30 s timeout)."""


_KERNELS_LOADED = {"exact": False, "network": False}
"""Which of load_kernels' parts this process has run (plan and make_setup run them once)."""


def load_kernels(robot: Robot, network: bool = False) -> float:
    """Compile (or load from numba's cache) the kernels a plan uses: the exact mode's (one plan
    in an empty scene, between two free states of `robot`, and the checker's depth and validity
    calls the gate's repairs use), and with `network` the network modes' (plans of the lazy and
    prefilter modes there that use the network from the start, with the robot's shipped model:
    the kernels are the same for any model). plan() and make_setup() run it once per process
    before their clocks start, so the compilation is neither planning time nor held against a
    timeout: on a fresh install the exact part took ~70 s, and the README's first
    plan(timeout=10) came back unsolved after 67 s; a lazy plan that used the network at once came
    back unsolved after 12 s (1.7 s once compiled). With the cache written, loading it made the
    README plan's planning_seconds 0.74 s, not 0.06 (2-core EPYC). Returns the seconds it took
    (0 once both parts asked for have run)."""
    from armfilter.network.prefilter import shipped_models

    exact, network = not _KERNELS_LOADED["exact"], network and not _KERNELS_LOADED["network"]
    if not (exact or network):
        return 0.0
    started = time.perf_counter()
    _KERNELS_LOADED["exact"] = True
    _KERNELS_LOADED["network"] |= network
    prefilter = None
    if network and robot.name in shipped_models():
        try:
            prefilter = Prefilter.load(robot.name, robot=robot)
        except ArmfilterError:  # a robot of that name whose model does not fit: no network to load for
            pass
    with ExactChecker(robot, Scene(())) as checker:
        q = robot.sample(64, np.random.default_rng(0))
        free = q[checker.is_valid(q)]
        if exact:
            checker.depths(free[:2])
            cloud_shapes([PointCloud([[1.5, 1.5, 1.5], [1.5, 1.5, 1.6]])])  # a cloud's field and patches, and
            points_near_robot(robot, q[0], np.zeros((1, 3)), 0.0)  # the body frames its ball probes place
            if len(free) >= 2:  # the proof of a path a search hands back unproven (its cuts used up): a
                note_proven(checker, free[:2], certified=False)  # demo shelf cloud's plan compiled it
            if len(free) >= 3:  # the certified shortening (plans in an empty scene are straight lines)
                shorten_path(free[:3], checker, longest_valid_segment(robot.lower, robot.upper))
            if len(free) >= 2:  # the gate's own certificate of a motion not in the cache (a shortened path's
                checker.forget()  # motions all are: a lazy plan's gate compiled it, on an empty numba cache)
                checker.certify_motion(free[0], free[1], check_limits=False)
                checker.certified_fraction(free[0], free[1], check_limits=False)
            pair_stretch(0.01, 1.0, 1.0, 0.0, 1.0, 0.0)  # called from Python where the gate measures a
            pair_travel(0.5, 1.0, 1.0, 0.0, 1.0, 0.0)  # close pair with pybullet (an empty scene has none)
        modes = (["exact"] if exact else []) + (["lazy", "prefilter"] if prefilter else [])
        for mode in modes if len(free) >= 2 else []:
            plan(robot, checker.scene, free[0], free[1], mode=mode, timeout=600.0, checker=checker,
                 prefilter=prefilter, search=SearchConfig(network_after=0))
    if prefilter is not None:
        network_costs(robot, prefilter)  # measured once per machine, stored: later processes read them
    return time.perf_counter() - started


COST_MOTIONS = 200
"""Motions each phase runs when the network modes' per-motion costs are measured (planners.costs):
in the paper's random scene 0 between the two free states of 256 whose tools lie farthest apart."""


def network_costs(robot: Robot, prefilter: Prefilter) -> dict:
    """{mode: {"exact_s_per_motion", "network_s_per_motion"}} for "lazy" and "prefilter" on this
    machine: read from planners.costs' file, or measured now (measure_network_costs) and stored."""
    from .costs import cost_key, read_costs, store_costs

    key = cost_key(robot)
    costs = read_costs(key)
    if costs is None or not {"lazy", "prefilter"} <= set(costs):
        costs = measure_network_costs(robot, prefilter)
        store_costs(key, costs)
    return costs


def measure_network_costs(robot: Robot, prefilter: Prefilter) -> dict:
    """Seconds per motion of the exact mode's compiled search and of each network mode's network
    phase (OMPL's planner with the network from the start), COST_MOTIONS motions each (or until
    solved), in the paper's random scene 0 between two free states far apart."""
    scene = Scene.random(0)
    out = {}
    with ExactChecker(robot, scene) as checker:
        q = robot.sample(256, np.random.default_rng(0))
        free = q[checker.is_valid(q)]
        if len(free) < 2:
            free = robot.sample(2, np.random.default_rng(1))
            scene = Scene(())
            checker.scene = scene
        tools = robot.fk(free)[:, -1, :3]
        far = np.linalg.norm(tools[:, None] - tools[None], axis=2)
        a, b = np.unravel_index(int(np.argmax(far)), far.shape)
        start, goal = free[a], free[b]
        started = time.perf_counter()
        _, found = search_path(checker, start, goal, robot.lower, robot.upper, SearchConfig().range, 0,
                               started + 10.0, cuts=0, prove=False, max_motions=COST_MOTIONS)
        exact = (time.perf_counter() - started) / max(found.motions if found else 0, 1)
        for mode in ("lazy", "prefilter"):
            search = SearchConfig(network_after=0)
            setup = _ompl_setup(robot, scene, _prepare(robot, scene, start, goal, mode, search, prefilter, checker),
                                search, None)
            counter, began = setup.armfilter.motion, time.perf_counter()
            oc.solve_until(setup, lambda counter=counter, began=began: counter.motions >= COST_MOTIONS
                           or time.perf_counter() > began + 10.0)
            network = (time.perf_counter() - began) / max(counter.motions, 1)
            out[mode] = {"exact_s_per_motion": exact, "network_s_per_motion": network}
    return out


class PlanningInputError(ArmfilterError):
    """A start or goal that cannot be planned from or to: wrong size, out of bounds, in collision."""


@dataclass
class PlanningContext:
    """What make_setup attaches to the SimpleSetup (as `setup.armfilter`); keeps it all alive."""

    robot: Robot
    scene: Scene
    mode: Mode
    search: SearchConfig
    checker: ExactChecker
    validity: ExactValidityChecker
    motion: StepMotionValidator | None
    prefilter: Prefilter | None
    samplers: list = field(default_factory=list)
    switch: Switch = field(default_factory=Switch)
    """Whether the PrefilterSamplers use the network (plan switches it off for its first phase)."""
    clock: SearchClock = field(default_factory=SearchClock)
    """Seconds and calls in the validators and samplers (planners.clock)."""
    start: np.ndarray | None = None
    goal: np.ndarray | None = None
    planner: object = None
    """The OMPL planner (kept alive here: OMPL holds a Python-made planner by a raw reference)."""


def _valid_state(name: str, q, robot: Robot) -> np.ndarray:
    try:
        qs = robot.validate(q)
    except InvalidStateError as e:
        raise PlanningInputError(f"{name}: {e}") from None
    if np.ndim(q) != 1:
        raise PlanningInputError(f"{name} must be one state of {robot.dof} joint values, got shape {np.shape(q)}")
    return qs[0]


def _check_endpoints(start, goal, robot: Robot, checker: ExactChecker) -> tuple[np.ndarray, np.ndarray]:
    """start and goal as (dof,) float64 states, free in the checker's scene (PlanningInputError
    naming the first that is not, and its deepest body), checked in one call (a compiled call
    from Python costs ~6 us before it checks anything)."""
    ends = {"start": _valid_state("start", start, robot), "goal": _valid_state("goal", goal, robot)}
    if checker.first_collision(np.stack(list(ends.values()))) >= 0:
        for name, q in ends.items():
            if checker.first_collision(q[None]) >= 0:
                depth = checker.depths(q[None])[0]
                b = int(np.argmax(depth))
                unseen = (" (the scene holds unknown space, what no depth camera saw free: the state may lie "
                          "in it; depth_clouds(unknown='free') / armfilter plan --unknown free takes it as free)"
                          if any(c.kind == "unknown" for c in checker.scene.clouds) else "")
                raise PlanningInputError(f"{name} is in collision: {robot.body_names[b]} penetrates by "
                                         f"{depth[b] * 1000:.1f} mm{unseen}")
    return ends["start"], ends["goal"]


def _check_bounds(bounds, robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """SearchConfig.bounds (already finite, lower < upper) against the robot's joints and limits."""
    lower, upper = (np.asarray(b, dtype=np.float64) for b in bounds)
    if lower.shape != (robot.dof,):
        raise ArmfilterError(f"bounds must be two arrays of {robot.dof} joint values, got {len(lower)} each")
    if (lower < robot.lower - LIMIT_TOLERANCE).any() or (upper > robot.upper + LIMIT_TOLERANCE).any():
        raise ArmfilterError("bounds must lie inside the joint limits")
    return lower, upper


_DEFAULT_SAMPLER = SamplerConfig()


@dataclass(frozen=True)
class _Problem:
    """A query checked by _prepare: what make_setup and plan's direct search start from."""

    kind: Mode
    check: str
    """The search check (SearchConfig.motion_check)."""
    checker: ExactChecker
    start: np.ndarray
    goal: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    prefilter: Prefilter | None


def _prepare(robot: Robot, scene: Scene, start, goal, mode: str, search: SearchConfig, prefilter: Prefilter | None,
             checker: ExactChecker | None) -> _Problem:
    """make_setup's checks of the mode, the options and the endpoints, before any search."""
    kind = find_mode(mode)
    if not isinstance(search, SearchConfig):
        raise ArmfilterError(f"search must be a planners.SearchConfig, got {search!r}")
    check = search.motion_check(kind)
    if check in COMPILED_CHECKS and (kind.network or not kind.gate or search.planner not in COMPILED_PLANNERS):
        raise ArmfilterError(f"search_check {check!r} runs {' or '.join(COMPILED_PLANNERS)} in the exact mode only, "
                             f"not planner {search.planner!r} in mode {mode!r}")
    if check == "ompl" and kind.sampler and not kind.lazy:
        raise ArmfilterError(f"mode {mode!r} hands over to the network after network_after motions, which armfilter "
                             f"cannot count in OMPL's own motion validator: use search_check 'batch', 'step' or "
                             f"'certified'")
    if search.sampler != _DEFAULT_SAMPLER and not kind.sampler:
        raise ArmfilterError(f"search.sampler holds PrefilterSampler options; mode {mode!r} has no prefilter sampler "
                             f"(use one of {sorted(m.name for m in MODES.values() if m.sampler)})")
    if checker is None:
        checker = ExactChecker(robot, scene)
    elif not isinstance(checker, ExactChecker):
        raise ArmfilterError(f"checker must be an armfilter.ExactChecker, got {type(checker).__name__}")
    else:
        if checker.robot is not robot:
            require_robot(robot, checker.robot, "the checker")
        if checker.scene is not scene:
            checker.scene = scene
    start, goal = _check_endpoints(start, goal, robot, checker)
    if kind.network:  # its scene is set where its network phase is made (_ompl_setup), not before
        prefilter = prefilter or Prefilter.load(robot.name, robot=robot)
        require_robot(robot, prefilter.robot, "the prefilter")
    lower, upper = (robot.lower, robot.upper) if search.bounds is None else _check_bounds(search.bounds, robot)
    return _Problem(kind, check, checker, start, goal, lower, upper, prefilter if kind.network else None)


def make_setup(robot: Robot, scene: Scene, start, goal, mode: str = "exact", search: SearchConfig = SearchConfig(),
               prefilter: Prefilter | None = None, checker: ExactChecker | None = None,
               clock: SearchClock | None = None):
    """An og.SimpleSetup for `robot` in `scene` from start to goal, with `setup.armfilter` holding
    the checker, validators, sampler and prefilter. `mode`: a name in planners.config.MODES;
    `search`: the search's options (planners.config.SearchConfig, which says what each does).
    `clock`: where the validators, samplers and planner count their calls (default a new
    one; two setups of one query share one). Raises PlanningInputError before planning for a
    bad start or goal, ArmfilterError for options the mode cannot use.
    """
    check_robot_and_scene(robot, scene)
    load_kernels(robot, network=find_mode(mode).network)
    return _ompl_setup(robot, scene, _prepare(robot, scene, start, goal, mode, search, prefilter, checker), search, clock)


def _ompl_setup(robot: Robot, scene: Scene, problem: _Problem, search: SearchConfig, clock: SearchClock | None):
    """make_setup's SimpleSetup for a checked query."""
    kind, check, checker, prefilter = problem.kind, problem.check, problem.checker, problem.prefilter
    start, goal, lower, upper = problem.start, problem.goal, problem.lower, problem.upper
    if prefilter is not None:
        prefilter.set_scene(scene)  # the network's voxel grid reads the scene (k-d trees of its clouds)
    compiled, max_step = check in COMPILED_CHECKS, search.max_step
    seed = search.seed
    oc.seed(seed + 1)  # OMPL takes 0 as "no seed"; our own samplers are seeded per setup below
    space = oc.make_space(lower, upper)
    setup = oc.og.SimpleSetup(space)
    si = setup.getSpaceInformation()
    clock, switch = clock or SearchClock(), Switch()
    validity = ExactValidityChecker(si, checker, clock)
    setup.setStateValidityChecker(validity)
    motion = None
    if kind.lazy:
        motion = NetworkMotionValidator(si, prefilter, checker, max_step or LAZY_STEP,
                                        prefilter.threshold if search.lazy_threshold is None else search.lazy_threshold,
                                        clock, switch)
    elif kind.gate and check != "ompl" and not compiled:
        motion = (CertifiedMotionValidator(si, checker, clock) if check == "certified"
                  else StepMotionValidator(si, checker, max_step or SEARCH_STEP, clock) if check == "step"
                  else StepMotionValidator(si, checker, clock=clock))
    if motion is not None:
        si.setMotionValidator(motion)
    context = PlanningContext(robot, scene, kind, search, checker, validity, motion, prefilter, switch=switch,
                              start=start, goal=goal, clock=clock)
    si.setup()  # before the Python samplers: OMPL's setup draws 100 states for its sanity checks (~1 ms from Python)
    if kind.sampler:
        context.samplers = oc.install_sampler(space, lambda s, n: PrefilterSampler(
            s, prefilter, goal, lower, upper, search.sampler, seed=(seed, n), switch=context.switch,
            clock=clock))
    else:
        context.samplers = oc.install_sampler(space, lambda s, n: UniformSampler(s, lower, upper, (seed, n), clock))
    setup.setStartAndGoalStates(oc.new_state(space, start), oc.new_state(space, goal))
    if compiled:
        algorithm = CompiledRRTConnect(si, checker, search.range, seed, clock, certified=check == "compiled-certified",
                                       cuts=PROOF_CUTS)  # a certified search has nothing to cut
    else:
        algorithm = oc.planner(search.planner, si)
    if hasattr(algorithm, "setRange"):
        algorithm.setRange(search.range)
    setup.setPlanner(algorithm)
    context.planner = algorithm
    setup.armfilter = context
    return setup


@dataclass
class PlanResult:
    solved: bool
    path: np.ndarray | None
    """(K, dof) waypoints from start to goal, or None."""
    planning_seconds: float
    """The setup (input checks, and OMPL's objects where the search runs in them), search, the
    gate and repairs: the time from the call to a path that passed the gate (a plain-OMPL run's
    report-only check is not in it)."""
    exact_checks: int
    network_states: int
    network_seconds: float
    pruned: int
    path_length: float | None
    dense_check: PathCheck | None
    """The exact gate's check of the returned path (armfilter.exact.paths.check_path with the
    setup's guarantee); for "exact-default", a continuous check made for the report only."""
    repaired_segments: int
    fell_back: bool
    """Lazy modes: the network-decided search failed and an exact search took over."""
    mode: str
    planner: str
    search: SearchStats | None = None
    """What the (first) search did and where its time went."""
    raw_path: np.ndarray | None = None
    """The path as the search (and repairs) left it, before shortening (the same array as `path`
    when nothing was shortened); certified unless raw_seconds is None."""
    raw_length: float | None = None
    raw_seconds: float | None = None
    """Seconds from the call to the raw certified path (planning_seconds less the shortening), or
    None where the raw path was never certified: the exact mode's shortening certifies the
    motions it keeps, not the raw path's (plan with shorten=False for that time)."""
    shorten_seconds: float = 0.0
    shortening: dict | None = None
    """What the certified shortening did (armfilter.planning.shortcut.shorten's counts), or None."""
    trajectory: Trajectory | None = None
    """The returned path timed under the robot's joint limits (armfilter.trajectory.time_path:
    rest to rest on each certified motion), or None (timing=None, or unsolved)."""
    timing_seconds: float = 0.0
    """Seconds spent timing the path (not in planning_seconds)."""
    network_choice: str | None = None
    """The network modes' measured choice (SearchConfig.network_probe): "exact" where the network
    phase's motions cost more than the exact search's and the exact search went on, "network"
    where they did not, None where no choice was made (solved before the hand-over, network_after
    0, network_probe 0, or a mode without the network)."""
    network_costs: dict | None = None
    """The two costs the choice compared, seconds per motion: exact_s_per_motion (the first
    phase's) and network_s_per_motion (the probe's); None where no choice was made."""
    certified_against: dict | None = None
    """What the certificate was made against (Scene.describe: the primitives by kind, meshes, each
    cloud's points, radius and filters' notes, unknown space), with `warnings` where the scene may
    hold less than the cell (a filter's gaps wider than the robot's thinnest body: gap_warnings;
    a depth image's points without the space behind them)."""


@dataclass(frozen=True)
class SearchStats:
    """The search of one plan() call (the lazy modes' exact fallback search not included):
    calls and seconds in armfilter's callbacks (planners.clock), the tree, and the time split.
    Predictions happen inside motion checks (lazy) and samples (prefilter): their seconds are
    part of those and also reported apart."""

    samples: int
    """Samples OMPL drew from armfilter's samplers."""
    pruned: int
    """Candidates the PrefilterSampler dropped as predicted in collision."""
    states: int
    """State validity checks OMPL asked for (the compiled search: the states it checked, and the
    certified states of the proofs it made)."""
    motions: int
    """Motion checks OMPL asked for (0 in exact-default: OMPL's own validator is not counted)."""
    paths_cut: int
    """Paths the compiled search cut when their proof failed (ConnectSearch's cuts; 0 elsewhere)."""
    tree_vertices: int | None
    """Vertices of the planner's trees or roadmap at the end of the search (None where ompl 1.7.0
    cannot report them safely: planners.ompl_compat.NO_PLANNER_DATA)."""
    predictions: int
    seconds: dict
    """setup (input checks and OMPL's objects), search (OMPL's solve, or the compiled search, all of
    it), motions, states, samples (the callbacks), predictions (network and features, within
    those), ompl (search minus callbacks: the planner and the glue; all of the compiled search),
    gate (exact gate and repairs)."""


def _passing_search_check(guarantee: str, planner: str = "RRTConnect") -> str:
    """The exact search check whose motions pass the gate of `guarantee` by construction
    (with max_step=DENSE_STEP for the discrete one): certified motions compiled with the search
    where the planner is compiled (the gate's repairs and fall-backs; on MBM problems 1-25 x 2
    seeds the repaired runs' gate time fell 35% against OMPL's RRTConnect with a Python callback
    per certified motion, 2-core EPYC)."""
    if guarantee != "continuous":
        return "step"
    return "compiled-certified" if planner in COMPILED_PLANNERS else "certified"


def _repair_search_check(guarantee: str, first_pass: bool) -> str:
    """The search check of a repair: on the first pass over a path with the continuous guarantee,
    the exact mode's own compiled search (discrete checks; its path's motions proven on the
    bounds after it, as in the search), whose detour the next pass checks like any path; on
    later passes, and for the other guarantees, _passing_search_check's, which passes by
    construction. The discrete first pass certifies only the detour it keeps, not every motion
    it tried: on MBM problems 1-25 x 2 seeds (47 runs repaired, 2-core EPYC, one session) the
    repaired runs' gate time fell 8.3 -> 7.3 ms and the p95 of all runs 37 -> 31 ms, for one
    segment repaired twice in 51."""
    return "compiled" if first_pass and guarantee == "continuous" else _passing_search_check(guarantee)


def _compiled_search(problem: _Problem, search: SearchConfig, deadline: float, prove: bool = True):
    """planners.compiled.search_path for a checked query whose search check is compiled: the
    search CompiledRRTConnect runs in make_setup's SimpleSetup, without OMPL's objects (making
    them, ~0.4 ms, and the planner's glue, ~0.3 ms, were a fifth of a median MotionBenchMaker
    plan, 2-core EPYC). prove=False: the path comes back as the discrete search found it, its
    motions not proven (for plan's shortening, which certifies the motions it keeps)."""
    return search_path(problem.checker, problem.start, problem.goal, problem.lower, problem.upper, search.range,
                       search.seed, deadline, certified=problem.check == "compiled-certified",
                       cuts=PROOF_CUTS if prove else 0, prove=prove)


def _exact_search(robot: Robot, scene: Scene, a, b, search: SearchConfig, checker: ExactChecker,
                  seconds: float) -> np.ndarray | None:
    """An exact-mode search from a to b for at most `seconds` (compiled ones without OMPL's
    objects), its path's waypoints or None."""
    problem = _prepare(robot, scene, a, b, "exact", search, None, checker)
    if problem.check in COMPILED_CHECKS:
        return _compiled_search(problem, search, time.perf_counter() + seconds)[0]
    setup = _ompl_setup(robot, scene, problem, search, None)
    return _setup_path(setup, robot) if oc.solve(setup, seconds) else None


def _replan_segment(a, b, robot: Robot, scene: Scene, checker: ExactChecker, deadline: float, seed: int,
                    guarantee: str, search_check: str) -> np.ndarray | None:
    """A path from a to b searched with `search_check` (_repair_search_check), or None.

    The search first samples a box around the segment (REPAIR_MARGINS), where a detour around
    what the segment grazed is usually found at once, and the whole joint space last; each
    attempt but the last may use REPAIR_LOCAL_SHARE of the time left."""
    for n, margin in enumerate(REPAIR_MARGINS):
        remaining = deadline - time.perf_counter()
        if remaining <= 0:
            return None
        bounds = None
        if margin is not None:
            bounds = (np.maximum(np.minimum(a, b) - margin, robot.lower), np.minimum(np.maximum(a, b) + margin, robot.upper))
        search = SearchConfig(seed=seed, bounds=bounds, guarantee=guarantee, search_check=search_check,
                              max_step=DENSE_STEP)
        path = _exact_search(robot, scene, a, b, search, checker,
                             remaining if n == len(REPAIR_MARGINS) - 1 else remaining * REPAIR_LOCAL_SHARE)
        if path is not None:
            return path
    return None


def repair(path: np.ndarray, robot: Robot, scene: Scene, checker: ExactChecker, deadline: float,
           seed: int, guarantee: str = "continuous") -> tuple[np.ndarray | None, int, PathCheck]:
    """Re-plan every segment of `path` that fails check_path(guarantee), and check the result
    again: the first pass searches as the exact mode does, later ones with motions that pass by
    construction (certified, or dense at DENSE_STEP): _repair_search_check.

    Returns the repaired path (None when a segment cannot be re-planned before `deadline`, or
    REPAIR_PASSES passes leave it failing), the number of segments re-planned and the last check.
    """
    repaired = 0
    dense = check_path(checker, path, guarantee)
    if dense.valid:  # the usual case: the path stands as found
        return path, repaired, dense
    # Waypoints that collide (possible after network-checked search or shortcuts) are dropped,
    # so every repair runs between two valid states; start and goal were checked on input.
    interior = path[1:-1]
    keep = checker.is_valid(interior, check_limits=False) if len(interior) else np.ones(0, dtype=bool)
    if not keep.all():
        path = np.concatenate([path[:1], interior[keep], path[-1:]])
        dense = check_path(checker, path, guarantee)
    for attempt in range(REPAIR_PASSES):
        if dense.valid:
            break
        near = checker.depths(path, check_limits=False).max(axis=1) > -REPAIR_CLEARANCE
        near[0] = near[-1] = False
        done = len(path)  # segments from here on were re-planned in this pass
        for i in reversed(dense.invalid_segments):
            if i >= done:
                continue
            lo, hi = i, i + 1  # a failing segment's ends at contact are bridged over (REPAIR_CLEARANCE)
            while near[lo]:
                lo -= 1
            while near[hi]:
                hi += 1
            detour = _replan_segment(path[lo], path[hi], robot, scene, checker, deadline, seed, guarantee,
                                     _repair_search_check(guarantee, attempt == 0))
            if detour is None:
                return None, repaired, dense
            path = np.concatenate([path[:lo], detour, path[hi + 1:]])
            repaired, done = repaired + 1, lo
        dense = check_path(checker, path, guarantee)  # the path this pass left
    return (path if dense.valid else None), repaired, dense


def _network_search(setup, budget: float) -> tuple[bool, bool, object]:
    """The network modes' search: the exact mode's for its first `search.network_after` motions;
    then, if no path was found, with the network's part switched on (the PrefilterSampler's
    samples, the lazy modes' network-decided motions), until `budget` seconds in all. With
    search_check None and a compiled planner the first phase is the exact mode's compiled
    search (a setup of its own, sharing this one's clock) and the network phase starts a new tree
    of OMPL's planner; otherwise the same OMPL planner goes on, its trees kept. Returns (solved,
    whether the network took part, the setup that holds the solution). plan() runs the compiled
    first phase without OMPL's objects, and chooses after it (_staged_search); this is
    make_setup's way (and plan's with simplify=True)."""
    ctx = setup.armfilter
    deadline = time.perf_counter() + budget
    network_after, lazy = ctx.search.network_after, ctx.mode.lazy
    if network_after > 0 and ctx.search.motion_check(MODES["exact"]) == "compiled":
        first = make_setup(ctx.robot, ctx.scene, ctx.start, ctx.goal, "exact",
                           replace(ctx.search, sampler=SamplerConfig()), checker=ctx.checker, clock=ctx.clock)
        planner = first.armfilter.planner
        if oc.solve_until(first, lambda: (planner.search is not None and planner.search.motions >= network_after)
                          or time.perf_counter() >= deadline):
            return True, False, first
    elif network_after > 0:
        exact = ctx.motion.exact if lazy else ctx.motion
        ctx.switch.on = False  # samples and motions exact, as in the exact mode
        stop = exact.motions + network_after
        solved = oc.solve_until(setup, lambda: exact.motions >= stop or time.perf_counter() >= deadline)
        ctx.switch.on = True
        if solved:
            return True, False, setup
    return _network_phase(setup, deadline), True, setup


def _network_phase(setup, deadline: float) -> bool:
    """The network's part of a network mode's search, on `setup` until `deadline`: OMPL's solve,
    and in the lazy modes at most LAZY_SEARCH_MOTIONS network-decided motions more."""
    ctx = setup.armfilter
    if ctx.mode.lazy:
        stop = ctx.motion.motions + LAZY_SEARCH_MOTIONS
        return oc.solve_until(setup, lambda: ctx.motion.motions >= stop or time.perf_counter() >= deadline)
    remaining = deadline - time.perf_counter()
    return remaining > 0 and oc.solve(setup, remaining)


def _setup_path(setup, robot: Robot) -> np.ndarray:
    """The waypoints (K, dof) of the solution path `setup` holds."""
    return np.array(oc.path_states(setup.getSolutionPath(), robot.dof))


def _staged_search(robot: Robot, scene: Scene, problem: _Problem, search: SearchConfig, deadline: float,
                   unproven: bool):
    """A network mode's search in plan(): first the exact mode's own search (search_path, without
    OMPL's objects, its path unproven where plan shortens it) for search.network_after motions;
    only if it has not solved by then, OMPL's planner with the network (the mode's setup), started
    only where this machine's stored per-motion costs say its motions are the cheaper
    (network_choice "stored", the default: planners.costs), or always ("always"); with
    network_probe > 0 instead, kept after that many motions only if its seconds per motion,
    measured here, are no more than the first phase's. Where the network phase is not kept, the
    first phase's search goes on with its trees. Returns (the path or None, the compiled search,
    the network phase's setup or None, the choice: ("exact" or "network", the two costs) or None)."""
    started = time.perf_counter()
    path, found = search_path(problem.checker, problem.start, problem.goal, problem.lower, problem.upper, search.range,
                              search.seed, deadline, cuts=0 if unproven else PROOF_CUTS, prove=not unproven,
                              max_motions=search.network_after)
    first_seconds = time.perf_counter() - started
    if path is not None or found is None or time.perf_counter() >= deadline:
        return path, found, None, None
    if search.network_probe == 0 and search.network_choice == "stored":
        costs = network_costs(robot, problem.prefilter)["lazy" if problem.kind.lazy else "prefilter"]
        if costs["network_s_per_motion"] > costs["exact_s_per_motion"]:  # the exact search goes on, its trees kept
            return resume_search(found, problem.checker, deadline, prove=not unproven), found, None, ("exact", costs)
        choice = ("network", costs)
    else:
        choice = None
    setup = _ompl_setup(robot, scene, problem, search, None)
    counter = setup.armfilter.motion
    if search.network_probe > 0 and found.motions > 0:
        exact_cost = first_seconds / found.motions
        begin, probing = counter.motions, time.perf_counter()
        if oc.solve_until(setup, lambda: counter.motions - begin >= search.network_probe
                          or time.perf_counter() >= deadline):
            return _setup_path(setup, robot), found, setup, ("network", None)
        done = counter.motions - begin
        costs = {"exact_s_per_motion": exact_cost,
                 "network_s_per_motion": (time.perf_counter() - probing) / done if done else None}
        if done > 0 and costs["network_s_per_motion"] > exact_cost:
            path = resume_search(found, problem.checker, deadline, prove=not unproven)
            return path, found, setup, ("exact", costs)
        choice = ("network", costs)
    return (_setup_path(setup, robot) if _network_phase(setup, deadline) else None), found, setup, choice


def plan(robot: Robot, scene: Scene, start, goal, mode: str = "exact", search: SearchConfig = SearchConfig(),
         timeout: float = 10.0, simplify: bool = False, prefilter: Prefilter | None = None,
         checker: ExactChecker | None = None, shorten: bool = True,
         timing: TrajectoryConfig | None = TrajectoryConfig()) -> PlanResult:
    """Plan, verify the path with the exact gate and repair what fails; the path comes back as
    a numpy array with statistics. Every mode but "exact-default" (plain OMPL, returned as
    found) returns only paths that pass armfilter.exact.paths.check_path with the search's
    guarantee. The lazy modes fall back to an exact search when the network-decided one fails.
    The exact mode's compiled search (and the compiled repairs) runs without OMPL's objects
    (planners.compiled.search_path: the path CompiledRRTConnect finds in make_setup's
    SimpleSetup); simplify=True runs it in them, for OMPL's simplifier.

    OMPL's informational log lines are turned off (ompl.util.setLogLevel turns them back on).
    """
    check_robot_and_scene(robot, scene)
    timeout = check_timeout(timeout)
    if not isinstance(shorten, bool):
        raise ArmfilterError(f"shorten must be True or False, got {shorten!r}")
    if timing is not None and not isinstance(timing, TrajectoryConfig):
        raise ArmfilterError(f"timing must be an armfilter.trajectory.TrajectoryConfig or None, got {timing!r}")
    oc.quiet()
    load_kernels(robot, network=find_mode(mode).network)
    against = certified_against(robot, scene)  # reported, not planning: before the clock, warnings before work
    t0 = time.perf_counter()
    checks0 = checker.checks if checker is not None else 0
    problem = _prepare(robot, scene, start, goal, mode, search, prefilter, checker)
    kind, checker, pf, guarantee, seed = problem.kind, problem.checker, problem.prefilter, search.guarantee, search.seed
    if np.array_equal(problem.start, problem.goal):  # nothing to search: the arm is there
        return _at_goal(problem, mode, search, t0, timing, against)
    direct = problem.check in COMPILED_CHECKS and not simplify  # the compiled search, without OMPL's objects
    # a network mode's first phase as the exact mode's direct search (_staged_search); OMPL's objects
    # only if it hands over
    staged = (kind.network and not simplify and search.network_after > 0
              and search.motion_check(MODES["exact"]) == "compiled")
    setup = None if direct or staged else _ompl_setup(robot, scene, problem, search, None)
    samplers = [] if setup is None else setup.armfilter.samplers
    net0 = (pf.predicted, pf.feature_seconds + pf.network_seconds) if pf else (0, 0.0)
    searching = time.perf_counter()
    choice, network_costs = None, None
    network_used = False
    # the exact mode's compiled discrete search, shortened: its raw path is not proven, the
    # shortening certifies the motions it keeps (armfilter.planning.shortcut.shorten, proven=False);
    # when one fails, the raw path is proven, repaired and shortened as any other mode's
    unproven = shorten and guarantee == "continuous" and (staged or (direct and problem.check == "compiled"))
    if direct:
        path, found = _compiled_search(problem, search, searching + timeout * (1 - GATE_RESERVE), prove=not unproven)
        solved = path is not None
        searched = time.perf_counter()
        search_stats = _compiled_stats(found, searched - searching)
    elif staged:
        budget = timeout * (LAZY_SEARCH_SHARE if kind.lazy else 1 - GATE_RESERVE)
        path, found, setup, choice = _staged_search(
            robot, scene, problem, search, searching + budget, unproven)
        solved = path is not None
        searched = time.perf_counter()
        choice, network_costs = choice or (None, None)
        if setup is None or choice == "exact":  # the path is the compiled search's
            search_stats = _compiled_stats(found, searched - searching)
        else:
            samplers = setup.armfilter.samplers
            unproven = False  # the network phase's path: proven and repaired by the gate
            fresh = ({k: 0.0 for k in KINDS}, {k: 0 for k in KINDS})  # the network phase's setup is new
            search_stats = _search_stats(setup, fresh, searched - searching, net0,
                                         first=found)
    else:
        clock0 = setup.armfilter.clock.snapshot()
        if kind.network:
            budget = timeout * (LAZY_SEARCH_SHARE if kind.lazy else 1 - GATE_RESERVE)
            solved, network_used, setup = _network_search(setup, budget)
        else:
            solved = oc.solve(setup, timeout * (1 - GATE_RESERVE) if kind.gate else timeout)
        if solved and simplify:
            setup.simplifySolution()
        elif solved and network_used and kind.lazy:  # one cheap shortcut pass, with network motion checks
            oc.og.PathSimplifier(setup.getSpaceInformation()).reduceVertices(setup.getSolutionPath())
        searched = time.perf_counter()
        search_stats = _search_stats(setup, clock0, searched - searching, net0)
        path = _setup_path(setup, robot) if solved else None
    repaired, dense, fell_back = 0, None, False
    segment = longest_valid_segment(problem.lower, problem.upper)
    short, shortened, shorten_seconds = None, None, 0.0
    if solved and unproven:
        started = time.perf_counter()
        short, shortened = shorten_path(path, checker, segment, seed, proven=False)
        if short is not None:
            dense = check_path(checker, short, guarantee)  # the cache's answers: every motion was certified
            short = short if dense.valid else None
        if short is None:
            dense = None
            note_proven(checker, path, certified=False)  # the raw path's proof, as the search would have made it
        shorten_seconds = time.perf_counter() - started
    if solved and kind.gate and short is None:
        path, repaired, dense = repair(path, robot, scene, checker, t0 + timeout, seed, guarantee)
        solved = path is not None
    remaining = t0 + timeout - time.perf_counter()
    if kind.lazy and not solved and remaining > 0:
        # The network misled the search (or it found nothing): plan again with exact checks only.
        fell_back = True
        fallback = SearchConfig(planner=search.planner, range=search.range, guarantee=guarantee, seed=seed,
                                search_check=_passing_search_check(guarantee, search.planner))
        path = _exact_search(robot, scene, problem.start, problem.goal, fallback, checker, remaining)
        if path is not None:
            path, more, dense = repair(path, robot, scene, checker, t0 + timeout, seed, guarantee)
            repaired += more
            solved = path is not None
    # the raw certified path's time, less a shortening that was tried first and failed (it is in shorten_seconds)
    raw_path, raw_seconds = path, (None if short is not None else time.perf_counter() - t0 - shorten_seconds)
    if short is not None:
        path = short
    elif solved and kind.gate and shorten and not simplify and len(path) > 2:
        started = time.perf_counter()
        again, more = shorten_path(path, checker, segment, seed)
        shortened = more if shortened is None else {**more, "raw_unproven": shortened}
        check = check_path(checker, again, guarantee)  # the cache's answers: every motion was certified
        if check.valid:
            path, dense = again, check
        shorten_seconds += time.perf_counter() - started
    seconds = time.perf_counter() - t0
    checks = checker.checks - checks0
    if solved and dense is None:  # plain OMPL's path: re-checked for the report only, not timed
        dense = check_path(checker, path, "continuous")
    dense = dense if solved else None
    trajectory, timing_seconds = None, 0.0
    if solved and timing is not None:
        started = time.perf_counter()
        trajectory = time_path(path, robot, timing)
        timing_seconds = time.perf_counter() - started
    return PlanResult(
        solved=solved, path=path, planning_seconds=seconds, exact_checks=checks,
        network_states=(pf.predicted - net0[0]) if pf else 0,
        network_seconds=(pf.feature_seconds + pf.network_seconds - net0[1]) if pf else 0.0,
        pruned=sum(s.stats.pruned for s in samplers if isinstance(s, PrefilterSampler)),
        path_length=path_length(path) if solved else None, dense_check=dense, repaired_segments=repaired,
        fell_back=fell_back, mode=mode, planner=search.planner,
        search=replace(search_stats, seconds={**search_stats.seconds, "setup": searching - t0,
                                              "gate": t0 + seconds - searched - shorten_seconds}),
        raw_path=raw_path, raw_length=path_length(raw_path) if solved else None,
        raw_seconds=raw_seconds if solved else None, shorten_seconds=shorten_seconds, shortening=shortened,
        trajectory=trajectory, timing_seconds=timing_seconds, network_choice=choice,
        network_costs=network_costs, certified_against=against)


def _at_goal(problem: _Problem, mode: str, search: SearchConfig, t0: float, timing, against: dict) -> PlanResult:
    """plan()'s answer where start is goal: the one state (checked free), no search, length 0."""
    path = np.stack([problem.start, problem.goal])
    dense = check_path(problem.checker, path, search.guarantee)
    trajectory = time_path(path, problem.checker.robot, timing) if timing is not None else None
    seconds = time.perf_counter() - t0
    return PlanResult(
        solved=True, path=path, planning_seconds=seconds, exact_checks=0, network_states=0, network_seconds=0.0,
        pruned=0, path_length=0.0, dense_check=dense, repaired_segments=0, fell_back=False, mode=mode,
        planner=search.planner, search=_compiled_stats(None, 0.0), raw_path=path, raw_length=0.0,
        raw_seconds=seconds, trajectory=trajectory, certified_against=against)


def _tree_vertices(setup) -> int | None:
    planner = setup.armfilter.planner
    if isinstance(planner, CompiledRRTConnect):
        return planner.search.vertices if planner.search else 0
    return oc.tree_vertices(setup, setup.armfilter.search.planner)


def _paths_cut(setup) -> int:
    planner = setup.armfilter.planner
    return planner.search.paths_cut if isinstance(planner, CompiledRRTConnect) and planner.search else 0


def _search_stats(setup, before: tuple[dict, dict], search_seconds: float, net0: tuple[int, float],
                  first=None) -> SearchStats:
    """SearchStats of the solve that just ended (clock counts since `before`; setup and gate
    times 0 until plan adds them), with the motions and states of `first`, a compiled first
    phase's ConnectSearch, where there was one."""
    ctx = setup.armfilter
    seconds0, calls0 = before
    spent = {k: ctx.clock.seconds[k] - seconds0[k] for k in KINDS}
    calls = {k: ctx.clock.calls[k] - calls0[k] for k in KINDS}
    pf = ctx.prefilter
    return SearchStats(
        samples=calls["samples"], pruned=sum(s.stats.pruned for s in ctx.samplers if isinstance(s, PrefilterSampler)),
        states=calls["states"] + (first.states if first else 0),
        motions=calls["motions"] + (first.motions if first else 0),
        paths_cut=_paths_cut(setup), tree_vertices=_tree_vertices(setup),
        predictions=(pf.predicted - net0[0]) if pf else 0,
        seconds={"search": search_seconds, **spent,
                 "predictions": (pf.feature_seconds + pf.network_seconds - net0[1]) if pf else 0.0,
                 "ompl": search_seconds - sum(spent.values()), "setup": 0.0, "gate": 0.0})


def _compiled_stats(found, search_seconds: float) -> SearchStats:
    """SearchStats of a _compiled_search (found: its ConnectSearch, None for an invalid start):
    no callbacks, all of its time compiled ("ompl" in the split, as for CompiledRRTConnect)."""
    states, motions, cut, vertices = ((found.states, found.motions, found.paths_cut, found.vertices) if found
                                      else (0, 0, 0, 0))
    return SearchStats(
        samples=0, pruned=0, states=states, motions=motions, paths_cut=cut, tree_vertices=vertices, predictions=0,
        seconds={"search": search_seconds, **{k: 0.0 for k in KINDS}, "predictions": 0.0, "ompl": search_seconds,
                 "setup": 0.0, "gate": 0.0})
