"""SOFA intervals of photos (paper §3.3.3) and their overlaps.

A photo's interval on an axis is [median of the first decile, median of the last decile] of the
global ranks of its words (robust to a few misplaced words). Intervals are (x0, x1, y0, y1) in
normalised ranks [0, 1].
"""

from __future__ import annotations

import math

import numpy as np

Interval = tuple[float, float, float, float]


def axis_interval(ranks: np.ndarray, decile: float = 0.1) -> tuple[float, float]:
    """(lo, hi) of one axis from (n,) ranks (NaN ignored); (nan, nan) when there are none."""
    r = np.sort(np.asarray(ranks, np.float64)[np.isfinite(ranks)])
    if len(r) == 0:
        return float("nan"), float("nan")
    m = max(1, math.ceil(decile * len(r)))
    return float(np.median(r[:m])), float(np.median(r[-m:]))


def interval(rank_x: np.ndarray, rank_y: np.ndarray, decile: float = 0.1) -> Interval:
    x0, x1 = axis_interval(rank_x, decile)
    y0, y1 = axis_interval(rank_y, decile)
    return x0, x1, y0, y1


def overlap_share(a: Interval, b: Interval) -> float:
    """Share of interval a's area (x extent * y extent) covered by interval b, in [0, 1].

    Degenerate (zero-width) extents count as width 1e-6 so that a point-like query still
    overlaps the photos containing it."""
    if not all(np.isfinite(v) for v in (*a, *b)):
        return 0.0
    eps = 1e-6
    ox = min(a[1], b[1]) - max(a[0], b[0])
    oy = min(a[3], b[3]) - max(a[2], b[2])
    if ox < -eps or oy < -eps:
        return 0.0
    ax = max(a[1] - a[0], eps)
    ay = max(a[3] - a[2], eps)
    return float(min(1.0, max(ox, eps) / ax) * min(1.0, max(oy, eps) / ay))
