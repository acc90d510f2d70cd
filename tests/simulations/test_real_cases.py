"""Held-out guide cases made from a set with ground-truth cameras and a COLMAP model (lund-door):
the format guide_cases.py reads, checked against the set's ground truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from simulations.real_cases import CaseGenConfig, make_guide_cases, read_colmap
from simulations.real_eval import load_cameras, triangulate


def test_lund_door_cases_hold_the_truth(shared_data, tmp_path):
    root = shared_data / "lund-door"
    if not (root / "colmap_ground_truth" / "points3D.txt").is_file():
        pytest.skip("lund-door's COLMAP model not found")
    cases = make_guide_cases(root, tmp_path, CaseGenConfig(cases=3, seed=0))
    assert len(cases) == 3
    assert make_guide_cases(root, tmp_path / "again", CaseGenConfig(cases=3, seed=0)) == cases  # seeded
    cams, img_dir = load_cameras(root)
    for i, case in enumerate(cases):
        d = tmp_path / f"case_{i:02d}"
        assert json.loads((d / "case.json").read_text()) == case
        w, h = case["initial_size"]
        A, B = cv2.imread(str(img_dir / case["initial_photo"])), cv2.imread(str(img_dir / case["destination_photo"]))
        first, dest = cv2.imread(str(d / "initial.jpg")), cv2.imread(str(d / "destination.jpg"))
        assert first.shape[:2] == (h, w) and dest.shape[:2] == (h, w)
        # the crops are where the case says: found in their photos, K shifted by the crop's offset
        oa = np.array(cv2.minMaxLoc(cv2.matchTemplate(A, first, cv2.TM_SQDIFF))[2], float)
        ob = np.array(cv2.minMaxLoc(cv2.matchTemplate(B, dest, cv2.TM_SQDIFF))[2], float)
        ca, cb = cams[case["initial_photo"]], cams[case["destination_photo"]]
        assert np.allclose(np.asarray(case["initial_K"])[:2, 2], ca.K[:2, 2] - oa)
        # the truth and the target are one scene point: triangulated from them, it projects into a
        # third photo of the model within a few px of that photo's own observation (lens distortion)
        X = triangulate([ca, cb], [np.asarray(case["truth"]) + oa, np.asarray(case["target"]) + ob])
        names, pts2d, points, _k = read_colmap(root / "colmap_ground_truth")
        best = min(points, key=lambda p: np.linalg.norm(p[0] - X))
        assert np.linalg.norm(best[0] - X) < 0.01 * np.linalg.norm(ca.center - X)
        third = [(i, j) for i, j in best[2] if names[i] not in (case["initial_photo"], case["destination_photo"])]
        iid, j = third[0]
        px = cams[names[iid]].project(X[None])[0][0]
        assert np.linalg.norm(px - pts2d[iid][j]) < 8.0
        # Bob does not see it at first: at least a view width (or height) from his view's centre
        dx, dy = np.abs(np.asarray(case["truth"]) - [w / 2, h / 2])
        assert dx >= w or dy >= h
