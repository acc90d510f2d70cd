"""Baselines on the same pairs as Experiment 1 (paper 3 and 5).

1. Homography transfer, which the paper rejects (section 3, "Image based panoramas" in 5): map
   I_d's centre into I^0 with a homography, p_T^0 ~ H p_T^d. I^0 and I_d do not overlap, so H is
   chained through store photos: the chain with the fewest hops (ties: the most inliers) in the
   graph whose edges are RANSAC homographies on word correspondences (the store's dictionary).
2. Guidance through SfM with pycolmap (optional `sfm` extra, imported lazily, skipped when absent):
   reconstruct a subset of 20-120 store photos together with I^0 (known intrinsics, one thread), put
   P_T on I_d's centre ray at its photo-consistent depth (a one-pixel plane sweep over the depths of
   the sparse points near it), and turn Bob's
   camera by the rotation that centres P_T in the recovered I^0 camera (paper Table 2; the full
   table with our time beside it: simulations/sfm_table.py).

Both give one transferred point in I^0; a perfect user then centres it, and the run succeeds when
P_T's true projection lies in the centre region of that view (the same test as ours). Their time is
measured beside ours and the speed ratio reported.
"""

from __future__ import annotations

import heapq
import json
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from peer.features import extract_features
from simulations import sfm_table
from simulations.evaluate import EvalConfig
from simulations.ground_truth import judge_transfer
from simulations.pairs import Pair, PairConfig, choose_pairs
from simulations.photo_cache import photo_id, world_code_tag
from simulations.sfm_table import (
    SfmTableConfig,
    best_model_for,
    direction_in_initial,
    have_pycolmap,
    model_K,
    reconstruct,
    target_from_model,
)
from simulations.world import make_world
from sofa_store import Store


@dataclass(frozen=True)
class HomographyConfig:
    min_shared_words: int = 25  # shared words before a photo pair is tried as an edge
    min_inliers: int = 15  # RANSAC inliers for an edge to count
    ransac_px: float = 4.0  # RANSAC reprojection threshold, pixels
    max_hops: int = 6  # longest chain I_d -> ... -> I^0


@dataclass
class BaselineResult:
    method: str  # "homography" or "sfm"
    scene: str
    pair: int
    ok: bool  # the method produced a point
    success: bool  # a perfect user centring that point gets P_T into the centre region
    angle_error_deg: float  # angle between the transferred ray and the true ray to P_T (inf if none)
    seconds: float  # the method's compute time for this pair (SfM: the reconstruction)
    hops: int = 0  # homography chain length (I_d -> ... -> I^0)
    note: str = ""


# --- homography chains -----------------------------------------------------------------------


def _unit_det(H: np.ndarray) -> np.ndarray:
    d = np.linalg.det(H)
    return H / np.cbrt(d) if abs(d) > 1e-300 else H


class HomographyTransfer:
    """Chained homographies over store photos by shared visual words (no SfM, no epipolar geometry)."""

    def __init__(self, store, config: HomographyConfig = HomographyConfig()) -> None:
        self.store = store
        self.config = config
        self.ids = store.photo_ids()
        self.kp = {}
        self.words = {}
        for pid in self.ids:
            self.kp[pid] = np.asarray(store.features(pid).keypoints, float)
            self.words[pid] = np.asarray(store.words_of(pid), np.int64)
        self._edges: dict[tuple[str, str], tuple[np.ndarray, int] | None] = {}

    def _fit(self, kp_a, w_a, kp_b, w_b) -> tuple[np.ndarray, int] | None:
        """H (3, 3) mapping a's pixels to b's and its inlier count, from features sharing a word."""
        cfg = self.config
        va, vb = w_a >= 0, w_b >= 0
        common, ia, ib = np.intersect1d(w_a[va], w_b[vb], return_indices=True)
        if len(common) < max(cfg.min_shared_words, 4):
            return None
        pa = kp_a[np.flatnonzero(va)[ia]].astype(np.float32)
        pb = kp_b[np.flatnonzero(vb)[ib]].astype(np.float32)
        H, mask = cv2.findHomography(pa, pb, cv2.RANSAC, cfg.ransac_px, maxIters=2000, confidence=0.995)
        if H is None or mask is None:
            return None
        n = int(mask.sum())
        if n < cfg.min_inliers:
            return None
        return _unit_det(H), n

    def _fit_matches(self, f_a, f_b) -> tuple[np.ndarray, int] | None:
        """H (3, 3) a -> b from ratio-test descriptor matches (FLANN kd-trees) and its inliers."""
        cfg = self.config
        if len(f_a) < 4 or len(f_b) < 4:
            return None
        flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 32})
        m = flann.knnMatch(f_a.descriptors_float(), f_b.descriptors_float(), k=2)
        good = [x[0] for x in m if len(x) == 2 and x[0].distance < 0.8 * x[1].distance]
        if len(good) < cfg.min_inliers:
            return None
        pa = np.float32([f_a.keypoints[g.queryIdx] for g in good])
        pb = np.float32([f_b.keypoints[g.trainIdx] for g in good])
        H, mask = cv2.findHomography(pa, pb, cv2.RANSAC, cfg.ransac_px, maxIters=2000, confidence=0.995)
        if H is None or mask is None or int(mask.sum()) < cfg.min_inliers:
            return None
        return _unit_det(H), int(mask.sum())

    def transfer(self, kp0: np.ndarray, words0: np.ndarray, dest_id: str,
                 target_d: np.ndarray, features0=None) -> tuple[np.ndarray | None, int, str]:
        """p_T^0 (3,) homogeneous in I^0 from the target pixel of store photo dest_id; (p, hops, note).

        Edges between store photos come from their shared words; edges into I^0 from its shared words
        or, when its Features are given, from descriptor matches (a new view finds few exact words).
        """
        cfg = self.config
        to0 = {}
        for pid in self.ids:
            if features0 is not None:
                e = self._fit_matches(self.store.features(pid), features0)
            else:
                e = self._fit(self.kp[pid], self.words[pid], kp0, words0)
            if e is not None:
                to0[pid] = e
        if not to0:
            return None, 0, "I^0 has no homography to any store photo"
        # Dijkstra from dest over store photos (cost: hops, then fewer inliers cost more).
        start = dest_id
        best = {start: (0, 0.0)}
        prev: dict[str, str] = {}
        heap = [(0, 0.0, start)]
        found = None
        while heap:
            hops, pen, u = heapq.heappop(heap)
            if best.get(u, (1e9, 1e9)) < (hops, pen):
                continue
            if u in to0:
                found = u
                break
            if hops >= cfg.max_hops:
                continue
            for v in self.ids:
                if v == u:
                    continue
                key = (u, v)
                if key not in self._edges:
                    self._edges[key] = self._fit(self.kp[u], self.words[u], self.kp[v], self.words[v])
                e = self._edges[key]
                if e is None:
                    continue
                cand = (hops + 1, pen + 1.0 / e[1])
                if cand < best.get(v, (1e9, 1e9)):
                    best[v] = cand
                    prev[v] = u
                    heapq.heappush(heap, (cand[0], cand[1], v))
        if found is None:
            return None, 0, "no homography chain from I_d to I^0"
        path = [found]
        while path[-1] != start:
            path.append(prev[path[-1]])
        path.reverse()  # dest ... found
        H = np.eye(3)
        for a, b in zip(path[:-1], path[1:], strict=True):
            H = self._edges[(a, b)][0] @ H
        H = to0[found][0] @ H
        p = H @ np.array([target_d[0], target_d[1], 1.0])
        return p, len(path), ""


# --- SfM through pycolmap ----------------------------------------------------------------------


def sfm_transfer(images: dict[str, np.ndarray], initial_name: str, dest_name: str, workdir: Path,
                 target_d: np.ndarray, intrinsics: dict[str, np.ndarray] | None = None
                 ) -> tuple[np.ndarray | None, dict]:
    """Reconstruct `images` with pycolmap and transfer I_d's target pixel into I^0.

    images: name -> BGR image (I^0 and I_d among them); intrinsics: name -> K (3, 3) given to COLMAP
    as fixed cameras (None: COLMAP estimates them). P_T is put on I_d's ray through target_d at the
    depth where I_d's patch around it is photo-consistent with the photos sharing the sparse points
    near it (else their median depth; simulations.sfm_table.target_from_model);
    the result is its direction from the recovered I^0 camera, as a homogeneous pixel of I^0 with
    I^0's known K (or the recovered K when intrinsics are not given): turning Bob's camera to centre
    that pixel is the rotation SfM asks for. Returns (p_T^0 (3,) or None, info with 'seconds',
    'registered', 'images', 'note'). One thread (simulations.sfm_table.SfmTableConfig.threads).
    """
    cfg = SfmTableConfig()
    workdir = Path(workdir)
    shutil.rmtree(workdir, ignore_errors=True)
    src = workdir / "src"
    src.mkdir(parents=True)
    paths = {}
    for name, img in images.items():
        cv2.imwrite(str(src / name), img)
        paths[name] = str(src / name)
    t0 = time.perf_counter()
    models, times = reconstruct(workdir / "colmap", paths, intrinsics, cfg)
    seconds = time.perf_counter() - t0
    info = {"seconds": seconds, "images": len(images),
            "registered": int(models[0].num_reg_images()) if models else 0, **times}
    rec = best_model_for(models, (initial_name, dest_name))
    if rec is None:
        info["note"] = "I^0 and I_d not registered in one model"
        return None, info
    P, tinfo = target_from_model(rec, dest_name, target_d, cfg, image_dir=src, exclude=(initial_name,))
    info.update(tinfo)
    if P is None:
        return None, info
    d = direction_in_initial(rec, initial_name, P)
    K0 = (np.asarray(intrinsics[initial_name], float) if intrinsics
          else model_K(rec, rec.find_image_with_name(initial_name)))
    return K0 @ d, info


# --- running them on the evaluation's pairs --------------------------------------------------------


def check_world_tag(scene_dir: Path) -> None:
    """Refuse to reuse a store/pairs made with other world code (the photos would not match)."""
    p = Path(scene_dir) / "world_tag.txt"
    if p.is_file() and p.read_text().strip() != world_code_tag():
        raise ValueError(f"{scene_dir} was made with world code {p.read_text().strip()}, now "
                         f"{world_code_tag()}: rerun the evaluation of this scene first")


def homography_baseline(scene: str, out: Path, config: EvalConfig, progress=None) -> list[BaselineResult]:
    """The homography transfer on the scene's pairs (same store and pairs as Experiment 1)."""
    say = progress or (lambda m: None)
    out = Path(out)
    world = make_world(scene, seed=config.seed)
    n_all = len(world.crowd_cameras())
    n = min(config.photos, n_all) if config.photos else n_all
    db = out / scene / "store.sqlite"
    if not db.is_file():
        raise ValueError(f"{db} not found: run the evaluation of {scene} first")
    check_world_tag(out / scene)
    pairs_p = out / scene / "pairs.json"
    pairs = ([Pair.from_json(d) for d in json.loads(pairs_p.read_text())] if pairs_p.is_file()
             else choose_pairs(world, scene, config.seed, PairConfig(n_pairs=config.n_pairs), n_photos=n))
    store = Store(str(db))
    results = []
    try:
        t0 = time.perf_counter()
        ht = HomographyTransfer(store)
        setup = time.perf_counter() - t0
        for pair in pairs:
            img0 = world.render(pair.initial, index=10_000 + pair.index).image
            t0 = time.perf_counter()
            f0 = extract_features(img0)
            w0 = np.asarray(store.quantize(f0), np.int64)
            p, hops, note = ht.transfer(np.asarray(f0.keypoints, float), w0,
                                        photo_id(scene, pair.destination), np.asarray(pair.target_pixel_d),
                                        features0=f0)
            dt = time.perf_counter() - t0
            ok, err = judge_transfer(pair.initial, p, pair.target_array)
            results.append(
                BaselineResult("homography", scene, pair.index, p is not None, ok, err, dt, hops, note)
            )
            say(f"{scene} pair {pair.index} homography: success={ok} error {err:.1f} deg hops {hops} "
                f"{dt:.1f} s {note}")
    finally:
        store.close()
    say(f"{scene}: homography setup {setup:.1f} s")
    return results


def sfm_baseline(scene: str, out: Path, config: EvalConfig, sizes: list[int], progress=None,
                 pairs_per_size: int = 6) -> list[dict]:
    """Paper Table 2 through the one Table 2 runner (simulations.sfm_table): SfM (pycolmap) and ours
    on nested subsets of `sizes` crowd photos, `pairs_per_size` pairs judged per size, in OUT/sfm_table.

    Returns the table rows of simulations.sfm_table.summarize (SfM and our wall/CPU time, registered
    cameras, successes, speed ratios), or one {"skipped": ...} row without pycolmap."""
    say = progress or (lambda m: None)
    if not have_pycolmap():
        say("sfm baseline skipped: pycolmap is not installed (pip install '.[sfm]')")
        return [{"skipped": "pycolmap not installed"}]
    out = Path(out) / "sfm_table" / scene
    argv = ["--scene", scene, "--sizes", ",".join(str(int(v)) for v in sizes), "--pairs", str(pairs_per_size),
            "--seed", str(config.seed), "--out", str(out)]
    if config.cache_dir:
        argv += ["--cache", str(config.cache_dir)]
    say("sfm baseline: python -m simulations.sfm_table " + " ".join(argv))
    sfm_table.main(argv)
    szs = sorted({int(v) for v in sizes})
    table = sfm_table.summarize(sfm_table.load_rows(out, "sfm", szs), sfm_table.load_rows(out, "ours", szs),
                                pairs_per_size)
    return [dict(r, scene=scene, report=str(out / "report.md")) for r in table]


def run_baselines(scenes: list[str], out: Path, config: EvalConfig, which: list[str], progress=None,
                  subset_sizes: list[int] | None = None) -> dict:
    out = Path(out)
    res: dict = {}
    ours = {}
    rp = out / "results.json"
    if rp.is_file():
        for s in json.loads(rp.read_text())["scenes"]:
            ours[s["scene"]] = s
    if "homography" in which:
        rows = []
        for scene in scenes:
            rows += [asdict(r) for r in homography_baseline(scene, out, config, progress)]
        res["homography"] = rows
    if "sfm" in which:
        sfm_scene = "park3" if "park3" in scenes else scenes[-1]
        sizes = subset_sizes or [20, 40, 60, 80, 100, 120]
        res["sfm"] = sfm_baseline(sfm_scene, out, config, sizes, progress)
        res["sfm_scene"] = sfm_scene
    res["ours"] = ours
    (out / "baselines.json").write_text(json.dumps(res, indent=1, default=float))
    return res


def append_report(report: Path, baselines: dict | None, real: dict | None) -> None:
    """Add the baseline and real-photo sections to report.md."""
    lines = []
    if baselines:
        ours = baselines.get("ours", {})
        if "homography" in baselines:
            lines += ["", "## Baseline: homography transfer (paper 3, 5)", "",
                      "Chained RANSAC homographies over store photos by shared words; a perfect user centres "
                      "the transferred point; success as ours.", "",
                      "| scene | homography success | median angle error (deg) | median time (s) "
                      "| ours success | ours guidance time (s) |", "| --- | --- | --- | --- | --- | --- |"]
            by = {}
            for r in baselines["homography"]:
                by.setdefault(r["scene"], []).append(r)
            for scene, rows in by.items():
                o = ours.get(scene, {})
                errs = [r["angle_error_deg"] for r in rows]
                lines.append(
                    f"| {scene} | {sum(r['success'] for r in rows)}/{len(rows)} | {np.median(errs):.1f} "
                    f"| {np.median([r['seconds'] for r in rows]):.2f} "
                    f"| {o.get('successes', '-')}/{o.get('pairs', '-')} "
                    f"| {o.get('guidance_seconds_mean', float('nan')):.2f} |"
                )
        if "sfm" in baselines:
            rows = [r for r in baselines["sfm"] if "size" in r]
            scene = baselines.get("sfm_scene")
            lines += ["", f"## Baseline: guidance through SfM (pycolmap), scene {scene} (paper Table 2)", ""]
            if not rows:
                lines.append("Skipped: pycolmap is not installed (`pip install '.[sfm]'`).")
            else:
                lines += sfm_table.table_lines(rows, int(rows[0]["pairs"]))
                lines += ["", f"Details: {rows[0]['report']}"]
    if real:
        lines += ["", "## Real photos (herz-jesus-p25), single step", ""]
        lines += [f"- {k}: {v}" for k, v in real.items() if not isinstance(v, list)]
    with open(report, "a") as fh:
        fh.write("\n".join(lines) + "\n")
