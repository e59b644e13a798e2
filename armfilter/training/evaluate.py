"""Accuracy of a depth predictor as a collision classifier: MSE, per-link and per-state confusion
matrices (the paper's Table 1), and a threshold sweep."""
from __future__ import annotations

import numpy as np

from armfilter.errors import ArmfilterError

SWEEP = np.round(np.arange(-0.01, 0.0201, 0.0005), 4)
"""Thresholds swept (metres): a body is flagged as colliding when its predicted depth exceeds it."""


def confusion(flagged: np.ndarray, colliding: np.ndarray) -> dict:
    """Counts and rates for boolean predictions against boolean truth (any shape)."""
    tp = int(np.sum(flagged & colliding))
    fn = int(np.sum(~flagged & colliding))
    fp = int(np.sum(flagged & ~colliding))
    tn = int(np.sum(~flagged & ~colliding))
    total = tp + fn + fp + tn
    return {"TP": tp, "FN": fn, "FP": fp, "TN": tn,
            "accuracy": (tp + tn) / total if total else float("nan"),
            "recall": tp / (tp + fn) if tp + fn else float("nan"),
            "precision": tp / (tp + fp) if tp + fp else float("nan"),
            "false_flag_rate": fp / (fp + tn) if fp + tn else float("nan")}


def metrics(pred: np.ndarray, true: np.ndarray, bodies: tuple[str, ...], threshold: float = 0.0) -> dict:
    """MSE and confusion matrices at `threshold` for (N, n_bodies) predicted and exact depths."""
    if pred.shape != true.shape or pred.ndim != 2 or pred.shape[1] != len(bodies):
        raise ArmfilterError(f"predictions {pred.shape} and labels {true.shape} must both be (N, {len(bodies)})")
    flagged, colliding = pred > threshold, true > 0
    err = (pred.astype(np.float64) - true) ** 2
    return {
        "states": int(len(pred)),
        "threshold": float(threshold),
        "mse": float(err.mean()),
        "mse_per_body": dict(zip(bodies, err.mean(axis=0).tolist())),
        "link": confusion(flagged, colliding),
        "link_per_body": {b: confusion(flagged[:, i], colliding[:, i]) for i, b in enumerate(bodies)},
        "state": confusion(flagged.any(axis=1), colliding.any(axis=1)),
    }


def sweep(pred: np.ndarray, true: np.ndarray, thresholds=SWEEP) -> list[dict]:
    """Recall and false-flag rate (free bodies / free states flagged) per threshold."""
    colliding, state_colliding = true > 0, (true > 0).any(axis=1)
    worst = pred.max(axis=1)
    rows = []
    for t in thresholds:
        link, state = confusion(pred > t, colliding), confusion(worst > t, state_colliding)
        rows.append({"threshold": float(t), "link_recall": link["recall"], "link_false_flag_rate": link["false_flag_rate"],
                     "state_recall": state["recall"], "state_false_flag_rate": state["false_flag_rate"]})
    return rows


BAND_EDGES = (0.0, 0.001, 0.002, 0.005, 0.01, np.inf)
"""Metres: the bands of true depth (colliding links) and true clearance (free ones) that
`by_depth` reports; clearance 0.01 is the label of every link free by 1 cm or more."""


def by_depth(pred: np.ndarray, true: np.ndarray, threshold: float = 0.0) -> list[dict]:
    """Per-link decisions by how deep (colliding links) or how clear (free ones) each link
    really is: per band, its links, their share of the colliding (free) links, and the share
    flagged (recall in a depth band, false-flag rate in a clearance band)."""
    flagged = pred > threshold
    depth = np.asarray(true, dtype=np.float64)
    edges = np.float32(BAND_EDGES).astype(np.float64)  # compared as the float32 labels are stored
    rows = []
    for kind, of, value in (("depth", depth > 0, depth), ("clearance", depth <= 0, -depth)):
        total = max(int(of.sum()), 1)
        for k in range(len(edges) - 1):
            lo, hi = edges[k], edges[k + 1]
            band = of & ((value > lo) & (value <= hi) if kind == "depth" else (value >= lo) & (value < hi))
            n = int(band.sum())
            rows.append({"kind": kind, "from_m": BAND_EDGES[k], "to_m": BAND_EDGES[k + 1], "links": n,
                         "share": n / total, "flagged": float(flagged[band].mean()) if n else float("nan")})
    return rows


FREE_FLAG_LIMIT = 0.03
"""The rule for the threshold the planner modes use: the largest state recall with at most this
share of free states flagged (chosen on validation data, per robot: experiments.ship_model)."""


def choose_threshold(rows: list[dict], limit: float = FREE_FLAG_LIMIT) -> dict | None:
    """The sweep row with the lowest threshold (so the largest recall) whose state false-flag
    rate is at most `limit`; None if no swept threshold gets there."""
    ok = [r for r in rows if r["state_false_flag_rate"] <= limit]
    return min(ok, key=lambda r: r["threshold"]) if ok else None


def report(pred: np.ndarray, true: np.ndarray, bodies: tuple[str, ...], threshold: float = 0.0) -> dict:
    rows = sweep(pred, true)
    return {**metrics(pred, true, bodies, threshold), "sweep": rows, "chosen_threshold": choose_threshold(rows),
            "by_depth": by_depth(pred, true, threshold)}
