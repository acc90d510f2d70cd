"""Crowd over loopback: N `havealook peer` processes x M photos each, replicas, look latency, memory.

Figures: time from the last photo published to every replica holding all N*M photos; latency
from a look request to each responder's first update ("accepted") and first guidance step,
median and worst; answers and successes; peak RSS per peer. The same run with a small baseline
crowd (2 peers) in the same process gives the ratios (machines are noisy).

Photos: crops of the real photo sets in ../shared/data (lund-door, herz-jesus-p25) so that photos
overlap like a crowd's; each peer is a folder source (fixed view: one guidance step, no user).

    python -m simulations.bench.bench_net [--peers 20] [--photos-per-peer 10] [--looks 2] [--json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2

SHARED = Path(__file__).resolve().parents[3] / "shared" / "data"
SESSION = "crowd"
SECRET = "bench-secret"


def crowd_photos(n: int, size: tuple[int, int] = (480, 360)) -> list:
    """n overlapping crops (W x H) of the real photo sets at half size, deterministic."""
    paths = sorted((SHARED / "lund-door" / "images").glob("*.JPG")) + sorted(
        (SHARED / "herz-jesus-p25" / "images").glob("*")
    )
    if not paths:
        raise SystemExit(f"bench_net needs the photo sets in {SHARED}")
    imgs = [cv2.resize(cv2.imread(str(p)), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) for p in paths]
    w, h = size
    out = []
    k = 0
    while len(out) < n:
        img = imgs[k % len(imgs)]
        j = k // len(imgs)  # which crop of this photo
        H, W = img.shape[:2]
        fx, fy = [0.0, 1.0, 0.5, 0.0, 1.0, 0.5, 0.25, 0.75][j % 8], [0.0, 1.0, 0.5, 1.0, 0.0, 0.0, 0.5, 0.5][j % 8]
        x0, y0 = int(fx * max(W - w, 0)), int(fy * max(H - h, 0))
        out.append(img[y0 : y0 + h, x0 : x0 + w].copy())
        k += 1
    return out


def run_crowd(n_peers: int, per_peer: int, looks: int, max_features: int, wd: Path, timeout: float = 900.0) -> dict:
    from peer.net.launch import start_mesh, stop_all, wait_until
    from peer.net.node import Peer
    from peer.net.zenoh_config import make_config

    photos = crowd_photos(n_peers * per_peer)
    sources = []
    for i in range(n_peers):
        d = wd / f"src{i:02d}"
        d.mkdir(parents=True, exist_ok=True)
        for j in range(per_peer):
            cv2.imwrite(str(d / f"ph{j:02d}.jpg"), photos[i * per_peer + j], [cv2.IMWRITE_JPEG_QUALITY, 90])
        sources.append(["--photos", str(d)])
    ids = [f"peer{i:02d}" for i in range(n_peers)]
    total = n_peers * per_peer
    t_start = time.time()
    procs = start_mesh(
        SESSION, SECRET, wd / "peers", sources, ids=ids, extra_args=["--no-jpegs", "--max-features", str(max_features)]
    )
    result: dict = {"peers": n_peers, "photos_per_peer": per_peer, "max_features": max_features}
    try:
        ok = wait_until(lambda: all(p.status() and p.status()["n_photos"] == total for p in procs), timeout, 0.5)
        sts = [p.status() or {} for p in procs]
        pub = [s.get("published_time") for s in sts]
        last_ing = [s.get("last_ingest_time") for s in sts]
        result["complete"] = ok
        result["replica_sizes"] = sorted({s.get("n_photos", 0) for s in sts})
        last_rcv = [s.get("last_receive_time") for s in sts]
        if ok and all(pub) and all(last_ing):
            t_last_photo = max(pub)
            result["startup_to_last_photo_s"] = t_last_photo - t_start
            # transport: every replica has received every feature set (own ones count as received)
            if all(last_rcv):
                result["last_photo_to_all_received_s"] = max(0.0, max(last_rcv) - t_last_photo)
            # store: every replica has ingested every photo (bound by the store's ingest cost on 2 cores)
            result["last_photo_to_all_replicas_s"] = max(last_ing) - t_last_photo
        rss0 = [s.get("peak_rss_mb") or 0.0 for s in sts]
        result["peak_rss_mb_before_looks_median"] = statistics.median(rss0)
        result["ingest_errors"] = sum(s.get("counters", {}).get("ingest_errors", 0) for s in sts)
        # Look requests from a bystander (no replica), one at a time.
        acc, step, answers, successes, expected = [], [], 0, 0, 0
        conf = make_config("peer", ["tcp/127.0.0.1:0"], [procs[0].endpoint])
        with Peer(SESSION, SECRET, "asker", zconf=conf, replica=False) as me:
            wait_until(lambda: len(me.present()) >= n_peers, 30)
            for k in range(looks):
                target = f"{ids[(k * 7) % n_peers]}.ph{(k * 3) % per_peer:02d}"
                h = me.look(target)
                h.wait(timeout=max(120.0, 20.0 * n_peers))
                if h.pending():
                    h.cancel("bench timeout")
                expected += len(h.expected)
                acc += list(h.first_update_s.values())
                step += list(h.first_step_s.values())
                answers += len(h.done)
                successes += sum(d.success for d in h.done.values())
                h.close()
        result["looks"] = looks
        result["answers"] = f"{answers}/{expected}"
        result["successes"] = successes
        for name, v in (("first_update", acc), ("first_step", step)):
            if v:
                result[f"{name}_median_s"] = statistics.median(v)
                result[f"{name}_worst_s"] = max(v)
        time.sleep(1.0)  # one more status write with the peak memory after the looks
        rss = [(p.status() or {}).get("peak_rss_mb") or 0.0 for p in procs]
        result["peak_rss_mb_median"] = statistics.median(rss)
        result["peak_rss_mb_max"] = max(rss)
    finally:
        stop_all(procs)
    result["exit_codes"] = sorted({p.proc.returncode for p in procs})
    return result


def store_ingest_baseline(n: int, max_features: int, wd: Path) -> dict:
    """One Store in this process ingesting the same n photos (wire form) one by one: the floor for a replica."""
    from dataclasses import replace

    from peer.config import FeatureConfig
    from peer.features import extract_features
    from peer.net.node import features_message, store_features
    from sofa_store import Store

    fc = replace(FeatureConfig(), max_features=max_features)
    feats = [
        store_features(features_message("p", f"x{i}", extract_features(img, fc), None, {}))
        for i, img in enumerate(crowd_photos(n))
    ]
    store = Store(str(wd / "baseline.sqlite"))
    try:
        t0 = time.perf_counter()
        for i, f in enumerate(feats):
            store.add_photo(f"p.x{i}", f)
        total = time.perf_counter() - t0
    finally:
        store.close()
    return {"photos": n, "ingest_total_s": total, "ingest_per_photo_s": total / n}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--peers", type=int, default=20)
    ap.add_argument("--photos-per-peer", type=int, default=10)
    ap.add_argument("--looks", type=int, default=2)
    ap.add_argument("--max-features", type=int, default=800)
    ap.add_argument("--baseline-peers", type=int, default=2)
    ap.add_argument(
        "--store-baseline",
        action="store_true",
        help="also time one in-process Store ingesting all N*M photos (the floor for a replica)",
    )
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    import signal

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # run the finally blocks: stop the peers
    with tempfile.TemporaryDirectory(prefix="bench_net_") as tmp:
        base = run_crowd(args.baseline_peers, args.photos_per_peer, 1, args.max_features, Path(tmp) / "base")
        crowd = run_crowd(args.peers, args.photos_per_peer, args.looks, args.max_features, Path(tmp) / "crowd")
        store = (
            store_ingest_baseline(args.peers * args.photos_per_peer, args.max_features, Path(tmp))
            if args.store_baseline
            else None
        )
    ratios = {}
    if store and "last_photo_to_all_replicas_s" in crowd:
        ratios["all_replicas_vs_one_store_ingest"] = crowd["last_photo_to_all_replicas_s"] / store["ingest_total_s"]
    for k in (
        "last_photo_to_all_received_s",
        "last_photo_to_all_replicas_s",
        "first_update_median_s",
        "first_step_median_s",
        "peak_rss_mb_max",
    ):
        if k in base and k in crowd and base[k]:
            ratios[k] = crowd[k] / base[k]
    out = {"baseline": base, "crowd": crowd, "store_baseline": store, "ratio_crowd_vs_baseline": ratios}
    if args.json:
        print(json.dumps(out))
    else:
        for name, r in (("baseline", base), ("crowd", crowd), ("one store in-process", store or {})):
            print(f"{name}: " + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in r.items()))
        print("ratios crowd/baseline: " + ", ".join(f"{k}={v:.2f}" for k, v in ratios.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
