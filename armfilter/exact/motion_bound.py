"""How far any point of a body can move along a straight joint-space motion (Schwarzer, Saha
and Latombe, "Adaptive dynamic collision checking for single and multiple articulated robots
in complex environments", IEEE T-RO 2005).

A point p of body b moves with speed |dp/dt| <= sum_j |dq_j/dt| * dist(p, axis_j) over the
joints j that carry b. If radii[j, b] bounds dist(p, axis_j) for every p of b in every
configuration, then along q(t) = q0 + t (q1 - q0), t in [0, 1], no point of b travels farther
than sum_j |q1_j - q0_j| * radii[j, b] from where it was at any other t. So a pair whose
distance is d at q(t) cannot touch within |dt| < d / (that length).

radii come from the robot's geometry: the joint offsets (configuration independent) and each
body's bounding box (whose farthest corner bounds every point of the body), grown by
`SHAPE_MARGIN` for pybullet's collision margins:
  radii[k, b] = max over box corners v of |v - (v . a_k) a_k|            (k: b's own joint)
  radii[j, b] = |offset_{j+1} - (offset_{j+1} . a_j) a_j|
                + sum_{i=j+2..k} |offset_i| + max over corners |v|       (j < k)
with v in the frame of b's joint k, a_j joint j's axis in its own frame.

At a checked state the bound is tightened with the configuration there (`local_rates`): the
distance of a body's points from axis j is at most its box's farthest distance d_j from the
axis now, plus what the joints between j and the body can add while the motion goes on,
c_j = sum_{j<i<=k} radii[i, b] |dq_i| per unit of t. Over a stretch of length tau on either side
no point moves farther than A tau + B tau^2 / 2, with A = sum_j |dq_j| min(d_j, radii[j, b]) and
B = sum_j |dq_j| c_j, nor farther than the configuration-independent bound.

A tighter first term (`local_rates`' corner_rates, `corner_growth`): a point x moves with velocity
v = sum_j dq_j u_j, u_j = w_j x (x - p_j) (w_j the unit axis, p_j a point on it), which is affine
in x, so over a box its largest length is at a corner: A' = max over corners |v| at the state,
with no triangle inequality over the joints (about half of A on MotionBenchMaker paths). Its
change along the motion: relative to the frame before joint s, du_j/dt = W x u_j + w_j x r_j
(Jacobi's identity), with W = sum_{s<=i<j} dq_i w_i the turning of joint j's axis and
r_j = sum_{i>=j} dq_i w_i x (x - p_i) the point's motion from joint j on, so
|dv/dt| <= B' = sum_{j>=s} |dq_j| (radii[j, b] sum_{s<=i<j} |dq_i| + sum_{j<=i<=k} |dq_i| radii[i, b]),
and no point moves farther than A' tau + B' tau^2 / 2. A pair is certified for the larger of the
stretches the two bounds give (each alone holds).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from armfilter.exact.broadphase import SELF, SHAPE_MARGIN


def body_joint(robot, b: int) -> int:
    """The last arm joint that moves body b (the tool rides on the last one)."""
    return min(b, robot.dof - 1)


def joint_radii(robot) -> np.ndarray:
    """(dof, n_bodies) bounds on the distance of any point of each body from each joint axis
    (0 where the joint does not move the body)."""
    offsets, _, axes, tool = robot.kinematic_arrays()
    radii = np.zeros((robot.dof, len(robot.bodies)))
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    for b, body in enumerate(robot.bodies):
        corners = body.reference_offset + signs * np.asarray(body.extent) / 2
        k = body_joint(robot, b)
        if b >= robot.dof:  # the tool: its corners in the last arm frame
            corners = corners @ tool[:3, :3].T + tool[:3, 3]
        reach = np.linalg.norm(corners, axis=1).max()
        a = axes[k]
        radii[k, b] = np.linalg.norm(corners - np.outer(corners @ a, a), axis=1).max() + SHAPE_MARGIN
        for j in range(k):
            o = offsets[j + 1]
            radii[j, b] = (np.linalg.norm(o - (o @ axes[j]) * axes[j]) + np.linalg.norm(offsets[j + 2:k + 1], axis=1).sum()
                           + reach + SHAPE_MARGIN)
    return radii


def pair_weights(robot, pairs, radii: np.ndarray | None = None) -> np.ndarray:
    """(P, dof) weights W: pair p's distance changes by at most W[p] @ |q1 - q0| along a motion
    (radii: joint_radii(robot), when the caller has it already: it costs ~2 ms).

    A body against a static object (obstacle, base): every joint that carries the body. Two
    bodies a < b: only the joints after a's own joint move b relative to a.
    """
    radii = joint_radii(robot) if radii is None else radii
    w = np.zeros((len(pairs), robot.dof))
    for p, (kind, first, second) in enumerate(pairs):
        if kind == SELF:
            start = body_joint(robot, first) + 1
            w[p, start:] = radii[start:, second]
        else:
            w[p] = radii[:, first]
    return w


def pair_starts(robot, pairs) -> np.ndarray:
    """(P,) the first joint that moves pair p's bodies relative to each other (0 for a body
    against a static object; the joint after a's own for two bodies a < b)."""
    return np.array([body_joint(robot, first) + 1 if kind == SELF else 0 for kind, first, _ in pairs], dtype=np.int64)


def pair_moving_body(pairs) -> np.ndarray:
    """(P,) the body whose motion pair p's bound measures (the later body of a self pair)."""
    return np.array([second if kind == SELF else first for kind, first, second in pairs], dtype=np.int64)


@numba.njit(cache=True)
def growth_terms(radii: np.ndarray, joint_of: np.ndarray, abs_delta: np.ndarray) -> np.ndarray:
    """(dof + 1, n_bodies) suffix sums over joints j >= s of |dq_j| c_j (B above), per motion."""
    dof, n_bodies = radii.shape
    out = np.zeros((dof + 1, n_bodies))
    for b in range(n_bodies):
        k = joint_of[b]
        for j in range(k, -1, -1):
            c = 0.0
            for i in range(j + 1, k + 1):
                c += radii[i, b] * abs_delta[i]
            out[j, b] = out[j + 1, b] + abs_delta[j] * c
    return out


@numba.njit(cache=True)
def local_rates(pos, rot, centre, half, axes, radii, joint_of, delta, bodies, rates, corner_rates):
    """Both bounds' first terms at the state whose frames are pos, rot, for the motion with joint
    changes delta, from the corners of each body's box (centre, rot[b], half, grown by
    SHAPE_MARGIN), in one pass over corners and joints, for the bodies b with bodies[b] true
    (the others' columns are left as they were):
    rates[s, b] = sum over joints s <= j <= joint_of[b] of |dq_j| min(d_j, radii[j, b]) (A above),
    d_j the largest distance of a corner from joint j's axis (the distance from a line is convex,
    so no point of the box is farther than its farthest corner); corner_rates[s, b] = A' above,
    the largest speed of a corner relative to the frame before joint s (the velocity is affine in
    the point, so its length is largest at a corner)."""
    dof = axes.shape[0]
    corners, velocity = np.empty((8, 3)), np.empty((8, 3))
    for b in range(centre.shape[0]):
        if not bodies[b]:
            continue
        k = 0
        ex, ey, ez = half[b, 0] + SHAPE_MARGIN, half[b, 1] + SHAPE_MARGIN, half[b, 2] + SHAPE_MARGIN
        for sx in (-1.0, 1.0):
            for sy in (-1.0, 1.0):
                for sz in (-1.0, 1.0):
                    hx, hy, hz = sx * ex, sy * ey, sz * ez
                    for a in range(3):
                        corners[k, a] = centre[b, a] + rot[b, a, 0] * hx + rot[b, a, 1] * hy + rot[b, a, 2] * hz
                        velocity[k, a] = 0.0
                    k += 1
        acc = 0.0
        rates[dof, b] = corner_rates[dof, b] = 0.0
        for j in range(dof - 1, -1, -1):
            fastest = 0.0
            if j <= joint_of[b]:
                u0 = rot[j, 0, 0] * axes[j, 0] + rot[j, 0, 1] * axes[j, 1] + rot[j, 0, 2] * axes[j, 2]
                u1 = rot[j, 1, 0] * axes[j, 0] + rot[j, 1, 1] * axes[j, 1] + rot[j, 1, 2] * axes[j, 2]
                u2 = rot[j, 2, 0] * axes[j, 0] + rot[j, 2, 1] * axes[j, 1] + rot[j, 2, 2] * axes[j, 2]
                far = 0.0
                for c in range(8):
                    v0, v1, v2 = corners[c, 0] - pos[j, 0], corners[c, 1] - pos[j, 1], corners[c, 2] - pos[j, 2]
                    along = v0 * u0 + v1 * u1 + v2 * u2
                    far = max(far, v0 * v0 + v1 * v1 + v2 * v2 - along * along)
                    velocity[c, 0] += delta[j] * (u1 * v2 - u2 * v1)
                    velocity[c, 1] += delta[j] * (u2 * v0 - u0 * v2)
                    velocity[c, 2] += delta[j] * (u0 * v1 - u1 * v0)
                    fastest = max(fastest, velocity[c, 0] ** 2 + velocity[c, 1] ** 2 + velocity[c, 2] ** 2)
                acc += abs(delta[j]) * min(math.sqrt(far), radii[j, b])
            rates[j, b] = acc
            corner_rates[j, b] = math.sqrt(fastest)


@numba.njit(cache=True)
def corner_growth(radii: np.ndarray, joint_of: np.ndarray, abs_delta: np.ndarray) -> np.ndarray:
    """(dof + 1, n_bodies) B' above for each first joint s, per motion."""
    dof, n_bodies = radii.shape
    out = np.zeros((dof + 1, n_bodies))
    for b in range(n_bodies):
        k = joint_of[b]
        for s in range(k + 1):
            total, turning = 0.0, 0.0
            for j in range(s, k + 1):
                onward = 0.0
                for i in range(j, k + 1):
                    onward += abs_delta[i] * radii[i, b]
                total += abs_delta[j] * (radii[j, b] * turning + onward)
                turning += abs_delta[j]
            out[s, b] = total
    return out


@numba.njit(cache=True)
def _quadratic_stretch(d, rate, rise):
    """The largest tau with rate tau + rise tau^2 / 2 <= d, for d >= 0."""
    quadratic = rate + math.sqrt(rate * rate + 2.0 * rise * d)
    return 2.0 * d / quadratic if quadratic > 0.0 else math.inf


@numba.njit(cache=True)
def pair_stretch(d, speed, rate, rise, corner_rate, corner_rise):
    """How far on either side of a state a pair at distance d >= 0 is certified: the largest tau
    at which one of the bounds (speed tau, A tau + B tau^2 / 2, A' tau + B' tau^2 / 2) still
    keeps the bodies' travel within d."""
    return max(d / speed, _quadratic_stretch(d, rate, rise), _quadratic_stretch(d, corner_rate, corner_rise))


@numba.njit(cache=True)
def pair_travel(tau, speed, rate, rise, corner_rate, corner_rise):
    """The smallest of the bounds on how far a pair's bodies move within tau: a pair at least
    this far apart is certified for tau (pair_stretch's inverse)."""
    return min(speed * tau, rate * tau + 0.5 * rise * tau * tau, corner_rate * tau + 0.5 * corner_rise * tau * tau)
