"""Batched oriented-box tests (numpy) used to select collision candidates cheaply."""
from __future__ import annotations

import numpy as np


def boxes_overlap(ca, ra, ha, cb, rb, hb, pad: float = 0.0) -> np.ndarray:
    """Whether oriented boxes a and b come closer than `pad` (a superset: never a false 'no').

    c: (..., 3) centres, r: (..., 3, 3) rotations (columns are the box axes), h: (..., 3) half
    sizes; leading dimensions broadcast. Box a is grown by `pad` in every half size, which
    contains every point within `pad` of it, then the 15-axis separating-axis test
    (Ericson, Real-Time Collision Detection, 4.4.1) decides.
    """
    ha = np.asarray(ha, dtype=np.float64) + pad
    hb = np.asarray(hb, dtype=np.float64)
    rot = np.swapaxes(ra, -1, -2) @ rb  # b's axes in a's frame
    t = (np.swapaxes(ra, -1, -2) @ (np.asarray(cb) - np.asarray(ca))[..., None])[..., 0]
    absr = np.abs(rot) + 1e-9  # guards the cross-product axes of parallel edges
    shape = np.broadcast_shapes(t.shape[:-1], ha.shape[:-1], hb.shape[:-1])
    separated = np.zeros(shape, dtype=bool)
    for i in range(3):  # a's face normals
        separated |= np.abs(t[..., i]) > ha[..., i] + np.sum(hb * absr[..., i, :], axis=-1)
    for j in range(3):  # b's face normals
        ra_j = np.sum(ha * absr[..., :, j], axis=-1)
        separated |= np.abs(np.sum(t * rot[..., :, j], axis=-1)) > ra_j + hb[..., j]
    for i in range(3):  # edge-edge cross products
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            r_a = ha[..., i1] * absr[..., i2, j] + ha[..., i2] * absr[..., i1, j]
            r_b = hb[..., j1] * absr[..., i, j2] + hb[..., j2] * absr[..., i, j1]
            dist = np.abs(t[..., i2] * rot[..., i1, j] - t[..., i1] * rot[..., i2, j])
            separated |= dist > r_a + r_b
    return ~separated
