"""The one place that knows which OMPL release armfilter runs on (ompl 1.7.0 from PyPI).

ompl 1.7.0 is the only published release whose Python bindings accept a Python StateSampler
allocator that RRT-Connect then draws from. Its wheel has one defect we work around here:
`ompl.util` calls `ompl.dll_loader("ompl", ...)`, which loads `site-packages/libompl.so` with
RTLD_GLOBAL, while the extension modules already link their own bundled copy
(`ompl.libs/libompl-*.so`). Two copies of the library then free the same static objects when
the interpreter exits, and every process that imported OMPL dies with SIGSEGV or SIGABRT
instead of its own exit status. The extension modules find their bundled copy by themselves,
so importing OMPL through this module skips that extra load: one copy, a clean exit.

Import `planners` (or this module) before anything imports `ompl.util`, `ompl.base` or
`ompl.geometric`.
"""
from __future__ import annotations

import sys
import warnings

from armfilter.errors import ArmfilterError


def _import_ompl():
    if "ompl.util" in sys.modules:
        import ompl

        if getattr(ompl, "dll_loader", None) is not _skip_second_copy:
            warnings.warn(
                "ompl was imported before armfilter's planners: its wheel has loaded a second copy "
                "of libompl, and this process will crash when it exits. Import planners first.",
                RuntimeWarning,
                stacklevel=3,
            )
    else:
        import ompl

        ompl.dll_loader = _skip_second_copy
    from ompl import base, geometric, util

    return base, geometric, util


def _skip_second_copy(lib: str, path: str) -> None:
    """Replaces ompl.dll_loader: the extension modules already link their own libompl."""


ob, og, ou = _import_ompl()


def seed(value: int) -> bool:
    """Seed OMPL's random numbers; True when it took effect. OMPL takes a seed only before its
    first random number (any planner or sampler made earlier in the process, by armfilter or the
    user, draws one): later calls change nothing, return False, and print nothing (OMPL itself
    would log an error line on stderr)."""
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(int(value))
    finally:
        ou.setLogLevel(level)
    return ou.RNG.getSeed() == int(value)


def quiet() -> None:
    ou.setLogLevel(ou.LOG_WARN)


def solve(setup, seconds: float) -> bool:
    """setup.solve for at most `seconds`; True when it found an exact solution path. The clock is
    checked in the planner's loop: OMPL's solve(t) for t >= 1 s starts a thread that checks it,
    which cost ~0.7 ms per call on a 2-core machine (a tenth of an easy plan)."""
    return bool(setup.solve(ob.timedPlannerTerminationCondition(seconds))) and setup.haveExactSolutionPath()


def solve_until(setup, stop) -> bool:
    """setup.solve until `stop()` (a Python callable OMPL asks between iterations) is true; True
    when it found an exact solution path."""
    condition = ob.PlannerTerminationCondition(ob.PlannerTerminationConditionFn(stop))
    return bool(setup.solve(condition)) and setup.haveExactSolutionPath()


NO_PLANNER_DATA = ("BITstar", "ABITstar", "AITstar")
"""Planners whose getPlannerData makes the process crash when it exits (SIGSEGV) in ompl 1.7.0's
wheel: measured for these three of the 32 geometric planners tried; the others exit cleanly."""


def tree_vertices(setup, planner: str) -> int | None:
    """Vertices of the planner's trees or roadmap (None for NO_PLANNER_DATA planners)."""
    if planner in NO_PLANNER_DATA:
        return None
    data = ob.PlannerData(setup.getSpaceInformation())
    setup.getPlannerData(data)
    return int(data.numVertices())


def make_space(lower, upper) -> "ob.RealVectorStateSpace":
    space = ob.RealVectorStateSpace(len(lower))
    bounds = ob.RealVectorBounds(len(lower))
    for i, (lo, hi) in enumerate(zip(lower, upper)):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    return space


def read_state(state, dof: int) -> list[float]:
    return [state[i] for i in range(dof)]


def write_state(state, values) -> None:
    for i, v in enumerate(values):
        state[i] = float(v)


def new_state(space, values) -> "ob.State":
    state = ob.State(space)
    write_state(state, values)
    return state


def install_sampler(space, factory) -> list:
    """Make OMPL allocate samplers from `factory(space, n)`, n counting the allocations from 0 (a
    planner that is cleared and solved again, as Benchmark's runs are, gets a new sampler);
    returns the list that keeps them alive (OMPL holds only a raw reference to Python-made
    samplers)."""
    alive = []

    def allocate(s):
        sampler = factory(s, len(alive))
        alive.append(sampler)
        return sampler

    space.setStateSamplerAllocator(ob.StateSamplerAllocator(allocate))
    return alive


def set_last_valid(pair, values, fraction: float) -> None:
    """Fill checkMotion's (State*, double) out-argument (a pairStateDouble in 1.7.0)."""
    if pair.first is not None:
        write_state(pair.first, values)
    pair.second = float(fraction)


def path_states(path, dof: int) -> list[list[float]]:
    return [read_state(path.getState(i), dof) for i in range(path.getStateCount())]


def is_planner(name) -> bool:
    """Whether `name` is the class name of one of OMPL's geometric planners (RRTConnect, RRT, PRM, ...)."""
    cls = getattr(og, name, None) if isinstance(name, str) and name.isidentifier() else None
    return cls is not None and isinstance(cls, type) and issubclass(cls, ob.Planner)


def planner(name: str, si):
    """A geometric planner by its OMPL class name (RRTConnect, RRT, PRM, LazyPRM, BITstar, KPIECE1, ...)."""
    if not is_planner(name):
        raise ArmfilterError(f"{name!r} is not an OMPL geometric planner in ompl {OMPL_VERSION}")
    return getattr(og, name)(si)


OMPL_VERSION = "1.7.0"
StateValidityChecker = ob.StateValidityChecker
StateSampler = ob.StateSampler
MotionValidator = ob.MotionValidator
