"""Store growth: synthetic stores of 200, 500, 1,000 and 2,000 photos x 2,000 features.

    python -m simulations.bench bench_store_growth
    python -m simulations.bench.bench_store_growth [--sizes 200,500,1000,2000] [--baseline 200,500]
                                                   [--incremental 200,500] [--json]

The scene is bench_store's synthetic one (simulations.store_synth: 26,000 points on a 300 m
facade, 40% distractors, the 2,000 strongest features per photo) with more and more photos of
it: a denser crowd at the same venue, as an event grows. Each size runs in a fresh process (so
its peak resident memory, VmHWM, is its own), photos generated one at a time and stored in a
SQLite file in batches of 100 without a dictionary, then one rebuild ("one batch then a
rebuild"); then 5 more photos one at a time (``add_photo``, the incremental path: quantised into
the current tree, geometric check, warm-started ranks); then one guidance step
(peer.guidance.planner.StepPlanner.step, target in the first photo) on 3 new views.

Per size: full build CPU seconds (ingest + rebuild, process CPU), one-more-photo CPU seconds
(median of 5), peak resident memory of the process, resident memory after the build, Kendall
distance of the global x / y ranks to the truth (each word's true position: the mean world x / y
of its observations' 3D points), word precision (share of word correspondences between photo
pairs that are the same 3D point), guidance step seconds; and the growth exponent of each
(least-squares slope of log(figure) on log(photos)).

Baseline in the same run: today's algorithm, the store of commit b318140 (``git archive``d into a
temporary folder and run in its own process the same way) at --baseline sizes only (200 and
500 by default: it takes ~3x longer and its memory grows ~2x faster; 1,000 took 84 s and 3.3 GB).

Incremental against full (--incremental sizes): the store built on the first 2/3 of the
photos, the last 1/3 added one at a time through the incremental path, against a full rebuild
of all: Kendall distance of each to the truth, Kendall distance between the two (words mapped to
their majority 3D point, over the points both rank), word precision of each.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
BASELINE_COMMIT = "b318140"  # main before this work (the "today")
SCENE = {"n_points": 26000, "facade": 300.0, "distractors": 0.4, "max_features": 2000, "seed": 1}
EXTRA = 5  # photos added one at a time after the build
VIEWS = 3  # new views for the guidance step
BATCH = 100  # photos per add_photos while filling the store


def _status(key: str) -> float:
    """VmHWM / VmRSS of this process, MB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


# ------------------------------------------------------------------- ground-truth figures ----
def word_points(store, ids: list[str], point_of: dict[str, np.ndarray]) -> tuple[np.ndarray, list[np.ndarray]]:
    """(word ids (W,) sorted, per word the true point ids of its observations)."""
    words, _, _ = store.ranks()
    obs: list[list[int]] = [[] for _ in range(len(words))]
    for pid in ids:
        w = store.words_of(pid)
        j = np.flatnonzero(w >= 0)
        k = np.searchsorted(words, w[j])
        ok = (k < len(words)) & (words[np.minimum(k, len(words) - 1)] == w[j])
        for kk, pt in zip(k[ok].tolist(), point_of[pid][j[ok]].tolist(), strict=True):
            obs[kk].append(pt)
    return words, [np.array(o, np.int64) for o in obs]


def precision(pts: list[np.ndarray]) -> float:
    """Share of a word's observation pairs that are the same 3D point (distractors: never)."""
    good = tot = 0
    for p in pts:
        n = len(p)
        tot += n * (n - 1) // 2
        real = p[p >= 0]
        if len(real):
            _, c = np.unique(real, return_counts=True)
            good += int((c * (c - 1) // 2).sum())
    return good / max(1, tot)


def truth_kendall(store, ids: list[str], point_of: dict[str, np.ndarray], points: np.ndarray) -> tuple[float, float]:
    """Kendall distance of the global x / y ranks to the words' true world x / y."""
    from sofa_store.kendall import discordant_share

    words, rx, ry = store.ranks()
    _, pts = word_points(store, ids, point_of)
    tx = np.full(len(words), np.nan)
    ty = np.full(len(words), np.nan)
    for k, p in enumerate(pts):
        p = p[p >= 0]
        if len(p):
            tx[k], ty[k] = points[p, 0].mean(), points[p, 1].mean()
    m = np.isfinite(tx)
    return discordant_share(rx[m], tx[m]), discordant_share(ry[m], ty[m])


def majority_point_ranks(store, ids: list[str], point_of: dict[str, np.ndarray]) -> dict[int, tuple[float, float]]:
    """3D point -> (rank x, rank y) of the word that sees it most (words of one point: first by id)."""
    words, rx, ry = store.ranks()
    _, pts = word_points(store, ids, point_of)
    out: dict[int, tuple[float, float]] = {}
    for k, p in enumerate(pts):
        p = p[p >= 0]
        if len(p):
            u, c = np.unique(p, return_counts=True)
            pt = int(u[np.argmax(c)])
            out.setdefault(pt, (float(rx[k]), float(ry[k])))
    return out


# --------------------------------------------------------------------------- one size -------
def _config(build: bool):
    from sofa_store import StoreConfig

    c = StoreConfig()
    return c if build else dataclasses.replace(c, min_photos_to_build=10**9, auto_rebuild=False)


def run_one(n: int, folder: str, incremental: bool) -> dict:
    """Build a store of n photos (module docstring) in ``folder``; figures as a dict."""
    from simulations.store_synth import iter_scene
    from sofa_store import Store

    out: dict = {"photos": n, "rss_start_mb": _status("VmRSS")}
    total = n + EXTRA + VIEWS
    points, photos = iter_scene(total, **SCENE)
    point_of: dict[str, np.ndarray] = {}
    path = os.path.join(folder, f"store-{n}.db")
    store = Store(path, _config(False))
    first = int(round(n * 2 / 3)) if incremental else n
    batch: list = []
    extra: list = []
    cpu_ingest = cpu_rebuild = 0.0
    for i, (pid, _cam, f, pt) in enumerate(photos):
        point_of[pid] = pt.astype(np.int32)
        if i >= n:
            extra.append((pid, f))
            continue
        batch.append((pid, f))
        if len(batch) == BATCH or i >= first - 1 or i == n - 1:  # after the build: one at a time
            c0 = time.process_time()
            store.add_photos(batch, rebuild=False)
            cpu_ingest += time.process_time() - c0
            batch = []
        if i == first - 1:
            store.config = _config(True)
            c0 = time.process_time()
            w0 = time.perf_counter()
            store.rebuild()
            cpu_rebuild += time.process_time() - c0
            out["rebuild_wall_s"] = time.perf_counter() - w0
    ids = store.photo_ids()[:n]
    out.update(build_cpu_s=cpu_ingest + cpu_rebuild, ingest_cpu_s=cpu_ingest, rebuild_cpu_s=cpu_rebuild)
    out["peak_build_mb"] = _status("VmHWM")
    out["rss_built_mb"] = _status("VmRSS")
    if incremental:
        out["incremental_ingest_cpu_s"] = cpu_ingest  # includes the one-at-a-time tail
        out["kendall_x"], out["kendall_y"] = truth_kendall(store, ids, point_of, points)
        out["precision"] = precision(word_points(store, ids, point_of)[1])
        inc = majority_point_ranks(store, ids, point_of)
        c0 = time.process_time()
        store.rebuild()
        out["full_rebuild_cpu_s"] = time.process_time() - c0
        out["full_kendall_x"], out["full_kendall_y"] = truth_kendall(store, ids, point_of, points)
        out["full_precision"] = precision(word_points(store, ids, point_of)[1])
        full = majority_point_ranks(store, ids, point_of)
        from sofa_store.kendall import discordant_share

        common = sorted(set(inc) & set(full))
        out["common_points"] = len(common)
        out["inc_vs_full_kendall_x"] = discordant_share([inc[p][0] for p in common], [full[p][0] for p in common])
        out["inc_vs_full_kendall_y"] = discordant_share([inc[p][1] for p in common], [full[p][1] for p in common])
        store.close()
        return out
    out["kendall_x"], out["kendall_y"] = truth_kendall(store, ids, point_of, points)
    out["precision"] = precision(word_points(store, ids, point_of)[1])
    st = store.stats()
    out.update(multi_view_words=st["multi_view_words"], observations=st["observations"], branching=st["branching"])
    one = []
    for pid, f in extra[:EXTRA]:
        c0 = time.process_time()
        store.add_photo(pid, f)
        one.append(time.process_time() - c0)
    out["one_more_cpu_s"] = float(np.median(one))
    out["one_more_max_cpu_s"] = float(np.max(one))
    out.update(_guidance_step(store, extra[EXTRA:]))
    out["peak_mb"] = _status("VmHWM")
    out["rss_end_mb"] = _status("VmRSS")
    store.close()
    return out


def _guidance_step(store, views: list) -> dict:
    """CPU seconds of one StepPlanner.step per new view, the target at the centre of the stored
    photo overlapping the view most (its SOFA interval): a session's step, not its setup."""
    from peer.guidance.planner import StepPlanner

    cpu, outcomes = [], []
    for _pid, view in views:
        over = store.overlapping(store.interval_of_words(store.quantize(view)))
        if not over:
            outcomes.append("no overlapping photo")
            continue
        dest = over[0][0]
        f = store.features(dest)
        planner = StepPlanner(store, {dest: (np.array([f.width / 2.0, f.height / 2.0]), 1.0)}, None)
        c0 = time.process_time()
        res = planner.step(view)
        cpu.append(time.process_time() - c0)
        outcomes.append(str(getattr(res, "status", None) or getattr(res, "reason", None) or type(res).__name__))
    return {"step_cpu_s": float(np.median(cpu)) if cpu else float("nan"), "step_outcomes": outcomes}


# ------------------------------------------------------------------------------ driver ------
def _child(n: int, baseline_dir: str | None, incremental: bool) -> dict:
    """Run one size in a fresh process (its own VmHWM); baseline_dir: the old sofa_store first on the path."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    path = [str(ROOT)] if baseline_dir is None else [baseline_dir, str(ROOT)]
    env["PYTHONPATH"] = os.pathsep.join(path)
    with tempfile.TemporaryDirectory(prefix="havealook-growth-") as folder:
        cmd = [sys.executable, "-m", "simulations.bench.bench_store_growth", "--one", str(n), "--folder", folder]
        if incremental:
            cmd.append("--incremental-one")
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=folder)
    if r.returncode != 0:
        return {"photos": n, "error": (r.stderr.strip().splitlines() or ["?"])[-1]}
    return json.loads(r.stdout.strip().splitlines()[-1])


def baseline_tree(folder: str) -> str | None:
    """Today's sofa_store (commit BASELINE_COMMIT) extracted into ``folder``; None without git."""
    try:
        arch = subprocess.run(["git", "-C", str(ROOT), "archive", BASELINE_COMMIT, "sofa_store"],
                              capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", folder], input=arch, check=True)
    except (OSError, subprocess.CalledProcessError) as exc:
        print(f"no baseline: cannot extract sofa_store at {BASELINE_COMMIT} ({exc})", flush=True)
        return None
    return folder


def exponent(sizes: list[int], values: list[float]) -> float:
    """Slope of log(value) on log(size) (NaN with fewer than 2 usable points)."""
    x = np.log([s for s, v in zip(sizes, values, strict=True) if v and np.isfinite(v) and v > 0])
    y = np.log([v for v in values if v and np.isfinite(v) and v > 0])
    return float(np.polyfit(x, y, 1)[0]) if len(x) >= 2 else float("nan")


COLS = [("build_cpu_s", "build CPU s", "{:.1f}"), ("one_more_cpu_s", "one more photo CPU s", "{:.3f}"),
        ("peak_mb", "peak MB", "{:.0f}"), ("rss_built_mb", "resident after build MB", "{:.0f}"),
        ("kendall_x", "Kendall x (truth)", "{:.4f}"), ("kendall_y", "Kendall y (truth)", "{:.4f}"),
        ("precision", "word precision", "{:.3f}"), ("step_cpu_s", "guidance step CPU s", "{:.3f}")]


def _table(rows: list[dict], title: str) -> str:
    lines = [f"{title}", "| photos | " + " | ".join(c[1] for c in COLS) + " |", "|---" * (len(COLS) + 1) + "|"]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['photos']} | error: {r['error']} |")
            continue
        lines.append(f"| {r['photos']} | " + " | ".join(
            (c[2].format(r[c[0]]) if isinstance(r.get(c[0]), int | float) else "-") for c in COLS) + " |")
    ok = [r for r in rows if "error" not in r]
    if len(ok) >= 2:
        lines.append("| exponent | " + " | ".join(
            f"{exponent([r['photos'] for r in ok], [r.get(c[0], float('nan')) for r in ok]):.2f}"
            for c in COLS) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="200,500,1000,2000")
    ap.add_argument("--baseline", default="200,500", help="sizes run with today's store too ('' for none)")
    ap.add_argument("--incremental", default="200,500", help="sizes of the incremental-vs-full comparison")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--one", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--folder", help=argparse.SUPPRESS)
    ap.add_argument("--incremental-one", action="store_true", help=argparse.SUPPRESS)
    a, _ = ap.parse_known_args(sys.argv[1:] if argv is None else argv)  # (python -m simulations.bench NAME)
    if a.one:
        print(json.dumps(run_one(a.one, a.folder, a.incremental_one), default=float))
        return 0
    sizes = [int(s) for s in a.sizes.split(",") if s]
    base = [int(s) for s in a.baseline.split(",") if s]
    incs = [int(s) for s in a.incremental.split(",") if s]
    print(f"load {os.getloadavg()[0]:.1f} at start (2 cores shared)", flush=True)
    new: list[dict] = []
    old: list[dict] = []
    inc: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="havealook-baseline-") as bdir:
        bt = baseline_tree(bdir) if base else None
        for n in sizes:
            if bt is not None and n in base:
                old.append(_child(n, bt, False))
                print("baseline " + json.dumps(old[-1], default=float), flush=True)
            new.append(_child(n, None, False))
            print("new " + json.dumps(new[-1], default=float), flush=True)
            if n in incs:  # right after its size: on a shared machine the small figures come first
                inc.append(_child(n, None, True))
                print("incremental " + json.dumps(inc[-1], default=float), flush=True)
        for n in [n for n in incs if n not in sizes]:
            inc.append(_child(n, None, True))
            print("incremental " + json.dumps(inc[-1], default=float), flush=True)
    print(f"load {os.getloadavg()[0]:.1f} at end", flush=True)
    print(_table(new, "this store (features on demand, file store):"))
    if old:
        print(_table(old, f"baseline (today's store, {BASELINE_COMMIT}), sizes {a.baseline} only:"))
        for o in old:
            m = next((r for r in new if r["photos"] == o["photos"]), None)
            if m is None or "error" in m or "error" in o:
                continue
            print(f"ratios at {o['photos']} photos (baseline / this): build CPU "
                  f"{o['build_cpu_s'] / m['build_cpu_s']:.2f}x, peak {o['peak_mb'] / m['peak_mb']:.2f}x, "
                  f"one more photo {o['one_more_cpu_s'] / m['one_more_cpu_s']:.2f}x, resident after build "
                  f"{o['rss_built_mb'] / m['rss_built_mb']:.2f}x")
    for r in inc:
        if "error" in r:
            print(f"incremental at {r['photos']}: error {r['error']}")
            continue
        print(f"incremental at {r['photos']} photos (built on 2/3, last 1/3 one at a time) vs a full rebuild: "
              f"Kendall to truth x/y {r['kendall_x']:.4f}/{r['kendall_y']:.4f} vs {r['full_kendall_x']:.4f}/"
              f"{r['full_kendall_y']:.4f}; between them x/y {r['inc_vs_full_kendall_x']:.4f}/"
              f"{r['inc_vs_full_kendall_y']:.4f} over {r['common_points']} points; word precision "
              f"{r['precision']:.3f} vs {r['full_precision']:.3f}")
    if a.json:
        print(json.dumps({"new": new, "baseline": old, "incremental": inc}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
