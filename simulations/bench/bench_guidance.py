"""One guidance step at 1280x720: features of the new view, F for the supporting set, transfer.

Real photos (herz-jesus-p25): a store of 11 photos (not Bob's 0011), Bob's views are 1280x720
crops of 0011, Alice's view a crop of 0012. The session's one-off setup (finding the target in the
store photos) is timed apart. Baseline in the same process: the naive pairwise step (descriptor
matching and F against every store photo, then the same transfer), and the step with the settings
before the speed-up (descriptor matching for every F, 10 photos linked). Prints medians and ratios.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
HJ = ROOT.parent / "shared" / "data" / "herz-jesus-p25" / "images"
STORE = ("0005.jpg", "0006.jpg", "0007.jpg", "0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg", "0013.jpg",
         "0022.jpg", "0023.jpg", "0024.jpg")
W, H = 1280, 720


def main(repeats: int = 5) -> None:
    from peer.config import GuidanceConfig
    from peer.features import extract_features, read_image
    from peer.guidance import GuidanceSession
    from peer.guidance.link import link_view
    from peer.guidance.support import transfer_supported
    from sofa_store import Store, StoreConfig

    if not HJ.is_dir():
        print(f"bench_guidance: skipped, {HJ} not found")
        return
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(STORE)))
    for name in STORE:
        store.add_photo(name, extract_features(read_image(HJ / name)))
    full = read_image(HJ / "0011.jpg")
    dest = read_image(HJ / "0012.jpg")[300:708, 0:614]
    offsets = [(256, 304), (200, 250), (128, 280), (240, 200), (60, 300)][:repeats]
    views = [np.ascontiguousarray(full[y:y + H, x:x + W]) for x, y in offsets]
    t0 = time.perf_counter()
    s = GuidanceSession(store, views[0], None, dest, None)
    setup = time.perf_counter() - t0
    cfg = GuidanceConfig()
    import dataclasses

    naive_cfg = dataclasses.replace(cfg, words_first=False)  # descriptor matching against every photo
    ours, feat_t, naive = [], [], []
    finals = 0
    for v in views:
        t0 = time.perf_counter()
        vf = extract_features(v)
        t1 = time.perf_counter()
        r = s.planner.step(vf)
        t2 = time.perf_counter()
        ours.append(t2 - t0)
        feat_t.append(t1 - t0)
        finals += int(r.final)
        # baseline: F against every store photo, same transfer
        t3 = time.perf_counter()
        vf2 = extract_features(v)
        links = link_view(vf2, {p: store.features(p) for p in STORE}, list(STORE), naive_cfg)
        transfer_supported(links, s.planner.target_points, (W, H), cfg)
        naive.append(time.perf_counter() - t3)
    mo, mn = statistics.median(ours), statistics.median(naive)
    print(f"guidance step at {W}x{H}: median {mo:.3f} s (features {statistics.median(feat_t):.3f} s), "
          f"{finals}/{len(views)} final; session setup {setup:.2f} s; goal < 0.5 s")
    print(f"baseline (F against all {len(STORE)} photos): median {mn:.3f} s; ratio baseline/ours {mn / mo:.2f}")
    # The settings before the speed-up (descriptor matching for every F, 10 photos linked per step).
    prev = dataclasses.replace(cfg, words_first=False, max_f_candidates=10)
    s.planner.config = prev
    t_prev, f_prev = [], 0
    for v in views:
        t0 = time.perf_counter()
        r = s.planner.step(extract_features(v))
        t_prev.append(time.perf_counter() - t0)
        f_prev += int(r.final)
    mp = statistics.median(t_prev)
    print(f"previous settings (words_first off, max_f_candidates=10): median {mp:.3f} s, {f_prev}/{len(views)} "
          f"final; ratio previous/ours {mp / mo:.2f}")
    store.close()


if __name__ == "__main__":
    main()
