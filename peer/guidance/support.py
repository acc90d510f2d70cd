"""Supporting sets (paper 3.1): store photos that overlap the view enough for a reliable F and that
contain the point to transfer, and the transfer from their epipolar lines.

All candidate lines go through the robust EPT first (outlier lines are rejected there); the
supporting set is then the ``max_support`` inlier photos whose lines cross at the best angles
(greedy on the smallest eigenvalue of the weighted line-normal matrix): a crowd on one side of a
scene gives nearly parallel lines, and the conditioning of the set, not its size, decides how well
the point is pinned down along them. The point is refined on the supporting set's lines.
Pure arrays; linking (F per photo) is peer.guidance.link; nothing here reads the store.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.ept import Transfer, orientation, point_side, transfer_point, weighted_intersection
from peer.geometry.fundamental import TwoView, epipolar_lines

_DEFAULT = GuidanceConfig()


@dataclass(frozen=True)
class SupportedPoint:
    """A point transferred into the view from a supporting set."""

    transfer: Transfer  # EPT on the supporting set's lines (point None when it failed)
    support: list[str]  # photo ids of the supporting set (their lines are the inlier lines)
    inlier_lines: np.ndarray  # (S, 3) lines of the supporting set in the view, unit normals
    outlier_lines: np.ndarray  # (O, 3) candidate lines rejected by the EPT
    candidates: list[str]  # every photo that gave a line (support + unused inliers + outliers)
    behind: bool = False  # the point is behind the view (oriented epipolar constraint): point is its mirror pixel
    side_vote: float = 0.0  # weighted vote of the supporting set, -1 (all say behind) .. 1 (all say in front)

    @property
    def point(self) -> np.ndarray | None:
        return self.transfer.point


def choose_diverse(lines: np.ndarray, weights: np.ndarray, k: int) -> np.ndarray:
    """Indices of at most k lines (K, 3) maximising the smallest eigenvalue of sum w n n^T.

    Greedy: the best crossing pair first (largest w_a w_b sin^2 of their angle), then each line
    that raises the weakest direction most. Lines must have unit normals.
    """
    n = lines[:, :2]
    K = len(lines)
    if K <= k:
        return np.arange(K)
    s2 = (n[:, None, 0] * n[None, :, 1] - n[:, None, 1] * n[None, :, 0]) ** 2
    score = s2 * weights[:, None] * weights[None, :]
    a, b = np.unravel_index(int(np.argmax(score)), score.shape)
    chosen = [int(a), int(b)]
    while len(chosen) < k:
        best, best_val = -1, -np.inf
        for i in range(K):
            if i in chosen:
                continue
            idx = chosen + [i]
            N = (n[idx] * weights[idx, None]).T @ n[idx]
            val = float(np.linalg.eigvalsh(N)[0])
            if val > best_val:
                best, best_val = i, val
        chosen.append(best)
    return np.array(chosen)


def transfer_supported(
    links: Mapping[str, TwoView],
    points: Mapping[str, tuple[np.ndarray, float]],
    view_size: tuple[int, int],
    config: GuidanceConfig = _DEFAULT,
) -> SupportedPoint:
    """Transfer one scene point into the view from every linked photo that holds it.

    links: photo id -> TwoView (photo -> view). points: photo id -> (pixel (2,) of the point in
    that photo, weight of that observation in (0, 1]). view_size (width, height).
    Line weight = sqrt(F inliers) * observation weight.
    """
    w, h = view_size
    ids = [pid for pid in sorted(points) if pid in links]
    if not ids:
        t = transfer_point(np.zeros((0, 3)))
        return SupportedPoint(t, [], np.zeros((0, 3)), np.zeros((0, 3)), [])
    lines = np.vstack([epipolar_lines(links[p].F, np.asarray(points[p][0])[None]) for p in ids])
    wts = np.array([np.sqrt(links[p].n_inliers) * float(points[p][1]) for p in ids])
    centre = np.array([w / 2.0, h / 2.0])
    kw = dict(inlier_px=config.line_inlier_px, inlier_rel=config.line_inlier_rel, center=centre,
              seed=config.seed)
    full = transfer_point(lines, wts, **kw)
    if full.point is None:
        return SupportedPoint(full, [], np.zeros((0, 3)), lines, ids)
    inl = np.flatnonzero(full.inliers)
    pick = inl[choose_diverse(lines[inl], wts[inl], config.max_support)]
    sub = transfer_point(lines[pick], wts[pick], **kw)
    if sub.point is None or sub.n_inliers < len(pick):
        # the diverse subset alone is degenerate: keep the refinement on all inliers
        q, _ = weighted_intersection(lines[inl], wts[inl])
        sub = full if q is None else full
        pick = inl
    support = [ids[i] for i in pick]
    outl = np.flatnonzero(~full.inliers)
    vote = side_vote(links, points, support, wts[pick], sub.point)
    return SupportedPoint(sub, support, lines[pick], lines[outl], ids, behind=vote < 0, side_vote=vote)


def side_vote(
    links: Mapping[str, TwoView],
    points: Mapping[str, tuple[np.ndarray, float]],
    support: list[str],
    weights: np.ndarray,
    p: np.ndarray | None,
) -> float:
    """Weighted vote in [-1, 1] of the supporting photos on whether point p (2,) px of the view is
    in front of it (> 0) or behind it (< 0), by the oriented epipolar constraint (peer.geometry.ept).

    Each photo votes with its line weight times its orientation's agreement margin (2 * agreement - 1)
    times |cos| of the oriented test; 0 when nothing can tell.
    """
    if p is None or not support:
        return 0.0
    num = den = 0.0
    for pid, wt in zip(support, weights, strict=True):
        tv = links[pid]
        sign, agree = orientation(tv.F, tv.pts_a, tv.pts_b)
        if sign == 0.0:
            continue
        v = point_side(tv.F, sign, np.asarray(points[pid][0], float), p)
        num += float(wt) * (2.0 * agree - 1.0) * v
        den += float(wt)
    return num / den if den > 0 else 0.0
