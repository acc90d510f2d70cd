"""Linking a view to stored photos (paper 3.1): a robust F from each candidate photo to the view.

The costly half of a guidance step (descriptor matching and MAGSAC per photo); the supporting set
and the transfer that use these links live in peer.guidance.support. Pure arrays: photos come in
as Features, nothing here reads the store.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from peer.config import GuidanceConfig
from peer.geometry.fundamental import TwoView, estimate_fundamental, two_view
from sofa_store.features import Features

_DEFAULT = GuidanceConfig()


def link_view(
    view: Features,
    photos: Mapping[str, Features],
    ids: Sequence[str],
    config: GuidanceConfig = _DEFAULT,
    word_pairs: Mapping[str, tuple[np.ndarray, np.ndarray]] | None = None,
    cache: dict[str, TwoView | None] | None = None,
) -> dict[str, TwoView]:
    """Robust F from each photo in ``ids`` to the view (a = photo, b = view); only reliable ones.

    ``word_pairs``: photo id -> (photo feature idx, view feature idx) of shared words, merged into
    the descriptor matches. ``cache`` (photo id -> TwoView or None) avoids re-estimating within a
    step. A photo is kept when F has at least ``config.min_f_inliers`` inliers.
    """
    dv = view.descriptors_float()
    out: dict[str, TwoView] = {}
    for pid in ids:
        if cache is not None and pid in cache:
            tv = cache[pid]
        else:
            f = photos[pid]
            seeds = None if word_pairs is None else word_pairs.get(pid)
            tv = None
            if config.words_first and seeds is not None and len(seeds[0]) >= config.min_f_inliers:
                # shared words alone (no descriptor matching): fast; kept only when clearly reliable
                tv = _from_pairs(f.keypoints, view.keypoints, seeds, config)
            if tv is None:
                tv = two_view(f.keypoints, f.descriptors_float(), view.keypoints, dv, seed_pairs=seeds,
                              ratio=config.ratio, threshold_px=config.f_threshold_px,
                              min_inliers=config.min_f_inliers, seed=config.seed)
            if cache is not None:
                cache[pid] = tv
        if tv is not None and tv.n_inliers >= config.min_f_inliers:
            out[pid] = tv
    return out


def _from_pairs(kp_a: np.ndarray, kp_b: np.ndarray, pairs: tuple[np.ndarray, np.ndarray],
                config: GuidanceConfig) -> TwoView | None:
    """F from given correspondences only; None unless it keeps ``words_first_inliers`` inliers."""
    ia, ib = (np.asarray(x, np.int64) for x in pairs)
    pa = np.asarray(kp_a, np.float64)[ia]
    pb = np.asarray(kp_b, np.float64)[ib]
    est = estimate_fundamental(pa, pb, threshold_px=config.f_threshold_px,
                               min_inliers=config.words_first_inliers, seed=config.seed)
    if est is None:
        return None
    F, inl = est
    return TwoView(F=F, idx_a=ia[inl], idx_b=ib[inl], pts_a=pa[inl], pts_b=pb[inl], n_putative=int(len(ia)))
