"""The exact per-body collision depth of an arm in a scene, computed with pybullet.

Convention (the paper's): every object is inflated by 0.005 m and 0.01 m is subtracted from
the penetration depth, which equals depth = max(-0.01, -signed_distance). A body free by 1 cm
or more reads -0.01, a near miss reads in (-0.01, 0), a penetrating body reads > 0.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from armfilter.errors import ArmfilterError
from armfilter.exact.broadphase import BASE, CLOUD, OBSTACLE, SELF, SPHERE, Broadphase
from armfilter.exact.bullet import PybulletWorld, pb
from armfilter.exact.certifier import (
    END,
    FORWARD,
    FULL,
    INVALID,
    LEVELS,
    MEASURE,
    NO_RESUME,
    VALID,
    Workspace,
    certify_walk,
    coarse_to_fine,
    deciding_levels,
    ends_within,
    first_touching,
    motion_terms,
    start_walk,
    touching,
)
from armfilter.exact.cloud import QUERY_FLOOR, BallProbe, cloud_shapes
from armfilter.exact.depth import FREE_DEPTH
from armfilter.exact.hulls import HullBounds
from armfilter.exact.motion_bound import (
    body_joint,
    joint_radii,
    pair_moving_body,
    pair_starts,
    pair_stretch,
    pair_travel,
    pair_weights,
)
from armfilter.exact.paths import interpolated_states
from armfilter.exact.self_tables import MAX_JOINTS, SelfTables
from armfilter.robots.model import InvalidStateError, Robot
from armfilter.scenes.scene import Scene

CERTIFY_RESOLUTION = 1e-4
"""Radians: a checked state that certifies less than this (largest joint change) around itself
ends the check as colliding (the motion grazes something within a fraction of a millimetre);
rejecting it is the safe answer."""


EXACT_WITHIN = 0.0005
"""Metres: a pair whose hull bound (armfilter.exact.hulls) is below this is measured by pybullet, so
contact and penetration are always pybullet's answer."""


CERTIFIED_CACHE = 200_000
"""Certified motions remembered per scene (a planner's final path is made of motions its
search certified; the gate then finds them here)."""


def _motion_key(ka: bytes, kb: bytes) -> bytes:
    """The cache key of a motion from its ends' float64 bytes, the same in either direction."""
    return ka + kb if ka <= kb else kb + ka


def _motion_keys(path: np.ndarray) -> list[bytes]:
    """The cache keys of the motions path[i] -> path[i + 1] of a (K, dof) float64 path."""
    rows = [q.tobytes() for q in path]
    return [_motion_key(ka, kb) for ka, kb in zip(rows[:-1], rows[1:])]


@dataclass(frozen=True)
class MotionCertificate:
    valid: bool
    """True: no state of the whole motion penetrates anything (continuous, not sampled)."""
    collision_at: float | None
    """Where on the motion (0 start, 1 end) a penetrating or uncertifiable state was found."""
    states_checked: int


_CACHED = MotionCertificate(True, None, 0)
"""The answer for a motion found in the cache of certified motions."""


def _self_tables(robot: Robot, lower, upper, body_links, name_of, has_geometry, radii, joint_of) -> SelfTables:
    """The robot's self tables (armfilter.exact.self_tables): the self pairs moved relative to
    each other by at most MAX_JOINTS joints, with the link pairs the robot checks (a scene's
    allowed pairs only remove some: the table's bound holds for what is left)."""
    hulls = HullBounds(robot)
    hulls.set_obstacles([])
    candidates, weights = {}, {}
    for a in range(len(robot.bodies)):
        for b in range(a + 1, len(robot.bodies)):
            joints = tuple(range(int(joint_of[a]) + 1, int(joint_of[b]) + 1))
            shapes = tuple((hulls.link(name_of[la]), hulls.link(name_of[lb])) for la in body_links[a]
                           for lb in body_links[b] if la in has_geometry and lb in has_geometry
                           and frozenset((name_of[la], name_of[lb])) not in robot.allowed_pairs)
            if shapes and len(joints) <= MAX_JOINTS:
                candidates[(a, b)] = (joints, shapes)
                weights[(a, b)] = pair_weights(robot, [(SELF, a, b)], radii)[0]
    return SelfTables.cached(robot, lower, upper, candidates, hulls, weights)


def check_robot_and_scene(robot, scene) -> None:
    """A clear error, before any work, where the checker (or plan, make_setup) gets something else
    than a Robot and a Scene, with the call that makes one."""
    import os

    from armfilter.scenes.cloud import PointCloud

    if not isinstance(robot, Robot):
        hint = (f": Robot.load({robot!r}) for a built-in robot, armfilter.from_urdf(path) for a URDF"
                if isinstance(robot, (str, os.PathLike)) else "")
        raise ArmfilterError(f"robot must be an armfilter.Robot, got {type(robot).__name__} {robot!r}{hint}")
    if not isinstance(scene, Scene):
        hint = (": read a scene file with armfilter.read_scene(path)" if isinstance(scene, (str, os.PathLike))
                else ": Scene(()) is an empty one" if scene is None
                else ": got a PointCloud, which goes in a scene: Scene((), clouds=(cloud,))"
                if isinstance(scene, PointCloud) else "")
        raise ArmfilterError(f"scene must be an armfilter.Scene, got {type(scene).__name__} {scene!r}{hint}")


class ExactChecker:
    """Exact per-body depths and validity of joint states of `robot` in `scene`.

    Each checker owns its pybullet DIRECT client; several can live in one process. Self-collision
    counts, except for the robot's and the scene's allowed pairs. `depths` is stateless: box
    bounds (armfilter.exact.broadphase) select candidate pairs, and pybullet's closest-point query
    measures each of them afresh (pybullet's cached contact manifolds can report stale depths and miss
    near misses against small shapes, so they are not used there).
    """

    def __init__(self, robot: Robot, scene: Scene):
        check_robot_and_scene(robot, scene)
        self.robot = robot
        self.world = w = PybulletWorld(robot, scene)
        cid, rid = w.client, w.robot_id
        self._body_links = [[w.link_index[n] for n in body.links] for body in robot.bodies]
        self._link_name = {idx: name for name, idx in w.link_index.items()}
        self._has_geometry = {idx for idx in self._link_name
                              if pb.getCollisionShapeData(rid, idx, physicsClientId=cid)}
        self.checks = 0
        """Number of states checked so far."""
        self.pair_queries = 0
        """Number of exact (pybullet) pair distance queries so far."""
        self._lower, self._upper = robot.accepted_range(True)
        self._radii = joint_radii(robot)
        self._joint_of = np.array([body_joint(robot, b) for b in range(len(robot.bodies))], dtype=np.int64)
        self._axes = robot.kinematic_arrays()[2]
        self.hulls = HullBounds(robot)
        self._self_tables = _self_tables(robot, self._lower, self._upper, self._body_links, self._link_name,
                                         self._has_geometry, self._radii, self._joint_of)
        self.scene = scene

    @property
    def scene(self) -> Scene:
        return self.world.scene

    @scene.setter
    def scene(self, scene: Scene) -> None:
        """Check in another scene (cheaper than a new checker: the robot stays loaded)."""
        if scene is not self.world.scene:
            self.world.set_scene(scene)
        self._certified: set[bytes] = set()
        allowed = self.robot.allowed_pairs | scene.allowed_pairs
        name_of, has_geometry, body_links = self._link_name, self._has_geometry, self._body_links

        def checked(la, lb):
            return (la in has_geometry and lb in has_geometry
                    and frozenset((name_of[la], name_of[lb])) not in allowed)

        n_bodies = len(self.robot.bodies)
        pairs = {(a, b): [(la, lb) for la in body_links[a] for lb in body_links[b] if checked(la, lb)]
                 for a in range(n_bodies) for b in range(a + 1, n_bodies)}
        self._self_pairs = {k: v for k, v in pairs.items() if v}
        self._self_keys = list(self._self_pairs)
        base_idx = [self.world.link_index[n] for n in self.robot.base_links]
        self._base_pairs = [[(la, lb) for la in body_links[b] for lb in base_idx if checked(la, lb)]
                            for b in range(n_bodies)]
        obs = scene.obstacles
        base_bodies = [b for b in range(n_bodies) if self._base_pairs[b]]
        if getattr(self, "_balls", None) is not None:
            self._balls.close()
        self.cloud = cloud = cloud_shapes(scene.clouds)
        self._balls = None if cloud is None else BallProbe(self.world, self.robot, cloud.world_points,
                                                           cloud.point_radius)
        cloud_bodies = [b for b in range(n_bodies) if any(la in has_geometry for la in body_links[b])]
        self.broadphase = Broadphase(self.robot, obs, self._self_keys, base_bodies, cloud, cloud_bodies)
        obstacle_shapes = self.hulls.set_obstacles(obs, cloud)
        queries, shapes = [], []
        for kind, first, second in self.broadphase.pairs:
            if kind == CLOUD:  # every hull of the body against every patch (far ones answered without GJK)
                links = [la for la in body_links[first] if la in has_geometry]
                queries.append([])
                hulls = np.array([self.hulls.link(name_of[la]) for la in links], dtype=np.int64)
                patches = self.hulls.patches
                shapes.append(np.column_stack([np.repeat(hulls, len(patches)), np.tile(patches, len(hulls))]))
            elif kind in (OBSTACLE, SPHERE):
                links = [la for la in body_links[first] if la in has_geometry]
                queries.append([(la, second, -1) for la in links])
                shapes.append([(self.hulls.link(name_of[la]), obstacle_shapes[second]) for la in links])
            else:
                link_pairs = self._base_pairs[first] if kind == BASE else self._self_pairs[(first, second)]
                queries.append([(la, -1, lb) for la, lb in link_pairs])
                shapes.append([(self.hulls.link(name_of[la]), self.hulls.link(name_of[lb])) for la, lb in link_pairs])
        self._queries = queries
        self.hulls.set_pairs(shapes)
        pairs = self.broadphase.pairs
        self._motion_bound = (self._axes, self._radii, self._joint_of, pair_starts(self.robot, pairs),
                              pair_moving_body(pairs), pair_weights(self.robot, pairs, self._radii))
        self._work = work = Workspace(len(queries), n_bodies, self.robot.dof)
        # the compiled calls' arguments, built once per scene (not per state or callback)
        self._tables = tables = self._self_tables.for_pairs(pairs)
        self._bounds = (self.broadphase.geometry, self.hulls.geometry, self.hulls.poses, tables, work.arrays)
        self._reach_args = (self.broadphase.geometry, self._motion_bound, self.hulls.geometry, self.hulls.poses, tables)
        # no pybullet in a compiled search: a pair is taken at its hull bound down to contact (0)
        self._certify_args = (CERTIFY_RESOLUTION, 0.0, *self._reach_args, work.terms, work.arrays,
                              np.empty((4096, 3)), np.zeros(4, dtype=np.int64), np.zeros(2))

    @property
    def state_bounds(self) -> tuple:
        """The compiled state check's arguments for the current scene (the boxes, the hulls, their
        poses, the self tables and the workspace of armfilter.exact.certifier.touching), for searches compiled
        whole (armfilter.planning); rebuilt when the scene changes."""
        return self._bounds

    @property
    def certify_bounds(self) -> tuple:
        """The compiled certification's arguments for the current scene (the gate's walk,
        armfilter.exact.certifier.certify_walk, at CERTIFY_RESOLUTION, on the bounds alone: a
        pair counts at its hull bound, a lower bound on pybullet's distance, down to contact, and
        one whose bound is below 0 is handed back, which such a search takes as blocked), for
        searches that certify their motions compiled (armfilter.planning); rebuilt when the
        scene changes."""
        return self._certify_args

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        if getattr(self, "_balls", None) is not None:
            self._balls.close()  # the probes leave the pooled pybullet client with the checker
            self._balls = None
        self.world.close()

    def depths(self, q, check_limits: bool = True) -> np.ndarray:
        """(N, n_bodies) float32 depths for joint states q of shape (N, dof) or (dof,).

        States outside the joint limits are an error unless check_limits=False.
        """
        qs = self.robot.validate(q, check_limits)
        out = np.full((len(qs), len(self.robot.bodies)), FREE_DEPTH, dtype=np.float64)
        for start in range(0, len(qs), 4096):
            self._depths_chunk(qs[start:start + 4096], out[start:start + 4096])
        self.checks += len(qs)
        return out.astype(np.float32)

    def _depths_chunk(self, qs: np.ndarray, out: np.ndarray) -> None:
        """Depths of the pairs whose box bound does not rule out a distance below the 0.01 m
        the convention reports; a pair's depth is its closest distance's negative, given to
        the body (to both bodies of a self pair)."""
        gaps = self.broadphase.gaps_batch(qs)
        near = gaps < -FREE_DEPTH
        pairs = self.broadphase.pairs
        for k in np.flatnonzero(near.any(axis=1)):
            candidates = np.flatnonzero(near[k])
            hull = self.hulls.bounds(qs[k], candidates, np.full(len(candidates), -FREE_DEPTH))
            candidates = candidates[hull < -FREE_DEPTH]
            if len(candidates) == 0:
                continue
            self.world.set_state(qs[k].tolist())
            depth = out[k]
            for p in candidates:
                kind, first, second = pairs[p]
                d = -self._distance(p, -FREE_DEPTH, qs[k])
                depth[first] = max(depth[first], d)
                if kind == SELF:
                    depth[second] = max(depth[second], d)

    # ------------------------------------------------------------------ fast yes/no
    def _distance(self, pair: int, cap: float, q: np.ndarray | None = None) -> float:
        """The exact distance of a broadphase pair at state q (the world's current state), or `cap`
        when it is at least that (pybullet's closest points within cap, asked within at least
        QUERY_FLOOR). A body against a cloud is measured ball by ball (armfilter.exact.cloud.BallProbe:
        a probe ball at each ball near it)."""
        if self.broadphase.kinds[pair] == CLOUD:  # q: required for a cloud's pair (its balls are probed)
            self.pair_queries += 1
            return self._balls.distance(q, int(self.broadphase.first[pair]), cap)
        world, d = self.world, cap
        cid, rid = world.client, world.robot_id
        asked = max(cap, QUERY_FLOOR)
        for la, obstacle, lb in self._queries[pair]:  # obstacle -1: the robot itself
            other = rid if obstacle < 0 else world.obstacle_id(obstacle)
            for c in pb.getClosestPoints(rid, other, asked, linkIndexA=la, linkIndexB=lb, physicsClientId=cid):
                if c[8] < d:
                    d = c[8]
        self.pair_queries += 1
        return d

    def _penetrates(self, q: np.ndarray, n: int) -> bool:
        """Whether one of the n touching pairs left in the workspace penetrates at state q
        (pybullet, most overlapping first); n = -1: intersecting hulls were found already."""
        if n < 0:
            return True
        self.world.set_state(q.tolist())
        return any(self._distance(p, 0.0, q) < 0.0 for p in self._work.close[:n])

    def _colliding(self, qs: np.ndarray, order: np.ndarray, first_only: bool) -> list[int]:
        """The states of qs (N, dof) float64 that collide, in `order` (only the first with
        first_only; the states checked are counted): only pairs whose boxes and then hulls may
        touch are measured (armfilter.exact.certifier.first_touching)."""
        found, pos = [], 0
        while True:
            pos, n = first_touching(qs, order, pos, *self._bounds)
            if pos == len(order):
                self.checks += len(order)
                return found
            k = int(order[pos])
            if self._penetrates(qs[k], n):
                found.append(k)
                if first_only:
                    self.checks += pos + 1
                    return found
            pos += 1

    def _collides(self, q: np.ndarray) -> bool:
        """Exact answer for one state (dof,) float64."""
        n = touching(q, *self._bounds)
        return n != 0 and self._penetrates(q, n)

    def first_collision(self, q, check_limits: bool = True) -> int:
        """Index of a colliding state of the batch q (N, dof), or -1 when none collides.

        No depths are computed: box and hull bounds clear most states without pybullet; the
        states are taken last first, then coarse to fine (as OMPL checks a motion), and the
        first penetration ends the call.
        """
        qs = np.ascontiguousarray(self.robot.validate(q, check_limits), dtype=np.float64)
        found = self._colliding(qs, coarse_to_fine(len(qs)), first_only=True)
        return found[0] if found else -1

    def motion_collides(self, a, b, n: int, check_limits: bool = True) -> bool:
        """Whether one of the n states a + i / n (b - a), i = 1..n, collides: the states OMPL's
        DiscreteMotionValidator checks for a motion it splits into n segments, in its order (the
        end, then coarse to fine). a and b are validated (InvalidStateError)."""
        a, b = self._ends(a, b, check_limits)
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
            raise ArmfilterError(f"motion_collides: n (the number of segments) must be a positive integer, got {n!r}")
        return bool(self._colliding(interpolated_states(a, b, int(n)), coarse_to_fine(int(n)), first_only=True))

    def deciding_level(self, q, check_limits: bool = True) -> np.ndarray:
        """(N,) the cheapest level of the exact check that decides each state, a name in LEVELS:
        "spheres" or "boxes" (every pair's bounding spheres, or boxes, apart: free), "tables"
        (every pair apart by its box or its self table, armfilter.exact.self_tables), "hulls" (the
        convex-hull bounds decide: free, or two hulls intersect) or "pybullet" (pairs closer than
        the bounds can tell are measured). A diagnostic of where the check's time goes; the
        answers are is_valid's."""
        qs = np.ascontiguousarray(self.robot.validate(q, check_limits), dtype=np.float64)
        levels = np.empty(len(qs), dtype=np.int64)
        deciding_levels(qs, *self._bounds, levels)
        return np.array(LEVELS, dtype=object)[levels]

    def is_valid(self, q, check_limits: bool = True) -> np.ndarray:
        """(N,) bool: True where no body penetrates anything (the same answer as depths <= 0)."""
        qs = np.ascontiguousarray(self.robot.validate(q, check_limits), dtype=np.float64)
        valid = np.ones(len(qs), dtype=bool)
        valid[self._colliding(qs, np.arange(len(qs)), first_only=False)] = False
        return valid

    def state_is_valid(self, values) -> bool:
        """One state, as a sequence of dof numbers, for planner callbacks.

        False for a non-finite value or a value outside the joint limits; a wrong number of
        values raises InvalidStateError. Independent of pybullet's process-wide contact
        thresholds (it uses closest-point queries only).
        """
        try:
            q = np.array(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise InvalidStateError(f"joint values must be a sequence of {self.robot.dof} numbers, got {values!r}") from None
        if q.shape != (self.robot.dof,):
            raise InvalidStateError(f"a state of {self.robot.name} has {self.robot.dof} joint values, got {values!r}")
        self.checks += 1
        if not ((q >= self._lower).all() and (q <= self._upper).all()):  # NaN fails both
            return False
        return not self._collides(q)

    def _ends(self, a, b, check_limits: bool) -> tuple[np.ndarray, np.ndarray]:
        """A motion's ends as (dof,) float64 arrays, validated as `Robot.validate` does (one
        fast test; Robot.validate's InvalidStateError, naming the end, when it fails)."""
        try:
            qa, qb = np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64)
        except (TypeError, ValueError):
            qa = qb = None
        if (qa is not None and qa.ndim == 1 and qb.ndim == 1
                and ends_within(qa, qb, *self.robot.accepted_range(check_limits))):
            return qa, qb
        for end, q in (("start", a), ("end", b)):
            try:
                if np.ndim(q) != 1:
                    raise InvalidStateError(f"must be a sequence of {self.robot.dof} joint values, got {q!r}")
                self.robot.validate(q, check_limits)
            except InvalidStateError as e:
                raise InvalidStateError(f"motion {end}: {e}") from None
        raise AssertionError("unreachable: one end failed the fast test")  # pragma: no cover

    # ------------------------------------------------------------------ certified motions
    def _start_motion(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
        """Motion a -> b's terms (ends validated by `_ends`) into the workspace
        (armfilter.exact.certifier.motion_terms): a and the span."""
        return a, motion_terms(a, b, self._motion_bound, self._tables, *self._work.terms)

    def _measured(self, q: np.ndarray, reach: float, close: np.ndarray) -> float:
        """`reach` (what the bounds certify around state q of the started motion) shortened by
        the pybullet distances of the close pairs whose box bound does not certify it already;
        -1 at a penetration. A pair at distance d is certified for every tau with
        pair_travel(tau) <= d (armfilter.exact.motion_bound)."""
        work = self._work
        bound, speed = work.bound, work.speed
        rate, rise, corner_rate, corner_rise = work.rate, work.rise, work.corner_rate, work.corner_rise
        close = close[bound[close] < reach]
        if len(close) == 0:
            return reach
        self.world.set_state(q.tolist())
        for p in close[np.argsort(bound[close])]:
            if bound[p] >= reach:  # this and every later pair certify `reach` already
                break
            cap = float(pair_travel(reach, speed[p], rate[p], rise[p], corner_rate[p], corner_rise[p]))
            d = self._distance(p, cap, q)
            if d < 0.0:
                return -1.0
            if d < cap:
                reach = max(pair_stretch(d, speed[p], rate[p], rise[p], corner_rate[p], corner_rise[p]), bound[p])
        return reach

    def certify_motion(self, a, b, check_limits: bool = True) -> MotionCertificate:
        """Whether no state on the straight joint-space motion a -> b penetrates anything
        (continuously, not at sampled states): see armfilter.exact.motion_bound.

        The end is checked first, then the start, then the midpoints of what is not yet
        certified, breadth first (armfilter.exact.certifier). At each checked state t the pairs'
        distances d_p (box and hull bounds, measured by pybullet only where they come within
        EXACT_WITHIN) certify every t' within the stretch motion_bound.pair_stretch gives for the
        closest of them (the larger of min_p d_p / (W_p . |b - a|) and the configuration and
        corner-speed bounds' stretches). A penetration found at a checked state makes the
        motion invalid; so does a checked state that certifies less than
        CERTIFY_RESOLUTION radians around itself (a graze closer than the bound resolves).
        Motions certified before in the same scene (either direction) are answered from a cache.
        Both ends are validated first (InvalidStateError; outside the joint limits too, unless
        check_limits=False).
        """
        a, b = self._ends(a, b, check_limits)
        return self._certify_motion(a, b, _motion_key(a.tobytes(), b.tobytes()))

    def certify_path(self, path, check_limits: bool = True) -> np.ndarray:
        """certify_motion's answer (valid or not) for each motion path[i] -> path[i + 1] of a
        waypoint path (K, dof), its waypoints validated once (Robot.validate's InvalidStateError):
        a planner's path, its motions certified already, is answered from the cache in ~1 us a
        motion, not ~5."""
        path = np.ascontiguousarray(self.robot.validate(path, check_limits))
        return np.array([self._certify_motion(a, b, key).valid
                         for a, b, key in zip(path[:-1], path[1:], _motion_keys(path))], dtype=bool)

    def _certify_motion(self, a: np.ndarray, b: np.ndarray, key: bytes) -> MotionCertificate:
        """certify_motion for validated ends, `key` the motion's in the cache."""
        if key in self._certified:
            return _CACHED
        before = self.checks
        certificate = self._certify(*self._start_motion(a, b))
        if certificate.valid:
            self._remember(key)
        return MotionCertificate(certificate.valid, certificate.collision_at, self.checks - before)

    def _remember(self, key: bytes) -> None:
        if len(self._certified) >= CERTIFIED_CACHE:
            self._certified.clear()
        self._certified.add(key)

    def _certify(self, a: np.ndarray, span: float, first: int = END) -> MotionCertificate:
        """armfilter.exact.certifier.certify_walk on the started motion (its first stretch checked
        as `first` says), with the close pairs it hands back measured here."""
        work = self._work
        start_walk(work.queue, work.cursor, first)
        resume = NO_RESUME
        while True:
            status = certify_walk(a, span, CERTIFY_RESOLUTION, EXACT_WITHIN, resume, *self._reach_args, work.terms,
                                  work.arrays, work.queue, work.cursor, work.info)
            resume = NO_RESUME
            if status == MEASURE:
                resume = self._measured(a + work.info[0] * work.delta, float(work.info[1]), work.close[:work.cursor[3]])
            elif status == FULL:
                work.grow_queue()
            else:
                break
        states = int(work.cursor[2])
        self.checks += states
        if status == INVALID:
            return MotionCertificate(False, float(work.info[0]), states)
        return MotionCertificate(status == VALID, None, states)

    def note_certified(self, path: np.ndarray, proven: np.ndarray) -> None:
        """Remember the motions path[i] -> path[i + 1] with proven[i] (path: (K, dof) float64) as
        certified in this scene, for a caller that certified them itself on this checker's
        bounds (armfilter.planning.rrt_connect.motions_proven), so that certify_motion and
        certify_path answer them from the cache."""
        for key, ok in zip(_motion_keys(path), proven):
            if ok:
                self._remember(key)

    def forget(self) -> None:
        """Drop what earlier checks left behind: the remembered certified motions and the hull
        searches' warm starts (a benchmark does this between runs, so no run is answered from
        another's certificates or starts from another's search state)."""
        self._certified.clear()
        self.hulls.forget_warm_starts()

    def certified_fraction(self, a, b, check_limits: bool = True) -> float:
        """The largest f such that the motion from a to a + f (b - a) is certified free (1.0:
        all of it; 0.0 when the start itself collides), by stepping from the start (the walk's
        FORWARD phase: each state certifies what is ahead of it, until a state certifies less than
        CERTIFY_RESOLUTION). Both ends are validated first (InvalidStateError)."""
        certificate = self._certify(*self._start_motion(*self._ends(a, b, check_limits)), FORWARD)
        return 1.0 if certificate.valid else certificate.collision_at
