"""Joint-space paths: interpolation with a per-joint step bound, dense exact validation, length."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DENSE_STEP = 0.01
"""Radians: the largest change of any joint between two checked states of a dense check."""


def segment_states(a, b, max_step: float = DENSE_STEP) -> np.ndarray:
    """The states after `a` up to and including `b`, no joint moving more than max_step between
    neighbours: a + (b - a) * k / n for k = 1..n, n = ceil(max |b - a| / max_step)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = max(1, math.ceil(float(np.abs(b - a).max()) / max_step - 1e-9))
    return a + (b - a) * (np.arange(1, n + 1)[:, None] / n)


def densify(path, max_step: float = DENSE_STEP) -> np.ndarray:
    """All states of a waypoint path (K, dof) with every segment interpolated by segment_states."""
    path = np.asarray(path, dtype=np.float64)
    return np.concatenate([path[:1]] + [segment_states(a, b, max_step) for a, b in zip(path[:-1], path[1:])])


@dataclass(frozen=True)
class PathCheck:
    valid: bool
    states_checked: int
    max_depth: float
    """Deepest penetration found along the path (metres; <= 0 when valid)."""
    invalid_segments: tuple[int, ...]
    """Indices i of the segments path[i] -> path[i + 1] holding a penetrating state."""


def check_path(checker, path, max_step: float = DENSE_STEP) -> PathCheck:
    """Exact re-validation of every waypoint and of interpolated states at most max_step apart."""
    path = np.asarray(path, dtype=np.float64)
    segments = [path[:1]] + [segment_states(a, b, max_step) for a, b in zip(path[:-1], path[1:])]
    depth = checker.depths(np.concatenate(segments), check_limits=False).max(axis=1)
    ends = np.cumsum([len(s) for s in segments])  # segment i's states end at ends[i + 1]
    bad = tuple(i for i in range(len(path) - 1) if (depth[ends[i]:ends[i + 1]] > 0).any())
    return PathCheck(not (depth > 0).any(), len(depth), float(depth.max()), bad)


def path_length(path) -> float:
    """Sum of Euclidean joint-space distances between consecutive waypoints (radians)."""
    path = np.asarray(path, dtype=np.float64)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0
