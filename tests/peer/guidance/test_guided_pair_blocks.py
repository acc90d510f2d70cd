"""guided_pair computes its (window x view) distances block by block (memory): the result is the
one of the whole matrix, whatever the block size."""

from __future__ import annotations

import cv2
import numpy as np

from peer.config import FeatureConfig, GuidanceConfig
from peer.features import extract_features
from peer.geometry.fundamental import epipolar_lines
from peer.guidance import confirm
from sofa_store.matching import TwoView


def _whole_matrix(pair, dest, view, t, *, radius_px, band_px, ratio, scale_tol, angle_tol_deg):
    """guided_pair as it was before the blocks (one (M, N) matrix): the reference."""
    ka, kb = dest.keypoints.astype(np.float64), view.keypoints.astype(np.float64)
    used_a = np.zeros(len(ka), bool)
    used_a[pair.idx_a] = True
    used_b = np.zeros(len(kb), bool)
    used_b[pair.idx_b] = True
    ia = np.flatnonzero((np.linalg.norm(ka - t, axis=1) <= radius_px) & ~used_a)
    ib = np.flatnonzero(~used_b)
    lines = epipolar_lines(pair.F, ka[ia])
    band = np.abs(lines @ np.c_[kb[ib], np.ones(len(ib))].T) <= band_px
    sr = np.log(view.scales[pair.idx_b].astype(float) / np.maximum(dest.scales[pair.idx_a].astype(float), 1e-6))
    da = (view.angles[pair.idx_b].astype(float) - dest.angles[pair.idx_a].astype(float) + 180.0) % 360.0 - 180.0
    s0, a0 = float(np.median(sr)), float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(da))))))
    srab = np.log(view.scales[ib].astype(float)[None, :] / np.maximum(dest.scales[ia].astype(float)[:, None], 1e-6))
    dang = view.angles[ib].astype(float)[None, :] - dest.angles[ia].astype(float)[:, None] - a0
    dang = (dang + 180.0) % 360.0 - 180.0
    band &= (np.abs(srab - s0) <= np.log(scale_tol)) & (np.abs(dang) <= angle_tol_deg)
    A = dest.descriptors_float()[ia]
    B = view.descriptors_float()[ib]
    D = np.sum(A * A, 1)[:, None] + np.sum(B * B, 1)[None, :] - 2.0 * (A @ B.T)
    D = np.where(band, np.maximum(D, 0.0), np.inf)
    order = np.argsort(D, axis=1)[:, :2]
    rows = np.arange(len(ia))
    d1, d2 = D[rows, order[:, 0]], D[rows, order[:, 1]]
    ok = np.isfinite(d1) & (d1 < (ratio ** 2) * d2)
    best_a = np.argmin(D, axis=0)
    j = order[:, 0]
    ok &= best_a[j] == rows
    return ia[ok], ib[j[ok]]


def test_blocks_give_the_whole_matrix_result(monkeypatch):
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(cv2.resize((rng.random((60, 80)) * 255).astype(np.uint8), (640, 480),
                                      interpolation=cv2.INTER_CUBIC), (0, 0), 1.0)
    Hm = np.array([[0.97, 0.05, 12.0], [-0.04, 0.98, 6.0], [2e-5, 1e-5, 1.0]])
    warped = cv2.warpPerspective(img, Hm, (640, 480))
    cfg = FeatureConfig(max_features=1500)
    a, b = extract_features(img, cfg), extract_features(warped, cfg)
    m = cv2.BFMatcher(cv2.NORM_L2).knnMatch(a.descriptors_float(), b.descriptors_float(), k=2)
    good = [x[0] for x in m if len(x) == 2 and x[0].distance < 0.7 * x[1].distance][:200]
    ia, ib = np.array([g.queryIdx for g in good]), np.array([g.trainIdx for g in good])
    F, mask = cv2.findFundamentalMat(a.keypoints[ia], b.keypoints[ib], cv2.FM_RANSAC, 1.0, 0.999)
    inl = mask.ravel().astype(bool)
    ia, ib = ia[inl][::3], ib[inl][::3]  # a third of the inliers: the guided matching has work to do
    pair = TwoView(F / np.linalg.norm(F), ia, ib, a.keypoints[ia].astype(float), b.keypoints[ib].astype(float),
                   len(good))
    g = GuidanceConfig()
    t = np.array([320.0, 240.0])
    kw = dict(radius_px=250.0, band_px=g.confirm_guided_band_px, ratio=g.ratio,
              scale_tol=g.confirm_guided_scale, angle_tol_deg=g.confirm_guided_angle_deg)
    want_a, want_b = _whole_matrix(pair, a, b, t, **kw)
    assert len(want_a) > 20  # the case has guided matches to find
    for block in (1 << 30, 1 << 18, 5000, 1):
        monkeypatch.setattr(confirm, "_GUIDED_BLOCK", block)
        grown, added = confirm.guided_pair(pair, a, b, t, **kw)
        assert added == len(want_a)
        assert np.array_equal(grown.idx_a[pair.n_inliers:], want_a)
        assert np.array_equal(grown.idx_b[pair.n_inliers:], want_b)
