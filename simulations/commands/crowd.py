"""`havealook crowd`: the event scenario at scale — N peers x M photos on loopback, look requests."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from simulations.demo_config import DemoConfig

# `havealook` loads this module for every command: run() imports the crowd scenario (peer
# processes, worlds) only when the command is chosen.


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "crowd",
        help="the event scenario at scale: N peer processes x M photos, replicas, look latency, memory",
        description="Start N `havealook peer` processes on loopback Zenoh, each sharing M photos; measure the "
        "time until every replica holds all N*M photos, the latency from a look request to the first "
        "guidance update, answers and successes, and peak memory per peer.",
    )
    p.add_argument("--peers", type=int, default=20, help="peer processes (default 20)")
    p.add_argument("--photos-per-peer", type=int, default=10, help="photos each peer shares (default 10)")
    p.add_argument("--looks", type=int, default=2, help="look requests asked one after the other (default 2)")
    features = DemoConfig().max_features  # the one default of demo and crowd (simulations/demo_config.py)
    p.add_argument("--max-features", type=int, default=features, help=f"SIFT features per photo (default {features})")
    p.add_argument(
        "--scene",
        default="real",
        help="'real': crops of the real photo sets (see --data) as folder peers (default); "
        "or a synthetic scene (park1, urban1, ...) whose seats have simulated users",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="DIR",
        help="where the real photo sets are (lund-door/, herz-jesus-p25/; default $HAVEALOOK_DATA, "
        "else ../shared/data relative to the current directory or the source tree)",
    )
    p.add_argument("--seed", type=int, default=0, help="world seed for --scene (default 0)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds to wait for the replicas (default 900)")
    p.add_argument("--out", default=None, help="keep the peers' stores, logs and status here (default: temporary)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object on the last line")
    p.add_argument("--no-shared-rebuild", action="store_true",
                   help="every peer computes its own rebuilds (the baseline of shared rebuilds)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from simulations.crowd import run_crowd

    if getattr(args, "no_shared_rebuild", False):
        import os

        os.environ["HAVEALOOK_SHARED_REBUILD"] = "off"  # the peer processes inherit it (peer.commands.peer)

    if args.peers < 2 or args.photos_per_peer < 1:
        raise ValueError("need --peers >= 2 and --photos-per-peer >= 1")
    scene = None if args.scene == "real" else args.scene
    if scene is None:
        from simulations.scenario.data import data_dir

        for photo_set in ("lund-door", "herz-jesus-p25"):  # FileNotFoundError: a one-line error, exit 1
            data_dir(args.data, photo_set)

    def say(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="havealook_crowd_") as tmp:
        wd = Path(args.out) if args.out else Path(tmp)
        r = run_crowd(args.peers, args.photos_per_peer, args.looks, args.max_features, wd,
                      timeout=args.timeout, scene=scene, seed=args.seed, say=say, data=args.data)
    for k, v in r.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    if args.json:
        print(json.dumps(r, default=str))
    return 0 if r.get("complete") else 1
