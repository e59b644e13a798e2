"""Joint-space paths: interpolation with a per-joint step bound, dense exact validation, length."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from armfilter.errors import ArmfilterError

DENSE_STEP = 0.01
"""Radians: the largest change of any joint between two checked states of a dense check."""


def interpolated_states(a, b, n: int) -> np.ndarray:
    """The n states a + i / n (b - a), i = 1..n (the end included, the start not): the states
    OMPL's DiscreteMotionValidator checks on a motion it splits into n segments."""
    a = np.asarray(a, dtype=np.float64)
    return a + (np.arange(1, n + 1, dtype=np.float64) / n)[:, None] * (np.asarray(b, dtype=np.float64) - a)


def segment_states(a, b, max_step: float = DENSE_STEP) -> np.ndarray:
    """The states after `a` up to and including `b`, no joint moving more than max_step between
    neighbours: a + (b - a) * k / n for k = 1..n, n = ceil(max |b - a| / max_step)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return interpolated_states(a, b, max(1, math.ceil(float(np.abs(b - a).max()) / max_step - 1e-9)))


def densify(path, max_step: float = DENSE_STEP) -> np.ndarray:
    """All states of a waypoint path (K, dof) with every segment interpolated by segment_states."""
    path = np.asarray(path, dtype=np.float64)
    return np.concatenate([path[:1]] + [segment_states(a, b, max_step) for a, b in zip(path[:-1], path[1:])])


GUARANTEES = ("continuous", "discrete")
"""What check_path certifies: "continuous", no state anywhere on a segment penetrates
(ExactChecker.certify_motion); "discrete", no state penetrates among the waypoints and the
states segment_states puts at most max_step apart."""


@dataclass(frozen=True)
class PathCheck:
    valid: bool
    guarantee: str
    states_checked: int
    """Exact state checks this check spent itself (each certified state or each discrete state): 0
    where every motion's certificate was already in the checker's cache (made by the search or
    the shortening of the same plan), so "0" on a certified path means "certified before", not
    "not checked"; `valid` is the answer either way."""
    invalid_segments: tuple[int, ...]
    """Indices i of the segments path[i] -> path[i + 1] that failed."""


def check_path(checker, path, guarantee: str = "continuous", max_step: float = DENSE_STEP) -> PathCheck:
    """Exact validation of every segment of a waypoint path (K, dof), as `guarantee` says."""
    if guarantee not in GUARANTEES:
        raise ArmfilterError(f"guarantee must be one of {GUARANTEES}, got {guarantee!r}")
    path = np.asarray(path, dtype=np.float64)
    before = checker.checks
    if len(path) == 1:
        ok = [checker.first_collision(path, check_limits=False) < 0]
    elif guarantee == "continuous":
        ok = checker.certify_path(path, check_limits=False).tolist()
    else:
        ok = [checker.first_collision(np.concatenate([a[None], segment_states(a, b, max_step)]),
                                      check_limits=False) < 0 for a, b in zip(path[:-1], path[1:])]
    bad = tuple(i for i, v in enumerate(ok) if not v) if len(path) > 1 else ()
    return PathCheck(all(ok), guarantee, checker.checks - before, bad)


def max_penetration(checker, path, max_step: float = DENSE_STEP) -> float:
    """The deepest penetration (metres, <= 0 when none) at the waypoints and at states at most
    max_step apart: for reports on paths that failed a check."""
    return float(checker.depths(densify(path, max_step), check_limits=False).max())


def path_length(path) -> float:
    """Sum of Euclidean joint-space distances between consecutive waypoints (radians)."""
    path = np.asarray(path, dtype=np.float64)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0
