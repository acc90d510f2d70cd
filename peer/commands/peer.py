"""`havealook peer`: join a session as a peer with a camera (a world seat, a photo folder or a video).

    havealook peer --session S --secret K [--listen E] [--connect E] [--mode peer|client|router]
                   (--world SCENE --seat N | --photos DIR | --video SRC) [--db FILE]
                   [--guidance FIELD=VALUE ...]

It publishes its photos, keeps a replica of everyone's, answers look requests with guidance on
its camera, and runs until SIGINT/SIGTERM (or --duration seconds). One line on stdout when ready:
"ready <peer id> photos=<n> zid=<zid>"; logs on stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
import threading
import time
import uuid
from dataclasses import replace

from peer.commands.session_options import add_session_arguments, secret_of
from peer.config import FeatureConfig, GuidanceConfig, NetworkConfig
from peer.net import zenoh_config
from peer.net.node import Peer
from peer.net.secret import SECRET_ENV
from peer.sources.base import ImageSource
from peer.sources.options import SourceOptions
from peer.sources.options import make_source as source_from_options

__all__ = ["SECRET_ENV", "add_session_arguments", "guidance_config", "make_source", "register", "run", "secret_of"]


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
    from peer.sources.options import add_camera_arguments  # --focal/--fov/--cameras/--colmap/--strict (light module)

    add_camera_arguments(p)
    p.add_argument("--db", default=None, help="SQLite file of this peer's store (default: ./<id>.sqlite)")
    p.add_argument("--status", default=None, help="write a JSON status file here (updated as photos arrive)")
    p.add_argument("--duration", type=float, default=None, help="leave after this many seconds")
    p.add_argument("--max-features", type=int, default=None, help="SIFT features per own photo (default: config)")
    p.add_argument(
        "--guidance",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="a GuidanceConfig field for the look requests this peer answers (repeatable), e.g. max_steps=4",
    )
    p.add_argument(
        "--exit-with-parent",
        action="store_true",
        help="leave when the process that started this one dies (scripted runs never leak peers)",
    )
    p.add_argument("--no-jpegs", action="store_true", help="do not keep received JPEGs (features only)")
    p.set_defaults(func=run)


def make_source(args: argparse.Namespace) -> ImageSource:
    """The image source the options name (--photos, --video or --world and its seat options)."""
    from peer.sources.options import camera_options

    return source_from_options(
        SourceOptions(
            photos=args.photos,
            video=args.video,
            world=args.world,
            seat=args.seat,
            seats=args.seats,
            photos_per_seat=args.photos_per_peer,
            seed=args.seed,
            **camera_options(args),
        )
    )


def guidance_config(overrides: list[str]) -> GuidanceConfig:
    """GuidanceConfig with "field=value" overrides, each value parsed as its field's default is
    typed (bool: true/false/1/0); ValueError naming an unknown field or a bad value."""
    base = GuidanceConfig()
    fields = {f.name for f in dataclasses.fields(base)}
    changes: dict[str, object] = {}
    for item in overrides:
        name, sep, text = item.partition("=")
        name = name.strip().replace("-", "_")
        if not sep or name not in fields:
            raise ValueError(f"--guidance {item!r}: expected FIELD=VALUE with a GuidanceConfig field")
        default = getattr(base, name)
        if isinstance(default, bool):
            if text.lower() not in ("true", "false", "1", "0"):
                raise ValueError(f"--guidance {item!r}: expected true or false")
            changes[name] = text.lower() in ("true", "1")
        else:
            changes[name] = type(default)(text)
    return replace(base, **changes)


def run(args: argparse.Namespace) -> int:
    secret = secret_of(args)
    peer_id = args.peer_id or f"p{uuid.uuid4().hex[:8]}"
    net = replace(NetworkConfig(), keep_jpegs=not args.no_jpegs)
    zconf = zenoh_config.config_from_args(args, net)
    guidance = guidance_config(args.guidance)
    db = args.db or f"{peer_id}.sqlite"
    stop = threading.Event()

    def on_signal(signum, _frame) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    source = make_source(args)
    fconf = None
    if args.max_features is not None:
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
        guidance=guidance,
    ) as peer:
        own = peer.publish_source_photos(should_stop=stop.is_set)
        print(f"ready {peer_id} photos={len(own)} zid={peer.zid()}", flush=True)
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
