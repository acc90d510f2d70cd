"""`havealook demo`: the main job — simulated peers on this machine, one look request, closed-loop guidance."""

from __future__ import annotations

import argparse
import json
import sys

from simulations.demo_config import DemoConfig

# `havealook` loads this module for every command: register() reads only DemoConfig (a light
# module); run() imports the demo itself (peers, worlds) when the command is chosen.


def register(sub: argparse._SubParsersAction) -> None:
    d = DemoConfig()
    p = sub.add_parser(
        "demo",
        help="the main job: N simulated peers over loopback Zenoh, Alice asks, the others are guided",
        description="Start N simulated peers as separate processes on loopback Zenoh in a synthetic world; "
        "their SOFA stores converge; Alice asks 'have a look at what I see'; every other peer is guided "
        "there in closed loop by a simulated user. Writes overlays, figure strips, logs and a summary.",
    )
    p.add_argument("--peers", type=int, default=d.peers, help=f"peers that answer (default {d.peers})")
    p.add_argument("--scene", default=d.scene, help=f"world (default {d.scene}; see `havealook world list`)")
    p.add_argument("--seed", type=int, default=d.seed, help=f"seed (default {d.seed})")
    p.add_argument("--out", default=d.out, help=f"output folder (default {d.out})")
    p.add_argument(
        "--photos-per-peer", type=int, default=d.photos_per_peer, help="crowd photos each seat shares (default: all)"
    )
    p.add_argument(
        "--max-features",
        type=int,
        default=d.max_features,
        help=f"SIFT features per shared photo (default {d.max_features}; 4000 is the peers' own default)",
    )
    p.add_argument("--keep", action="store_true", help="keep the peers' stores in OUT/peers (default: deleted)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on the last line")
    p.add_argument("--web", metavar="HOST:PORT", nargs="?", const="127.0.0.1:8444",
                   help="serve the session page (every peer's guidance live) at http://HOST:PORT/session "
                   "(default 127.0.0.1:8444); its URL is printed first")
    p.add_argument("--web-hold", type=float, default=30.0, metavar="S",
                   help="with --web: keep serving S seconds after the look (default 30)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from simulations.demo import peer_line, run_demo, total_line

    if args.peers < 1:
        raise ValueError("--peers must be at least 1")
    cfg = DemoConfig(
        scene=args.scene,
        peers=args.peers,
        seed=args.seed,
        out=args.out,
        photos_per_peer=args.photos_per_peer,
        max_features=args.max_features,
        keep=args.keep,
    )
    verbose = getattr(args, "verbose", 0) > 0  # progress (replicas, every guidance step) with -v only

    def say(m: str) -> None:
        if verbose:
            print(m, file=sys.stderr, flush=True)

    def show(url: str) -> None:
        print(f"watch the demo: {url}", flush=True)

    s = run_demo(cfg, say=say, web=args.web, on_web=show, web_hold_s=args.web_hold)
    for a in s["per_peer"]:
        print(peer_line(a))
    print(total_line(s, cfg.out))
    if args.json:
        print(json.dumps(s, default=str))
    return 0 if s["answers"] == cfg.peers else 1
