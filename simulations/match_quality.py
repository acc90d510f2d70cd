"""How hard is a photo set? The share of SIFT ratio-test matches that are correct by ground truth.

The same method for synthetic and real sets (it needs only images and cameras): SIFT
(OpenCV, 3000 features), brute-force 2-NN matching, Lowe's ratio test at 0.8, and a match counts
as correct when it lies within 2 px of the ground-truth epipolar line (F from the cameras).
This is the figure ../shared/tools/check_world.py prints for a real set. Pairs: every pair whose
optical axes are within ``max_angle_deg`` (so most could overlap), a deterministic sample of at
most ``max_pairs``; matches are pooled over the pairs.

    python -m simulations.match_quality                  # urban1, park1 and herz-jesus-p25
    python -m simulations.match_quality --mode=nearest   # each photo with its nearest-axis neighbour
    python -m simulations.match_quality --min-overlap=0.3 urban1 park1   # worlds: pairs overlapping >= 30%
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from peer.geometry.camera import Camera, fundamental_from_cameras
from simulations.real_photos import load_photo_set
from simulations.world import make_world
from sofa_store.matching import MatchConfig, Matcher, estimate_fundamental, match_descriptors

RATIO = 0.8  # Lowe's ratio test
THRESHOLD_PX = 2.0  # a match within this distance of its ground-truth epipolar line is correct
N_FEATURES = 3000  # SIFT features per image (as ../shared/tools/check_world.py)
# Plain SIFT matching as ../shared/tools/check_world.py does it (OpenCV brute force, one-way ratio
# test, no cross check) and the MAGSAC fit whose inliers' GT distances are reported: 1 px, OpenCV's
# default 1000 iterations, OpenCV's RNG left as it is, any inlier count (min_inliers=0).
MATCH = MatchConfig(
    matcher=Matcher.OPENCV_BF, ratio=RATIO, mutual=False, threshold_px=1.0, max_iters=1000, min_inliers=0, seed=None
)
MIN_MATCHES_F = 15  # a pair needs this many ratio-test matches to fit F for the inlier figure


@dataclass
class MatchQuality:
    """Pooled figures over the evaluated pairs."""

    matches: int  # ratio-test matches
    correct: int  # of them within THRESHOLD_PX of the ground-truth epipolar line
    pairs: list[tuple[int, int]]  # evaluated pairs (indices into the set)
    per_pair: list[tuple[int, int]] = field(default_factory=list)  # (matches, correct) per pair
    inlier_median_px: float = float("nan")  # median GT epipolar distance of MAGSAC inliers

    @property
    def share(self) -> float:
        return self.correct / self.matches if self.matches else float("nan")


def sift_features(image: np.ndarray, n_features: int = N_FEATURES) -> tuple[np.ndarray, np.ndarray]:
    """SIFT keypoints (N, 2) float64 pixels and descriptors (N, 128) float32 of a BGR or grey image."""
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    kp, desc = cv2.SIFT_create(n_features).detectAndCompute(grey, None)
    if desc is None:
        return np.zeros((0, 2)), np.zeros((0, 128), np.float32)
    return np.array([k.pt for k in kp], float), desc


def ratio_matches(da: np.ndarray, db: np.ndarray, ratio: float = RATIO) -> tuple[np.ndarray, np.ndarray]:
    """Indices (M,), (M,) int64 of the 2-NN matches a -> b of SIFT descriptors da (Na, 128), db (Nb, 128)
    float32 that pass the ratio test (``MATCH``: OpenCV brute force, no cross check)."""
    return match_descriptors(da, db, ratio=ratio, mutual=MATCH.mutual, matcher=MATCH.matcher)


def epipolar_distance(F: np.ndarray, pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Distance (N,) in pixels of pb (N, 2) to the epipolar lines F pa of pa (N, 2)."""
    lines = np.c_[pa, np.ones(len(pa))] @ F.T
    return np.abs(np.sum(lines * np.c_[pb, np.ones(len(pb))], 1)) / np.hypot(lines[:, 0], lines[:, 1])


def candidate_pairs(
    cameras: Sequence[Camera], max_angle_deg: float = 30.0, max_pairs: int = 40, seed: int = 0, mode: str = "within"
) -> list[tuple[int, int]]:
    """Pairs (i < j) to evaluate, a deterministic sample of at most max_pairs.

    mode "within": every pair whose optical axes are within max_angle_deg (many overlap, some not);
    "nearest": each photo with the photo whose optical axis is closest to its own (mostly overlapping,
    like consecutive photos of a sequence).
    """
    axes = np.array([c.R[2] for c in cameras])
    ang = np.degrees(np.arccos(np.clip(axes @ axes.T, -1, 1)))
    if mode == "within":
        pairs = [(i, j) for i in range(len(cameras)) for j in range(i + 1, len(cameras)) if ang[i, j] < max_angle_deg]
    elif mode == "nearest":
        np.fill_diagonal(ang, np.inf)
        pairs = sorted({(min(i, int(j)), max(i, int(j))) for i, j in enumerate(np.argmin(ang, 1))})
    else:
        raise ValueError(f"mode must be 'within' or 'nearest', got {mode!r}")
    if len(pairs) > max_pairs:
        pick = np.random.default_rng(seed).choice(len(pairs), max_pairs, replace=False)
        pairs = [pairs[k] for k in sorted(pick)]
    return pairs


def match_quality(
    image: Callable[[int], np.ndarray],
    cameras: Sequence[Camera],
    pairs: Sequence[tuple[int, int]],
    n_features: int = N_FEATURES,
    ratio: float = RATIO,
    threshold_px: float = THRESHOLD_PX,
) -> MatchQuality:
    """Pooled share of ratio-test matches within threshold_px of the GT epipolar lines over `pairs`.

    image(i) returns photo i (BGR uint8); cameras[i] is its ground-truth camera.
    """
    feats: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    total = good = 0
    per_pair = []
    inlier_d: list[np.ndarray] = []
    for i, j in pairs:
        for k in (i, j):
            if k not in feats:
                feats[k] = sift_features(image(k), n_features)
        (ka, da), (kb, db) = feats[i], feats[j]
        ia, ib = ratio_matches(da, db, ratio)
        if len(ia) == 0:
            per_pair.append((0, 0))
            continue
        F = fundamental_from_cameras(cameras[i], cameras[j])
        d = epipolar_distance(F, ka[ia], kb[ib])
        c = int((d < threshold_px).sum())
        total += len(ia)
        good += c
        per_pair.append((len(ia), c))
        if len(ia) >= MIN_MATCHES_F:
            est = estimate_fundamental(ka[ia], kb[ib], threshold_px=MATCH.threshold_px, confidence=MATCH.confidence,
                                       max_iters=MATCH.max_iters, min_inliers=MATCH.min_inliers, seed=MATCH.seed)
            if est is not None:
                inlier_d.append(d[est[1]])
    med = float(np.median(np.concatenate(inlier_d))) if inlier_d else float("nan")
    return MatchQuality(total, good, list(pairs), per_pair, med)


def world_quality(
    name: str, seed: int = 0, n_photos: int = 40, max_pairs: int = 40, mode: str = "within", min_overlap: float = 0.0
) -> MatchQuality:
    """match_quality on the first n_photos crowd photos of a synthetic world (JPEG as shared)."""
    w = make_world(name, seed)
    cams = w.crowd_cameras(n_photos)
    if min_overlap > 0:  # ground truth only a world has: keep pairs that see the same part of the scene
        pairs = candidate_pairs(cams, max_pairs=10**9, seed=seed, mode=mode)
        pairs = [(i, j) for i, j in pairs if w.overlap(cams[i], cams[j], grid=(16, 9)) >= min_overlap]
        if len(pairs) > max_pairs:
            pick = np.random.default_rng(seed).choice(len(pairs), max_pairs, replace=False)
            pairs = [pairs[k] for k in sorted(pick)]
    else:
        pairs = candidate_pairs(cams, max_pairs=max_pairs, seed=seed, mode=mode)
    cache: dict[int, np.ndarray] = {}
    return match_quality(lambda i: cache.setdefault(i, w.photo(i)[0]), cams, pairs)


def real_quality(set_name: str = "herz-jesus-p25", max_pairs: int = 40, mode: str = "within") -> MatchQuality:
    """match_quality on a real photo set from ../shared/data."""
    ps = load_photo_set(set_name)
    cams = [ps.cameras[n] for n in ps.names]
    pairs = candidate_pairs(cams, max_pairs=max_pairs, mode=mode)
    return match_quality(lambda i: ps.image(ps.names[i]), cams, pairs)


def main(argv: Sequence[str] | None = None) -> int:
    cv2.setNumThreads(1)
    argv = list(sys.argv[1:] if argv is None else argv)
    mode = "within"
    min_overlap = 0.0
    while argv and argv[0].startswith("--"):
        key, _, val = argv.pop(0).partition("=")
        if key == "--mode":
            mode = val
        elif key == "--min-overlap":
            min_overlap = float(val)
        else:
            raise ValueError(f"unknown option {key}")
    sets = argv or ["urban1", "park1", "herz-jesus-p25"]
    which = "optical axes within 30 deg" if mode == "within" else "each photo with its nearest optical axis"
    print(
        f"share of SIFT ratio-test matches within {THRESHOLD_PX} px of the GT epipolar line "
        f"(SIFT {N_FEATURES}, ratio {RATIO}, pairs: {which}, <= 40 pairs, pooled)"
    )
    for s in sets:
        t = time.perf_counter()
        real = s.startswith(("herz", "lund", "sacre")) or "/" in s
        q = real_quality(s, mode=mode) if real else world_quality(s, mode=mode, min_overlap=min_overlap)
        print(
            f"  {s:16s} share {100 * q.share:5.1f}%  ({q.correct}/{q.matches} matches, {len(q.pairs)} pairs, "
            f"MAGSAC-inlier median GT epipolar distance {q.inlier_median_px:.2f} px, "
            f"{time.perf_counter() - t:.0f} s)",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
