"""`havealook peer`: join a session as a peer with a camera (a world seat, a photo folder or a video).

    havealook peer --session S --secret K [--listen E] [--connect E] [--mode peer|client|router]
                   (--world SCENE --seat N | --photos DIR | --video SRC) [--db FILE]
                   [--guidance FIELD=VALUE ...] [--json]

It publishes its photos, keeps a replica of everyone's, answers look requests with guidance on
its camera, and runs until SIGINT/SIGTERM (or --duration seconds). With neither --listen nor
--connect, the first peer on this machine listens on the local rendezvous tcp/127.0.0.1:7447 and
later ones connect to it ($HAVEALOOK_RENDEZVOUS overrides it, "off" disables it). The endpoints
are logged (stderr) and in the status file. One line on stdout when ready: "ready <peer id>
photos=<n> zid=<zid>", one when it leaves. --json: JSON lines instead, the first with the
endpoints, the last the final status.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import TYPE_CHECKING

from peer.commands.session_options import add_session_arguments, secret_of
from peer.config import FeatureConfig, GuidanceConfig, NetworkConfig
from peer.net import zenoh_config
from peer.net.secret import SECRET_ENV

SHARED_REBUILD_ENV = "HAVEALOOK_SHARED_REBUILD"  # "off": NetworkConfig.shared_rebuild False (a crowd's baseline)

if TYPE_CHECKING:
    from peer.net.node import Peer
    from peer.sources.base import ImageSource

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
    p.add_argument("--max-features", type=int, default=FeatureConfig.max_features, metavar="N",
                   help="SIFT features per own photo (peer.config.FeatureConfig.max_features)")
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
    p.add_argument("--no-shared-rebuild", action="store_true",
                   help="compute every dictionary rebuild here instead of installing the one a peer shares "
                   f"(also ${SHARED_REBUILD_ENV}=off)")
    p.add_argument("--move-aside-damaged", action="store_true",
                   help="a damaged --db is renamed to <db>.damaged-<time> and a new one caught up from the network")
    p.add_argument("--json", action="store_true",
                   help="JSON lines on stdout: the endpoints first, then ready, the final status last")
    p.set_defaults(func=run)


CONNECT_WAIT_S = 3.0  # how long a peer waits for a link to each --connect endpoint before it warns


def _open_peer(
    make: Callable[[zenoh_config.NetPlan], Peer], plan: zenoh_config.NetPlan
) -> tuple[Peer, zenoh_config.NetPlan]:
    """Open a Peer on ``plan``; when it was to hold the local rendezvous and another process took
    the port first (two started at once), it connects to it instead. zenoh.ZError otherwise."""
    import zenoh  # here, not at the top: keeps `havealook --help` fast

    peer = make(plan)
    try:
        peer.open()
    except zenoh.ZError:
        if not plan.holds_rendezvous:
            raise
        plan = plan.as_joiner()
        peer = make(plan)
        peer.open()
    return peer, plan


def _watch(peer: Peer, plan: zenoh_config.NetPlan, check, stop: threading.Event) -> None:
    """Warn (once each) when a --connect endpoint has no peer behind it, and when the secret does
    not open the heartbeats of the peers present (a background thread)."""
    import zenoh  # here, not at the top: keeps `havealook --help` fast

    from peer.net.secret_check import OK, WRONG, wrong_secret_message

    log = logging.getLogger("havealook.net")
    try:
        w = peer.wire
        for e in zenoh_config.unreachable(w.z, plan.connect, CONNECT_WAIT_S) if w is not None else ():
            log.warning("no peer reachable at %s; is it running? (Zenoh keeps trying in the background)", e)
        while not stop.is_set():
            v = check.wait(1.0)
            if v.state == WRONG:
                log.warning("%s; this peer and those cannot see each other's photos",
                            wrong_secret_message(peer.session, v))
                return
            if v.state == OK:
                return
    except zenoh.ZError as exc:  # the session closed meanwhile
        log.debug("watch: %s", exc)


def make_source(args: argparse.Namespace) -> ImageSource:
    """The image source the options name (--photos, --video or --world and its seat options)."""
    # here, not at the top: the sources import cv2/numpy, and this keeps `havealook --help` fast
    from peer.sources.options import SourceOptions, camera_options
    from peer.sources.options import make_source as source_from_options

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
    import zenoh  # here, not at the top: keeps `havealook --help` fast

    from peer.net.node import Peer
    from peer.net.secret_check import SecretCheck
    from peer.net.status import to_json

    secret = secret_of(args)
    peer_id = args.peer_id or f"p{uuid.uuid4().hex[:8]}"
    shared = not args.no_shared_rebuild and os.environ.get(SHARED_REBUILD_ENV, "on") != "off"
    net = replace(NetworkConfig(), keep_jpegs=not args.no_jpegs, shared_rebuild=shared)
    plan = zenoh_config.plan_from_args(args, net, role="serve")
    guidance = guidance_config(args.guidance)
    db = args.db or f"{peer_id}.sqlite"
    stop = threading.Event()
    net_log = logging.getLogger("havealook.net")
    if net_log.getEffectiveLevel() > logging.INFO and not getattr(args, "quiet", 0):
        net_log.setLevel(logging.INFO)  # where it listens is shown by default

    def on_signal(signum, _frame) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    source = make_source(args)
    fconf = None
    if args.max_features is not None:
        fconf = replace(FeatureConfig(), max_features=int(args.max_features))

    def make(p: zenoh_config.NetPlan) -> Peer:
        return Peer(
            args.session,
            secret,
            peer_id,
            db=db,
            source=source,
            zconf=p.config(net),
            net=net,
            status_path=args.status,
            feature_config=fconf,
            guidance=guidance,
            move_aside_damaged=args.move_aside_damaged,
        )

    try:
        peer, plan = _open_peer(make, plan)
    except zenoh.ZError as exc:
        source.close()
        print(f"havealook peer: error: {zenoh_config.open_error(exc, plan.listen)}", file=sys.stderr, flush=True)
        return 1
    try:
        assert peer.wire is not None
        net_log.info("peer %s %s", peer_id, plan.describe())
        if args.json:
            print(json.dumps({"event": "listening", "peer_id": peer_id, "session": args.session,
                              "listen": list(plan.listen), "connect": list(plan.connect),
                              "rendezvous": plan.rendezvous, "holds_rendezvous": plan.holds_rendezvous,
                              "zid": peer.zid()}), flush=True)
        check = SecretCheck(args.session, peer.key, peer_id).start(peer.wire.z)
        watcher = threading.Thread(target=_watch, args=(peer, plan, check, stop), name="net-watch", daemon=True)
        watcher.start()
        own = peer.publish_source_photos(should_stop=stop.is_set)
        if args.json:
            print(json.dumps({"event": "ready", "peer_id": peer_id, "photos": len(own), "zid": peer.zid()}), flush=True)
        else:
            print(f"ready {peer_id} photos={len(own)} zid={peer.zid()}", flush=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        parent = os.getppid()
        while not stop.wait(0.2):
            if end is not None and time.monotonic() > end:
                break
            if args.exit_with_parent and os.getppid() != parent:
                break
        stop.set()
        check.close()
        peer.wire.rejects.flush()
    finally:
        peer.close()
    st = peer.status()
    if args.json:
        print(to_json({"event": "left", **st}), flush=True)
    else:
        print(f"left {peer_id} replica={st['n_photos']} rejected={st['counters']['rejected']}", flush=True)
    sys.stdout.flush()
    return 0
