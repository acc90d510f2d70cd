"""Where the time from the last photo to agreement goes, from a crowd's status files.

Usage: ``python -m simulations.bench.rebuild_phases OUT`` where OUT is a ``havealook crowd --out``
folder (its peers/*.status.json). Each replica's status carries ``store_state.rebuild_phases`` (wall-clock
times of the phases of its latest rebuild, peer.net.shared_rebuild.SharedRebuild.mark) and its
store state's ``time`` (when the status last changed the store state). Times are printed in
seconds after the last photo was published (the latest ``published_time`` of all peers): the
builder's phases, then per phase the median and the max over the replicas that fetched.
"""

from __future__ import annotations

import json
import statistics
import sys
from pathlib import Path

BUILDER = ("planned", "compute_start", "computed", "published", "installed")
FETCHER = ("planned", "fetch_start", "parts_received", "checked", "installed")


def breakdown(out: Path) -> dict:
    """{"builders": [{peer, phase: s after the last photo}], "fetchers": {phase: {median, max}},
    "agree_s": latest store-state time after the last photo, "last_photo_to_last_ingest_s"}."""
    sts = [json.loads(p.read_text()) for p in sorted((out / "peers").glob("*.status.json"))]
    t0 = max(s["published_time"] for s in sts if s.get("published_time"))
    builders, fetch = [], {k: [] for k in FETCHER}
    for s in sts:
        ph = s["store_state"].get("rebuild_phases") or {}
        if "computed" in ph:
            builders.append({"peer": s["peer_id"], **{k: round(ph[k] - t0, 2) for k in BUILDER if k in ph}})
        elif "fetch_start" in ph:
            for k in FETCHER:
                if k in ph:
                    fetch[k].append(ph[k] - t0)
    fetchers = {k: {"median": round(statistics.median(v), 2), "max": round(max(v), 2), "n": len(v)}
                for k, v in fetch.items() if v}
    return {
        "builders": builders,
        "fetchers": fetchers,
        "last_photo_to_last_ingest_s": round(max(s.get("last_ingest_time") or t0 for s in sts) - t0, 2),
        "agree_s": round(max(s["store_state"]["time"] for s in sts) - t0, 2),
    }


if __name__ == "__main__":
    print(json.dumps(breakdown(Path(sys.argv[1])), indent=1))
