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
"""
from __future__ import annotations

import numpy as np

from .broadphase import SELF, SHAPE_MARGIN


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


def pair_weights(robot, pairs) -> np.ndarray:
    """(P, dof) weights W: pair p's distance changes by at most W[p] @ |q1 - q0| along a motion.

    A body against a static object (obstacle, base): every joint that carries the body. Two
    bodies a < b: only the joints after a's own joint move b relative to a.
    """
    radii = joint_radii(robot)
    w = np.zeros((len(pairs), robot.dof))
    for p, (kind, first, second) in enumerate(pairs):
        if kind == SELF:
            start = body_joint(robot, first) + 1
            w[p, start:] = radii[start:, second]
        else:
            w[p] = radii[:, first]
    return w
