"""What a planning run is made of, each part one validated, printable config: the mode (a small
registry), the search's options (SearchConfig) and the PrefilterSampler's (SamplerConfig).
Validated when built, so a wrong option fails before any work, with its name; `to_dict` is what
benchmarks store beside their results."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from armfilter.errors import ArmfilterError
from armfilter.exact import GUARANTEES
from armfilter.util.numbers import MAX_SEED

SEARCH_CHECKS = ("compiled", "compiled-certified", "batch", "ompl", "step", "certified")
"""How the exact search checks a motion; see SearchConfig.search_check."""
COMPILED_PLANNERS = ("RRTConnect",)
"""Planners the COMPILED_CHECKS run compiled whole (planners.compiled)."""
COMPILED_CHECKS = ("compiled", "compiled-certified")
"""The search checks that run the search compiled: discrete, or every motion certified."""
DEFAULT_RANGE = 1.0
"""RRT-Connect's range (radians of joint-space distance); OMPL's default for the Panda, 2.68,
plans about 4x slower on MotionBenchMaker problems. For the compiled search too (MBM 1-25, two
seeds, 2-core EPYC: ranges 0.5 / 1.0 / 1.5 / 2.0 gave means 20.1 / 14.8 / 17.9 / 26.7 ms,
medians 7.2 / 6.1 / 5.1 / 5.2 ms, p95 30 / 50 / 61 / 110 ms)."""
NETWORK_AFTER = 250
"""Motions every network mode's search checks exactly, as the exact mode does (uniform samples),
before the network joins in: problems an exact search solves at once never pay for predictions
(or for repairing what the network missed), and the network takes over where the search is
long. A count of work, not seconds, so a seeded run hands over at the same point on any machine
(measured: 212-291 motions in the first 50 ms of the exact search, MBM problems 1-25, 2-core
Xeon, the old clock-based hand-over)."""


MAX_TIMEOUT = 1e6
"""Seconds (about 11.6 days): the longest timeout plan takes. OMPL 1.7.0's timed termination
condition overflows on a very long one: a timeout of 1e10 s came back unsolved at once in the
modes that run OMPL's planner."""


def check_timeout(value) -> float:
    """value as seconds, if it is a number in (0, MAX_TIMEOUT]; ArmfilterError naming it otherwise."""
    if not (isinstance(value, (int, float)) or hasattr(value, "__float__")) or isinstance(value, bool) \
            or not 0 < float(value) <= MAX_TIMEOUT:
        raise ArmfilterError(f"timeout must be a positive number of seconds up to {MAX_TIMEOUT:g}, got {value!r}")
    return float(value)


def timeout_arg(text: str) -> float:
    """argparse type: a timeout, as check_timeout takes it."""
    import argparse

    try:
        return check_timeout(float(text))
    except (ValueError, ArmfilterError):
        raise argparse.ArgumentTypeError(f"must be a number of seconds in (0, {MAX_TIMEOUT:g}], got {text!r}") from None


NETWORK_PROBE = 0
"""network_probe's default: no measured choice. With network_probe=N > 0 the network modes'
network phase runs N motions after the hand-over (network_after), and its seconds per motion
are compared with the exact search's, measured in the same plan: where the network's cost more,
the exact search goes on with its trees and the network phase is dropped
(PlanResult.network_choice). That choice is by wall time, so it is opt-in: a seeded run must
give the same path and counts twice on any machine, and every default hand-over counts work.
Measured with N = 20 on MotionBenchMaker 1-50 x 2 with the shipped Panda model (2-core EPYC;
39 runs per mode reached the hand-over): an exact motion 10.3 us (median), a network-phase
motion 277 us (lazy) and 298 us (prefilter), 18-38x apart in every run, so the choice never
came near its boundary; the handed-over runs took 28-30 ms on the mean against the exact mode's
22.7 ms (at N = 100, 41-43 ms: the probe is the price of asking)."""


NETWORK_CHOICES = ("stored", "always")
"""SearchConfig.network_choice: what decides, at the hand-over (network_after motions), whether the
network phase starts. "stored" (the default): the machine's per-motion costs of the two phases,
measured once per machine, robot and model (planners.costs, at load_kernels, before any plan's
clock) and stored: the network phase starts only where its motion costs less than the exact
search's, so a seeded run repeats its path and counts on a machine. "always": it starts whatever
it costs (the paper's reproduction). network_probe > 0 measures instead, in the plan."""


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


@dataclass(frozen=True)
class Mode:
    """A planner mode: which parts of the plugin it uses."""

    name: str
    description: str
    sampler: bool = False
    """Samples from PrefilterSampler (once the hand-over has come)."""
    lazy: bool = False
    """The network decides the search's motions (NetworkMotionValidator)."""
    gate: bool = True
    """The exact gate certifies the path and what fails is re-planned (False: plain OMPL)."""

    @property
    def network(self) -> bool:
        return self.sampler or self.lazy


MODES = {m.name: m for m in (
    Mode("exact", "RRT-Connect compiled whole (or OMPL's planner with the search_check asked for), then the exact "
                  "gate certifies the path and what fails is re-planned with certified motions"),
    Mode("exact-default", "plain OMPL: the exact checker at OMPL's default motion resolution, path returned as found",
         gate=False),
    Mode("prefilter", "OMPL's planner with compiled batch motion checks (search_check 'batch'), the exact gate, and "
                      "samples from PrefilterSampler once the search has checked network_after motions",
         sampler=True),
    Mode("lazy", "once the search has checked network_after motions, the network decides motions (the states it "
                 "flags are confirmed exactly); the path is shortened with those checks, then the exact gate verifies "
                 "it and what fails is re-planned exactly", lazy=True),
    Mode("lazy+prefilter", "lazy, with samples from PrefilterSampler once the search has checked network_after motions",
         sampler=True, lazy=True),
)}


def mode(name: str) -> Mode:
    """The registered Mode called `name`; ArmfilterError listing the modes otherwise."""
    if name not in MODES:
        raise ArmfilterError(f"mode must be one of {sorted(MODES)}, got {name!r}")
    return MODES[name]


STRATEGIES = ("prune", "bridge", "gaussian")
"""How PrefilterSampler fills its queue: prune uniform candidates predicted in collision (the
paper's), or look for narrow passages with the bridge test or Gaussian pairs on predicted
depths (PrefilterSampler._passage_samples)."""


@dataclass(frozen=True)
class SamplerConfig:
    """PrefilterSampler's options (see its docstring for what each does and how the defaults were
    measured)."""

    strategy: str = "prune"
    spread: float = 0.3
    """Radians: the standard deviation, per joint, of a bridge or Gaussian pair's second state."""
    batch: int = 256
    threshold: float | None = None
    """Metres; None: the model's own threshold."""
    segment_points: int = 0
    keep: int = 64
    uniform_fraction: float = 0.05
    local_batch: int = 16
    record: bool = False

    def __post_init__(self):
        if self.strategy not in STRATEGIES:
            raise ArmfilterError(f"sampler strategy must be one of {STRATEGIES}, got {self.strategy!r}")
        if not (_is_number(self.spread) and self.spread > 0):
            raise ArmfilterError(f"sampler spread must be a positive number of radians, got {self.spread!r}")
        for name in ("batch", "keep", "local_batch"):
            value = getattr(self, name)
            if not (_is_int(value) and value > 0):
                raise ArmfilterError(f"sampler {name} must be a positive integer, got {value!r}")
        if not (_is_int(self.segment_points) and self.segment_points >= 0):
            raise ArmfilterError(f"sampler segment_points must be a non-negative integer, got {self.segment_points!r}")
        if not (_is_number(self.uniform_fraction) and 0 <= self.uniform_fraction <= 1):
            raise ArmfilterError(f"sampler uniform_fraction must be in [0, 1], got {self.uniform_fraction!r}")
        if self.threshold is not None and not _is_number(self.threshold):
            raise ArmfilterError(f"sampler threshold must be a finite number of metres, got {self.threshold!r}")
        if not isinstance(self.record, bool):
            raise ArmfilterError(f"sampler record must be True or False, got {self.record!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SearchConfig:
    """make_setup's and plan's search options.

    planner: an OMPL geometric planner's class name. range: its range, where it has one.
    guarantee: what plan's exact gate certifies for the returned path, "continuous" or "discrete"
    (armfilter.exact.paths.GUARANTEES). search_check: how the exact modes check motions during
    the search: "compiled" (RRT-Connect run compiled whole, planners.compiled.CompiledRRTConnect:
    OMPL's states at the space's default resolution, each decided by the exact checker's bounds
    alone, conservatively, then its path's motions certified on the bounds for the gate's cache),
    "compiled-certified" (the same search with every motion certified continuously by the bounds,
    conservatively: its paths pass the continuous gate), "batch" (the states OMPL's
    DiscreteMotionValidator checks at the space's default resolution, as plain OMPL does, in one
    compiled call per motion), "ompl" (OMPL's own
    validator, one Python callback per state), "step" (states max_step apart per joint) or
    "certified" (every motion passes the continuous gate by construction); None: "compiled"
    where it applies (the exact mode with RRTConnect), else "batch". lazy_threshold: in the
    lazy modes, a state whose predicted depth is above it is checked exactly (default: the
    model's threshold). bounds: (lower, upper) of the box the search samples, inside the joint
    limits (default: the limits). seed: seeds the search's samples for each setup, so a run does
    not depend on what ran before it in the process. network_after: motions the network modes
    check exactly before the network joins in (0: from the start): with search_check None and
    RRTConnect the exact mode's compiled search runs them and the network's search starts a new
    tree; otherwise OMPL's planner runs them and keeps its trees. network_probe: with the compiled
    first phase, the network phase's motions after which the two phases' seconds per motion are
    compared and the cheaper goes on (0, the default: network_choice decides; a choice by wall
    time, see NETWORK_PROBE). network_choice: "stored" or "always" (NETWORK_CHOICES). sampler: the
    PrefilterSampler's options (modes with a sampler only).
    """

    planner: str = "RRTConnect"
    range: float = DEFAULT_RANGE
    guarantee: str = "continuous"
    search_check: str | None = None
    max_step: float | None = None
    lazy_threshold: float | None = None
    bounds: tuple | None = None
    seed: int = 0
    network_after: int = NETWORK_AFTER
    network_probe: int = NETWORK_PROBE
    network_choice: str = "stored"
    sampler: SamplerConfig = field(default_factory=SamplerConfig)

    def __post_init__(self):
        from .ompl_compat import OMPL_VERSION, is_planner

        if not is_planner(self.planner):
            raise ArmfilterError(f"planner must be the class name of an OMPL geometric planner (RRTConnect, RRT, "
                                 f"PRM, BITstar, ...) in ompl {OMPL_VERSION}, got {self.planner!r}")
        if not (_is_number(self.range) and self.range > 0):
            raise ArmfilterError(f"range must be a positive number of radians, got {self.range!r}")
        if self.guarantee not in GUARANTEES:
            raise ArmfilterError(f"guarantee must be one of {GUARANTEES}, got {self.guarantee!r}")
        if self.search_check is not None and self.search_check not in SEARCH_CHECKS:
            raise ArmfilterError(f"search_check must be one of {SEARCH_CHECKS}, got {self.search_check!r}")
        if self.max_step is not None and not (_is_number(self.max_step) and self.max_step > 0):
            raise ArmfilterError(f"max_step must be a positive number of radians, got {self.max_step!r}")
        if self.lazy_threshold is not None and not _is_number(self.lazy_threshold):
            raise ArmfilterError(f"lazy_threshold must be a finite number of metres, got {self.lazy_threshold!r}")
        if self.bounds is not None:
            try:
                lower, upper = (tuple(float(v) for v in b) for b in self.bounds)
            except (TypeError, ValueError):
                raise ArmfilterError(f"bounds must be two sequences of joint values (lower, upper), "
                                     f"got {self.bounds!r}") from None
            if len(lower) != len(upper):
                raise ArmfilterError(f"bounds must be two sequences of the same length, got {len(lower)} and {len(upper)}")
            if not all(math.isfinite(v) for v in lower + upper) or not all(lo < hi for lo, hi in zip(lower, upper)):
                raise ArmfilterError(f"bounds must be finite with lower < upper, got {list(lower)}, {list(upper)}")
            object.__setattr__(self, "bounds", (lower, upper))
        if not _is_int(self.seed) or not 0 <= self.seed <= MAX_SEED:
            raise ArmfilterError(f"seed must be an integer in [0, {MAX_SEED}], got {self.seed!r}")
        if not (_is_int(self.network_after) and self.network_after >= 0):
            raise ArmfilterError(f"network_after must be a number of motions >= 0 (an integer), "
                                 f"got {self.network_after!r}")
        if not (_is_int(self.network_probe) and self.network_probe >= 0):
            raise ArmfilterError(f"network_probe must be a number of motions >= 0 (an integer), "
                                 f"got {self.network_probe!r}")
        if self.network_choice not in NETWORK_CHOICES:
            raise ArmfilterError(f"network_choice must be one of {NETWORK_CHOICES}, got {self.network_choice!r}")
        if not isinstance(self.sampler, SamplerConfig):
            raise ArmfilterError(f"sampler must be a SamplerConfig, got {self.sampler!r}")

    def motion_check(self, mode: Mode) -> str:
        """The search check `mode` runs with: search_check, or its default (None) resolved."""
        if self.search_check is not None:
            return self.search_check
        compiled = mode.gate and not mode.network and self.planner in COMPILED_PLANNERS
        return "compiled" if compiled else "batch"

    def to_dict(self) -> dict:
        return asdict(self)
