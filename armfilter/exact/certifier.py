"""The compiled loops of the exact checker: one state's suspect pairs, and a whole motion's
certification (ExactChecker.certify_motion), with pybullet left to the caller.

Per checked state the bounds are applied in order of cost: bounding spheres and boxes
(armfilter.exact.broadphase), the motion bound (armfilter.exact.motion_bound), convex-hull distances
(armfilter.exact.hulls). What they cannot decide, a pair closer than `exact_within`, is handed back:
the caller measures those pairs with pybullet and resumes the walk with the stretch it found.
"""
from __future__ import annotations

from functools import lru_cache

import numba
import numpy as np

from armfilter.exact.broadphase import box_gap, place_bodies, sphere_gaps, state_gaps
from armfilter.exact.hulls import pair_bound, place_shapes, scratch
from armfilter.exact.motion_bound import corner_growth, growth_terms, local_rates, pair_stretch, pair_travel
from armfilter.exact.self_tables import table_bound, table_clears_motion

VALID, INVALID, MEASURE, FULL = 0, 1, 2, 3
"""certify_walk's answers: certified; a penetration or graze at info[0]; measure the close pairs
of the state at info[0] (the hull stretch so far is info[1]) and resume; the queue is full."""

END, START, MIDDLE, FORWARD = 0, 1, 2, 3
"""Which state of a queued stretch [lo, hi] is checked next: hi, lo or the midpoint; FORWARD: lo,
and what it leaves uncertified is walked on from its start (ExactChecker.certified_fraction)."""

NO_RESUME = -2.0


class Workspace:
    """Buffers of one checker's compiled calls (per pair and per body): the current motion's
    terms (motion_terms), the last state's box-bound stretches and rates, readable for the
    exact measurement that follows, and the scratch space of the box and hull bounds (made once
    here: allocating it per certified state cost ~1 us of ~12)."""

    def __init__(self, n_pairs: int, n_bodies: int, dof: int):
        self.delta, self.abs_delta = np.empty(dof), np.empty(dof)
        self.speed, self.rise, self.corner_rise = np.empty(n_pairs), np.empty(n_pairs), np.empty(n_pairs)
        self.settled = np.zeros(n_pairs, dtype=np.bool_)
        self.gaps, self.zeros = np.empty(n_pairs), np.zeros(n_pairs)
        self.rate, self.bound = np.empty(n_pairs), np.empty(n_pairs)
        self.close = np.empty(n_pairs, dtype=np.int64)
        self.rates, self.corner_rates = np.empty((dof + 1, n_bodies)), np.empty((dof + 1, n_bodies))
        self.corner_rate = np.empty(n_pairs)
        self.order, self.needed = np.empty(n_pairs, dtype=np.int64), np.empty(n_bodies, dtype=np.bool_)
        self.box_scratch, self.hull_scratch = (np.empty((3, 3)), np.empty((3, 3)), np.empty(3)), scratch()
        self.pos, self.rot, self.centre = np.empty((n_bodies, 3)), np.empty((n_bodies, 3, 3)), np.empty((n_bodies, 3))
        self.queue = np.empty((1024, 3))
        self.cursor = np.zeros(4, dtype=np.int64)
        self.info = np.zeros(2)

    @property
    def terms(self) -> tuple:
        return self.delta, self.abs_delta, self.speed, self.rise, self.corner_rise, self.settled

    @property
    def arrays(self) -> tuple:
        return (self.gaps, self.zeros, self.rate, self.bound, self.close, self.rates, self.pos, self.rot, self.centre,
                self.corner_rate, self.corner_rates, self.order, self.needed, self.box_scratch, self.hull_scratch)

    def grow_queue(self) -> None:
        """Twice the queue, with the pending stretches moved to its start."""
        head, tail = self.cursor[0], self.cursor[1]
        queue = np.empty((2 * len(self.queue), 3))
        queue[:tail - head] = self.queue[head:tail]
        self.queue, self.cursor[0], self.cursor[1] = queue, 0, tail - head


@numba.njit(cache=True)
def ends_within(a: np.ndarray, b: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> bool:
    """Whether both (dof,) states lie in [lower, upper] (NaN never does): a motion's ends
    validated in about a microsecond, on every call of the exact motion checks."""
    if a.shape[0] != lower.shape[0] or b.shape[0] != lower.shape[0]:
        return False
    for i in range(lower.shape[0]):
        if not (lower[i] <= a[i] <= upper[i] and lower[i] <= b[i] <= upper[i]):
            return False
    return True


@numba.njit(cache=True)
def motion_terms(a, b, motion_bound, tables, delta, abs_delta, speed, rise, corner_rise, settled) -> float:
    """The terms of the straight motion a -> b that every checked state on it uses: delta = b - a,
    |delta|, per pair the speed W |delta| (metres per unit of t), the rises B and B'
    (armfilter.exact.motion_bound), and whether its self table keeps it apart along the whole
    motion (settled: armfilter.exact.self_tables.table_clears_motion; no state of the motion
    bounds it then). Returns the span, max |delta| (radians)."""
    axes, radii, joint_of, starts, moving, weights = motion_bound
    pair_table = tables[0]
    span = 0.0
    for j in range(a.shape[0]):
        delta[j] = b[j] - a[j]
        abs_delta[j] = abs(delta[j])
        span = max(span, abs_delta[j])
    growth, corner = growth_terms(radii, joint_of, abs_delta), corner_growth(radii, joint_of, abs_delta)
    for p in range(speed.shape[0]):
        v = 0.0
        for j in range(a.shape[0]):
            v += weights[p, j] * abs_delta[j]
        speed[p] = max(v, 1e-12)
        rise[p] = growth[starts[p], moving[p]]
        corner_rise[p] = corner[starts[p], moving[p]]
        settled[p] = pair_table[p] >= 0 and table_clears_motion(p, a, b, tables)  # a call only for tabled pairs
    return span


@numba.njit(cache=True)
def touching(q, boxes, hulls, poses, tables, work) -> int:
    """The pairs at state q that neither their boxes, nor their self tables, nor their hulls
    keep apart, written to work's `close`, smallest hull bound first. Returns how many, or -1
    when two hulls are found to intersect (the state collides)."""
    gaps, zeros, rate, bound, close, rates, pos, rot, centre, _, _, _, _, _, _ = work
    frame, cs, rs = poses
    state_gaps(q, boxes, zeros, pos, rot, centre, gaps)
    suspects = np.nonzero(gaps <= 0.0)[0]
    if len(suspects) == 0:
        return 0
    place_shapes(frame, pos, rot, cs, rs)
    tmp = scratch()
    n = 0
    for p in suspects[np.argsort(gaps[suspects])]:  # most overlapping boxes first
        if table_bound(p, q, tables) > 0.0:
            continue
        d = pair_bound(p, 0.0, 0.0, hulls, cs, rs, tmp)
        if d == -np.inf:  # intersecting hulls: a collision, no measurement needed
            return -1
        if d <= 0.0:
            close[n] = p
            bound[n] = d
            n += 1
    order = np.argsort(bound[:n])
    close[:n] = close[:n][order]
    return n


LEVELS = ("spheres", "boxes", "tables", "hulls", "pybullet")
"""The levels of the exact check, cheapest first (deciding_levels, ExactChecker.deciding_level)."""


@numba.njit(cache=True)
def deciding_levels(qs, boxes, hulls, poses, tables, work, out):
    """out[n]: the index in LEVELS of the cheapest level that decides state n: every pair's
    bounding spheres apart, every pair's boxes apart, every pair's box or self table apart, the
    hull bounds (touching finds no pair to measure, or intersecting hulls), or pybullet
    (touching leaves pairs to measure)."""
    gaps, zeros, _, _, _, _, pos, rot, centre, _, _, _, _, _, _ = work
    spheres_only = np.full(gaps.shape[0], -np.inf)  # no pair reaches it: the box bound is never taken
    for n in range(qs.shape[0]):
        state_gaps(qs[n], boxes, spheres_only, pos, rot, centre, gaps)
        if (gaps > 0.0).all():
            out[n] = 0
            continue
        state_gaps(qs[n], boxes, zeros, pos, rot, centre, gaps)
        if (gaps > 0.0).all():
            out[n] = 1
            continue
        tabled = True
        for p in range(gaps.shape[0]):
            if gaps[p] <= 0.0 and table_bound(p, qs[n], tables) <= 0.0:
                tabled = False
                break
        if tabled:
            out[n] = 2
        else:
            out[n] = 3 if touching(qs[n], boxes, hulls, poses, tables, work) <= 0 else 4


@numba.njit(cache=True)
def first_touching(qs, order, start, boxes, hulls, poses, tables, work):
    """The first position from `start` in `order` whose state of qs has touching pairs, and how
    many (they are in work's `close`; -1: the state collides); (len(order), 0) when none has."""
    for pos in range(start, order.shape[0]):
        n = touching(qs[order[pos]], boxes, hulls, poses, tables, work)
        if n != 0:
            return pos, n
    return order.shape[0], 0


@lru_cache(maxsize=4096)
def coarse_to_fine(n: int) -> np.ndarray:
    """An order of 0..n-1: the last index, then the midpoints of ever finer halvings (the order
    OMPL's DiscreteMotionValidator checks a motion's states in)."""
    order, seen, queue = [n - 1], {n - 1}, [(0, n - 1)]
    while queue:
        lo, hi = queue.pop(0)
        mid = (lo + hi) // 2
        if mid not in seen and lo <= mid < hi:
            order.append(mid)
            seen.add(mid)
        if hi - lo > 1:
            queue += [(lo, mid), (mid + 1, hi)]
    order += [i for i in range(n) if i not in seen]
    return np.array(order, dtype=np.int64)


@numba.njit(cache=True)
def _checked_state(lo, hi, phase):
    """Where a queued stretch [lo, hi] is checked, and how far around it certification is
    needed: its end, its start (START, FORWARD) or its midpoint."""
    if phase == END:
        return hi, hi - lo
    if phase == START or phase == FORWARD:
        return lo, hi - lo
    return (lo + hi) / 2, (hi - lo) / 2


@numba.njit(cache=True)
def start_walk(queue, cursor, first=END) -> None:
    """Sets up certify_walk's queue and cursor for a new motion: the whole of it, [0, 1], its end
    checked first (or as `first` says: FORWARD walks it from its start)."""
    queue[0, 0], queue[0, 1], queue[0, 2] = 0.0, 1.0, first
    cursor[0], cursor[1], cursor[2], cursor[3] = 0, 1, 0, 0


@numba.njit(cache=True)
def certify_walk(a, span, resolution, exact_within, resume, boxes, motion_bound, hulls, poses, tables, terms, work,
                 queue, cursor, info) -> int:
    """Walks the stretches of the motion from a (terms: motion_terms'; span) that are not yet
    certified (start_walk sets up a new motion), breadth first: the end, then the start, then
    midpoints. cursor: queue head, tail, states checked, close pairs handed back. resume: the
    stretch the caller measured for the state handed back (NO_RESUME: none).

    At each checked state q, how far around it (in t, at most the stretch's need) the bounds
    certify the motion: a pair at distance >= d is certified for the stretch
    armfilter.exact.motion_bound.pair_stretch gives. A pair its self table keeps apart along the
    whole motion (settled) is left out; every other pair gets its sphere bound; then, in order of
    the stretches these give, a pair that may shorten the stretch found so far gets its box bound
    (or its self table's, where larger) and, if still short, its hull bound (computed only as far
    as it matters). A pair whose hull bound is below exact_within does not shorten the stretch
    but is listed in work's `close`, for the caller to measure (MEASURE). work's `bound` keeps,
    for each pair left short, the stretch its sphere or box bound gives, and `rate`,
    `corner_rate` its A and A', for that measurement. A pair's stretch is at least its gap over
    its configuration-independent speed (W |delta|), so only the pairs that one leaves short get
    the local bounds, and only their bodies' rates are computed (on MotionBenchMaker paths ~19 of
    ~94 pairs, ~4 of 8 bodies).

    The state's bounds are written out in the walk's loop, its arrays unpacked once per call: as
    an inlined function of their own they took ~70 arrays per state, which numba copies and
    reference-counts each time (the proofs of MBM 1-25 x 2 paths, the same 15,126 states:
    9.2 -> 8.5 us a state, 2-core EPYC)."""
    delta, _, speed, rise, corner_rise, settled = terms
    gaps, _, rate, bound, close, rates, pos, rot, centre, corner_rate, corner_rates, order, needed, box_tmp, tmp = work
    axes, radii, joint_of, starts, moving, _ = motion_bound
    frame, cs, rs = poses
    rel, absr, box_t = box_tmp
    head, tail = cursor[0], cursor[1]
    q = np.empty(a.shape[0])
    while True:
        if resume != NO_RESUME:  # the state handed back, the entry popped before
            lo, hi, phase = queue[head - 1, 0], queue[head - 1, 1], int(queue[head - 1, 2])
            t, need = _checked_state(lo, hi, phase)
            r, resume = resume, NO_RESUME
        else:
            if head == tail:
                cursor[0], cursor[1] = head, tail
                return VALID
            if tail + 2 > queue.shape[0]:  # room for the two stretches a check may leave
                if tail - head + 2 > queue.shape[0]:
                    cursor[0], cursor[1] = head, tail
                    return FULL
                queue[:tail - head] = queue[head:tail].copy()
                head, tail = 0, tail - head
            lo, hi, phase = queue[head, 0], queue[head, 1], int(queue[head, 2])
            head += 1
            t, need = _checked_state(lo, hi, phase)
            for j in range(q.shape[0]):
                q[j] = a[j] + t * delta[j]
            cursor[2] += 1
            r, n_close = need, 0
            place_bodies(q, boxes, pos, rot, centre)
            sphere_gaps(boxes, centre, gaps)
            n = 0
            needed[:] = False
            for p in range(gaps.shape[0]):
                if not settled[p] and max(gaps[p], 0.0) / speed[p] < need:
                    order[n] = p
                    n += 1
                    needed[moving[p]] = True
            short = 0  # order[:short]: the pairs still short, by their stretch (insertion: a few dozen at most)
            if n > 0:
                local_rates(pos, rot, centre, boxes[4], axes, radii, joint_of, delta, needed, rates, corner_rates)
                for k in range(n):
                    p = order[k]
                    rate[p], corner_rate[p] = rates[starts[p], moving[p]], corner_rates[starts[p], moving[p]]
                    bound[p] = pair_stretch(max(gaps[p], 0.0), speed[p], rate[p], rise[p], corner_rate[p], corner_rise[p])
                    if bound[p] < need:
                        i = short
                        while i > 0 and bound[order[i - 1]] > bound[p]:
                            order[i] = order[i - 1]
                            i -= 1
                        order[i] = p
                        short += 1
            if short > 0:
                place_shapes(frame, pos, rot, cs, rs)
                reach = need
                for k in range(short):
                    p = order[k]
                    if bound[p] >= reach:  # so does every later pair: all certify `reach`
                        break
                    g = max(box_gap(p, boxes, rot, centre, rel, absr, box_t), table_bound(p, q, tables))
                    if g > gaps[p]:
                        gaps[p] = g
                        bound[p] = pair_stretch(max(g, 0.0), speed[p], rate[p], rise[p], corner_rate[p], corner_rise[p])
                        if bound[p] >= reach:
                            continue
                    cap = pair_travel(reach, speed[p], rate[p], rise[p], corner_rate[p], corner_rise[p])
                    d = pair_bound(p, cap, exact_within, hulls, cs, rs, tmp)
                    if d == -np.inf:  # intersecting hulls
                        reach, n_close = -1.0, 0
                        break
                    if d < exact_within:
                        close[n_close] = p
                        n_close += 1
                    elif d < cap:
                        reach = max(pair_stretch(d, speed[p], rate[p], rise[p], corner_rate[p], corner_rise[p]), bound[p])
                r = reach
            if n_close > 0:
                cursor[0], cursor[1], cursor[3] = head, tail, n_close
                info[0], info[1] = t, r
                return MEASURE
        # a penetration (r < 0), or in the middle (or walking forward) a graze: a stretch too
        # short to resolve
        if r < 0.0 or ((phase == MIDDLE or phase == FORWARD) and r < need and r * span < resolution):
            info[0] = t
            cursor[0], cursor[1] = head, tail
            return INVALID
        if r < need:  # what the check left uncertified
            if phase == END:
                queue[tail, 0], queue[tail, 1], queue[tail, 2] = lo, hi - r, START
            elif phase == START:
                queue[tail, 0], queue[tail, 1], queue[tail, 2] = lo + r, hi, MIDDLE
            elif phase == FORWARD:
                queue[tail, 0], queue[tail, 1], queue[tail, 2] = lo + r, hi, FORWARD
            else:
                queue[tail, 0], queue[tail, 1], queue[tail, 2] = lo, t - r, MIDDLE
                tail += 1
                queue[tail, 0], queue[tail, 1], queue[tail, 2] = t + r, hi, MIDDLE
            tail += 1
