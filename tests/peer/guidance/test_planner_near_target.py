"""Near the target, its own loose transfer leads, not a word on B_T's side (synthetic ground truth).

A facade crowd (simulations.store_synth): 20 store photos, Bob's view is a 21st photo and P_T the
scene point nearest its centre. The rank box is empty and B_T's x rank says "turn right" (as when
Bob stands at the target and the ranks are noisy); the target's lines are held to a precision they
cannot reach, so no final answer comes. The planner must then give the target's own transfer as
the intermediate point; a word to the right of the view (the side fallback) sent Bob away from a
target he was looking at (herz-jesus case 8, park1 pair 8: centred on it, sent 30 deg off, back).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from peer.config import GuidanceConfig
from peer.guidance.planner import StepPlanner
from simulations.store_synth import make_scene


def test_near_the_target_its_loose_transfer_beats_a_word_on_its_side(tmp_path):
    from sofa_store import Store, StoreConfig

    sc = make_scene(n_photos=21, n_points=3000, max_features=1500, seed=3)
    store = Store(str(tmp_path / "s.db"), StoreConfig(min_photos_to_build=20))
    try:
        for pid, f in zip(sc.ids[:20], sc.features[:20], strict=True):
            store.add_photo(pid, f)
        view, cam = sc.features[20], sc.cameras[20]
        w, h = view.width, view.height
        px, z = cam.project(sc.points)
        p_t = int(np.argmin(np.where(z > 0, np.hypot(px[:, 0] - w / 2, px[:, 1] - h / 2), np.inf)))
        X = sc.points[p_t : p_t + 1]
        truth = cam.project(X)[0][0]
        targets = {}
        for pid, c in zip(sc.ids[:20], sc.cameras[:20], strict=True):
            q, d = c.project(X)
            if d[0] > 0 and 0 <= q[0, 0] < w and 0 <= q[0, 1] < h:
                targets[pid] = (q[0], 0.9)  # carried, not exact (an exact one is found in the view directly)
        assert len(targets) >= 3
        vw = np.asarray(store.quantize(view), np.int64)
        rx, ry = store.rank_of(vw[vw >= 0])
        alpha, alpha_p = float(np.nanmedian(rx)), float(np.nanmedian(ry))
        ranks = (min(alpha + 0.3, 1.0), alpha_p)  # B_T "to the right": the ranks are wrong here
        loose = replace(GuidanceConfig(), max_final_sigma=1e-6, max_final_sigma_rel=1e-6, rank_margin=-1.0)
        r = StepPlanner(store, targets, ranks, loose).step(view)
        assert r.status == "intermediate" and not r.final and r.extra.get("weak")
        assert np.linalg.norm(r.point - truth) < 0.03 * w
        # the same step with the target's lines precise enough: the final answer, at the truth
        f = StepPlanner(store, targets, ranks, replace(loose, max_final_sigma=0.03)).step(view)
        assert f.final and np.linalg.norm(f.point - truth) < 0.03 * w
    finally:
        store.close()


def test_a_split_side_vote_is_not_a_final_answer():
    """Supports that disagree on in front / behind give no final answer (far to the side the two are
    opposite turns); a one-sided vote, or none at all (0: nothing could tell), does not block it."""
    from peer.geometry.ept import transfer_point
    from peer.guidance.planner import _split_side
    from peer.guidance.support import SupportedPoint

    lines = np.array([[1.0, 0.0, -100.0], [0.0, 1.0, -50.0], [0.7071, 0.7071, -106.07]])
    t = transfer_point(lines)
    cfg = GuidanceConfig()

    def sp(vote):
        return SupportedPoint(t, ["a", "b", "c"], lines, np.zeros((0, 3)), ["a", "b", "c"], behind=vote < 0,
                              side_vote=vote)

    assert _split_side(sp(-0.09), cfg) and _split_side(sp(0.3), cfg)
    assert not _split_side(sp(0.95), cfg) and not _split_side(sp(-0.8), cfg) and not _split_side(sp(0.0), cfg)
    assert not _split_side(sp(-0.09), replace(cfg, final_min_side_vote=0.0))
