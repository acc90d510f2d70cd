"""The observation table (sofa_store.state.ObservationTable): built from per-photo word rows, or
extended by one photo. Pure: arrays in, a new table out (the input table is never changed)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from sofa_store.features import Features
from sofa_store.state import EMPTY_TABLE, ColumnBuffers, ObservationTable
from sofa_store.words import multi_view_mask


def build_table(
    ids: Sequence[str],
    features: Mapping[str, Features],
    leaf: Mapping[str, np.ndarray],
    ok: Mapping[str, np.ndarray],
    min_photos: int,
) -> ObservationTable:
    """The table of the photos ``ids`` (in that order): one row per feature with a leaf (>= 0)
    that cleaning kept. leaf/ok: per photo (N,) arrays; min_photos: config.min_photos_per_word."""
    ids = tuple(ids)
    parts = []
    rows: dict[str, tuple[int, int]] = {}
    start = 0
    for i, pid in enumerate(ids):
        f = features[pid]
        sel = np.flatnonzero((leaf[pid] >= 0) & ok[pid])
        parts.append((i, sel, leaf[pid][sel], f.keypoints[sel].astype(np.float64), (f.width, f.height)))
        rows[pid] = (start, start + len(sel))
        start += len(sel)
    t = EMPTY_TABLE
    photo, feat, word, xy, size = t.photo, t.feat, t.word, t.xy, t.size
    if parts:
        photo = np.concatenate([np.full(len(p[1]), p[0], np.int64) for p in parts])
        feat = np.concatenate([p[1] for p in parts]).astype(np.int64)
        word = np.concatenate([p[2] for p in parts]).astype(np.int64)
        xy = np.concatenate([p[3] for p in parts]).reshape(-1, 2)
        size = np.concatenate([np.tile(np.array(p[4], np.float64), (len(p[1]), 1)) for p in parts])
    mv = multi_view_mask(photo, word, np.ones(len(word), bool), min_photos)
    sw_rows = np.argsort(word, kind="stable")
    return ObservationTable(
        ids, {p: i for i, p in enumerate(ids)}, rows, photo, feat, word, xy, size, mv, word[sw_rows], sw_rows
    )


def append_photo(
    t: ObservationTable, pid: str, sel: np.ndarray, w_new: np.ndarray, f: Features, min_photos: int
) -> ObservationTable:
    """``t`` with photo ``pid`` appended: its features ``sel`` (K,) carry words ``w_new`` (K,).
    The word index stays sorted; rows of words that become multi-view by it are marked so."""
    p = len(t.ids)
    start = len(t.word)
    new_rows = np.arange(start, start + len(sel))
    # np.insert keeps the given order for equal positions: insert in word order, or two new
    # words falling into one gap would leave the index unsorted (wrong rows, KeyError later)
    by_word = np.argsort(w_new, kind="stable")
    pos = np.searchsorted(t.sw_words, w_new[by_word], "right")
    sw_words = np.insert(t.sw_words, pos, w_new[by_word])
    sw_rows = np.insert(t.sw_rows, pos, new_rows[by_word])
    # multi-view status of the new rows and of the rows they join
    lo = np.searchsorted(sw_words, w_new, "left")
    hi = np.searchsorted(sw_words, w_new, "right")
    mv_new = (hi - lo) >= min_photos
    mv = np.concatenate([t.mv, mv_new])  # a new array: marking the joined rows below is ours to do
    if mv_new.any():
        joined = np.concatenate([sw_rows[a:b] for a, b in zip(lo[mv_new], hi[mv_new], strict=True)])
        mv[joined] = True
    buf, cols = _append_columns(
        t,
        {
            "photo": np.full(len(sel), p, np.int64),
            "feat": sel.astype(np.int64),
            "word": w_new.astype(np.int64),
            "xy": f.keypoints[sel].astype(np.float64),
            "size": np.tile([float(f.width), float(f.height)], (len(sel), 1)),
        },
    )
    return ObservationTable(
        t.ids + (pid,),
        {**t.pidx, pid: p},
        {**t.rows, pid: (start, start + len(sel))},
        cols["photo"],
        cols["feat"],
        cols["word"],
        cols["xy"],
        cols["size"],
        mv,
        sw_words,
        sw_rows,
        buf,
    )


APPEND_GROWTH = 1.25  # column buffers grow by this factor when full (amortised O(rows added) appends)


def _append_columns(t: ObservationTable, new: dict[str, np.ndarray]) -> tuple[ColumnBuffers, dict[str, np.ndarray]]:
    """The columns of ``t`` with the rows ``new`` (name -> (k, ...)) appended, as views of column
    buffers: ``t``'s own when ``t`` ends where they are used up to and they have room (nothing of
    ``t`` is copied or changed: the rows go past its end), else new ones (``t``'s rows copied once,
    room for APPEND_GROWTH times as many). Copying every column at every photo was the cost of an
    incremental photo in a large store (~70 bytes per observation of the whole store)."""
    n0 = len(t.word)
    k = len(new["word"])
    buf = t.buffers
    if buf is None or buf.used != n0 or len(buf.cols["word"]) < n0 + k:
        cap = max(n0 + k, int(APPEND_GROWTH * (n0 + k)) + 256)
        cols = {}
        for name, add in new.items():
            old = getattr(t, name)
            a = np.empty((cap, *add.shape[1:]), add.dtype)
            a[:n0] = old
            cols[name] = a
        buf = ColumnBuffers(cols, n0)
    out = {}
    for name, add in new.items():
        a = buf.cols[name]
        a[n0 : n0 + k] = add
        out[name] = a[: n0 + k]
    buf.used = n0 + k
    return buf, out


def mv_rows(t: ObservationTable, pid: str) -> np.ndarray:
    """Rows (K,) of the photo's multi-view observations (empty for a photo not in the table)."""
    if pid not in t.rows:
        return np.zeros(0, np.int64)
    s0, s1 = t.rows[pid]
    return np.arange(s0, s1)[t.mv[s0:s1]]


def word_ranges(t: ObservationTable, words: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (K,) each: the rows of word k are t.sw_rows[lo[k]:hi[k]]."""
    return np.searchsorted(t.sw_words, words, "left"), np.searchsorted(t.sw_words, words, "right")
