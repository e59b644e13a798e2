"""RRT-Connect (Kuffner and LaValle, ICRA 2000) compiled whole: sampling, nearest neighbours,
extension and the discrete motion checks in one loop, as OMPL's RRTConnect runs it, with the
exact checker's bounds deciding each state without pybullet.

A state is taken as free only when the box, self-table and convex-hull bounds prove every pair
apart (armfilter.exact.certifier.touching finds no pair to measure); a state they cannot clear (a
pair within a fraction of a millimetre of contact: about 0.2% of the free uniform states on
MotionBenchMaker scenes) is taken as colliding. The search is therefore conservative: every state it accepts is
free for pybullet too. What it cannot see, the stretches between the states it checks, is
certified afterwards: the path's motions continuously on the bounds (motions_proven), in one
compiled call, and what they cannot prove by the exact gate (planners.plan), which repairs what
fails. With ConnectSearch(cuts=K) the search proves its path itself when the trees meet: it
certifies the path's motions not proven before (each tree edge at most once), and where one
fails it cuts that edge's subtree from its tree (never extended again) and searches on, up to K
times; a path found after that comes back unproven, for the caller to prove.

A certified search (ConnectSearch(certified=True)) checks each motion continuously instead, with
the exact gate's walk (armfilter.exact.certifier.certify_walk) on the bounds alone: a motion is
taken only when every state on it is proven free, so its paths pass the gate by construction
(again conservatively: a pair is taken at its hull bound, and one the bounds cannot keep apart
blocks the motion, where the gate would ask pybullet). It costs several discrete checks per
motion, and is what the gate's repairs search with.

The search resumes: ConnectSearch.run(iterations) goes on from where the last call stopped, so
the caller (an OMPL planner's solve) can ask its termination condition between calls.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from armfilter.exact.broadphase import OBSTACLE, SPHERE, box_gap, place_bodies, sphere_gaps
from armfilter.exact.certifier import NO_RESUME, VALID, certify_walk, motion_terms, start_walk
from armfilter.exact.hulls import pair_bound, place_shapes, scratch
from armfilter.exact.inner import CYLINDER_SHAPE, SPHERE_SHAPE
from armfilter.exact.self_tables import table_bound
from armfilter.util.borrowed import borrowed

INLINE = "always"
"""motion_free is inlined into its caller at numba's level: a compiled call that passes the
bounds' tuples (some 50 arrays) cost ~1.3 us per state, a third of the check (measured on the
86,296 states of a long MotionBenchMaker search, 2-core EPYC)."""

TRAPPED, ADVANCED, REACHED = 0, 1, 2
"""What one extension of a tree did (OMPL's RRTConnect::GrowState)."""

RUNNING, SOLVED, FULL = 0, 1, 2
"""connect's answers: the iterations ran out, the trees met, or a tree needs more room."""

ITERATIONS, MOTIONS, STATES, NEXT_TREE, CUTS = range(5)
"""The counters' entries: iterations run, motions and states checked, the tree extended next
(0: the start tree), paths cut by their proof (connect's `cuts`)."""


@numba.njit(cache=True)
def _uniform(rng) -> float:
    """A number in [0, 1) from xorshift64* (Vigna 2016); the state is rng[0], never zero."""
    x = rng[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[0] = x
    return float((x * np.uint64(2685821657736338717)) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


_MASK = (1 << 64) - 1


def _splitmix64(x: int) -> int:
    """One step of SplitMix64 (Steele, Lea and Flood 2014) on a 64-bit integer."""
    x = (x + 0x9E3779B97F4A7C15) & _MASK
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & _MASK
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & _MASK
    return x ^ (x >> 31)


def seed_state(seed) -> int:
    """_uniform's starting state (never zero) from a seed, an int or a sequence of ints, each
    mixed in by SplitMix64: distinct seeds give unrelated streams, in ~1 us (numpy's
    SeedSequence took ~11 us of a ConnectSearch's ~50 us start)."""
    x = 0x5EED
    for v in ([seed] if np.ndim(seed) == 0 else seed):
        x = _splitmix64(x ^ (int(v) & _MASK))
    return x | 1


STRETCHES = 32
"""state_scratch's default room for motion_free's queue of stretches (a motion of up to that
many segments; a longer one makes a bigger queue for itself)."""


@numba.njit(cache=True)
def state_scratch(stretches=STRETCHES):
    """motion_free's scratch space, made once per search, not per state or motion: the state
    check's, and the queue of stretches of a motion of up to `stretches` segments."""
    return np.empty((3, 3)), np.empty((3, 3)), np.empty(3), scratch(), np.empty((2, max(stretches, 1)), dtype=np.int64)


@numba.njit(cache=True, inline=INLINE)
def motion_free(a, b, segment, counters, bounds, hint, tmp, q) -> bool:
    """Whether the motion a -> b is free at the states OMPL's DiscreteMotionValidator checks: the
    end b, then the interior a + i / n (b - a), i = 1..n-1, n = ceil(|b - a| / segment), in its
    order (midpoints of ever smaller intervals, breadth first); the start is taken as valid.
    counters: the MOTIONS and STATES entries count the work; tmp: state_scratch(); q (dof,) is
    scratch.

    A state is free when the bounds alone prove it (bounds: ExactChecker.state_bounds): the
    answer of armfilter.exact.certifier.touching(...) == 0, pair by pair, each pair's bounds
    cheapest first (bounding spheres, boxes, self table, hulls), ending at the first pair they
    do not clear. Before GJK on a body-obstacle pair, the body's inner spheres
    (armfilter.exact.inner): one that meets the obstacle proves the pair colliding, as the hull
    bound would. hint[0], the pair that ended the last such check, is tried first: consecutive
    states of a motion, and of a search, mostly collide on the same pair.

    The state check is written out in the loop over the motion's states, its arrays unpacked
    once per motion: as an inlined function of its own it took the bounds' ~60 arrays as an
    argument per state, which numba copies and reference-counts each time (the discrete search
    of MBM 1-25 x 2, the same 191,043 states: 3.28 -> 2.84 us a state, 2-core EPYC)."""
    boxes, hulls, poses, tables, work = bounds
    gaps, _, _, _, _, _, pos, rot, centre, _, _, _, _, _, _ = work
    frame, cs, rs = poses
    rel, absr, box_t, hull_tmp, stretch = tmp
    kinds, bodies, others, ob_c, ob_r, ob_h, spheres, shapes = (boxes[6], boxes[7], boxes[8], boxes[9], boxes[10],
                                                                boxes[11], boxes[18], boxes[19])
    n_pairs = gaps.shape[0]
    counters[MOTIONS] += 1
    dist = 0.0
    for j in range(a.shape[0]):
        dist += (b[j] - a[j]) ** 2
    n = int(math.ceil(math.sqrt(dist) / segment))
    # the stretches still to check, as index ranges [lo, hi] of the states a + i / n (b - a); the
    # first is the end alone, b itself. One call site of the state check, not two: plans right
    # after a plain OMPL plan (cold caches) median 2.02 -> 1.74-1.80 ms, MBM 1-25 x 2
    if n > stretch.shape[1]:  # longer than the scratch's queue holds (at most n stretches)
        stretch = np.empty((2, n), dtype=np.int64)
    stretch[0, 0], stretch[1, 0] = n, n
    head, tail = 0, 1
    while head < tail:
        first, last = stretch[0, head], stretch[1, head]
        head += 1
        mid = (first + last) // 2
        x = b
        if mid != n:
            for j in range(a.shape[0]):
                q[j] = a[j] + (b[j] - a[j]) * (mid / n)
            x = q
        counters[STATES] += 1
        place_bodies(x, boxes, pos, rot, centre)
        sphere_gaps(boxes, centre, gaps, True)  # only their signs are asked for
        placed = False
        hinted = hint[0] if hint[0] < n_pairs else 0
        for k in range(-1, n_pairs):
            p = hinted if k < 0 else k
            if (k >= 0 and p == hinted) or gaps[p] > 0.0:
                continue
            if box_gap(p, boxes, rot, centre, rel, absr, box_t) > 0.0 or table_bound(p, x, tables) > 0.0:
                continue
            hit = False  # an inner sphere of the body inside the obstacle (armfilter.exact.inner): colliding
            if kinds[p] == OBSTACLE or kinds[p] == SPHERE:
                body, m = bodies[p], others[p]
                for s in range(spheres.shape[1]):
                    cx, cy, cz, radius = spheres[body, s, 0], spheres[body, s, 1], spheres[body, s, 2], spheres[body, s, 3]
                    if radius == 0.0:
                        break
                    dx = pos[body, 0] + rot[body, 0, 0] * cx + rot[body, 0, 1] * cy + rot[body, 0, 2] * cz - ob_c[m, 0]
                    dy = pos[body, 1] + rot[body, 1, 0] * cx + rot[body, 1, 1] * cy + rot[body, 1, 2] * cz - ob_c[m, 1]
                    dz = pos[body, 2] + rot[body, 2, 0] * cx + rot[body, 2, 1] * cy + rot[body, 2, 2] * cz - ob_c[m, 2]
                    u = abs(ob_r[m, 0, 0] * dx + ob_r[m, 1, 0] * dy + ob_r[m, 2, 0] * dz)
                    v = abs(ob_r[m, 0, 1] * dx + ob_r[m, 1, 1] * dy + ob_r[m, 2, 1] * dz)
                    w = abs(ob_r[m, 0, 2] * dx + ob_r[m, 1, 2] * dy + ob_r[m, 2, 2] * dz)
                    if shapes[m] == SPHERE_SHAPE:
                        outside = max(math.sqrt(dx * dx + dy * dy + dz * dz) - ob_h[m, 0], 0.0) ** 2
                    elif shapes[m] == CYLINDER_SHAPE:
                        outside = max(math.sqrt(u * u + v * v) - ob_h[m, 0], 0.0) ** 2 + max(w - ob_h[m, 2], 0.0) ** 2
                    else:
                        outside = (max(u - ob_h[m, 0], 0.0) ** 2 + max(v - ob_h[m, 1], 0.0) ** 2
                                   + max(w - ob_h[m, 2], 0.0) ** 2)
                    if outside < radius * radius:
                        hit = True
                        break
            if hit:
                hint[0] = p
                return False
            if not placed:
                place_shapes(frame, pos, rot, cs, rs)
                placed = True
            if pair_bound(p, 0.0, 0.0, hulls, cs, rs, hull_tmp) > 0.0:
                continue
            hint[0] = p
            return False
        if mid == n:  # then the interior, if any
            if n >= 2:
                stretch[0, tail], stretch[1, tail] = 1, n - 1
                tail += 1
            continue
        if first < mid:
            stretch[0, tail], stretch[1, tail] = first, mid - 1
            tail += 1
        if last > mid:
            stretch[0, tail], stretch[1, tail] = mid + 1, last
            tail += 1
    return True


@numba.njit(cache=True)
def state_free(q, bounds, hint, tmp) -> bool:
    """Whether the bounds alone prove state q free: motion_free's state check, on the one state
    a motion of length zero (q -> q) checks (for callers that check states one at a time)."""
    return motion_free(q, q, 1.0, np.zeros(5, dtype=np.int64), bounds, hint, tmp, np.empty(q.shape[0]))


@numba.njit(cache=True)
def _proven(a, b, certify):
    """(whether the bounds prove every state of the motion a -> b free, the states it took)."""
    resolution, exact_within, boxes, motion_bound, hulls, poses, tables, terms, work, queue, cursor, info = certify
    span = motion_terms(a, b, motion_bound, tables, *terms)
    start_walk(queue, cursor)
    status = certify_walk(a, span, resolution, exact_within, NO_RESUME, boxes, motion_bound, hulls, poses, tables,
                          terms, work, queue, cursor, info)
    return status == VALID, cursor[2]


@numba.njit(cache=True)
def motion_certified(a, b, counters, certify) -> bool:
    """Whether the bounds prove every state of the motion a -> b free (certify:
    ExactChecker.certify_bounds); a pair the bounds cannot keep apart (the walk would hand it to
    pybullet), or a walk that outgrows its queue, blocks the motion. counters: as motion_free's
    (STATES counts the certified states)."""
    ok, states = _proven(a, b, certify)
    counters[MOTIONS] += 1
    counters[STATES] += states
    return ok


@numba.njit(cache=True)
def motions_proven(path, certify, out) -> int:
    """out[i]: whether the bounds prove every state of the motion path[i] -> path[i + 1] free
    (as motion_certified; certify: ExactChecker.certify_bounds), for a path (K, dof); returns the
    states certified. The caller's arrays are used borrowed (armfilter.util.borrowed)."""
    path, certify, out = borrowed((path, certify, out))
    states = 0
    for i in range(path.shape[0] - 1):
        out[i], n = _proven(path[i], path[i + 1], certify)
        states += n
    return states


@numba.njit(cache=True)
def _nearest(columns, t, n, target, dist, cut) -> int:
    """The node of tree t nearest to target (Euclidean) among those not cut, from the trees'
    columns (2, dof, cap): one pass per joint over contiguous values, which the compiler
    vectorizes (3.5x faster than node by node at 2,000 nodes, 2-core EPYC; the scan sets long
    searches' cost). dist[:n]: the squared distances, on return."""
    for i in range(n):
        dist[i] = 0.0
    for j in range(target.shape[0]):
        x, column = target[j], columns[t, j]
        for i in range(n):
            dist[i] += (column[i] - x) ** 2
    best, nearest = np.inf, 0
    for i in range(n):
        if dist[i] < best and not cut[t, i]:
            best, nearest = dist[i], i
    return nearest


@numba.njit(cache=True)
def _grow(t, target, nodes, columns, dist, parent, size, cut, max_distance, segment, counters, bounds, hint, tmp, q,
          certify, certified):
    """Extend tree t from its node nearest to target by at most max_distance (OMPL's growTree):
    (REACHED or ADVANCED, the new node's index) when the motion is free, (TRAPPED, -1) if not.
    columns mirrors nodes joint by joint, for _nearest."""
    nearest = _nearest(columns, t, size[t], target, dist, cut)
    d = math.sqrt(dist[nearest])
    k = size[t]
    new = nodes[t, k]
    if d > max_distance:
        f = max_distance / d
        for j in range(target.shape[0]):
            new[j] = nodes[t, nearest, j] + f * (target[j] - nodes[t, nearest, j])
        status = ADVANCED
    else:
        new[:] = target
        status = REACHED
    if certified:
        free = motion_certified(nodes[t, nearest], new, counters, certify)
    else:
        free = motion_free(nodes[t, nearest], new, segment, counters, bounds, hint, tmp, q)
    if not free:
        return TRAPPED, -1
    columns[t, :, k] = new
    parent[t, k] = nearest
    size[t] = k + 1
    return status, k


@numba.njit(cache=True)
def _prove_link(nodes, parent, size, link, proven, cut, counters, certify) -> bool:
    """Certify the motions of the path through the trees' meeting nodes link (each tree's
    edges parent[t, k] -> k from link[t] to its root) that are not proven yet (motion_certified;
    proven[t, k] notes those that are). At the first that fails, node k and every node below it
    in its tree are cut (never extended again) and False is returned: the search goes on."""
    for t in range(2):
        k = link[t]
        while parent[t, k] >= 0:
            if not proven[t, k]:
                if not motion_certified(nodes[t, parent[t, k]], nodes[t, k], counters, certify):
                    cut[t, k] = True
                    for i in range(k + 1, size[t]):  # a child is added after its parent
                        if cut[t, parent[t, i]]:
                            cut[t, i] = True
                    return False
                proven[t, k] = True
            k = parent[t, k]
    return True


@numba.njit(cache=True)
def connect(nodes, columns, parent, size, counters, rng, link, lower, upper, max_distance, segment, room, iterations,
            hint, certify, certified, cuts, proven, cut, scratch) -> int:
    """Up to `iterations` of RRT-Connect on the trees (nodes[t, :size[t]], parent[t]; t = 0 the
    start tree, 1 the goal tree; columns: the nodes joint by joint, (2, dof, capacity)): sample,
    extend one tree towards the sample, then the other towards the new node for as long as it
    advances. Motions are checked at discrete states (motion_free, with the state bounds, which
    are part of certify: ExactChecker.state_bounds' arrays, so they are not passed twice) or, if
    certified, continuously (motion_certified, with certify). SOLVED: link[0], link[1] are the
    nodes where the trees met (the same state); FULL: fewer than `room` free slots are left in a
    tree (an iteration adds at most that many nodes). scratch: (target, q, dist, tmp) of sizes
    dof, dof, capacity and state_scratch()'s. Every array comes from the caller and is used
    borrowed (armfilter.util.borrowed: not reference counted below; with the state check written
    out in motion_free, MBM 1-25 x 2 plans median ~1.40 -> ~1.38 ms, mean 3.80 -> 3.72 ms, 2-core
    EPYC, alternated)."""
    nodes, columns, parent, size, counters, rng, link, lower, upper, hint, certify, proven, cut, scratch = borrowed(
        (nodes, columns, parent, size, counters, rng, link, lower, upper, hint, certify, proven, cut, scratch))
    _, _, boxes, _, hulls, poses, tables, _, work, _, _, _ = certify
    bounds = (boxes, hulls, poses, tables, work)
    dof = lower.shape[0]
    target, q, dist, tmp = scratch
    for _ in range(iterations):
        if max(size[0], size[1]) + room > nodes.shape[1]:
            return FULL
        t = counters[NEXT_TREE]
        counters[NEXT_TREE] = 1 - t
        counters[ITERATIONS] += 1
        for j in range(dof):
            target[j] = lower[j] + _uniform(rng) * (upper[j] - lower[j])
        status, added = _grow(t, target, nodes, columns, dist, parent, size, cut, max_distance, segment, counters,
                              bounds, hint, tmp, q, certify, certified)
        if status == TRAPPED:
            continue
        target[:] = nodes[t, added]
        status, last = ADVANCED, -1
        while status == ADVANCED:
            status, last = _grow(1 - t, target, nodes, columns, dist, parent, size, cut, max_distance, segment,
                                 counters, bounds, hint, tmp, q, certify, certified)
        if status == REACHED:
            link[t], link[1 - t] = added, last
            if counters[CUTS] >= cuts or _prove_link(nodes, parent, size, link, proven, cut, counters, certify):
                return SOLVED
            counters[CUTS] += 1
    return RUNNING


@numba.njit(cache=True)
def _path(nodes, parent, link) -> np.ndarray:
    """The waypoints from the start tree's root to link[0], then from the goal tree's link[1]
    (the same state, left out) to its root (~1 us; a Python walk took ~15)."""
    depth = np.zeros(2, dtype=np.int64)
    for t in range(2):
        k = link[t]
        while k >= 0:
            depth[t] += 1
            k = parent[t, k]
    out = np.empty((depth[0] + depth[1] - 1, nodes.shape[2]))
    k, i = link[0], depth[0] - 1
    while k >= 0:
        out[i] = nodes[0, k]
        k, i = parent[0, k], i - 1
    k, i = parent[1, link[1]], depth[0]
    while k >= 0:
        out[i] = nodes[1, k]
        k, i = parent[1, k], i + 1
    return out


@numba.njit(cache=True)
def _trees(start, goal, capacity, stretches):
    """ConnectSearch's arrays for two trees of `capacity` nodes rooted at start and goal: nodes,
    their columns (only the nodes' entries are ever read), parent, proven, cut, size, counters,
    link, hint and connect's scratch, its queue room for motions of `stretches` segments (made in
    one compiled call: ~20 numpy calls from Python took ~20 us, ~50 right after another scene's
    plans, of a ~1.6 ms median plan, 2-core EPYC)."""
    dof = start.shape[0]
    nodes = np.empty((2, capacity, dof))
    columns = np.empty((2, dof, capacity))
    for j in range(dof):
        nodes[0, 0, j], nodes[1, 0, j] = start[j], goal[j]
        columns[0, j, 0], columns[1, j, 0] = start[j], goal[j]
    return (nodes, columns, np.full((2, capacity), -1, dtype=np.int64), np.zeros((2, capacity), dtype=np.bool_),
            np.zeros((2, capacity), dtype=np.bool_), np.ones(2, dtype=np.int64), np.zeros(5, dtype=np.int64),
            np.full(2, -1, dtype=np.int64), np.zeros(1, dtype=np.int64),
            (np.empty(dof), np.empty(dof), np.empty(capacity), state_scratch(stretches)))


class ConnectSearch:
    """One RRT-Connect search from start to goal in the box [lower, upper], resumable.

    max_distance: the range of an extension (radians of joint-space distance); segment: the
    longest joint-space distance between two checked states of a motion (OMPL's
    getLongestValidSegmentLength); seed (an int or a sequence of ints): the search's own random
    numbers; certified: check motions continuously (motion_certified) instead of at discrete
    states segment apart; cuts: how many paths whose proof fails the search may cut and search
    on from (0: the path comes back unproven, as OMPL's RRTConnect would find it; proven_path
    says whether the search proved it). The start and goal are taken as valid (the caller checks
    them).
    """

    def __init__(self, start, goal, lower, upper, max_distance: float, segment: float, seed,
                 capacity: int = 1024, certified: bool = False, cuts: int = 0):
        self.certified, self.cuts = bool(certified), 0 if certified else int(cuts)
        self.lower, self.upper = (np.ascontiguousarray(v, dtype=np.float64) for v in (lower, upper))
        self.max_distance, self.segment = float(max_distance), float(segment)
        self.room = int(math.ceil(math.dist(self.lower, self.upper) / self.max_distance)) + 2
        (self.nodes, self.columns, self.parent, self.proven, self.cut, self.size, self.counters, self.link,
         self.hint, self.scratch) = _trees(np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64),
                             max(capacity, 2 * self.room), int(math.ceil(self.max_distance / self.segment)) + 1)
        self.rng = np.array([seed_state(seed)], dtype=np.uint64)
        self.solved = False

    @property
    def motions(self) -> int:
        return int(self.counters[MOTIONS])

    @property
    def states(self) -> int:
        return int(self.counters[STATES])

    @property
    def proven_path(self) -> bool:
        """Whether the search proved its path's motions (cuts > 0 and fewer paths cut than
        allowed: the last meeting of the trees was proven)."""
        return bool(self.solved and self.counters[CUTS] < self.cuts)

    @property
    def paths_cut(self) -> int:
        return int(self.counters[CUTS])

    @property
    def iterations(self) -> int:
        return int(self.counters[ITERATIONS])

    @property
    def vertices(self) -> int:
        return int(self.size.sum())

    def run(self, iterations: int, checker) -> bool:
        """Up to `iterations` more iterations, checking with `checker`'s bounds (an ExactChecker
        in the scene of the problem); True once the trees have met."""
        while not self.solved:
            status = connect(self.nodes, self.columns, self.parent, self.size, self.counters, self.rng, self.link,
                             self.lower, self.upper, self.max_distance, self.segment, self.room, iterations,
                             self.hint, checker.certify_bounds, self.certified, self.cuts, self.proven, self.cut,
                             self.scratch)
            if status == FULL:
                self._grow_capacity()
                continue
            self.solved = status == SOLVED
            break
        return self.solved

    def _grow_capacity(self) -> None:
        n = self.nodes.shape[1]
        nodes = np.empty((2, 2 * n, self.nodes.shape[2]))
        nodes[:, :n] = self.nodes
        parent = np.full((2, 2 * n), -1, dtype=np.int64)
        parent[:, :n] = self.parent
        self.nodes, self.parent = nodes, parent
        for name in ("proven", "cut"):
            grown = np.zeros((2, 2 * n), dtype=np.bool_)
            grown[:, :n] = getattr(self, name)
            setattr(self, name, grown)
        self.columns = np.ascontiguousarray(nodes.transpose(0, 2, 1))
        self.scratch = self.scratch[:2] + (np.empty(2 * n),) + self.scratch[3:]  # connect's dist grows too

    def path(self) -> np.ndarray:
        """(K, dof) waypoints from start to goal through the nodes where the trees met."""
        if not self.solved:
            raise RuntimeError("the search has not found a path")
        return _path(self.nodes, self.parent, self.link)
