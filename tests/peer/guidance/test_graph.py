"""The photo-overlap graph (peer.guidance.graph): hops along a chain of overlapping photos."""

from __future__ import annotations

import numpy as np

from peer.guidance.graph import lookup, photo_hops, shared_words, spread_order, widest_paths, word_hops


def _chain():
    # photos a - b - c - d: neighbours share 6 words, a and d share 2 (chance matches), e is alone
    words = {
        "a": np.r_[np.arange(0, 10), -1],
        "b": np.arange(4, 20),
        "c": np.arange(14, 30),
        "d": np.r_[np.arange(24, 34), 0, 1],
        "e": np.arange(100, 110),
    }
    return words


def test_shared_counts_and_hops():
    words = _chain()
    ids, A = shared_words(words)
    assert ids == ["a", "b", "c", "d", "e"]
    assert A[0, 1] == 6 and A[1, 2] == 6 and A[2, 3] == 6 and A[0, 3] == 2 and A[0, 0] == 0 and A[4].sum() == 0
    hops = photo_hops(ids, A, ["a"], min_shared=5)
    assert hops == {"a": 0, "b": 1, "c": 2, "d": 3}  # the 2 chance words do not make a shortcut; e unreachable
    assert photo_hops(ids, A, ["a"], min_shared=2)["d"] == 1


def test_word_hops_take_the_nearest_photo():
    words = _chain()
    ids, A = shared_words(words)
    table = word_hops(words, photo_hops(ids, A, ["d"], min_shared=5))
    h = lookup(table, np.array([0, 5, 15, 25, 105, 999]))
    # word 0 is in a (3 hops) and in d (0 hops); 5 in a, b (b: 2); 15 in b, c (c: 1); 25 in c, d
    assert h.tolist() == [0.0, 2.0, 1.0, 0.0, np.inf, np.inf]


def test_spread_order_follows_chains_of_overlap():
    """Candidates for the target grow from I_d along shared words: a photo two overlaps away comes
    before photos sharing nothing with anything taken (an order by words shared with I_d alone put
    those first, in id order)."""
    ids = ["a", "b", "c", "d", "e", "f"]
    S = np.zeros((6, 6), int)
    for i, j, n in [(0, 1, 30), (1, 2, 25), (2, 3, 20), (4, 5, 3)]:
        S[i, j] = S[j, i] = n
    seeds = {"a": 100.0, "b": 30.0}
    assert spread_order(ids, S, seeds, 4) == ["a", "b", "c", "d"]
    assert spread_order(ids, S, seeds, 6)[:4] == ["a", "b", "c", "d"]
    assert spread_order(ids, S, {}, 2) == ["a", "b"]  # no seeds: id order, then the strongest tie


def test_widest_paths_take_the_best_overlapping_way():
    """The target is carried on to a photo along the path whose weakest overlap is strongest: a-b-c-d
    (weakest 20 shared words) beats the direct a-d (4 chance words); a photo no edge reaches is left
    out, as are the sources."""
    ids = ["a", "b", "c", "d", "e"]
    S = np.zeros((5, 5), int)
    for i, j, n in [(0, 1, 30), (1, 2, 25), (2, 3, 20), (0, 3, 4), (1, 3, 12)]:
        S[i, j] = S[j, i] = n
    got = widest_paths(ids, S, ["a"], ["d", "e", "a"])
    assert got == {"d": ["b", "c", "d"]}
    assert widest_paths(ids, S, ["a"], ["d"], min_shared=21) == {}  # no path of edges with >= 21 words
    assert widest_paths(ids, S, ["a", "c"], ["d"]) == {"d": ["d"]}  # from the nearest source
