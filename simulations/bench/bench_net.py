"""Crowd over loopback: N `havealook peer` processes x M photos each, replicas, look latency, memory.

Figures: time from the last photo published to every replica holding all N*M photos (received,
complete = stored + quantised + ranked, agreeing = rebuilt with one fingerprint); latency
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
import signal
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from peer.config import FeatureConfig
from peer.features import extract_features
from peer.net.node import features_message, store_features
from simulations.crowd import crowd_photos, run_crowd
from sofa_store import Store


def store_ingest_baseline(n: int, max_features: int, wd: Path) -> dict:
    """One Store in this process ingesting the same n photos (wire form) one by one with inline
    rebuilds (the replica before batching), and as one burst plus one rebuild (a replica now)."""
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
    # what a replica does now: the burst in one add_photos, then one rebuild prepared and installed
    store = Store(str(wd / "batched.sqlite"))
    try:
        t0 = time.perf_counter()
        store.add_photos([(f"p.x{i}", f) for i, f in enumerate(feats[:2])], rebuild=False)  # first tree
        store.add_photos([(f"p.x{i}", f) for i, f in enumerate(feats) if i >= 2], rebuild=False)
        complete = time.perf_counter() - t0
        store.install_rebuild(store.prepare_rebuild())
        settled = time.perf_counter() - t0
    finally:
        store.close()
    return {
        "photos": n,
        "ingest_total_s": total,
        "ingest_per_photo_s": total / n,
        "batched_complete_s": complete,
        "batched_settled_s": settled,
    }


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
        "last_photo_to_all_agree_s",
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
