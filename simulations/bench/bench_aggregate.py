"""Rank aggregation: the paper's Markov chain (reference, §3.3.2) vs robust sparse least squares.

Same inputs for both: W words on a line (true coordinate = order), photos that each see a
window of ~150 consecutive words at a random zoom and offset, pixel noise, and 5% wrong
observations (a word placed at a random position of the photo). Prints time and Kendall
distance (vs the true order, and photo-vs-global) at 1k, 5k and 20k words; the reference
stops at a time limit and is reported as such (its unfinished tail is ordered by the last
stationary vector). Ratio = reference time / least-squares time (a lower bound when stopped).

    python -m simulations.bench bench_aggregate      (or: python -m simulations.bench.bench_aggregate)
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from sofa_store import aggregate_lsq as lsq  # noqa: E402
from sofa_store.aggregate_markov import markov_order  # noqa: E402
from sofa_store.kendall import discordant_share, mean_photo_distance  # noqa: E402


def make_inputs(n_words: int, per_photo: int = 150, coverage: int = 8, outliers: float = 0.05, seed: int = 0):
    """(word (M,), photo (M,), u (M,) in [0,1], n_photos, true position of each word (W,))."""
    rng = np.random.default_rng(seed)
    n_photos = max(2, n_words * coverage // per_photo)
    words, photos, us = [], [], []
    for p in range(n_photos):
        span = int(rng.integers(per_photo // 2, per_photo * 2))
        # photos spread evenly along the line (jittered) so the whole line is connected
        centre = (p + 0.5) / n_photos * n_words + rng.uniform(-0.25, 0.25) * span
        start = int(np.clip(centre - span / 2, 0, max(0, n_words - span)))
        cand = np.arange(start, min(n_words, start + span))
        w = np.sort(rng.choice(cand, min(len(cand), per_photo), replace=False))
        zoom = rng.uniform(0.7, 1.4)
        u = (w - start) / span * zoom + rng.uniform(-0.1, 0.1) + rng.normal(0, 0.003, len(w))
        bad = rng.random(len(w)) < outliers
        u[bad] = rng.uniform(u.min(), u.max(), int(bad.sum()))
        words.append(w)
        photos.append(np.full(len(w), p))
        us.append(u)
    # word labels are shuffled so that no order can be read off the indices; truth[label] = position
    label = rng.permutation(n_words)
    truth = np.empty(n_words)
    truth[label] = np.arange(n_words)
    return label[np.concatenate(words)], np.concatenate(photos), np.concatenate(us), n_photos, truth


def _kendalls(order_score: np.ndarray, word, photo, u, n_words, true_pos) -> tuple[float, float]:
    seen = np.bincount(word, minlength=n_words) >= 2  # like the store: multi-view words only
    truth = discordant_share(order_score[seen], true_pos[seen])
    photo_vs_global = mean_photo_distance(photo, u, order_score[word])
    return truth, photo_vs_global


def run(n_words: int, time_limit_s: float) -> dict:
    word, photo, u, P, true_pos = make_inputs(n_words)
    t0 = time.perf_counter()
    sol = lsq.solve(word, photo, u, n_words, P)
    t_lsq = time.perf_counter() - t0
    k_lsq = _kendalls(sol.r, word, photo, u, n_words, true_pos)
    res = markov_order(word, photo, u, n_words, time_limit_s=time_limit_s)
    score = np.empty(n_words)
    score[res.order] = np.arange(n_words)
    k_mk = _kendalls(score, word, photo, u, n_words, true_pos)
    return {
        "words": n_words,
        "photos": P,
        "observations": len(word),
        "lsq_s": t_lsq,
        "lsq_kendall_truth": k_lsq[0],
        "lsq_kendall_photo": k_lsq[1],
        "markov_s": res.seconds,
        "markov_finished": res.finished,
        "markov_removed": res.removed,
        "markov_kendall_truth": k_mk[0],
        "markov_kendall_photo": k_mk[1],
        "ratio": res.seconds / max(t_lsq, 1e-9),
    }


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    args = [a for a in args if not a.startswith("bench_")]  # `python -m simulations.bench bench_aggregate`
    limit = float(args[0]) if args else 60.0
    print(f"rank aggregation, Markov reference (time limit {limit:.0f} s) vs robust sparse LSQ (default)")
    print(
        f"{'words':>6} {'photos':>6} {'LSQ s':>7} {'K truth':>8} {'K photo':>8} | {'Markov s':>8} "
        f"{'done':>9} {'K truth':>8} {'K photo':>8} | {'ratio':>7}"
    )
    for n in (1000, 5000, 20000):
        r = run(n, limit)
        done = "yes" if r["markov_finished"] else f"{r['markov_removed']}/{n}"
        lb = "" if r["markov_finished"] else " (>=)"
        print(
            f"{n:>6} {r['photos']:>6} {r['lsq_s']:>7.3f} {r['lsq_kendall_truth']:>8.4f} "
            f"{r['lsq_kendall_photo']:>8.4f} | {r['markov_s']:>8.1f} {done:>9} {r['markov_kendall_truth']:>8.4f} "
            f"{r['markov_kendall_photo']:>8.4f} | {r['ratio']:>7.0f}x{lb}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
