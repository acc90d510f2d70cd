"""SOFA store figures: build and incremental times, peak memory, word quality, Kendall distances.

    python -m simulations.bench bench_store                    (synthetic 200-photo scene + herz-jesus)
    python -m simulations.bench.bench_store [synthetic] [burst] [herz] [world [SCENE [N]]]

synthetic: 200 photos at 1280x720 with 2000 features each (simulations.store_synth: points on a
  facade, noisy descriptors, distractors); full build (ingest + dictionary + cleaning + ranks,
  feature extraction excluded), then 10 more photos one at a time (incremental, warm start);
  peak memory of the build (tracemalloc: numpy and Python allocations); precision / recall of
  word correspondences against the true 3D points for t_k = 0.9 and 0.5; Kendall distance of the
  global orders vs the true order (world x and y along the facade) and vs each photo's order.
  Baseline run in the same process: brute-force pairwise matching (mutual nearest neighbours,
  one GEMM per photo pair), the O(n^2) work the dictionary avoids, timed on 10 pairs and scaled
  to all pairs (build) and to one photo against all (incremental).
burst: a crowd's burst at one replica, 200 photos x 500 features arriving at once: photo by photo
  with inline rebuilds (baseline) vs batches (Store.add_photos) and one rebuild after the burst.
herz: ../shared/data/herz-jesus-p25 (features extracted once): build figures and the precision
  of word correspondences by the ground-truth epipolar test (< 2 px) for t_k = 0.9 and 0.5.
world: a rendered world of simulations.world (default urban1, 60 photos): precision / recall of
  word correspondences (same 3D point within 5 cm), Kendall vs the world's true order; baseline in
  the same process: the store without the weak-link cut and the bridges (StoreConfig link_min_shared=0,
  bridge=False), build time ratio.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import dataclasses  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import tracemalloc  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.sparse.csgraph import connected_components  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from peer.features import extract_features, read_image  # noqa: E402
from peer.geometry.camera import Camera, fundamental_from_cameras  # noqa: E402
from simulations.store_synth import make_scene  # noqa: E402
from simulations.world import make_world  # noqa: E402
from sofa_store import Features, Store, StoreConfig  # noqa: E402
from sofa_store.kendall import discordant_share  # noqa: E402
from sofa_store.words import shared_counts  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
HERZ = ROOT.parent / "shared" / "data" / "herz-jesus-p25"


# --------------------------------------------------------------------------- helpers --------
def pairwise_match_time(feats: list[Features], n_pairs: int = 10) -> float:
    """Median seconds of brute-force mutual-NN matching of one photo pair (baseline)."""
    ts = []
    for i in range(n_pairs):
        a = feats[i % len(feats)].descriptors_float()
        b = feats[(i + 1) % len(feats)].descriptors_float()
        t0 = time.perf_counter()
        d = a @ b.T
        ab = np.argmax(d, axis=1)
        ba = np.argmax(d, axis=0)
        _ = np.flatnonzero(ba[ab] == np.arange(len(a)))
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def word_pairs(store: Store, ids: list[str]) -> tuple[list[np.ndarray], list[np.ndarray], list[tuple[int, int]]]:
    """All word correspondences (feature index arrays) of all photo pairs."""
    ia_all, ib_all, pairs = [], [], []
    for i, a in enumerate(ids):
        for j in range(i + 1, len(ids)):
            ia, ib = store.correspondences(a, ids[j])
            if len(ia):
                ia_all.append(ia)
                ib_all.append(ib)
                pairs.append((i, j))
    return ia_all, ib_all, pairs


def precision_recall_ids(store: Store, ids: list[str], point_of: list[np.ndarray]) -> tuple[float, float, int]:
    """Precision, recall and count of word correspondences with ground-truth point ids (-1 = none)."""
    ia_all, ib_all, pairs = word_pairs(store, ids)
    good = tot = 0
    for ia, ib, (i, j) in zip(ia_all, ib_all, pairs, strict=True):
        pa, pb = point_of[i][ia], point_of[j][ib]
        good += int(((pa == pb) & (pa >= 0)).sum())
        tot += len(ia)
    # all true correspondences: pairs of features (different photos) of the same point
    n_true = 0
    for i in range(len(ids)):
        pi = point_of[i][point_of[i] >= 0]
        for j in range(i + 1, len(ids)):
            n_true += len(np.intersect1d(pi, point_of[j][point_of[j] >= 0]))
    return good / max(tot, 1), good / max(n_true, 1), tot


def true_kendall(store: Store, ids: list[str], true_xy_of: list[np.ndarray]) -> tuple[float, float]:
    """Kendall distance of the global x / y ranks vs a true coordinate of each word (the mean of
    its observations' true coordinates; true_xy_of[i] (N_i, 2), NaN = unknown)."""
    words, rx, ry = store.ranks()
    acc = np.zeros((len(words), 2))
    cnt = np.zeros(len(words))
    for i, pid in enumerate(ids):
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        k = np.searchsorted(words, w[j])
        t = true_xy_of[i][j]
        ok = np.isfinite(t).all(axis=1)
        np.add.at(acc, k[ok], t[ok])
        np.add.at(cnt, k[ok], 1)
    m = cnt > 0
    tx = acc[m, 0] / cnt[m]
    ty = acc[m, 1] / cnt[m]
    return discordant_share(rx[m], tx), discordant_share(ry[m], ty)


def _build(feats: dict[str, Features], cfg: StoreConfig, K: dict | None = None) -> tuple[Store, float, float]:
    s = Store(":memory:", dataclasses.replace(cfg, min_photos_to_build=10**9, auto_rebuild=False))
    t0 = time.perf_counter()
    for pid, f in feats.items():
        s.add_photo(pid, f, K=None if K is None else K.get(pid))
    t1 = time.perf_counter()
    s.config = cfg
    s.rebuild()
    return s, t1 - t0, time.perf_counter() - t1


# ------------------------------------------------------------------------- synthetic --------
def bench_synthetic(n_photos: int = 200, extra: int = 10, seed: int = 1) -> dict:
    t0 = time.perf_counter()
    sc = make_scene(n_photos + extra, n_points=26000, facade=300.0, distractors=0.4, max_features=2000, seed=seed)
    gen_s = time.perf_counter() - t0
    feats = dict(zip(sc.ids[:n_photos], sc.features[:n_photos], strict=True))
    out: dict = {"photos": n_photos, "features": int(sum(len(f) for f in feats.values())), "generate_s": gen_s}
    cfg = StoreConfig()
    tracemalloc.start()
    c0 = time.process_time()
    store, ingest_s, rebuild_s = _build(feats, cfg)
    out["build_cpu_s"] = time.process_time() - c0  # wall time depends on the machine's load
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    out.update(ingest_s=ingest_s, rebuild_s=rebuild_s, build_s=ingest_s + rebuild_s, peak_mb=peak / 2**20)
    st = store.stats()
    out.update(
        multi_view_words=st["multi_view_words"], kendall_photo_x=st["kendall_x"], kendall_photo_y=st["kendall_y"]
    )
    ids = sc.ids[:n_photos]
    truth = [sc.points[np.maximum(p, 0)][:, :2] + np.where(p[:, None] >= 0, 0.0, np.nan) for p in sc.point_of]
    out["kendall_true_x"], out["kendall_true_y"] = true_kendall(store, ids, truth[:n_photos])
    out["precision"], out["recall"], out["correspondences"] = precision_recall_ids(store, ids, sc.point_of[:n_photos])
    # incremental
    ts, cs = [], []
    for pid, f in zip(sc.ids[n_photos:], sc.features[n_photos:], strict=True):
        t1 = time.perf_counter()
        c1 = time.process_time()
        store.add_photo(pid, f)
        ts.append(time.perf_counter() - t1)
        cs.append(time.process_time() - c1)
    out["incremental_median_s"] = float(np.median(ts))
    out["incremental_median_cpu_s"] = float(np.median(cs))
    out["incremental_max_s"] = float(np.max(ts))
    # the other dictionary setting, quality only
    s5, _, rb5 = _build(feats, dataclasses.replace(cfg, t_k=0.5))
    out["tk05_precision"], out["tk05_recall"], out["tk05_correspondences"] = precision_recall_ids(
        s5, ids, sc.point_of[:n_photos]
    )
    out["tk05_rebuild_s"] = rb5
    out["tk05_kendall_true_x"], out["tk05_kendall_true_y"] = true_kendall(s5, ids, truth[:n_photos])
    # raw words (no cleaning) at t_k = 0.9, for the effect of cleaning
    sr, _, _ = _build(feats, dataclasses.replace(cfg, geo_check=False, rank_clean=False, word_radius=0.0))
    out["raw_precision"], out["raw_recall"], out["raw_correspondences"] = precision_recall_ids(
        sr, ids, sc.point_of[:n_photos]
    )
    out["raw_kendall_photo_x"], out["raw_kendall_photo_y"] = sr.kendall()
    pair_s = pairwise_match_time(list(feats.values()))
    n_pairs = n_photos * (n_photos - 1) // 2
    out["baseline_pairwise_build_s"] = pair_s * n_pairs
    out["baseline_pairwise_incremental_s"] = pair_s * n_photos
    out["ratio_build"] = out["baseline_pairwise_build_s"] / out["build_s"]
    out["ratio_incremental"] = out["baseline_pairwise_incremental_s"] / out["incremental_median_s"]
    return out


# ---------------------------------------------------------------------------- burst ---------
def bench_burst(n_photos: int = 200, max_features: int = 500, batch: int = 20, seed: int = 2) -> dict:
    """A crowd's burst (as a peer replica sees it): n photos arriving at once, ingested (a) photo by
    photo with the rebuild policy inside add_photo (the peer before batching: the baseline) and
    (b) in batches of ``batch`` (Store.add_photos, rebuild=False) then one rebuild prepared off the
    store and installed. Complete = every photo stored, quantised and ranked; settled = rebuilt."""
    sc = make_scene(n_photos, n_points=9000, facade=150.0, distractors=0.4, max_features=max_features, seed=seed)
    order = np.random.default_rng(seed).permutation(n_photos)  # arrival order is interleaved
    items = [(sc.ids[i], sc.features[i], None, None) for i in order]
    out: dict = {"photos": n_photos, "features": int(sum(len(f) for f in sc.features)), "batch": batch}
    t0, c0 = time.perf_counter(), time.process_time()
    one = Store(":memory:")
    for pid, f, _, _ in items:
        one.add_photo(pid, f)
    out.update(baseline_complete_s=time.perf_counter() - t0, baseline_cpu_s=time.process_time() - c0)
    out["baseline_rebuilds"] = one.generation
    t0, c0 = time.perf_counter(), time.process_time()
    two = Store(":memory:")
    for k in range(0, n_photos, batch):
        two.add_photos(items[k : k + batch], rebuild=False)
    out["complete_s"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    rb = two.prepare_rebuild()
    two.install_rebuild(rb)
    out.update(rebuild_s=time.perf_counter() - t1, settled_s=time.perf_counter() - t0)
    out["cpu_s"] = time.process_time() - c0
    out["ratio_complete"] = out["baseline_complete_s"] / out["complete_s"]
    out["ratio_settled"] = out["baseline_complete_s"] / out["settled_s"]
    # determinism: the settled store equals a from-scratch build of the same photos
    one.rebuild()
    out["same_as_rebuilt_baseline"] = one.fingerprint() == two.fingerprint()
    out["multi_view_words"] = len(two.ranks()[0])
    return out


# ----------------------------------------------------------------------------- herz ---------
def _herz_features(cache: Path) -> dict[str, Features]:
    cache.mkdir(parents=True, exist_ok=True)
    out = {}
    for p in sorted((HERZ / "images").glob("*.jpg")):
        c = cache / (p.stem + ".npz")
        if c.is_file():
            z = np.load(c)
            f = Features(z["k"], z["d"], z["s"], z["a"], int(z["wh"][0]), int(z["wh"][1]))
        else:
            f = extract_features(read_image(p))
            np.savez(c, k=f.keypoints, d=f.descriptors, s=f.scales, a=f.angles, wh=[f.width, f.height])
        out[p.stem] = f
    return out


def herz_precision(store: Store, cams: dict) -> tuple[float, int]:
    C = {
        k: Camera(np.array(v["K"]), np.array(v["R"]), np.array(v["t"]), v["width"], v["height"])
        for k, v in cams.items()
    }
    ids = store.photo_ids()
    ia_all, ib_all, pairs = word_pairs(store, ids)
    good = tot = 0
    for ia, ib, (i, j) in zip(ia_all, ib_all, pairs, strict=True):
        a, b = ids[i], ids[j]
        F = fundamental_from_cameras(C[a + ".jpg"], C[b + ".jpg"])
        xa = np.c_[store.features(a).keypoints[ia], np.ones(len(ia))]
        xb = np.c_[store.features(b).keypoints[ib], np.ones(len(ib))]
        line = xa @ F.T
        d = np.abs((line * xb).sum(1)) / np.hypot(line[:, 0], line[:, 1])
        good += int((d < 2.0).sum())
        tot += len(d)
    return good / max(tot, 1), tot


def herz_true_kendall(store: Store, cams: dict, reference: str = "0012.jpg") -> tuple[float, float, int, float, float]:
    """Kendall distance of the global ranks vs the true order: each word triangulated (linear,
    all its observations) with the ground-truth cameras, projected into a reference photo's
    camera; words whose triangulation has a reprojection error > 2 px are left out."""
    C = {
        k: Camera(np.array(v["K"]), np.array(v["R"]), np.array(v["t"]), v["width"], v["height"])
        for k, v in cams.items()
    }
    words, rx, ry = store.ranks()
    obs: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for pid in store.photo_ids():
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        P = C[pid + ".jpg"].P
        kp = store.features(pid).keypoints
        for jj, ww in zip(j, w[j], strict=True):
            obs.setdefault(int(ww), []).append((P, kp[jj].astype(np.float64)))
    ref = C[reference]
    tx = np.full(len(words), np.nan)
    ty = np.full(len(words), np.nan)
    for i, w in enumerate(words):
        rows = []
        for P, (x, y) in obs.get(int(w), []):
            rows += [x * P[2] - P[0], y * P[2] - P[1]]
        if len(rows) < 4:
            continue
        X = np.linalg.svd(np.array(rows))[2][-1]
        if abs(X[3]) < 1e-12:
            continue
        X = X[:3] / X[3]
        err = max(np.linalg.norm(P @ np.r_[X, 1] / (P @ np.r_[X, 1])[2] - np.r_[xy, 1]) for P, xy in obs[int(w)])
        if err > 2.0:
            continue
        px, z = ref.project(X[None])
        if z[0] > 0:
            tx[i], ty[i] = px[0]
    ok = np.isfinite(tx)
    # the floor: how far each photo's own order is from the reference camera's (perspective, depth)
    floor = []
    for pid in store.photo_ids():
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        k = np.searchsorted(words, w[j])
        good = ok[k]
        if good.sum() >= 10:
            kp = store.features(pid).keypoints[j[good]]
            floor.append((discordant_share(kp[:, 0], tx[k[good]]), discordant_share(kp[:, 1], ty[k[good]])))
    fl = np.mean(floor, axis=0) if floor else (np.nan, np.nan)
    return discordant_share(rx[ok], tx[ok]), discordant_share(ry[ok], ty[ok]), int(ok.sum()), float(fl[0]), float(fl[1])


def bench_herz() -> dict:
    if not (HERZ / "cameras.json").is_file():
        return {"skipped": f"{HERZ} not found"}
    cams = json.loads((HERZ / "cameras.json").read_text())["cameras"]
    t0 = time.perf_counter()
    feats = _herz_features(Path(os.environ.get("HAVEALOOK_CACHE", "/tmp")) / "havealook-bench-herz")
    out: dict = {"extract_or_load_s": time.perf_counter() - t0}
    for t_k, tag in ((0.9, "tk09"), (0.5, "tk05")):
        for clean in (True, False):
            cfg = (
                StoreConfig(t_k=t_k)
                if clean
                else StoreConfig(t_k=t_k, geo_check=False, rank_clean=False, word_radius=0.0)
            )
            s, ingest_s, rebuild_s = _build(feats, cfg)
            st = s.stats()
            prec, n = herz_precision(s, cams)
            key = f"{tag}_{'clean' if clean else 'raw'}"
            ktx, kty, n_tri, flx, fly = herz_true_kendall(s, cams)
            out[key] = {
                "kendall_true_x": ktx,
                "kendall_true_y": kty,
                "triangulated_words": n_tri,
                "photo_own_vs_true_x": flx,
                "photo_own_vs_true_y": fly,
                "build_s": ingest_s + rebuild_s,
                "multi_view_words": st["multi_view_words"],
                "correspondences": n,
                "correct": int(round(prec * n)),
                "precision": prec,
                "kendall_x": st["kendall_x"],
                "kendall_y": st["kendall_y"],
            }
    return out


# ----------------------------------------------------------------------------- world --------
def bench_world(scene: str = "urban1", n: int = 60, radius: float = 0.05) -> dict:
    w = make_world(scene, seed=0)
    t0 = time.perf_counter()
    feats, pts3 = {}, []
    cache = Path(os.environ.get("HAVEALOOK_CACHE", "/tmp")) / f"havealook-bench-world-{scene}"
    cache.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        c = cache / f"{i:03d}.npz"
        if c.is_file():
            z = np.load(c)
            f = Features(z["k"], z["d"], z["s"], z["a"], int(z["wh"][0]), int(z["wh"][1]))
            X = z["X"]
        else:
            img, cam = w.photo(i)
            f = extract_features(img)
            X = w.point_at(cam, f.keypoints.astype(np.float64), index=i)
            np.savez(c, k=f.keypoints, d=f.descriptors, s=f.scales, a=f.angles, wh=[f.width, f.height], X=X)
        feats[f"{scene}_{i:03d}"] = f
        pts3.append(X)
    render_extract_s = time.perf_counter() - t0
    ids = list(feats)
    # ground-truth point id: features of different photos whose 3D points are within radius
    allp = np.concatenate(pts3)
    owner = np.concatenate([np.full(len(p), i) for i, p in enumerate(pts3)])
    valid3 = np.isfinite(allp).all(axis=1)
    out: dict = {"scene": scene, "photos": n, "render_extract_s": render_extract_s}
    tree = cKDTree(np.where(valid3[:, None], allp, 1e9))
    n_true = 0
    for i in range(n):
        sel = np.flatnonzero((owner == i) & valid3)
        nb = tree.query_ball_point(allp[sel], r=radius)
        # one true correspondence per feature and later photo that sees the same point
        n_true += sum(len({int(owner[q]) for q in lst if owner[q] > i}) for lst in nb)
    # baseline in the same process: the same store without the weak-link cut and the bridges
    variants = [
        ("tk0.9", StoreConfig(t_k=0.9)),
        ("tk0.5", StoreConfig(t_k=0.5)),
        ("tk0.9_no_link_cut", StoreConfig(t_k=0.9, link_min_shared=0, bridge=False)),
    ]
    for name, cfg in variants:
        s, ingest_s, rebuild_s = _build(feats, cfg)
        ia_all, ib_all, pairs = word_pairs(s, ids)
        good = tot = 0
        for ia, ib, (i, j) in zip(ia_all, ib_all, pairs, strict=True):
            d = np.linalg.norm(pts3[i][ia] - pts3[j][ib], axis=1)
            good += int((d < radius).sum())
            tot += len(ia)
        # true order of all features' 3D points at once (ranks are relative to the set given)
        tx, ty = w.true_order(np.where(np.isfinite(allp), allp, 0.0))
        txy = np.where(valid3[:, None], np.c_[tx, ty], np.nan)
        rx_true = [txy[owner == i] for i in range(n)]
        kx, ky = true_kendall(s, ids, rx_true)
        # floor: each photo's own order vs the true order of its words
        fl = []
        for i, pid in enumerate(ids):
            wds = s.words_of(pid)
            j = np.flatnonzero(wds >= 0)
            t = rx_true[i][j]
            ok = np.isfinite(t).all(axis=1)
            if ok.sum() >= 10:
                kp = s.features(pid).keypoints[j[ok]]
                fl.append((discordant_share(kp[:, 0], t[ok, 0]), discordant_share(kp[:, 1], t[ok, 1])))
        # connected components of the photo graph (photos sharing >= 10 words)
        _, ph, _, wd, _ = s.observations()
        S = shared_counts(ph, wd, len(ids))
        n_comp, _ = connected_components(S.multiply(S >= 10), directed=False)
        st = s.stats()
        out[name] = {
            "build_s": ingest_s + rebuild_s,
            "multi_view_words": st["multi_view_words"],
            "correspondences": tot,
            "precision": good / max(tot, 1),
            "recall": good / max(n_true, 1),
            "kendall_true_x": kx,
            "kendall_true_y": ky,
            "kendall_photo_x": st["kendall_x"],
            "kendall_photo_y": st["kendall_y"],
            "photo_own_vs_true_x": float(np.mean([f[0] for f in fl])) if fl else float("nan"),
            "photo_own_vs_true_y": float(np.mean([f[1] for f in fl])) if fl else float("nan"),
            "photo_graph_components": int(n_comp),
        }
    out["ratio_build_vs_no_link_cut"] = out["tk0.9"]["build_s"] / max(out["tk0.9_no_link_cut"]["build_s"], 1e-9)
    return out


def _fmt(d: dict) -> str:
    return json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in d.items()}, sort_keys=True)


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    args = [a for a in args if not a.startswith("bench_")]  # `python -m simulations.bench bench_store`
    todo = args or ["synthetic", "burst", "herz"]
    if "synthetic" in todo:
        r = bench_synthetic()
        print(
            f"synthetic 200 photos x 2000 features: full build {r['build_s']:.2f} s (ingest {r['ingest_s']:.2f}, "
            f"dictionary+cleaning+ranks {r['rebuild_s']:.2f}), incremental median {r['incremental_median_s']:.3f} s "
            f"(max {r['incremental_max_s']:.3f}), peak memory {r['peak_mb']:.0f} MB"
        )
        print(
            f"  CPU time of this process: build {r['build_cpu_s']:.2f} s, incremental median "
            f"{r['incremental_median_cpu_s']:.3f} s (wall times depend on the machine's load)"
        )
        print(
            f"  vs pairwise matching baseline: build {r['baseline_pairwise_build_s']:.1f} s -> "
            f"{r['ratio_build']:.1f}x, one photo {r['baseline_pairwise_incremental_s']:.2f} s -> "
            f"{r['ratio_incremental']:.1f}x"
        )
        print(
            f"  t_k=0.9: precision {r['precision']:.3f} recall {r['recall']:.3f} ({r['correspondences']} corr.); "
            f"raw words: precision {r['raw_precision']:.3f} recall {r['raw_recall']:.3f}; "
            f"t_k=0.5: precision {r['tk05_precision']:.3f} recall {r['tk05_recall']:.3f}"
        )
        print(
            f"  Kendall vs truth x {r['kendall_true_x']:.4f} y {r['kendall_true_y']:.4f}; photo-vs-global "
            f"x {r['kendall_photo_x']:.4f} y {r['kendall_photo_y']:.4f} (raw words: "
            f"{r['raw_kendall_photo_x']:.4f} {r['raw_kendall_photo_y']:.4f})"
        )
        print("  " + _fmt(r), flush=True)
    if "burst" in todo:
        r = bench_burst()
        print(
            f"burst of {r['photos']} photos x 500 features (batches of {r['batch']}): "
            f"complete {r['complete_s']:.2f} s, "
            f"rebuild {r['rebuild_s']:.2f} s, settled {r['settled_s']:.2f} s; baseline photo by photo with "
            f"inline rebuilds ({r['baseline_rebuilds']}) {r['baseline_complete_s']:.2f} s -> ratio "
            f"{r['ratio_complete']:.1f}x complete, {r['ratio_settled']:.1f}x settled; same store as a rebuild: "
            f"{r['same_as_rebuilt_baseline']}"
        )
        print("  " + _fmt(r), flush=True)
    if "herz" in todo:
        r = bench_herz()
        print("herz-jesus-p25: " + json.dumps(r, sort_keys=True, default=float), flush=True)
    if "world" in todo:
        i = todo.index("world")
        scene = todo[i + 1] if len(todo) > i + 1 else "urban1"
        n = int(todo[i + 2]) if len(todo) > i + 2 else 60
        print("world: " + json.dumps(bench_world(scene, n), sort_keys=True, default=float), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
