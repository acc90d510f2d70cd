"""Ingest between rebuilds: checking new photos, quantising them into the current dictionary,
cleaning their words geometrically and placing them in the ranks (warm start), or for a burst
one quantisation and one rank solve; and the rebuild policy that says when this no longer fits.

Works on a ``Draft`` (sofa_store.state) and returns what to persist; no I/O here (the facade
writes it through StoreDB).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence

import numpy as np

from sofa_store.config import StoreConfig
from sofa_store.features import Features
from sofa_store.persist import WordRows, sofa_bytes
from sofa_store.ranking import full_ranks, update_ranks_incremental
from sofa_store.state import Draft, StoreState
from sofa_store.table import append_photo, build_table, word_ranges
from sofa_store.words import geometric_votes, representatives

PhotoIn = tuple  # (photo_id, Features, K or None, meta or None), see Store.add_photos
Fresh = dict[str, tuple[Features, np.ndarray | None, dict | None, str]]  # id -> (features, K, meta, digest)


def digest(f: Features, K: np.ndarray | None) -> str:
    """Content hash of a photo's features and intrinsics (tells a re-send from a different photo)."""
    h = hashlib.sha256()
    for a in (f.keypoints, f.descriptors, f.scales, f.angles):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(f"{f.width}x{f.height}".encode())
    if K is not None:
        h.update(np.ascontiguousarray(K, np.float64).tobytes())
    return h.hexdigest()


MIN_IMAGE_SIDE = 16  # check_features: a photo narrower or lower than this is not a photo, pixels
MAX_FOCAL_FACTOR = 100.0  # ... focal length at most this many times the image's larger side
PRINCIPAL_SLACK = 0.5  # ... principal point within this fraction of the size outside the image


def check_features(
    keypoints: np.ndarray, scales: np.ndarray, descriptors: np.ndarray, K: np.ndarray | None, width: int, height: int
) -> None:
    """ValueError unless a photo's features are plausible for a (width x height) px image:
    keypoints (N, 2) finite and inside the image (1 px slack), scales (N,) finite and positive,
    descriptors (N, 128) uint8 not all zero, K (3, 3) (if given) with positive finite focal
    lengths below MAX_FOCAL_FACTOR x the larger side, principal point near the image, last row
    (0, 0, 1), and the image at least MIN_IMAGE_SIDE on each side. For content from the network:
    shapes alone (checked by the protocol) let a peer store keypoints at 3e38 or K = 0."""
    w, h = int(width), int(height)
    if w < MIN_IMAGE_SIDE or h < MIN_IMAGE_SIDE:
        raise ValueError(f"image size {w}x{h} is implausible (at least {MIN_IMAGE_SIDE} px a side)")
    kp = np.asarray(keypoints, dtype=np.float64)
    n = len(kp)
    if n == 0 or kp.shape != (n, 2):
        raise ValueError(f"keypoints must be (N >= 1, 2), got {kp.shape}")
    if not np.all(np.isfinite(kp)):
        raise ValueError("keypoints contain NaN or inf")
    if kp.min(axis=0)[0] < -1 or kp.min(axis=0)[1] < -1 or kp[:, 0].max() > w + 1 or kp[:, 1].max() > h + 1:
        raise ValueError(f"keypoints outside the {w}x{h} image (x {kp[:, 0].min():.3g}..{kp[:, 0].max():.3g}, "
                         f"y {kp[:, 1].min():.3g}..{kp[:, 1].max():.3g})")
    sc = np.asarray(scales, dtype=np.float64)
    if sc.shape != (n,) or not np.all(np.isfinite(sc)) or not np.all(sc > 0):
        raise ValueError("scales must be (N,) finite and positive")
    d = np.asarray(descriptors)
    if d.dtype != np.uint8 or d.shape != (n, 128):
        raise ValueError(f"descriptors must be (N, 128) uint8, got {d.shape} {d.dtype}")
    if not d.any():
        raise ValueError("descriptors are all zero")
    if K is None:
        return
    Km = np.asarray(K, dtype=np.float64)
    if Km.shape != (3, 3) or not np.all(np.isfinite(Km)):
        raise ValueError("K must be a finite (3, 3) matrix")
    side = max(w, h)
    fx, fy, cx, cy = Km[0, 0], Km[1, 1], Km[0, 2], Km[1, 2]
    if not (0 < fx <= MAX_FOCAL_FACTOR * side and 0 < fy <= MAX_FOCAL_FACTOR * side):
        raise ValueError(f"K focal lengths {fx:.3g}, {fy:.3g} implausible for a {w}x{h} image")
    sx, sy = PRINCIPAL_SLACK * w, PRINCIPAL_SLACK * h
    if not (-sx <= cx <= w + sx and -sy <= cy <= h + sy):
        raise ValueError(f"K principal point ({cx:.3g}, {cy:.3g}) far outside the {w}x{h} image")
    if not np.allclose(Km[2], (0.0, 0.0, 1.0)) or Km[1, 0] != 0 or abs(Km[0, 1]) > fx:
        raise ValueError("K must be upper triangular with last row (0, 0, 1)")


def validate(photo_id: str, features: Features, K: np.ndarray | None) -> tuple[Features, np.ndarray | None]:
    """The photo as the store keeps it (contiguous arrays of the store's dtypes); ValueError for bad input."""
    if not isinstance(photo_id, str) or not photo_id:
        raise ValueError(f"photo id must be a non-empty string, got {photo_id!r}")
    if not isinstance(features, Features):
        raise ValueError(f"features must be sofa_store.Features, got {type(features).__name__}")
    n = len(features.keypoints)
    if n == 0:
        raise ValueError(f"photo {photo_id!r} has no features")
    # re-check shapes (a Features could have been mutated or built around the constructor)
    if features.keypoints.shape != (n, 2) or features.descriptors.shape != (n, 128):
        raise ValueError(
            f"photo {photo_id!r}: mismatched arrays keypoints {features.keypoints.shape}, "
            f"descriptors {features.descriptors.shape}"
        )
    if features.scales.shape != (n,) or features.angles.shape != (n,):
        raise ValueError(
            f"photo {photo_id!r}: mismatched scales/angles {features.scales.shape}/{features.angles.shape}"
        )
    if features.descriptors.dtype != np.uint8:
        raise ValueError(f"photo {photo_id!r}: descriptors must be uint8, got {features.descriptors.dtype}")
    if not np.isfinite(features.keypoints).all():
        raise ValueError(f"photo {photo_id!r}: keypoints contain NaN or inf")
    f = Features(
        np.ascontiguousarray(features.keypoints, np.float32),
        np.ascontiguousarray(features.descriptors),
        np.ascontiguousarray(features.scales, np.float32),
        np.ascontiguousarray(features.angles, np.float32),
        int(features.width),
        int(features.height),
    )
    if K is not None:
        K = np.asarray(K, np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise ValueError(f"photo {photo_id!r}: K must be a finite (3, 3) matrix, got shape {K.shape}")
    return f, K


def screen(known: Mapping[str, str], photos: Sequence[PhotoIn]) -> tuple[list[bool], Fresh]:
    """Check a batch against the stored digests ``known`` (photo id -> digest). Returns (one bool
    per item: False = already stored with the same content or repeated in the batch, the new
    photos in batch order). Raises ValueError for any bad item (then nothing may be stored)."""
    result: list[bool] = []
    fresh: Fresh = {}
    for item in photos:
        if not isinstance(item, tuple | list) or len(item) not in (2, 3, 4):
            raise ValueError("each photo must be (photo_id, features[, K[, meta]])")
        photo_id, features, K, meta = (tuple(item) + (None, None))[:4]
        f, K = validate(photo_id, features, K)
        dg = digest(f, K)
        seen = known.get(photo_id) or (fresh[photo_id][3] if photo_id in fresh else None)
        if seen is not None:
            if seen == dg:
                result.append(False)
                continue
            raise ValueError(f"photo {photo_id!r} is already stored with different content")
        if meta is not None:
            if not isinstance(meta, dict):
                raise ValueError(f"meta must be a dict, got {type(meta).__name__}")
            try:
                json.dumps(meta)
            except (TypeError, ValueError) as exc:
                raise ValueError(f"photo {photo_id!r}: meta must be JSON-serialisable: {exc}") from exc
        fresh[photo_id] = (f, K, meta, dg)
        result.append(True)
    return result, fresh


def photo_rows(fresh: Fresh, seq0: int) -> list[dict]:
    """The photos table rows (StoreDB.ingest_many) of the new photos, ingest order from ``seq0``."""
    return [
        {
            "id": pid,
            "seq": seq0 + i,
            "width": f.width,
            "height": f.height,
            "keypoints": f.keypoints,
            "descriptors": f.descriptors,
            "scales": f.scales,
            "angles": f.angles,
            "K": K,
            "meta": meta,
            "digest": dg,
        }
        for i, (pid, (f, K, meta, dg)) in enumerate(fresh.items())
    ]


def needs_rebuild(st: StoreState, c: StoreConfig) -> bool:
    """The rebuild policy (sofa_store.store module docstring) for a state that has a dictionary."""
    n = len(st.photos.features)
    new = n - st.built_photos
    if new >= c.rebuild_min_new and n >= c.rebuild_growth * st.built_photos:
        return True
    if len(st.recent_fit) >= c.rebuild_fit_window and np.isfinite(st.built_fit):
        recent = float(np.mean(st.recent_fit[-c.rebuild_fit_window :]))
        if recent < c.rebuild_fit_drop * st.built_fit:
            return True
    return False


def rebuild_due(st: StoreState, c: StoreConfig) -> bool:
    """The rebuild policy asks for a rebuild now (the first build once enough photos are in)."""
    if st.tree is None:
        return len(st.photos.features) >= c.min_photos_to_build
    return needs_rebuild(st, c)


def _note_fit(d: Draft, pid: str, c: StoreConfig) -> None:
    """Remember the photo's share of multi-view features for the fit rule of the policy."""
    s0, s1 = d.table.rows[pid]
    d.recent_fit.append(float(d.table.mv[s0:s1].sum()) / max(1, len(d.photos.features[pid])))
    d.recent_fit = d.recent_fit[-max(1, c.rebuild_fit_window) :]


def derive_batch(d: Draft, new: list[str], c: StoreConfig) -> tuple[WordRows, dict[str, bytes | bytearray | None]]:
    """Words and ranks of newly stored photos (in d.photos, not yet in d.table) into ``d``.
    Returns (word rows, state) to persist."""
    assert d.tree is not None
    if len(new) <= max(1, c.batch_incremental_max):
        words: WordRows = {}
        state: dict[str, bytes | bytearray | None] = {}
        for pid in new:
            w, st = ingest_derived(d, pid, c)
            words.update(w)
            state.update(st)
        return words, state
    # a burst: one quantisation of all its features, one rank solve of the whole table
    feats = d.photos.features
    leaf, dist = d.tree.quantize(np.concatenate([feats[p].descriptors for p in new]))
    words = {}
    start = 0
    for pid in new:
        n = len(feats[pid])
        rep = representatives(leaf[start : start + n], dist[start : start + n], c.word_radius_d2())
        d32 = dist[start : start + n].astype(np.float32)
        ok = np.ones(n, bool)
        d.leaf[pid], d.dist[pid], d.ok[pid] = rep, d32, ok
        words[pid] = (d.generation, rep, d32, ok)
        start += n
    d.table = build_table(d.table.ids + tuple(new), feats, d.leaf, d.ok, c.min_photos_per_word)
    full_ranks(d, c, clean=False)
    for pid in new:
        _note_fit(d, pid, c)
    d.unsaved = 0
    return words, {"sofa": sofa_bytes(d)}


def ingest_derived(d: Draft, pid: str, c: StoreConfig) -> tuple[WordRows, dict[str, bytes | bytearray | None]]:
    """Quantise a stored photo into the existing dictionary, clean its words, update the ranks
    incrementally (warm start). Returns (word rows, state) to persist: the SOFA state every
    config.sofa_persist_every ingests."""
    assert d.tree is not None
    t = d.table
    f = d.photos.features[pid]
    leaf, dist = d.tree.quantize(f.descriptors)
    rep = representatives(leaf, dist, c.word_radius_d2())
    ok = np.ones(len(rep), bool)
    p = len(t.ids)
    sel = np.flatnonzero(rep >= 0)
    w_new = rep[sel]
    # other photos' rows of the same words
    lo, hi = word_ranges(t, w_new)
    seen = hi > lo
    # geometric check of the new photo's rows against its partners
    if c.geo_check and seen.sum() >= c.geo_min_shared:
        other = np.concatenate([t.sw_rows[a:b] for a, b in zip(lo[seen], hi[seen], strict=True)])
        g_photo = np.concatenate([t.photo[other], np.full(int(seen.sum()), p)])
        g_word = np.concatenate([t.word[other], w_new[seen]])
        g_xy = np.concatenate([t.xy[other], f.keypoints[sel[seen]].astype(np.float64)])
        inl, outl, _ = geometric_votes(
            g_photo,
            g_word,
            g_xy,
            p + 1,
            min_shared=c.geo_min_shared,
            max_partners=c.geo_incr_partners,
            threshold=c.geo_threshold_px,
            max_iters=c.geo_max_iters,
            confidence=c.geo_confidence,
            min_inlier_share=c.geo_min_inlier_share,
            only=np.array([p]),
        )
        mine = slice(len(other), None)
        bad = outl[mine] > inl[mine]
        ok[sel[seen][bad]] = False
    words = {pid: (d.generation, rep, dist.astype(np.float32), ok)}
    apply(d, pid, rep, dist.astype(np.float32), ok, c)
    d.unsaved += 1
    state: dict[str, bytes | bytearray | None] = {}
    if d.unsaved >= max(1, c.sofa_persist_every):
        state["sofa"] = sofa_bytes(d)
        d.unsaved = 0
    return words, state


def apply(d: Draft, pid: str, rep: np.ndarray, dist: np.ndarray, ok: np.ndarray, c: StoreConfig) -> None:
    """Append a photo's word observations (leaf rep (N,), dist (N,), ok (N,)) and update the
    ranks incrementally (warm start)."""
    f = d.photos.features[pid]
    sel = np.flatnonzero((rep >= 0) & ok)
    d.leaf[pid], d.dist[pid], d.ok[pid] = rep, dist, ok
    d.table = append_photo(d.table, pid, sel, rep[sel], f, c.min_photos_per_word)
    update_ranks_incremental(d, pid, c)
    _note_fit(d, pid, c)
