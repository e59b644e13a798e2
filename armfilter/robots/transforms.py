"""Batched rigid-body helpers in torch (float64): axis-angle rotations and quaternions.

Quaternions are (x, y, z, w) with the canonical sign w >= 0.
"""
from __future__ import annotations

import numpy as np
import torch


def matrix_to_quaternion(rot: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions (x, y, z, w), w >= 0.

    Shepperd's method: the largest of |w|, |x|, |y|, |z| comes from a square root, the
    others from off-diagonal sums, which keeps full precision near 180-degree rotations.
    """
    m = rot
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace_terms = torch.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], dim=-1
    )
    d21, d02, d10 = m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]
    s21, s02, s10 = m[..., 2, 1] + m[..., 1, 2], m[..., 0, 2] + m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1]
    # Row k: 4 * q_k * (x, y, z, w), each exact for the case where component k is largest.
    candidates = torch.stack(
        [
            torch.stack([trace_terms[..., 0], s10, s02, d21], dim=-1),
            torch.stack([s10, trace_terms[..., 1], s21, d02], dim=-1),
            torch.stack([s02, s21, trace_terms[..., 2], d10], dim=-1),
            torch.stack([d21, d02, d10, trace_terms[..., 3]], dim=-1),
        ],
        dim=-2,
    )
    best = trace_terms.argmax(dim=-1, keepdim=True)
    picked = torch.gather(candidates, -2, best[..., None].expand(*best.shape[:-1], 1, 4)).squeeze(-2)
    quat = picked / torch.linalg.vector_norm(picked, dim=-1, keepdim=True)
    return torch.where(quat[..., 3:4] < 0, -quat, quat)


def axis_rotation_terms(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The constant parts of Rodrigues' formula R = cos*I + sin*K + (1 - cos)*a a^T."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    skew = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3), skew, np.outer(a, a)
