"""Kendall distance: the share of discordant pairs between two orders (paper §3.3.2).

``discordant_share(a, b)`` = (number of pairs ordered one way by a and the other by b) /
(number of pairs untied in both), computed in O(n log n) through Kendall's tau-b
(exact when there are no ties; pixel positions and continuous ranks have practically none).
"""

from __future__ import annotations

import numpy as np


def discordant_share(a: np.ndarray, b: np.ndarray) -> float:
    """Normalised Kendall distance in [0, 1] between two score vectors (N,) (NaN if N < 2)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    if len(a) != len(b):
        raise ValueError(f"score vectors differ in length: {len(a)} vs {len(b)}")
    if len(a) < 2:
        return float("nan")
    from scipy.stats import kendalltau  # here: scipy.stats costs a peer process ~42 MB resident at import

    tau = kendalltau(a, b, variant="b").statistic
    if not np.isfinite(tau):
        return float("nan")
    return float((1.0 - tau) / 2.0)


def mean_photo_distance(photo: np.ndarray, position: np.ndarray, global_score: np.ndarray, min_words: int = 2) -> float:
    """Average over photos of the Kendall distance between the photo's own order of its words
    (position (M,): pixel x or y of each observation) and the global order (global_score (M,):
    the global rank of each observation's word). photo: (M,) photo index of each observation."""
    photo = np.asarray(photo)
    if len(photo) == 0:
        return float("nan")
    order = np.argsort(photo, kind="stable")
    ps = photo[order]
    cuts = np.flatnonzero(np.diff(ps)) + 1
    vals = []
    for idx in np.split(order, cuts):
        if len(idx) >= min_words:
            d = discordant_share(position[idx], global_score[idx])
            if np.isfinite(d):
                vals.append(d)
    return float(np.mean(vals)) if vals else float("nan")
