"""`havealook look`: ask the session "have a look at photo ID" and print the answers as they come.

    havealook look --session S --secret K --photo ID [--target X,Y] [--connect E] [--timeout T]

ID is a global photo id "<peer>.<photo>". The asker keeps no replica; every peer with a camera
runs guidance and streams its steps; a peer that cannot help says why. Exit 0 when every peer
present answered, 1 on timeout (the answers so far are still printed). --json: one summary line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from dataclasses import replace
from pathlib import Path

from peer.commands import add_target_argument
from peer.commands.session_options import add_session_arguments, secret_of
from peer.config import NetworkConfig
from peer.net import zenoh_config


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "look",
        help='ask the session to "have a look" at one photo',
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_session_arguments(p)
    p.add_argument("--photo", required=True, help='global photo id "<peer>.<photo>"')
    add_target_argument(p, "that photo")
    p.add_argument("--timeout", type=float, default=NetworkConfig.look_timeout_s, help="seconds to wait")
    p.add_argument("--wait-peers", type=int, default=1, help="wait (up to 10 s) for this many peers first")
    p.add_argument("--out", default=None, help="write the overlay JPEGs here")
    p.add_argument("--json", action="store_true", help="print one JSON summary line at the end")
    p.set_defaults(func=run)


def describe(msg, t: float) -> str:
    from protocol import GuidanceDone  # here, not at the top: keeps `havealook --help` fast

    if isinstance(msg, GuidanceDone):
        return (
            f"[{t:6.2f}s] {msg.responder}: done {msg.outcome} steps={msg.steps} "
            f"centred={'yes' if msg.centred else 'no'}"
        )
    d = "" if msg.direction is None else f" direction=({msg.direction[0]:+.2f},{msg.direction[1]:+.2f})"
    r = "" if msg.rotation_deg is None else f" turn={msg.rotation_deg:.1f}deg"
    return (
        f"[{t:6.2f}s] {msg.responder}: step {msg.step} {msg.state}{d}{r} "
        f"centred={'yes' if msg.centred else 'no'}"
    )


def run(args: argparse.Namespace) -> int:
    # here, not at the top: they keep `havealook --help` fast
    from peer.net.node import Peer
    from protocol import keys

    keys.split_global_photo_id(args.photo)
    secret = secret_of(args)
    net = replace(NetworkConfig(), keep_jpegs=False)
    zconf = zenoh_config.config_from_args(args, net)
    out = Path(args.out) if args.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    me = f"look{uuid.uuid4().hex[:8]}"
    with Peer(
        args.session, secret, me, db=":memory:", source=None, zconf=zconf, net=net, replica=False
    ) as peer:
        end = time.monotonic() + 10.0
        while len(peer.present()) < args.wait_peers and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.3)  # let the last joiners' declarations settle
        if not peer.present():
            print(f"havealook look: error: no peer present in session {args.session}", file=sys.stderr)
            return 1
        handle = peer.look(args.photo, target=tuple(args.target) if args.target else None)
        if not args.json:
            print(
                f"asked {sorted(handle.expected)} to look at {args.photo} (request {handle.request_id})",
                flush=True,
            )
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            # pending() turns empty as soon as the last result arrives; print what is still queued first
            msg = handle.next(timeout=0.2 if handle.pending() else 0.0)
            if msg is None:
                if not handle.pending():
                    break
                continue
            if not args.json:
                print(describe(msg, time.monotonic() - handle.t0), flush=True)
            if out and getattr(msg, "overlay_jpeg", None):
                (out / f"{msg.responder}-step{msg.step:02d}.jpg").write_bytes(msg.overlay_jpeg)
        complete = not handle.pending()
        if not complete:
            handle.cancel("timeout")
        summary = handle.summary()
        summary["complete"] = complete
        handle.close()
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"answers={len(summary['answered'])}/{len(summary['expected'])} successes={summary['successes']} "
            f"complete={'yes' if complete else 'no'}"
        )
    return 0 if complete else 1
