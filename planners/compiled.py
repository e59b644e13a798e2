"""CompiledRRTConnect: an OMPL planner whose whole RRT-Connect loop runs compiled
(armfilter.planning.ConnectSearch), checking states with the exact checker's bounds and no
Python callback per state, motion or sample; and search_path, the same search run without
OMPL's objects (for planners.plan, where making them cost a fifth of a median plan)."""
from __future__ import annotations

import math
import time

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.exact import ExactChecker
from armfilter.planning import ConnectSearch
from armfilter.planning.rrt_connect import motions_proven

from .clock import SearchClock
from .config import DEFAULT_RANGE
from .ompl_compat import ob, og, read_state, write_state

ITERATIONS_PER_CALL = 16
"""RRT-Connect iterations per compiled call between two looks at the termination condition
(about 0.1-1 ms of search on MotionBenchMaker problems, 2-core EPYC): a timeout or a Python stop
condition ends the search within that."""
SEARCH_FIRST_CALL = 64
"""search_path's first compiled call's iterations: 63% of the searches of MBM 1-25 x 2 end within
64 (median 33), so a median search makes one call, not three (each ~11 us of argument passing,
2-core EPYC); the deadline is overrun by at most 64 iterations (~1-3 ms on MotionBenchMaker
scenes) or, later, the time the search has spent."""
MAX_ITERATIONS_PER_CALL = 512
"""search_path's largest call: each call runs as many iterations as the search has run so far
(from SEARCH_FIRST_CALL up to this), so a long search pays the compiled call's ~16 us of
argument passing less often (MBM 1-50 x 2 seeds, alternated in one process, 2-core EPYC: mean
6.13 -> 5.73 ms, p95 22.2 -> 20.6 ms, the same 498 paths), and the deadline is overrun by at
most the time the search has spent, and 512 iterations (~10-20 ms on MotionBenchMaker scenes)."""
PROOF_CUTS = 2
"""The paths make_setup's and search_path's compiled search may cut when their proof fails
(ConnectSearch's cuts) before a path comes back unproven, for the gate to repair: the search
proves its path in the compiled call that finds it, and searches around a motion that grazes
between its discrete states in the same trees. Chosen on MBM 1-25 (2-core EPYC, alternated in
one process): 0 / 1 / 2 / 4 cuts, 4 seeds: plan median 2.76 / 2.60 / 2.53 / 2.50 ms, mean 9.1 /
10.3 / 10.6 / 11.1 ms, runs repaired 91 / 31 / 17 / 8 of 500; 0 / 2 / 1 cuts, 2 seeds, final code:
median 2.06 / 1.94 / 1.92 ms, mean 4.48 / 5.03 / 4.57 ms, p95 11.0 / 11.7 / 12.9 ms. More cuts
trade a little median for a longer tail (a bookshelf run: 85 ms at 0 cuts, 235 ms at 2 or more).
Held out, MBM 26-50 x 2: median 2.24 / 1.98 ms, mean 5.27 / 4.71 ms, p95 21.6 / 20.3 ms at 0 / 2."""
SEGMENT_FRACTION = 0.01
"""OMPL's default longest valid segment, as a fraction of the space's maximum extent."""


def longest_valid_segment(lower: np.ndarray, upper: np.ndarray) -> float:
    """What a RealVectorStateSpace with these bounds answers to getLongestValidSegmentLength at
    OMPL's default fraction, computed as OMPL does (the bounds' diagonal times the fraction: the
    same floating-point operations, so the same motion-check states; tested)."""
    extent = 0.0
    for lo, hi in zip(lower, upper):
        extent += (float(hi) - float(lo)) ** 2
    return math.sqrt(extent) * SEGMENT_FRACTION


def note_proven(checker: ExactChecker, waypoints: np.ndarray, certified: bool) -> None:
    """The path's motions certified on the bounds in one compiled call (motions_proven; all of
    them when the search certified every motion), and those proven noted in the checker's cache
    of certified motions, where the gate finds them."""
    proven = np.ones(len(waypoints) - 1, dtype=bool)
    if not certified:
        motions_proven(waypoints, checker.certify_bounds, proven)
    checker.note_certified(waypoints, proven)


def search_path(checker: ExactChecker, start: np.ndarray, goal: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                range: float, seed: int, deadline: float, certified: bool = False, cuts: int = 0,
                prove: bool = True, max_motions: int = 0) -> tuple[np.ndarray | None, ConnectSearch | None]:
    """The search a fresh CompiledRRTConnect runs in a SimpleSetup of these bounds from start
    to goal (checked by the caller, as make_setup checks them), without OMPL's objects: with
    cuts=0 the same random numbers, motion-check states and path (tested). Returns the path's
    waypoints, or None when the start lies outside the bounds (OMPL's INVALID_START) or
    time.perf_counter() passes `deadline` first, and the search (None for an invalid start).
    cuts: ConnectSearch's (planners.plan passes PROOF_CUTS). The path's motions are proven, by
    the search or after it, and noted (note_proven); prove=False: only those the search proved.
    max_motions > 0: the search stops unsolved (None, the search, to resume) after that many motions."""
    if not ((lower <= start).all() and (start <= upper).all()):
        return None, None
    search = ConnectSearch(start, goal, lower, upper, range, longest_valid_segment(lower, upper), (seed, 0),
                           certified=certified, cuts=cuts)
    return resume_search(search, checker, deadline, max_motions, prove), search


def resume_search(search: ConnectSearch, checker: ExactChecker, deadline: float, max_motions: int = 0,
                  prove: bool = True) -> np.ndarray | None:
    """Run `search` on (search_path's calls) until its trees meet, time.perf_counter() passes
    `deadline` or, with max_motions > 0, it has checked that many motions; its path's waypoints
    (proven as search_path says) or None. A search stopped by max_motions resumes where it was."""
    while not search.solved:
        if time.perf_counter() >= deadline or 0 < max_motions <= search.motions:
            return None
        search.run(min(max(search.iterations, SEARCH_FIRST_CALL), MAX_ITERATIONS_PER_CALL), checker)
    waypoints = search.path()
    if prove or search.certified or search.proven_path:
        note_proven(checker, waypoints, search.certified or search.proven_path)
    return waypoints


class CompiledRRTConnect(ob.Planner):
    """OMPL's RRT-Connect (same extensions, range and motion-check states as og.RRTConnect with a
    DiscreteMotionValidator at the space's longest valid segment), compiled whole. A state is
    free when `checker`'s box and hull bounds prove it (conservative: a state within a fraction
    of a millimetre of contact counts as colliding, and no pybullet query is made). The space
    must be a RealVectorStateSpace of the robot's joints and the goal one state (a GoalState).
    The random numbers are the planner's own, from `seed` and the number of searches started
    before (so the runs of an ompl.tools.Benchmark, which clears the planner between them,
    differ, and repeat as a whole); `clock` counts its motion and state checks
    (planners.clock). The path it finds has its motions certified continuously on the bounds in
    one compiled call, and those proven go to the checker's cache of certified motions, where
    the gate finds them (note_proven); the gate certifies (or repairs) the others. certified:
    every motion certified during the search instead (ConnectSearch's certified search); cuts:
    ConnectSearch's (0, the default: OMPL's RRTConnect's path; make_setup passes PROOF_CUTS).
    solve() resumes the search until the trees meet; clear() starts over."""

    def __init__(self, si, checker: ExactChecker, range: float = DEFAULT_RANGE, seed: int = 0,
                 clock: SearchClock | None = None, certified: bool = False, cuts: int = 0):
        super().__init__(si, "CompiledRRTConnect")
        self.checker, self.range, self.seed, self.certified = checker, float(range), int(seed), bool(certified)
        self.cuts = int(cuts)
        self.clock = clock or SearchClock()
        self._dof = checker.robot.dof
        self.search: ConnectSearch | None = None
        """The search of the current query (None until solve)."""
        self.searches = 0
        """Searches started so far (each clear() and new solve starts one)."""

    def _start_search(self):
        """The search of the problem, or the PlannerStatus type that says why there is none (as
        OMPL's planners answer: INVALID_START, UNRECOGNIZED_GOAL_TYPE)."""
        si = self.getSpaceInformation()
        space = si.getStateSpace()
        if space.getDimension() != self._dof or not isinstance(space, ob.RealVectorStateSpace):
            raise ArmfilterError(f"CompiledRRTConnect plans in a RealVectorStateSpace of {self._dof} joints")
        goal = self.getProblemDefinition().getGoal()
        if not hasattr(goal, "getState"):
            return ob.PlannerStatus.UNRECOGNIZED_GOAL_TYPE
        bounds = space.getBounds()
        low, high = bounds.low, bounds.high
        lower = np.array([low[i] for i in range(self._dof)])
        upper = np.array([high[i] for i in range(self._dof)])
        start = self._first_valid_start(lower, upper)
        if start is None:
            return ob.PlannerStatus.INVALID_START
        self.searches += 1
        return ConnectSearch(start, read_state(goal.getState(), self._dof), lower, upper,
                             self.range, space.getLongestValidSegmentLength(), (self.seed, self.searches - 1),
                             certified=self.certified, cuts=self.cuts)

    def _first_valid_start(self, lower: np.ndarray, upper: np.ndarray) -> np.ndarray | None:
        """The problem's first start state within the space's bounds that the checker finds free
        (as OMPL's PlannerInputStates.nextStart, with the compiled exact check instead of a
        Python validity callback: ~12 us, not ~50), or None."""
        pdef = self.getProblemDefinition()
        for i in range(pdef.getStartStateCount()):
            q = np.array(read_state(pdef.getStartState(i), self._dof))
            within = (lower <= q).all() and (q <= upper).all()
            if within and self.checker.first_collision(q[None], check_limits=False) < 0:
                return q
        return None

    def solve(self, ptc):
        if self.search is None:
            search = self._start_search()
            if not isinstance(search, ConnectSearch):
                return ob.PlannerStatus(search)
            self.search = search
        search = self.search
        motions, states = search.motions, search.states
        solved = search.solved
        while not solved and not ptc():
            solved = search.run(ITERATIONS_PER_CALL, self.checker)
        self.clock.calls["motions"] += search.motions - motions
        self.clock.calls["states"] += search.states - states
        if not solved:
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        si = self.getSpaceInformation()
        path = og.PathGeometric(si)
        state = si.allocState()
        waypoints = search.path()
        for q in waypoints:
            write_state(state, q)
            path.append(state)
        si.freeState(state)
        note_proven(self.checker, waypoints, self.certified or search.proven_path)
        self.getProblemDefinition().addSolutionPath(path, False, 0.0, self.getName())
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)

    def clear(self):
        super().clear()
        self.search = None
