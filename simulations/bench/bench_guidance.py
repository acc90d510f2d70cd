"""One guidance step at 1280x720: features of the new view, F for the supporting set, transfer.

Real photos (herz-jesus-p25): a store of 11 photos (not Bob's 0011), Bob's views are 1280x720
crops of 0011, Alice's view a crop of 0012. The session's one-off setup (finding the target in the
store photos) is timed apart. Baselines in the same process, interleaved view by view with our
step (the machine is shared, so the ratios are the robust figures):
- naive: exact descriptor matching and F against every store photo, then the same transfer;
- previous settings: the step with exact matching (coarse_match off, this session's start);
- older settings: exact matching, words_first off, 10 photos linked per step.
Each step is timed in wall-clock and process CPU seconds; one BLAS thread, as every peer entry
point sets (peer/__init__.py).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as peer/__init__.py: before numpy is imported

import dataclasses  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from peer.config import GuidanceConfig  # noqa: E402
from peer.features import extract_features, read_image  # noqa: E402
from peer.guidance import GuidanceSession  # noqa: E402
from peer.guidance.link import link_view  # noqa: E402
from peer.guidance.support import transfer_supported  # noqa: E402
from sofa_store import Store, StoreConfig  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
HJ = ROOT.parent / "shared" / "data" / "herz-jesus-p25" / "images"
STORE = ("0005.jpg", "0006.jpg", "0007.jpg", "0008.jpg", "0009.jpg", "0010.jpg", "0012.jpg", "0013.jpg",
         "0022.jpg", "0023.jpg", "0024.jpg")
W, H = 1280, 720
OFFSETS = ((256, 304), (200, 250), (128, 280), (240, 200), (60, 300))


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def main(rounds: int = 3) -> None:
    if not HJ.is_dir():
        print(f"bench_guidance: skipped, {HJ} not found")
        return
    store = Store(":memory:", StoreConfig(min_photos_to_build=len(STORE)))
    for name in STORE:
        store.add_photo(name, extract_features(read_image(HJ / name)))
    full = read_image(HJ / "0011.jpg")
    dest = read_image(HJ / "0012.jpg")[300:708, 0:614]
    views = [np.ascontiguousarray(full[y:y + H, x:x + W]) for x, y in OFFSETS]
    cfg = GuidanceConfig()
    settings = {
        "ours": cfg,
        "previous": dataclasses.replace(cfg, coarse_match=False),
        "older": dataclasses.replace(cfg, coarse_match=False, words_first=False, max_f_candidates=10),
        "late": dataclasses.replace(cfg, early_final_sigma=0.0),
    }
    sessions, setup = {}, {}
    for name, c in settings.items():
        sessions[name], setup[name], _ = _timed(
            lambda c=c: GuidanceSession(store, views[0], None, dest, None, config=c))
    plain = {p: store.features(p) for p in STORE}
    naive_cfg = dataclasses.replace(cfg, words_first=False, coarse_match=False)
    wall: dict[str, list[float]] = {k: [] for k in [*settings, "naive"]}
    cpu: dict[str, list[float]] = {k: [] for k in wall}
    feat_w, feat_c, finals = [], [], {k: 0 for k in settings}
    points: dict[str, list[np.ndarray]] = {k: [] for k in settings}
    for _ in range(rounds):
        for v in views:
            for name, s in sessions.items():
                def step(s=s, v=v):
                    vf, tw, tc = _timed(lambda: extract_features(v))
                    return vf, tw, tc, s.planner.step(vf)
                (vf, tw, tc, r), dw, dc = _timed(step)
                wall[name].append(dw)
                cpu[name].append(dc)
                if name == "ours":
                    feat_w.append(tw)
                    feat_c.append(tc)
                finals[name] += int(r.final)
                points[name].append(np.full(2, np.nan) if r.point is None else np.asarray(r.point, float))

            def naive(v=v):
                vf = extract_features(v)
                links = link_view(vf, plain, list(STORE), naive_cfg)
                return transfer_supported(links, sessions["ours"].planner.target_points, (W, H), cfg)
            _, dw, dc = _timed(naive)
            wall["naive"].append(dw)
            cpu["naive"].append(dc)
    med = {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in wall}
    n = len(wall["ours"])
    mo, co = med["ours"]
    print(f"guidance step at {W}x{H} ({n} steps: {len(views)} views x {rounds} rounds): median {mo:.3f} s wall, "
          f"{co:.3f} s CPU (features {statistics.median(feat_w):.3f} s wall, {statistics.median(feat_c):.3f} s CPU), "
          f"{finals['ours']}/{n} final; session setup {setup['ours']:.2f} s; goal < 0.5 s")
    mn, cn = med["naive"]
    print(f"baseline naive (exact matching, F against all {len(STORE)} photos): median {mn:.3f} s wall, "
          f"{cn:.3f} s CPU; ratio baseline/ours {mn / mo:.2f} wall, {cn / co:.2f} CPU")
    for name, label in (("previous", "previous settings (coarse_match off: exact matching)"),
                        ("older", "older settings (exact matching, words_first off, max_f_candidates=10)"),
                        ("late", "no early stop (early_final_sigma=0: every target photo linked)")):
        mp, cp = med[name]
        d = np.linalg.norm(np.array(points[name]) - np.array(points["ours"]), axis=1)
        print(f"{label}: median {mp:.3f} s wall, {cp:.3f} s CPU, {finals[name]}/{n} final, setup "
              f"{setup[name]:.2f} s; ratio {name}/ours {mp / mo:.2f} wall, {cp / co:.2f} CPU; "
              f"answers differ from ours by median {np.nanmedian(d):.1f} px, max {np.nanmax(d):.1f} px")
    store.close()


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:2] if a.isdigit()))
