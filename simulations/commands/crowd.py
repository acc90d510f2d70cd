"""`havealook crowd`: the event scenario at scale — N peers x M photos on loopback, look requests."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from simulations.crowd_config import CrowdConfig
from simulations.demo_config import DemoConfig

# `havealook` loads this module for every command: run() imports the crowd scenario (peer
# processes, worlds) only when the command is chosen.


def register(sub: argparse._SubParsersAction) -> None:
    c = CrowdConfig()
    p = sub.add_parser(
        "crowd",
        help="the event scenario at scale: N peer processes x M photos, replicas, guidance by ground truth, memory",
        description="Start N `havealook peer` processes on loopback Zenoh, each sharing M photos; measure the "
        "time until every replica holds all photos and agrees, the latency from a look request to the first "
        "guidance update and step, the answers counted by ground truth (claimed successes, successes, false "
        "claims, unconfirmed, no overlap, failures), and peak memory per peer. By default the peers are world "
        "seats whose cameras turn (simulated users follow the overlay); --routers and --link-* give an "
        "event's network.",
    )
    p.add_argument("--peers", type=int, default=c.peers, help=f"peer processes (default {c.peers})")
    p.add_argument("--photos-per-peer", type=int, default=c.photos_per_peer,
                   help=f"photos each peer shares (default {c.photos_per_peer}; a world seat shares at most its "
                   "share of the scene's photos)")
    p.add_argument("--looks", type=int, default=c.looks, help=f"look requests asked one after the other "
                   f"(default {c.looks})")
    features = DemoConfig().max_features  # the one default of demo and crowd (simulations/demo_config.py)
    p.add_argument("--max-features", type=int, default=features, help=f"SIFT features per photo (default {features})")
    p.add_argument(
        "--scene",
        default=c.scene,
        help=f"a synthetic scene (park1, urban1, ..., default {c.scene}: the most crowd photos) whose seats are "
        "cameras that turn, held by simulated users, judged by ground truth; or 'real': crops of the real photo "
        "sets (see --data) as photo-folder peers that cannot turn (the crowd before; one guidance step each)",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="DIR",
        help="where the real photo sets are for --scene real (lund-door/, herz-jesus-p25/; default "
        "$HAVEALOOK_DATA, else ../shared/data relative to the current directory or the source tree)",
    )
    p.add_argument("--seed", type=int, default=0, help="world seed for a synthetic --scene (default 0)")
    g = p.add_argument_group("an event's network (all on 127.0.0.1)")
    g.add_argument("--routers", type=int, default=c.routers, metavar="N",
                   help="start N Zenoh routers (connected to each other) and run the peers as their clients, "
                   "spread round robin (default 0: the peers form a mesh around one seed)")
    g.add_argument("--link-delay-ms", type=float, default=c.link_delay_ms, metavar="MS",
                   help="venue Wi-Fi between each client peer and its router: one-way delay per direction in ms "
                   "(RTT = 2 x MS; e.g. 50), through a user-space TCP relay (this kernel has no netem); needs "
                   "--routers")
    g.add_argument("--link-loss", type=float, default=c.link_loss, metavar="P",
                   help="on that link, the probability that a TCP segment is lost (e.g. 0.02); the relay never "
                   "drops bytes but stalls the direction by --link-stall-ms per lost segment, as TCP's "
                   "retransmission would (in order: everything behind it waits)")
    g.add_argument("--link-stall-ms", type=float, default=c.link_stall_ms, metavar="MS",
                   help=f"what one lost segment costs (default {c.link_stall_ms:g}: Linux's minimum "
                   "retransmission timeout)")
    p.add_argument("--timeout", type=float, default=c.timeout_s, help=f"seconds to wait for the replicas "
                   f"(default {c.timeout_s:g})")
    p.add_argument("--look-timeout", type=float, default=None, metavar="S",
                   help="seconds one look's answers are awaited (default max(120, 20 per peer))")
    p.add_argument("--out", default=None, help="keep the peers' stores, logs and status here (default: temporary)")
    p.add_argument("--json", action="store_true", help="print the figures as one JSON object on the last line")
    p.add_argument("--no-shared-rebuild", action="store_true",
                   help="every peer computes its own rebuilds (the baseline of shared rebuilds)")
    p.add_argument("--render-in-peers", action="store_true",
                   help="world seats render their simulated cameras in their own processes (each holds the World), "
                   "not in the one render service the crowd starts by default (simulations.render_service)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from simulations.crowd import run_crowd
    from simulations.link_relay import LinkConfig

    if getattr(args, "no_shared_rebuild", False):
        import os

        os.environ["HAVEALOOK_SHARED_REBUILD"] = "off"  # the peer processes inherit it (peer.commands.peer)

    if args.peers < 2 or args.photos_per_peer < 1:
        raise ValueError("need --peers >= 2 and --photos-per-peer >= 1")
    if args.routers < 0:
        raise ValueError("--routers must be >= 0")
    link = LinkConfig(args.link_delay_ms, args.link_loss, args.link_stall_ms, args.seed)
    if not 0.0 <= link.loss < 1.0 or link.delay_ms < 0 or link.stall_ms < 0:
        raise ValueError("need --link-delay-ms >= 0, 0 <= --link-loss < 1 and --link-stall-ms >= 0")
    if link.active() and args.routers == 0:
        raise ValueError("--link-delay-ms/--link-loss stand between phones and routers: give --routers N too")
    scene = None if args.scene == "real" else args.scene
    if scene is None:
        from simulations.scenario.data import data_dir

        for photo_set in ("lund-door", "herz-jesus-p25"):  # FileNotFoundError: a one-line error, exit 1
            data_dir(args.data, photo_set)
    else:
        if args.data is not None:
            raise ValueError(f"--data is where the real photo sets are, for --scene real (not --scene {scene})")
        from simulations.world import SCENES

        if scene not in SCENES:
            raise ValueError(f"unknown --scene {scene!r} (known: real, {', '.join(sorted(SCENES))})")

    def say(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="havealook_crowd_") as tmp:
        wd = Path(args.out) if args.out else Path(tmp)
        r = run_crowd(args.peers, args.photos_per_peer, args.looks, args.max_features, wd,
                      timeout=args.timeout, scene=scene, seed=args.seed, say=say, data=args.data,
                      routers=args.routers, link=link, look_timeout_s=args.look_timeout,
                      render_service=not getattr(args, "render_in_peers", False))
    for k, v in r.items():
        print(f"{k}: {v:.3f}" if isinstance(v, float) else f"{k}: {v}")
    if args.json:
        print(json.dumps(r, default=str))
    return 0 if r.get("complete") else 1
