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
