"""Shared rebuilds at the crowd's scale: `havealook crowd` with sharing on and, in the same run,
the baseline with sharing off (every peer computes its own rebuilds, HAVEALOOK_SHARED_REBUILD=off
for the peer processes). Prints the figures of both and the ratios.

    python -m simulations.bench bench_shared_rebuild            (20 peers x 10 photos, 800 features)
    python -m simulations.bench.bench_shared_rebuild --peers 6 --photos-per-peer 4

Figures: complete / agreeing seconds after the last photo, first guidance step median after a look,
peak memory per peer (median, max), rebuilds computed / installed from a peer / published (summed
over the peers' status "rebuilds"), the shared generation's size, the machine's load.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

KEYS = ("last_photo_to_all_replicas_s", "last_photo_to_all_agree_s", "first_step_median_s", "first_update_median_s",
        "peak_rss_mb_median", "peak_rss_mb_max", "pss_mb_end_median", "computed", "installed_shared", "published",
        "generations", "computed_per_generation", "generation_bytes")


def _load() -> str:
    return " ".join(f"{v:.1f}" for v in os.getloadavg())


def _rebuild_counts(wd: Path) -> dict[str, float]:
    """Sums of the peers' status "rebuilds" and the largest shared generation (status files in ``wd``)."""
    out = {"computed": 0.0, "installed_shared": 0.0, "published": 0.0, "generation_bytes": 0.0}
    per_peer = []  # background rebuilds each replica installed (computed or shared): its generations
    for f in sorted(wd.rglob("*.status.json")):
        try:
            st = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        rb = st.get("rebuilds") or {}
        for k, v in rb.items():
            if k in out:
                out[k] += v
        per_peer.append(rb.get("computed", 0) + rb.get("installed_shared", 0))
        size = (st.get("store_state") or {}).get("shared_generation_bytes") or 0
        out["generation_bytes"] = max(out["generation_bytes"], float(size))
    out["generations"] = statistics.median(per_peer) if per_peer else 0.0
    out["computed_per_generation"] = out["computed"] / out["generations"] if out["generations"] else 0.0
    return out


def run_one(shared: bool, peers: int, per_peer: int, features: int, looks: int, wd: Path) -> dict:
    """One crowd run; its figures with the rebuild counters."""
    from simulations.crowd import run_crowd

    if shared:
        os.environ.pop("HAVEALOOK_SHARED_REBUILD", None)
    else:
        os.environ["HAVEALOOK_SHARED_REBUILD"] = "off"
    load0 = _load()
    try:
        r = run_crowd(peers, per_peer, looks, features, wd, timeout=900.0)
    finally:
        os.environ.pop("HAVEALOOK_SHARED_REBUILD", None)
    r.update(_rebuild_counts(wd))
    r["load_before"], r["load_after"] = load0, _load()
    return r


def main(argv: list[str] | None = None) -> None:
    from simulations.demo_config import DemoConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--peers", type=int, default=20)
    ap.add_argument("--photos-per-peer", type=int, default=10)
    ap.add_argument("--max-features", type=int, default=DemoConfig().max_features)
    ap.add_argument("--looks", type=int, default=2)
    ap.add_argument("--out", default=None, help="keep the runs' folders here")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv if argv is not None else [])
    with tempfile.TemporaryDirectory(prefix="bench_shared_") as tmp:
        root = Path(args.out or tmp)
        res = {}
        for name, shared in (("shared", True), ("baseline", False)):
            t0 = time.time()
            res[name] = run_one(shared, args.peers, args.photos_per_peer, args.max_features, args.looks, root / name)
            res[name]["wall_s"] = time.time() - t0
    print(f"{args.peers} peers x {args.photos_per_peer} photos, {args.max_features} features; "
          f"load {res['shared']['load_before']} -> {res['baseline']['load_after']}")
    print(f"{'figure':34s} {'shared':>12s} {'no sharing':>12s} {'ratio':>8s}")
    for k in KEYS:
        a, b = res["shared"].get(k), res["baseline"].get(k)
        ratio = f"{a / b:.2f}" if isinstance(a, int | float) and isinstance(b, int | float) and b else "-"
        fa = f"{a:.2f}" if isinstance(a, float) else str(a)
        fb = f"{b:.2f}" if isinstance(b, float) else str(b)
        print(f"{k:34s} {fa:>12s} {fb:>12s} {ratio:>8s}")
    for name in res:
        r = res[name]
        print(f"{name}: agreed {r.get('agreed')}, fingerprints {r.get('fingerprints')}, words {r.get('words')}, "
              f"answers {r.get('answers')}, wall {r['wall_s']:.0f} s")
    if args.json:
        print(json.dumps(res, default=str))


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
