"""Bridges: geometric links the dictionary missed between weakly linked groups of photos.

With ~1 feature per leaf (t_k = 0.9) the vocabulary tree splits many true correspondences
between photos seen from rather different places (RootSIFT distance ~0.3): a group of photos
(e.g. of something beside the crowd) can end up with no reliable word link to the rest, and
then its ranks are set by nothing but look-alike textures. Once the weak links are cut (see
``words.supported_mask``), the photo graph (pairs sharing enough words) falls into connected
components; every photo outside the largest one is matched directly (mutual nearest neighbours
with a ratio test both ways, ``sofa_store.matching``) against the largest component's photos: a
coarse screen on each photo's largest-scale features picks the best partners, full matching and
a robust fundamental matrix (USAC MAGSAC) keep only geometrically consistent matches. Pure arrays
in, arrays out.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from sofa_store.config import StoreConfig
from sofa_store.features import Features
from sofa_store.matching import Matcher, fit_two_view, match_descriptors
from sofa_store.threads import ordered_map
from sofa_store.words import shared_counts

_DEFAULT = StoreConfig()


def components(obs_photo: np.ndarray, obs_word: np.ndarray, n_photos: int, min_shared: int) -> np.ndarray:
    """(P,) int64 component label of each photo in the graph of pairs sharing >= min_shared words;
    label 0 is the largest component (ties: the one holding the lowest photo index), the others
    follow by size. Photos without words are components of their own."""
    S = shared_counts(obs_photo, obs_word, n_photos).tocsr()
    S.setdiag(0)
    S.eliminate_zeros()
    A = (S >= max(1, min_shared)).astype(np.int8)
    n, lab = connected_components(sp.csr_matrix(A), directed=False)
    size = np.bincount(lab, minlength=n)
    first = np.full(n, n_photos, np.int64)
    np.minimum.at(first, lab, np.arange(n_photos))
    order = np.lexsort((first, -size))  # largest first, then by lowest photo index
    remap = np.empty(n, np.int64)
    remap[order] = np.arange(n)
    return remap[lab]


def _coarse(f: Features, n: int) -> np.ndarray:
    """Indices of the n largest-scale features (ties by index): the most repeatable across views."""
    order = np.lexsort((np.arange(len(f.scales)), -np.asarray(f.scales, np.float64)))
    return np.sort(order[:n])


def mutual_ratio_matches(da: np.ndarray, db: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Mutual nearest neighbours of unit-norm descriptors da (Na, 128), db (Nb, 128) passing the
    ratio test on distances both ways. Returns index arrays (M,), (M,) int64 sorted by the first."""
    return match_descriptors(da, db, ratio=ratio, mutual=True, ratio_both_ways=True, matcher=Matcher.UNIT_DOT)


def find_bridges(
    feats: list[Features],
    label: np.ndarray,
    *,
    coarse: int = _DEFAULT.bridge_coarse,
    partners: int = _DEFAULT.bridge_partners,
    match_features: int = _DEFAULT.bridge_features,
    ratio: float = _DEFAULT.bridge_ratio,
    min_inliers: int = _DEFAULT.bridge_min_inliers,
    min_inlier_share: float = _DEFAULT.bridge_min_inlier_share,
    threshold: float = _DEFAULT.geo_threshold_px,
    max_iters: int = _DEFAULT.geo_max_iters,
    confidence: float = _DEFAULT.geo_confidence,
    max_photos: int = _DEFAULT.bridge_max_photos,
    threads: int = 1,
) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
    """Verified matches between each photo outside component 0 and its best partners in
    component 0. feats: the photos' features (P,), label: (P,) from ``components``. Returns
    (photo a, photo b, features of a (M,), features of b (M,)) per bridged pair, a outside the
    main component; at most ``max_photos`` photos are bridged (smallest components last). The
    full matching uses each photo's ``match_features`` largest-scale features (cost bound);
    ``threshold`` is the F fit's, pixels. The weak photos are matched on ``threads`` threads and
    their bridges listed in weak-photo order: the same result as one thread."""
    main = np.flatnonzero(label == 0)
    weak = np.flatnonzero(label != 0)
    if len(main) == 0 or len(weak) == 0:
        return []
    weak = weak[np.lexsort((weak, label[weak]))][:max_photos]
    cidx = [_coarse(feats[p], coarse) for p in main]
    cdesc = np.concatenate([feats[p].descriptors_float()[c] for p, c in zip(main, cidx, strict=True)])
    cown = np.concatenate([np.full(len(c), k) for k, c in enumerate(cidx)])

    def bridges_of(a: int) -> list[tuple[int, int, np.ndarray, np.ndarray]]:
        fa = feats[a]
        da_all = fa.descriptors_float()
        qa = da_all[_coarse(fa, coarse)]
        sa = _coarse(fa, match_features)
        da = da_all[sa]
        # coarse screen: ratio-test nearest neighbours of a's coarse features among all main photos'
        # coarse features (one way: a feature of a may pick any main photo), counted per photo
        _, nearest = match_descriptors(qa, cdesc, ratio=ratio, mutual=False, matcher=Matcher.UNIT_DOT)
        votes = np.bincount(cown[nearest], minlength=len(main))
        cand = np.lexsort((main, -votes))[:partners]
        out = []
        for k in cand:
            if votes[k] == 0:
                continue
            b = int(main[k])
            sb = _coarse(feats[b], match_features)
            ia, ib = mutual_ratio_matches(da, feats[b].descriptors_float()[sb], ratio)
            # the store never seeds OpenCV's RNG (seed=None): the fits stay those of earlier builds
            tv = fit_two_view(fa.keypoints, feats[b].keypoints, sa[ia], sb[ib], threshold_px=threshold,
                              confidence=confidence, max_iters=max_iters, min_inliers=min_inliers, seed=None)
            if tv is None or tv.n_inliers / tv.n_putative < min_inlier_share:
                continue
            out.append((int(a), b, tv.idx_a, tv.idx_b))
        return out

    out = [br for per in ordered_map(bridges_of, [int(a) for a in weak], threads) for br in per]
    return out
