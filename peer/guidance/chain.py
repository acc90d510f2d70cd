"""A rank-free sense of direction: relative rotations chained over overlapping store photos.

Departs from the paper (3.3.3 trusts the SOFA x order alone for the way to turn). Where the crowd
surrounds the scene, or a cluster of photos is tied to the rest only by a few false word matches,
the x rank of B_T can be badly wrong: on park1 the side kiosks behind-left of the crowd ranked
0.92-0.97 ("far right"), so Bob was sent 226 deg the long way round instead of 134 deg to the left.

Here the direction of P_T from the view is estimated from geometry instead: the view's link to a
store photo A (its F) and Bob's and A's intrinsics give the relative rotation R_view<-A (essential
matrix); A is joined to a photo T that holds the target by a short chain of overlapping photos
(most shared SOFA words first, each hop verified by its own robust F), and

    d = R_view<-A R_A<-B ... R_.<-T K_T^-1 [p_T, 1]

is the direction of the target's ray at infinity in the view's camera frame. Translation is ignored
(the crowd's baselines are small against the distance to what they photograph), so d is a coarse
direction: it decides which way to turn, the epipolar transfers still place the points. Needs K for
the view and for the photos of the chain; without them there is no chain (the ranks decide).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from peer.geometry.fundamental import TwoView

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChainDirection:
    """The direction of P_T from the view, by chained rotations."""

    direction: np.ndarray  # (3,) unit vector in the view's camera frame (x right, y down, z forward)
    path: list[str]  # store photos from the linked photo to the target photo
    angle_deg: float  # angle between the view's optical axis and the direction
    yaw_deg: float  # signed horizontal angle, > 0: to the right (atan2(d_x, d_z))


def relative_rotation(tv: TwoView, K_a: np.ndarray, K_b: np.ndarray, min_inliers: int = 20) -> np.ndarray | None:
    """R (3, 3) with x_b ~ R x_a + t (camera a to camera b) from a robust F between a and b and the
    intrinsics K_a, K_b; None when too few correspondences agree with the recovered pose."""
    if tv.n_inliers < min_inliers:
        return None
    E = K_b.T @ tv.F @ K_a
    na = cv2.undistortPoints(tv.pts_a.reshape(-1, 1, 2).astype(np.float64), K_a, None).reshape(-1, 2)
    nb = cv2.undistortPoints(tv.pts_b.reshape(-1, 1, 2).astype(np.float64), K_b, None).reshape(-1, 2)
    try:
        n, R, _t, _m = cv2.recoverPose(E, na, nb, np.eye(3))
    except cv2.error as exc:  # degenerate essential matrix
        log.debug("no relative rotation: %s", exc)
        return None
    if n < min_inliers or not np.all(np.isfinite(R)):
        return None
    return np.asarray(R, float)


class RotationChains:
    """Chains of overlapping store photos from a view's linked photos to the target's photos.

    ``ids`` (P,) photo ids and ``shared`` (P, P) shared SOFA word counts (peer.guidance.graph);
    ``pair(a, b)`` -> TwoView a -> b or None (a robust F between two store photos); ``K(pid)`` ->
    (3, 3) or None. The cheapest path by 1 / shared words is found on the word graph, then each of
    its hops is verified by its own F (cached for the session); a hop that fails is removed and the
    path searched again. The store is only read.
    """

    def __init__(self, ids: list[str], shared: np.ndarray, pair: Callable[[str, str], TwoView | None],
                 K: Callable[[str], np.ndarray | None], min_shared: int, max_verify: int, min_inliers: int) -> None:
        self.ids, self.index = list(ids), {p: i for i, p in enumerate(ids)}
        A = np.asarray(shared, float)
        self.W = np.where(A >= min_shared, 1.0 / np.maximum(A, 1.0), 0.0)  # hop cost; 0 = no edge
        self.pair, self.K = pair, K
        self.max_verify, self.min_inliers = max_verify, min_inliers
        self._R: dict[tuple[str, str], np.ndarray | None] = {}  # (a, b) -> R_b<-a

    def rotation(self, a: str, b: str) -> np.ndarray | None:
        """R_b<-a between two store photos (verified, cached both ways; a failed hop leaves the graph)."""
        if (a, b) in self._R:
            return self._R[(a, b)]
        Ka, Kb = self.K(a), self.K(b)
        R = None
        if Ka is not None and Kb is not None:
            tv = self.pair(a, b)
            R = None if tv is None else relative_rotation(tv, Ka, Kb, self.min_inliers)
        self._R[(a, b)] = R
        self._R[(b, a)] = None if R is None else R.T
        if R is None:
            i, j = self.index[a], self.index[b]
            self.W[i, j] = self.W[j, i] = 0.0
        return R

    def direction(self, links: Mapping[str, TwoView], K_view: np.ndarray,
                  targets: Mapping[str, tuple[np.ndarray, float]]) -> ChainDirection | None:
        """The direction of P_T in the view (see module doc) by the cheapest verified chain; at most
        ``max_verify`` new hops are verified per call."""
        start: dict[str, np.ndarray] = {}
        for pid, tv in links.items():
            Kp = self.K(pid)
            if Kp is None or pid not in self.index:
                continue
            R = relative_rotation(tv, Kp, K_view, self.min_inliers)  # R_view<-pid
            if R is not None:
                start[pid] = R
        tids = [p for p in targets if p in self.index and self.K(p) is not None]
        if not start or not tids:
            return None
        src = np.array([self.index[p] for p in sorted(start)])
        tix = np.array([self.index[p] for p in tids])
        verified = 0
        while True:
            dist, pred, _ = dijkstra(csr_matrix(self.W), directed=False, indices=src, min_only=True,
                                     return_predecessors=True)
            reach = tix[np.isfinite(dist[tix])]
            if not len(reach):
                return None
            t = int(reach[np.argmin(dist[reach])])
            path = [t]
            while pred[path[-1]] >= 0:
                path.append(int(pred[path[-1]]))
            path = [self.ids[i] for i in reversed(path)]  # linked photo ... target photo
            R_vp = start[path[0]]
            ok = True
            for a, b in zip(path[:-1], path[1:], strict=True):
                if (b, a) not in self._R:
                    if verified >= self.max_verify:
                        return None
                    verified += 1
                R_ab = self.rotation(b, a)  # R_a<-b
                if R_ab is None:
                    ok = False
                    break
                R_vp = R_vp @ R_ab
            if not ok:
                continue
            Kt = self.K(path[-1])
            p = np.asarray(targets[path[-1]][0], float)
            d = R_vp @ (np.linalg.inv(Kt) @ np.r_[p, 1.0])
            d = d / np.linalg.norm(d)
            ang = float(np.degrees(np.arccos(np.clip(d[2], -1.0, 1.0))))
            yaw = float(np.degrees(np.arctan2(d[0], d[2])))
            return ChainDirection(d, path, ang, yaw)
