"""Linking stops early once the target's first lines pin it down (GuidanceConfig.early_final_sigma):
same final answer against ground truth (herz-jesus case 00), fewer photos linked."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from peer.config import GuidanceConfig
from peer.features import extract_features, read_image
from peer.guidance import GuidanceSession

pytestmark = pytest.mark.realdata
STORE_PHOTOS = ("0005.jpg", "0006.jpg", "0007.jpg", "0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg",
                "0013.jpg", "0024.jpg")
W, H = 614, 408
X0, Y0 = 922, 308  # Bob's view initial.jpg is 0011.jpg[308:716, 922:1536]


def test_early_stop_links_fewer_photos_same_answer(shared_data):
    from sofa_store import Store, StoreConfig

    hj = shared_data / "herz-jesus-p25"
    case = json.loads((hj / "guide-cases" / "case_00" / "case.json").read_text())
    dest = read_image(hj / "guide-cases" / "case_00" / "destination.jpg")
    full = read_image(hj / "images" / "0011.jpg")
    view = np.ascontiguousarray(full[Y0:Y0 + H, X0:X0 + W])
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(STORE_PHOTOS)))
    try:
        for name in STORE_PHOTOS:
            store.add_photo(name, extract_features(read_image(hj / "images" / name)))
        truth = np.array(case["truth"])
        base = GuidanceConfig()
        out = {}
        for sigma in (0.0, 0.03):
            cfg = dataclasses.replace(base, early_final_sigma=sigma)
            r = GuidanceSession(store, view, None, dest, tuple(case["target"]), config=cfg).step_result
            assert r.final and np.linalg.norm(r.point - truth) < 0.05 * W
            out[sigma] = r
        assert out[0.03].extra["linked"] < out[0.0].extra["linked"]
        assert out[0.03].extra.get("early_stop", 0) >= base.min_final_support
        assert np.linalg.norm(out[0.03].point - out[0.0].point) < 0.03 * W
    finally:
        store.close()


def test_early_stop_waits_for_crossing_lines(shared_data):
    """herz-jesus case 02 with Bob's view re-aimed at the truth in photo 0010 (all other photos
    stored), as guide_cases.py re-aims it, and shifted by a few px. The first three lines (0008,
    0009, 0011) cross at 2-3 degrees and agree to a few px: their sigma says 8 px while the point
    lies 70 px along them (11-12% of the width). With early_final_pin_deg linking goes on until two
    lines cross at that angle: no answer is farther from the true projection, and their median
    is within 10% of the width (where centring it puts P_T in the centre region). The pinning of
    similarity-only locations for an image I_d (target_pin_image_dest) removes the bad lines
    before linking, so it is off for the with/without-pin pair and checked on its own: with the
    defaults the answer is within 10% of the width too."""
    import cv2

    from sofa_store import Store, StoreConfig

    hj = shared_data / "herz-jesus-p25"
    case = json.loads((hj / "guide-cases" / "case_02" / "case.json").read_text())
    names = sorted(p.name for p in (hj / "images").glob("*.jpg") if p.name != case["initial_photo"])
    full = read_image(hj / "images" / case["initial_photo"])
    initial = read_image(hj / "guide-cases" / "case_02" / "initial.jpg")
    off = np.array(cv2.minMaxLoc(cv2.matchTemplate(full, initial, cv2.TM_SQDIFF))[2], float)
    w, h = case["initial_size"]
    truth = np.array(case["truth"]) + off  # in the full photo
    dest = read_image(hj / "guide-cases" / "case_02" / "destination.jpg")
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(names)))
    pin = GuidanceConfig().early_final_pin_deg
    err: dict[float, list[float]] = {0.0: [], pin: []}
    defaults: list[float] = []
    try:
        for name in names:
            store.add_photo(name, extract_features(read_image(hj / "images" / name)))
        for dx in (-8, -4, 0, 1, 4, 8):
            o = np.array([int(np.clip(truth[0] - w / 2, 0, full.shape[1] - w)) + dx,
                          int(np.clip(truth[1] - h / 2, 0, full.shape[0] - h))])
            view = np.ascontiguousarray(full[o[1]:o[1] + h, o[0]:o[0] + w])
            for p in err:
                cfg = dataclasses.replace(GuidanceConfig(), early_final_pin_deg=p, target_pin_image_dest=False)
                r = GuidanceSession(store, view, None, dest, tuple(case["target"]), config=cfg).step_result
                assert r.final
                err[p].append(float(np.linalg.norm(r.point - (truth - o))))
            r = GuidanceSession(store, view, None, dest, tuple(case["target"])).step_result
            assert r.final
            defaults.append(float(np.linalg.norm(r.point - (truth - o))))
    finally:
        store.close()
    assert all(a <= b + 0.5 for a, b in zip(err[pin], err[0.0], strict=True)), err
    assert np.median(err[pin]) <= 0.1 * w < np.median(err[0.0]), err
    assert max(defaults) <= 0.1 * w, defaults
