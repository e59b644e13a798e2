"""The statistics every benchmark script reports for a set of run times, computed one way."""
from __future__ import annotations

import statistics

import numpy as np


def time_statistics(seconds) -> dict:
    """runs, mean_s, median_s (the mean of the two middle values for an even count) and p95_s
    (numpy's linear interpolation) of a non-empty sequence of run times."""
    seconds = [float(s) for s in seconds]
    if not seconds:
        raise ValueError("no run times")
    return {"runs": len(seconds), "mean_s": statistics.fmean(seconds), "median_s": statistics.median(seconds),
            "p95_s": float(np.percentile(seconds, 95))}
