"""Scalable rank aggregation: robust sparse least squares on per-photo positions.

Each photo p sees word w at normalised position u = x / width (or y / height). Model: the
photo maps the global coordinate r_w of a word affinely into its own frame,

    u_pw = s_p * r_w + b_p        (s_p > 0 scale, b_p offset; one (s, b) per photo and axis)

which is least squares on per-photo position differences (u_pi - u_pj = s_p (r_i - r_j)),
HodgeRank-like but with each photo's zoom. Solved by alternation: with the scales fixed, r and
b come from one sparse least-squares problem (scipy lsqr, warm-started); with r fixed, each
photo's (s, b) is a closed-form weighted line fit. Huber IRLS weights make it robust to wrong
word observations. The global order is the order of r. A new photo warm-starts from the
previous solution: only its (s, b) and the coordinates of its words are updated
(``add_photo``), which costs O(observations of its words).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

_MAD = 1.4826


@dataclass
class LsqSolution:
    r: np.ndarray  # (W,) global coordinate of each word (compact index), arbitrary gauge
    s: np.ndarray  # (P,) scale of each photo (> 0)
    b: np.ndarray  # (P,) offset of each photo
    weight: np.ndarray  # (M,) robust weight of each observation in [0, 1]
    sigma: float  # robust residual scale (normalised photo units)

    def residuals(self, word: np.ndarray, photo: np.ndarray, u: np.ndarray) -> np.ndarray:
        return u - (self.s[photo] * self.r[word] + self.b[photo])


def _huber(e: np.ndarray, sigma: float, c: float) -> np.ndarray:
    a = np.abs(e)
    t = c * max(sigma, 1e-9)
    return np.where(a <= t, 1.0, t / np.maximum(a, 1e-300))


def _robust_sigma(e: np.ndarray) -> float:
    if len(e) == 0:
        return 1.0
    return float(_MAD * np.median(np.abs(e - np.median(e)))) + 1e-6


def _fit_photos(
    word: np.ndarray,
    photo: np.ndarray,
    u: np.ndarray,
    r: np.ndarray,
    w: np.ndarray,
    n_photos: int,
    s_old: np.ndarray,
    b_old: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed-form weighted line fit u ~ s r + b per photo; keeps the old values when degenerate.
    word, photo, u, w: (M,) observations; r: (W,); s_old, b_old: (n_photos,). Returns (s, b)."""
    rv = r[word]
    sw = np.bincount(photo, w, n_photos)
    sr = np.bincount(photo, w * rv, n_photos)
    su = np.bincount(photo, w * u, n_photos)
    srr = np.bincount(photo, w * rv * rv, n_photos)
    sru = np.bincount(photo, w * rv * u, n_photos)
    with np.errstate(invalid="ignore", divide="ignore"):
        mr = sr / sw
        mu = su / sw
        var = srr / sw - mr * mr
        cov = sru / sw - mr * mu
        s = cov / var
    ok = (sw > 0) & (var > 1e-10) & np.isfinite(s)
    s_new = np.where(ok, s, s_old)
    # photos are never mirrored: keep scales positive and within a sane range of the typical one
    med = float(np.median(s_new[ok])) if ok.any() else 1.0
    med = med if med > 0 else 1.0
    s_new = np.clip(s_new, 0.1 * med, 10.0 * med)
    b_new = np.where(sw > 0, mu - s_new * np.nan_to_num(mr), b_old)
    return s_new, b_new


def _fit_words(
    word: np.ndarray,
    photo: np.ndarray,
    u: np.ndarray,
    s: np.ndarray,
    b: np.ndarray,
    w: np.ndarray,
    n_words: int,
    r_old: np.ndarray,
) -> np.ndarray:
    """Closed-form weighted least squares of each word's coordinate with the photos fixed."""
    sp_ = s[photo]
    num = np.bincount(word, w * sp_ * (u - b[photo]), n_words)
    den = np.bincount(word, w * sp_ * sp_, n_words)
    return np.where(den > 0, num / np.maximum(den, 1e-300), r_old)


def _solve_rb(
    word: np.ndarray,
    photo: np.ndarray,
    u: np.ndarray,
    s: np.ndarray,
    w: np.ndarray,
    n_words: int,
    n_photos: int,
    x0: np.ndarray | None,
    iter_lim: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Weighted least squares for (r, b) with the scales fixed, solved exactly.

    The words are eliminated in closed form (each r_w is a weighted mean given the offsets),
    leaving the (P, P) normal equations of the photo offsets (the Schur complement, sparse:
    photo pairs sharing words), solved directly by SuperLU. A tiny ridge fixes the gauge of
    each connected component. Iterative lsqr converged far too slowly on long chains of photos
    (a panorama of 1000 photos), a direct solve does not care. x0 and iter_lim are unused
    (kept for the warm-start signature)."""
    del x0, iter_lim
    sp_ = s[photo]
    a_w = np.bincount(word, w * sp_ * sp_, n_words)  # diagonal of the word block
    inv_a = np.where(a_w > 0, 1.0 / np.maximum(a_w, 1e-300), 0.0)
    # normal equations of  sqrt(w) (s r_w + b_p - u) = 0
    #   word block  A = diag(a_w), cross block B[w, p] = sum w s, photo block D = diag(sum w)
    B = sp.csr_matrix((w * sp_, (word, photo)), shape=(n_words, n_photos))
    d_p = np.bincount(photo, w, n_photos)
    g_w = np.bincount(word, w * sp_ * u, n_words)
    g_p = np.bincount(photo, w * u, n_photos)
    # float64 named: with no observation d_p is bincount's int64 and diags() warns (FutureWarning)
    S = sp.diags(d_p, dtype=np.float64) - B.T @ sp.diags(inv_a) @ B
    rhs = g_p - B.T @ (inv_a * g_w)
    ridge = 1e-8 * max(1.0, float(d_p.max()) if len(d_p) else 1.0)
    S = (S + sp.identity(n_photos) * ridge).tocsc()
    b = spsolve(S, rhs)
    b = np.atleast_1d(np.asarray(b, np.float64))
    r = inv_a * (g_w - B @ b)
    return r, b


def _gauge(r: np.ndarray, s: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fix the free affine gauge: r has mean 0 and std 1."""
    if len(r) < 2:
        return r, s, b
    m = float(r.mean())
    sd = float(r.std()) or 1.0
    return (r - m) / sd, s * sd, b + s * m


def solve(
    word: np.ndarray,
    photo: np.ndarray,
    u: np.ndarray,
    n_words: int,
    n_photos: int,
    *,
    rounds: int = 8,
    huber: float = 1.5,
    iter_lim: int = 300,
    init: LsqSolution | None = None,
    polish_every: int = 2,
) -> LsqSolution:
    """Aggregate one axis. word, photo: (M,) int64 compact indices; u: (M,) positions in [0, 1].

    Rounds alternate closed-form photo fits and word fits (cheap, O(M)); every
    ``polish_every``-th round the words and offsets are solved jointly by lsqr instead.
    Returns the solution; ``np.argsort(sol.r)`` is the global order (leftmost first)."""
    word = np.asarray(word, np.int64)
    photo = np.asarray(photo, np.int64)
    u = np.asarray(u, np.float64)
    M = len(u)
    w = np.ones(M)
    if init is not None and len(init.r) == n_words and len(init.s) == n_photos:
        r, s, b = init.r.copy(), init.s.copy(), init.b.copy()
    else:
        s = np.ones(n_photos)
        r, b = _solve_rb(word, photo, u, s, w, n_words, n_photos, None, iter_lim)
    sigma = 1.0
    for k in range(rounds):
        s, b = _fit_photos(word, photo, u, r, w, n_photos, s, b)
        r, s, b = _gauge(r, s, b)
        if polish_every and (k + 1) % polish_every == 0:
            # global coupling (offsets along chains of photos) needs the joint solve
            r, b = _solve_rb(word, photo, u, s, w, n_words, n_photos, np.concatenate([r, b]), iter_lim)
        else:
            r = _fit_words(word, photo, u, s, b, w, n_words, r)
        r, s, b = _gauge(r, s, b)
        e = u - (s[photo] * r[word] + b[photo])
        sigma = _robust_sigma(e)
        w = _huber(e, sigma, huber)
    return LsqSolution(r=r, s=s, b=b, weight=w, sigma=sigma)


def add_photo(
    sol: LsqSolution,
    word: np.ndarray,
    photo: np.ndarray,
    u: np.ndarray,
    new_photo: int,
    n_words: int,
    *,
    rounds: int = 3,
    huber: float = 1.5,
) -> LsqSolution:
    """Warm start for one new photo (index ``new_photo``, may equal len(sol.s)).

    word/photo/u: the observations of every word the new photo sees (all photos' rows of those
    words, including the new photo's). Words with index >= len(sol.r) are new (first seen in
    two photos now). Only the new photo's (s, b) and those words' r change.
    """
    r = np.concatenate([sol.r, np.full(max(0, n_words - len(sol.r)), np.nan)])
    n_p = max(len(sol.s), new_photo + 1)
    s = np.concatenate([sol.s, np.full(n_p - len(sol.s), np.nan)])
    b = np.concatenate([sol.b, np.full(n_p - len(sol.b), np.nan)])
    word = np.asarray(word, np.int64)
    photo = np.asarray(photo, np.int64)
    u = np.asarray(u, np.float64)
    mine = photo == new_photo
    sig = sol.sigma
    for it in range(rounds):
        known = mine & np.isfinite(r[word])
        if known.sum() >= 2:
            e0 = None
            if it > 0 or np.isfinite(s[new_photo]):
                e0 = u[known] - (s[new_photo] * r[word[known]] + b[new_photo])
            w = np.ones(int(known.sum())) if e0 is None else _huber(e0, sig, huber)
            pk = np.zeros(int(known.sum()), np.int64)
            s0 = np.array([np.nan_to_num(s[new_photo], nan=float(np.nanmedian(sol.s)) if len(sol.s) else 1.0)])
            b0 = np.array([np.nan_to_num(b[new_photo], nan=0.0)])
            sn, bn = _fit_photos(np.arange(int(known.sum())), pk, u[known], r[word[known]], w, 1, s0, b0)
            # a line fit with very few points is unreliable: pull the scale to the typical one
            s[new_photo], b[new_photo] = sn[0], bn[0]
        elif not np.isfinite(s[new_photo]):
            # nothing known: place the photo with the typical scale, its words get relative positions
            s[new_photo] = float(np.median(sol.s)) if len(sol.s) else 1.0
            b[new_photo] = 0.0
        # update the coordinates of the words the photo sees from all their observations
        ok = np.isfinite(s[photo]) & np.isfinite(b[photo])
        e = u - (s[photo] * np.nan_to_num(r[word]) + b[photo])
        w = np.where(np.isfinite(r[word]), _huber(e, sig, huber), 1.0) * ok
        sw = s[photo] ** 2 * w
        num = np.bincount(word, np.where(ok, w * s[photo] * (u - b[photo]), 0.0), n_words)
        den = np.bincount(word, np.where(ok, sw, 0.0), n_words)
        touched = den > 0
        r[touched] = num[touched] / den[touched]
    r = np.where(np.isfinite(r), r, 0.0)
    weight = sol.weight
    return LsqSolution(r=r, s=np.nan_to_num(s, nan=1.0), b=np.nan_to_num(b), weight=weight, sigma=sig)
