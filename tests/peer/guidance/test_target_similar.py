"""The target carried by single-match similarities (few matches near it: a close-up I_d against a
photo from 2-4x farther), against the ground truth of a known warp of a real SIFT image pair."""

import cv2
import numpy as np
import pytest

from peer.features import extract_features
from peer.guidance.target import locate_local, similar_consensus


def _texture(seed: int, w: int = 960, h: int = 720) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 90, np.uint8)
    for _ in range(900):
        c = tuple(int(v) for v in rng.integers(0, 255, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        r = int(rng.integers(3, 18))
        if rng.random() < 0.5:
            cv2.circle(img, (x, y), r, c, -1)
        else:
            cv2.rectangle(img, (x, y), (x + r, y + int(rng.integers(3, 18))), c, -1)
    return cv2.GaussianBlur(img, (3, 3), 0)


def _similarity(scale: float, deg: float, centre_a: np.ndarray, centre_b: np.ndarray) -> np.ndarray:
    """(2, 3) a -> b: rotate by deg (counter-clockwise on screen) and scale about centre_a, then
    move it to centre_b."""
    M = cv2.getRotationMatrix2D((float(centre_a[0]), float(centre_a[1])), deg, scale)
    M[:, 2] += centre_b - centre_a
    return M


@pytest.fixture(scope="module")
def warped():
    a = _texture(3)
    M = _similarity(0.45, 25.0, np.array([480.0, 360.0]), np.array([480.0, 360.0]))
    b = cv2.warpAffine(a, M, (a.shape[1], a.shape[0]), borderValue=(90, 90, 90))
    return extract_features(a), extract_features(b), M


def test_consensus_of_single_matches_finds_the_point(warped):
    fa, fb, M = warped
    t = np.array([500.0, 340.0])
    truth = M[:, :2] @ t + M[:, 2]
    # few matches (the regime where the affine needs too many): at most 6 near the point, min_local 50
    got = locate_local(t, fa.keypoints, fa.descriptors_float(), fb.keypoints, fb.descriptors_float(),
                       radius_px=120.0, min_local=50, k_near=6, shape_a=(fa.scales, fa.angles),
                       shape_b=(fb.scales, fb.angles), min_similar=3, similar_tol_px=10.0)
    assert got is not None
    assert np.linalg.norm(got.point - truth) < 4.0
    assert got.n_local >= 3
    # without the similarities the same few matches give nothing
    assert locate_local(t, fa.keypoints, fa.descriptors_float(), fb.keypoints, fb.descriptors_float(),
                        radius_px=120.0, min_local=50, k_near=6) is None


def test_consensus_rejects_disagreeing_matches(warped):
    fa, fb, M = warped
    t = np.array([500.0, 340.0])
    rng = np.random.default_rng(1)
    pa = t + rng.uniform(-80, 80, (6, 2))
    pb = rng.uniform(0, 900, (6, 2))  # matches on other objects: each says something else
    one = np.ones(6)
    assert similar_consensus(t, pa, pb, one, one * 0.45, one * 0, one * -25, tol_px=10.0, min_agree=3) is None
    # the true similarity for three of them: those three agree on the true point
    pb[:3] = pa[:3] @ M[:, :2].T + M[:, 2]
    got = similar_consensus(t, pa, pb, one, one * 0.45, one * 0.0, one * -25.0, tol_px=10.0, min_agree=3)
    assert got is not None
    assert got[1] == 3
    assert np.linalg.norm(got[0] - (M[:, :2] @ t + M[:, 2])) < 1e-6


def test_point_far_from_its_matches_is_refused(warped):
    fa, fb, M = warped
    t = np.array([500.0, 340.0])
    truth = M[:, :2] @ t + M[:, 2]
    kw = dict(radius_px=150.0, min_local=8, k_near=16)
    got = locate_local(t, fa.keypoints, fa.descriptors_float(), fb.keypoints, fb.descriptors_float(),
                       near_px=30.0, near_k=3, **kw)
    assert got is not None and np.linalg.norm(got.point - truth) < 3.0
    # only matches from the far side of the neighbourhood: an extrapolation, refused when none of
    # them lies near the point in b
    keep = np.linalg.norm(fa.keypoints - t, axis=1) > 100.0
    far = locate_local(t, fa.keypoints[keep], fa.descriptors_float()[keep], fb.keypoints, fb.descriptors_float(),
                       near_px=30.0, near_k=3, **kw)
    assert far is None
    assert locate_local(t, fa.keypoints[keep], fa.descriptors_float()[keep], fb.keypoints,
                        fb.descriptors_float(), **kw) is not None
