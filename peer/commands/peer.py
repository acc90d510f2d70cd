"""`havealook peer`: join a session as a peer with a camera (a world seat, a photo folder or a video).

    havealook peer --session S --secret K [--listen E] [--connect E] [--mode peer|client|router]
                   (--world SCENE --seat N | --photos DIR | --video SRC) [--db FILE]

It publishes its photos, keeps a replica of everyone's, answers look requests with guidance on
its camera, and runs until SIGINT/SIGTERM (or --duration seconds). One line on stdout when ready:
"ready <peer id> photos=<n> zid=<zid>"; logs on stderr.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
import time
from dataclasses import replace

from peer.config import NetworkConfig
from peer.net import zenoh_config

SECRET_ENV = "HAVEALOOK_SECRET"


def add_session_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--session", required=True, help="session name, [A-Za-z0-9_-]")
    p.add_argument(
        "--secret",
        default=None,
        help=f"session join secret (default: ${SECRET_ENV}); every message is HMAC-signed with it",
    )
    zenoh_config.add_arguments(p)


def secret_of(args: argparse.Namespace) -> str:
    secret = args.secret if args.secret is not None else os.environ.get(SECRET_ENV, "")
    if not secret:
        raise ValueError(f"a session secret is required (--secret or ${SECRET_ENV})")
    return secret


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "peer",
        help="join a session as a peer with a camera",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_session_arguments(p)
    p.add_argument("--id", dest="peer_id", default=None, help="peer id (default: random)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--world", metavar="SCENE", help="simulated seat in a synthetic world (plug-in 'world')")
    src.add_argument("--photos", metavar="DIR", help="a folder of photos (its last photo is the fixed view)")
    src.add_argument("--video", metavar="SRC", help="a video file or a webcam index through OpenCV")
    p.add_argument("--seat", type=int, default=0, help="--world: seat number of this peer")
    p.add_argument("--seats", type=int, default=None, help="--world: number of seats sharing the crowd photos")
    p.add_argument("--photos-per-peer", type=int, default=None, help="--world: photos this seat shares")
    p.add_argument("--seed", type=int, default=0, help="--world: world and user seed")
    p.add_argument("--db", default=None, help="SQLite file of this peer's store (default: ./<id>.sqlite)")
    p.add_argument("--status", default=None, help="write a JSON status file here (updated as photos arrive)")
    p.add_argument("--duration", type=float, default=None, help="leave after this many seconds")
    p.add_argument("--max-features", type=int, default=None, help="SIFT features per own photo (default: config)")
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="leave when the process that started this one dies (scripted runs never leak peers)",
    )
    p.add_argument("--no-jpegs", action="store_true", help="do not keep received JPEGs (features only)")
    p.set_defaults(func=run)


def make_source(args: argparse.Namespace):
    if args.photos:
        from peer.sources.folder import FolderSource

        return FolderSource(args.photos)
    if args.video:
        from peer.sources.video import VideoSource

        return VideoSource(args.video)
    from peer.sources.base import load_source

    kwargs = {"scene": args.world, "seat": args.seat, "seed": args.seed}
    if args.seats is not None:
        kwargs["seats"] = args.seats
    if args.photos_per_peer is not None:
        kwargs["photos_per_seat"] = args.photos_per_peer
    return load_source("world", **kwargs)


def run(args: argparse.Namespace) -> int:
    import uuid

    from peer.net.node import Peer

    secret = secret_of(args)
    peer_id = args.peer_id or f"p{uuid.uuid4().hex[:8]}"
    net = replace(NetworkConfig(), keep_jpegs=not args.no_jpegs)
    zconf = zenoh_config.config_from_args(args, net)
    db = args.db or f"{peer_id}.sqlite"
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    source = make_source(args)
    fconf = None
    if args.max_features is not None:
        from peer.config import FeatureConfig

        fconf = replace(FeatureConfig(), max_features=int(args.max_features))
    with Peer(
        args.session,
        secret,
        peer_id,
        db=db,
        source=source,
        zconf=zconf,
        net=net,
        status_path=args.status,
        feature_config=fconf,
    ) as peer:
        own = peer.publish_source_photos(should_stop=stop.is_set)
        print(f"ready {peer_id} photos={len(own)} zid={peer._z.zid()}", flush=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        parent = os.getppid()
        while not stop.wait(0.2):
            if end is not None and time.monotonic() > end:
                break
            if args.exit_with_parent and os.getppid() != parent:
                break
        st = peer.status()
    print(f"left {peer_id} replica={st['n_photos']} rejected={st['counters']['rejected']}", flush=True)
    sys.stdout.flush()
    return 0
