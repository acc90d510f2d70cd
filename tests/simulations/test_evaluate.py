"""Experiment 1: the success test is the true projection of P_T in the centre region of the final view."""

from __future__ import annotations

import numpy as np
import pytest

from peer.config import OverlayConfig
from peer.geometry.camera import Camera
from simulations.evaluate import target_centred, target_offset


def _cam(w: int = 1280, h: int = 720) -> Camera:
    K = np.array([[1000.0, 0, w / 2], [0, 1000.0, h / 2], [0, 0, 1]])
    return Camera(K, np.eye(3), np.zeros(3), w, h)


def test_success_region_is_the_central_fifth():
    cam = _cam()
    assert OverlayConfig().centre_fraction == 0.2
    z = 10.0
    # |x - W/2| <= 0.1 W = 128 px; at depth 10 m and f = 1000 px that is 1.28 m
    assert target_centred(cam, np.array([1.27, 0.0, z]))
    assert not target_centred(cam, np.array([1.29, 0.0, z]))
    # |y - H/2| <= 0.1 H = 72 px -> 0.72 m
    assert target_centred(cam, np.array([0.0, -0.71, z]))
    assert not target_centred(cam, np.array([0.0, 0.73, z]))
    assert not target_centred(cam, np.array([0.0, 0.0, -z]))  # behind the camera
    assert target_offset(cam, np.array([1.28, 0.0, z])) == pytest.approx(0.1)


@pytest.mark.slow
def test_small_evaluation_writes_report_strips_and_success_from_ground_truth(tmp_path):
    import json

    import cv2

    from simulations.evaluate import EvalConfig, evaluate
    from simulations.pairs import Pair, PairConfig
    from simulations.user import UserConfig

    cfg = EvalConfig(
        n_pairs=2,
        seed=0,
        photos=30,
        strips=1,
        user=UserConfig(max_frames=60, max_captures=3),
        pairs=PairConfig(n_pairs=2, n_large=1, n_occluded=0, n_seats=16),
    )
    results = evaluate(["park1"], tmp_path, cfg)
    report = (tmp_path / "report.md").read_text()
    assert "| park1 | 30 |" in report  # the Table 1 row
    strip = cv2.imread(str(tmp_path / "park1" / "strip_00.png"))
    assert strip is not None and strip.shape[1] == 5 * 320 + 4 * 4  # five panels side by side
    doc = json.loads((tmp_path / "results.json").read_text())
    scene = doc["scenes"][0]
    stored = json.loads((tmp_path / "park1" / "pairs.json").read_text())
    pairs = {p.index: p for p in (Pair.from_json(d) for d in stored)}
    assert len(scene["pairs_detail"]) == 2
    # Recompute each run's success from ground truth: P_T's true projection in the final view's centre.
    recomputed = []
    for row in scene["pairs_detail"]:
        final = Camera.from_json(row["final_camera"])
        centred = target_centred(final, pairs[row["index"]].target_array)
        assert centred == row["centred"]
        recomputed.append(bool(centred and row["outcome"] == "success"))
        assert recomputed[-1] == row["success"]
    assert scene["successes"] == sum(recomputed)
    assert results[0].success_rate == pytest.approx(np.mean(recomputed))
    # A quick rerun on chosen pairs reuses that store (same photos, same world code) and runs only them.
    import shutil
    from dataclasses import replace

    rerun = tmp_path / "rerun"
    (rerun / "park1").mkdir(parents=True)
    for name in ("store.sqlite", "world_tag.txt", "store_tag.txt"):
        shutil.copy(tmp_path / "park1" / name, rerun / "park1" / name)
    reused = evaluate(["park1"], rerun, replace(cfg, only_pairs=(1,), reuse_store=True))
    assert np.isnan(reused[0].dictionary_seconds)  # no dictionary built: the earlier store served
    assert [r.index for r in reused[0].pairs] == [1]
    assert reused[0].pairs[0].outcome == next(r for r in results[0].pairs if r.index == 1).outcome
    with pytest.raises(ValueError, match="no pair"):
        evaluate(["park1"], rerun, replace(cfg, only_pairs=(7,), reuse_store=True))
