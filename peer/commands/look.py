"""`havealook look`: ask the session "have a look at photo ID" and print the answers as they come.

    havealook look --session S --secret K --photo ID [--target X,Y] [--connect E] [--timeout T]

ID is a global photo id "<peer>.<photo>". The asker keeps no replica; every peer with a camera
runs guidance and streams its steps; a peer that cannot help says why. With neither --listen nor
--connect it connects to the local rendezvous (tcp/127.0.0.1:7447), where the first `havealook
peer` started on this machine listens. Exit 0 when every peer present answered; 1 on timeout (the
answers so far are still printed), when no peer is reachable, when the secret does not open the
session's messages, or when no peer present shares photo ID; 2 for bad input (--target outside
the photo). --json: one summary line.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import uuid
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from peer.commands import add_target_argument
from peer.commands.session_options import add_session_arguments, secret_of
from peer.config import NetworkConfig
from peer.net import zenoh_config

if TYPE_CHECKING:
    from peer.net.node import Peer

PRESENCE_WAIT_S = 10.0  # how long the asker waits for --wait-peers verified peers
REACH_WAIT_S = 3.0  # ... and for a link to each --connect endpoint before it says none is reachable
SECRET_WAIT_S = 5.0  # ... and for the peers' heartbeats (every 2 s) to tell whether the secret opens them
PHOTO_LOOKUP_S = 3.0  # ... and for the photo's features from its owner or a replica holding a copy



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


def _error(msg: str) -> None:
    print(f"havealook look: error: {msg}", file=sys.stderr, flush=True)


def _photo_size(peer: Peer, photo_id: str) -> tuple[int, int] | None:
    """(width, height) of a session photo, from its owner's features queryable or a replica's
    copy (the first reply that verifies); None when no peer present answers within PHOTO_LOOKUP_S."""
    from protocol import PhotoFeatures, keys  # here, not at the top: keeps `havealook --help` fast

    owner, pid = keys.split_global_photo_id(photo_id)
    w, s = peer.wire, peer.session
    assert w is not None
    found: list[tuple[int, int]] = []

    def on_reply(kind: str, key: str, payload: bytes) -> None:
        r = w.open(key, payload, kind, PhotoFeatures)
        if r is not None and (r[0].peer_id, r[0].photo_id) == (owner, pid):
            found.append((int(r[0].width), int(r[0].height)))

    w.get(keys.features(s, owner, pid), on_reply, PHOTO_LOOKUP_S)
    # any relay: copy/<relay>/<owner>/<photo> (the owner may have left)
    w.get(f"{keys.ROOT}/{s}/copy/*/{owner}/{pid}", on_reply, PHOTO_LOOKUP_S)
    end = time.monotonic() + PHOTO_LOOKUP_S
    while not found and time.monotonic() < end:
        time.sleep(0.02)
    return found[0] if found else None


def _wait_for_peers(peer: Peer, args: argparse.Namespace, plan: zenoh_config.NetPlan, check) -> int | None:
    """Wait for --wait-peers verified peers; an exit code (after one error line) when there is no
    point in asking: nobody reachable, the wrong secret, nobody present. None: go on."""
    from peer.net.secret_check import WRONG, wrong_secret_message

    start = time.monotonic()
    end = start + PRESENCE_WAIT_S
    reach_checked = False
    while len(peer.verified_present()) < args.wait_peers and time.monotonic() < end:
        v = check.verdict()
        if v.state == WRONG:
            break
        if not reach_checked and plan.connect and time.monotonic() - start >= REACH_WAIT_S:
            reach_checked = True
            missing = zenoh_config.unreachable(peer.wire.z, plan.connect, 0.0)
            if len(missing) == len(plan.connect) and not v.holders:
                _error(f"no peer reachable at {', '.join(missing)}; is it running?"
                       + (" (start `havealook peer` first: the first one listens there)" if plan.rendezvous else ""))
                return 1
        time.sleep(0.05)
    if not peer.verified_present():
        v = check.verdict()
        if v.holders:  # tokens there: give their heartbeats up to SECRET_WAIT_S in all to tell
            v = check.wait(max(0.0, start + SECRET_WAIT_S - time.monotonic()))
        if v.state == WRONG:
            _error(wrong_secret_message(args.session, v))
            return 1
        _error(f"no peer present in session {args.session}"
               + (f" ({v.holders} hold a presence token but sent no heartbeat that opens)" if v.holders else
                  f" (connected to {', '.join(plan.connect)})" if plan.connect else ""))
        return 1
    time.sleep(0.3)  # let the last joiners' declarations settle
    return None


def run(args: argparse.Namespace) -> int:
    import zenoh  # here, not at the top: keeps `havealook --help` fast

    from peer.net.node import Peer
    from peer.net.secret_check import SecretCheck
    from protocol import keys

    keys.split_global_photo_id(args.photo)
    secret = secret_of(args)
    # its rejection lines at INFO from the start: the asker says what they mean itself (-v shows them)
    net = replace(NetworkConfig(), keep_jpegs=False, reject_log_level="INFO")
    plan = zenoh_config.plan_from_args(args, net, role="join")
    out = Path(args.out) if args.out else None
    if out:
        out.mkdir(parents=True, exist_ok=True)
    me = f"look{uuid.uuid4().hex[:8]}"
    peer = Peer(args.session, secret, me, db=":memory:", source=None, zconf=plan.config(net), net=net, replica=False)
    try:
        peer.open()
    except zenoh.ZError as exc:
        _error(zenoh_config.open_error(exc, plan.listen))
        return 1
    try:
        assert peer.wire is not None
        check = SecretCheck(args.session, peer.key, me).start(peer.wire.z)
        code = _wait_for_peers(peer, args, plan, check)
        check.close()
        if code is not None:
            return code
        size = _photo_size(peer, args.photo)
        if size is None:
            _error(f"photo {args.photo} is not shared in session {args.session}: none of the "
                   f"{len(peer.verified_present())} peers present has it (ids are <peer>.<photo>)")
            return 1
        if args.target is not None and not (0 <= args.target[0] < size[0] and 0 <= args.target[1] < size[1]):
            _error(f"--target {args.target[0]:g},{args.target[1]:g} is outside photo {args.photo} "
                   f"({size[0]}x{size[1]} pixels: 0 <= X < {size[0]}, 0 <= Y < {size[1]})")
            return 2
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
    finally:
        peer.close()
    if args.json:
        print(json.dumps(summary))
    else:
        print(
            f"answers={len(summary['answered'])}/{len(summary['expected'])} successes={summary['successes']} "
            f"complete={'yes' if complete else 'no'}"
        )
    return 0 if complete else 1
