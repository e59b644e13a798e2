"""Certified path shortening compiled beside the search: shortcuts between points of a path whose
motions are all certified, each new motion certified on the exact checker's bounds as the
search's are, in one compiled call (OMPL's simplifier runs the same idea through its objects,
with a Python callback per state: ~40 ms median on MotionBenchMaker problems, 2-core EPYC).

The maths, in one pass. A path is waypoints w_0..w_K whose straight motions are certified (every
state on them free). Three moves shorten it, each kept only when the new straight motion is
certified and the path gets shorter:

1. from the start, jump to the farthest waypoint a certified motion reaches (greedy);
2. partial shortcuts (Geraerts and Overmars 2007, as OMPL's shortcutPath): two points p, r drawn
   uniformly by arc length on different motions, the stretch between them replaced by p -> r;
3. each interior waypoint whose neighbours a certified motion joins is dropped.

The motions w_a -> p and r -> w_b+1 left around a shortcut are parts of certified straight
motions, so every state on them was already proven free: they are certified by containment. A
candidate is first checked at the discrete states the search checks (motion_free: a collision is
usually found at one of its first states), and only a motion that passes is certified
(motion_certified's walk). Every motion of the result is certified; the caller notes them in the
checker's cache (ExactChecker.note_certified), where the gate finds them.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from armfilter.util.borrowed import borrowed

from .rrt_connect import MOTIONS, STATES, _proven, _uniform, motion_free, seed_state, state_scratch

SHORTCUT_TRIES = 8
"""Partial shortcuts drawn at most per path (move 2). Chosen on MotionBenchMaker 1-25 x 2 seeds
(2-core EPYC, plan() alternated in one process, raw plans 1.52 ms median): tries / stall 12 / 4,
8 / 3, 6 / 2 gave 2.02 / 1.88 / 1.85 ms median to the short path and 5.115 / 5.145 / 5.154 rad
(OMPL's simplifier on those runs: 5.53 rad); timed after a raw plan, 20 / 6 and 30 / 10 cost
0.71 and 0.89 ms against 12 / 4's 0.67 for 5.03 and 4.96 rad."""
SHORTCUT_STALL = 3
"""Partial shortcuts that fail in a row before move 2 stops (see SHORTCUT_TRIES)."""
SNAP = 0.05
"""A drawn point within this fraction of its motion's length of a waypoint is that waypoint (so
shortcuts do not leave waypoints a hair apart)."""
MIN_GAIN = 1e-6
"""Radians: a shortcut must shorten the path by more than this to be kept."""
KEPT, TRIED, CERTIFIED = 5, 6, 7
"""shorten_path's counters beside rrt_connect's MOTIONS and STATES (discrete and certified states):
shortcuts kept, partial shortcuts tried, certified states (of STATES)."""


@numba.njit(cache=True)
def _dist(a, b) -> float:
    s = 0.0
    for j in range(a.shape[0]):
        s += (b[j] - a[j]) ** 2
    return math.sqrt(s)


@numba.njit(cache=True)
def _free(a, b, segment, counters, bounds, hint, tmp, q, certify, defer) -> bool:
    """Whether the motion a -> b passes the discrete check at `segment` and (unless `defer`: the
    caller certifies it later) is then certified."""
    if not motion_free(a, b, segment, counters, bounds, hint, tmp, q):
        return False
    if defer:
        return True
    ok, states = _proven(a, b, certify)
    counters[STATES] += states
    counters[CERTIFIED] += states
    return ok


@numba.njit(cache=True)
def _cumulative(path, n, out) -> float:
    out[0] = 0.0
    for i in range(1, n):
        out[i] = out[i - 1] + _dist(path[i - 1], path[i])
    return out[n - 1]


@numba.njit(cache=True)
def _reduce(path, proven, n, segment, counters, bounds, hint, tmp, q, certify, defer, greedy) -> int:
    """Moves 1 and 3 in place on path[:n] (proven[i]: whether motion i is certified); returns the
    new n."""
    i = 0  # move 1: from each kept waypoint, the farthest one a motion reaches
    out = 1
    while greedy and i < n - 1:
        j = n - 1
        while j > i + 1 and not _free(path[i], path[j], segment, counters, bounds, hint, tmp, q, certify, defer):
            j -= 1
        proven[out - 1] = proven[i] if j == i + 1 else not defer
        path[out] = path[j]
        out += 1
        i = j
    n = out if greedy else n
    k = 1  # move 3: drop each interior waypoint whose neighbours join
    while k < n - 1:
        if _free(path[k - 1], path[k + 1], segment, counters, bounds, hint, tmp, q, certify, defer):
            for m in range(k, n - 1):
                path[m] = path[m + 1]
            proven[k - 1] = not defer
            for m in range(k, n - 2):
                proven[m] = proven[m + 1]
            n -= 1
            counters[KEPT] += 1
        else:
            k += 1
    return n


@numba.njit(cache=True)
def shorten_path(path, certify, segment, rng, tries, stall, defer, proven_in):
    """The shortened path (moves 1-3 of the module's docstring) of `path` (K, dof), every motion of
    which is certified (proven_in), and counters (KEPT, TRIED, CERTIFIED, MOTIONS, STATES). certify:
    ExactChecker.certify_bounds; segment: the discrete pre-check's state spacing (the search's);
    rng: a one-element uint64 state (seed_state). proven_in: whether path's motions are certified
    (False: they are certified here, the parts the result keeps; needs defer). defer: the new
    motions are checked at discrete states while shortening and certified once, those of the
    result only (a shortcut a later one replaces is never certified); the path comes back None
    when one fails, for the caller to shorten again with defer=False. The caller's arrays are used borrowed (armfilter.util.borrowed)."""
    path, certify, rng = borrowed((path, certify, rng))
    _, _, boxes, _, hulls, poses, tables, _, work, _, _, _ = certify
    bounds = (boxes, hulls, poses, tables, work)
    counters = np.zeros(8, dtype=np.int64)  # motion_free's own counters sit at MOTIONS and STATES
    hint = np.zeros(1, dtype=np.int64)
    tmp = state_scratch(int(math.ceil(1.0 / segment)) + 1)
    n, dof = path.shape[0], path.shape[1]
    cap = n + 2 * tries + 2
    work_path = np.empty((cap, dof))
    work_path[:n] = path
    proven = np.ones(cap, dtype=np.bool_)  # proven[i]: motion work_path[i] -> work_path[i + 1] certified
    proven[:n - 1] = proven_in
    q = np.empty(dof)
    arc = np.empty(cap)
    n = _reduce(work_path, proven, n, segment, counters, bounds, hint, tmp, q, certify, defer, True)
    failed = 0
    p = np.empty(dof)
    r = np.empty(dof)
    for _ in range(tries):
        if failed >= stall or n < 3 or n + 2 > cap:
            break
        counters[TRIED] += 1
        total = _cumulative(work_path, n, arc)
        t1, t2 = _uniform(rng) * total, _uniform(rng) * total
        if t1 > t2:
            t1, t2 = t2, t1
        a = 0
        while a < n - 2 and arc[a + 1] <= t1:
            a += 1
        b = a
        while b < n - 2 and arc[b + 1] <= t2:
            b += 1
        if a == b:
            failed += 1
            continue
        la, lb = arc[a + 1] - arc[a], arc[b + 1] - arc[b]
        fa, fb = (t1 - arc[a]) / la, (t2 - arc[b]) / lb
        fa = 0.0 if fa < SNAP else (1.0 if fa > 1.0 - SNAP else fa)
        fb = 0.0 if fb < SNAP else (1.0 if fb > 1.0 - SNAP else fb)
        for j in range(dof):
            p[j] = work_path[a, j] + fa * (work_path[a + 1, j] - work_path[a, j])
            r[j] = work_path[b, j] + fb * (work_path[b + 1, j] - work_path[b, j])
        along = (arc[b] + fb * lb) - (arc[a] + fa * la)
        if _dist(p, r) >= along - MIN_GAIN:
            failed += 1
            continue
        if not _free(p, r, segment, counters, bounds, hint, tmp, q, certify, defer):
            failed += 1
            continue
        # the new waypoints: w_0..w_head-1, [p], [r], w_tail.. (p is w_a or w_a+1 when snapped, r is
        # w_b or w_b+1); the motions w_a -> p and r -> w_b+1 are parts of motions a and b, and as
        # proven as they are (every state on them is one of theirs)
        head = a + 1 + (1 if fa >= 1.0 else 0)
        keep_p, keep_r = 0.0 < fa < 1.0, 0.0 < fb < 1.0
        tail = b + (1 if fb > 0.0 else 0)
        rest, rest_proven = work_path[tail:n].copy(), proven[tail:n].copy()
        proven_a, proven_b = proven[a], proven[b]
        m = head
        if keep_p:
            work_path[m] = p
            proven[m - 1] = proven_a
            m += 1
        proven[m - 1] = not defer  # the shortcut p -> r
        if keep_r:
            work_path[m] = r
            proven[m] = proven_b
            m += 1
        work_path[m:m + n - tail] = rest
        proven[m:m + n - tail] = rest_proven
        n = m + n - tail
        counters[KEPT] += 1
        failed = 0
    n = _reduce(work_path, proven, n, segment, counters, bounds, hint, tmp, q, certify, defer, False)
    for i in range(n - 1):  # the result's motions not proven yet, certified once
        if not proven[i]:
            ok, states = _proven(work_path[i], work_path[i + 1], certify)
            counters[STATES] += states
            counters[CERTIFIED] += states
            if not ok:
                return None, counters
    return work_path[:n].copy(), counters


def shorten(path: np.ndarray, checker, segment: float, seed=0, tries: int = SHORTCUT_TRIES,
            stall: int = SHORTCUT_STALL, proven: bool = True) -> tuple[np.ndarray | None, dict]:
    """The shortened path of a path (K, dof) in checker's scene (shorten_path, certificates
    deferred to the result's motions), those motions noted certified in the checker's cache, and
    what it did (motions and states checked, certified states, shortcuts kept, partial shortcuts
    tried, whether it shortened again certifying as it went).

    proven: whether path's motions are all certified (the gate passed them). Then a deferred
    certificate that fails makes it shorten again certifying every shortcut as it is made, and
    the answer is always a certified path. With proven=False (the search's raw path, unproven)
    the answer is None when one of the result's motions fails its certificate: the caller proves
    and repairs the raw path, and shortens that."""
    path = np.ascontiguousarray(path, dtype=np.float64)
    stats = {"motions": 0, "states": 0, "certified_states": 0, "kept": 0, "tried": 0, "certified_again": False}
    if len(path) < 2:
        return path, stats
    certify = checker.certify_bounds
    out, counters = shorten_path(path, certify, float(segment), np.array([seed_state(seed)], dtype=np.uint64),
                                 int(tries), int(stall), True, bool(proven))
    if out is None and proven:  # a deferred certificate failed: shorten again, certifying each shortcut made
        out, more = shorten_path(path, certify, float(segment), np.array([seed_state(seed)], dtype=np.uint64),
                                 int(tries), int(stall), False, True)
        counters = counters + more
        stats["certified_again"] = True
    stats.update(motions=int(counters[MOTIONS]), states=int(counters[STATES]),
                 certified_states=int(counters[CERTIFIED]), kept=int(counters[KEPT]), tried=int(counters[TRIED]))
    if out is not None:
        checker.note_certified(out, np.ones(len(out) - 1, dtype=bool))
    return out, stats
