"""The main job (`havealook demo`): a crowd of simulated peers on this machine, one look request.

Alice and N other peers sit in the crowd of a synthetic world. Each is a separate process on
loopback Zenoh (Alice is this process); each shares the photos its seat took, every replica of
the SOFA store converges, Alice asks "have a look at what I see" about one of her photos, and every
other peer is guided there in closed loop by a simulated user who follows the overlay. Success is
judged against the world's ground truth: the true projection of P_T (the 3D point behind the
centre of Alice's photo) lies in the centre region of the responder's final view.

Writes into OUT: peers/ (each peer's store, status and log), overlays/ (every overlay JPEG a
responder streamed back), strips/ (I^0, I^0 + interface, I^1 + interface, I^m, I_d per
responder), summary.json and summary.md.
"""

from __future__ import annotations

import json
import secrets
import time
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from peer.config import FeatureConfig
from peer.geometry.camera import Camera
from peer.net.launch import wait_until
from simulations.demo_config import DemoConfig
from simulations.ground_truth import look_target, score_final_view
from simulations.mesh import join_mesh, running_mesh
from simulations.sources import WorldSource, seat_arguments, seat_indices
from simulations.world import make_world


def _decode_jpeg(data: bytes | None) -> np.ndarray | None:
    if not data:
        return None
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _tile(images: list[np.ndarray | None], labels: list[str], height: int = 240) -> np.ndarray:
    tiles = []
    for img, label in zip(images, labels, strict=True):
        if img is None:
            img = np.full((height, int(height * 16 / 9), 3), 40, np.uint8)
        w = int(round(img.shape[1] * height / img.shape[0]))
        t = cv2.resize(img, (w, height), interpolation=cv2.INTER_AREA)
        cv2.rectangle(t, (0, 0), (w, 26), (0, 0, 0), -1)
        cv2.putText(t, label, (6, 19), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(t)
    gap = np.full((height, 6, 3), 255, np.uint8)
    out = tiles[0]
    for t in tiles[1:]:
        out = np.hstack([out, gap, t])
    return out


def run_demo(cfg: DemoConfig = DemoConfig(), say: Callable[[str], None] = print) -> dict[str, Any]:  # noqa: B008 (frozen)
    """Run the whole demo; returns the summary (also written to OUT/summary.json)."""
    t_start = time.monotonic()
    out = Path(cfg.out)
    for sub in ("peers", "overlays", "strips"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    secret = secrets.token_hex(16)
    seats = cfg.peers + 1
    world = make_world(cfg.scene, seed=cfg.seed)
    # seat s shares crowd photos i with i % seats == s (WorldSource), at most photos_per_peer of them
    n_total = sum(len(seat_indices(world.n_photos, s, seats, cfg.photos_per_peer)) for s in range(seats))
    say(f"demo: scene {cfg.scene} ({n_total} crowd photos), Alice + {cfg.peers} peers, output in {out}/")

    features = [] if cfg.max_features is None else ["--max-features", str(cfg.max_features)]
    sources = [seat_arguments(cfg.scene, i, seats, cfg.seed, cfg.photos_per_peer) + features
               for i in range(cfg.peers)]
    ids = [f"bob{i + 1}" for i in range(cfg.peers)]
    summary: dict[str, Any] = {"config": asdict(cfg)}
    with running_mesh(cfg.session, secret, out / "peers", sources, ids) as procs:
        alice_src = WorldSource(
            cfg.scene, seat=cfg.peers, seats=seats, seed=cfg.seed, photos_per_seat=cfg.photos_per_peer
        )
        fconf = None
        if cfg.max_features is not None:
            fconf = replace(FeatureConfig(), max_features=int(cfg.max_features))
        with join_mesh(procs, cfg.session, secret, "alice", db=str(out / "peers" / "alice.sqlite"),
                       source=alice_src, feature_config=fconf) as alice:
            say("alice: photographing her seat's share of the scene and publishing it ...")
            alice.publish_source_photos()
            t_pub = time.monotonic()

            def counts() -> list[int]:
                return [len(p.photos()) for p in procs] + [len(alice.photo_ids())]

            last = [-1]

            def converged() -> bool:
                c = counts()
                dead = [p.peer_id for p in procs if not p.alive()]
                if dead:
                    raise RuntimeError(f"peer(s) {dead} exited early; see their logs in {out / 'peers'}")
                if sum(c) != last[0]:
                    last[0] = sum(c)
                    say(f"  replicas: {' '.join(f'{n}/{n_total}' for n in c)}")
                return min(c) >= n_total

            if not wait_until(converged, cfg.converge_timeout_s, interval=1.0):
                raise RuntimeError(f"replicas did not converge within {cfg.converge_timeout_s:.0f} s: {counts()}")
            t_conv = time.monotonic()
            say(f"every replica holds all {n_total} photos ({t_conv - t_pub:.1f} s after Alice published)")

            # Alice asks about her first photo whose centre sees one static surface; P_T is the 3D
            # point behind its centre.
            i_d, target_X = look_target(world, alice_src.indices)
            img_d, _ = world.photo(i_d)
            photo_id = f"alice.c{i_d:03d}"
            cv2.imwrite(str(out / "destination.jpg"), img_d)
            say(f"alice: \"have a look at what I see\" ({photo_id})")
            handle = alice.look(photo_id)
            seen_steps: dict[str, int] = {}

            def finished() -> bool:
                while True:
                    msg = handle.next(timeout=0)
                    if msg is None:
                        break
                    who = msg.responder
                    if hasattr(msg, "overlay_jpeg"):
                        k = seen_steps.get(who, -1) + 1
                        seen_steps[who] = k
                        if msg.overlay_jpeg:
                            (out / "overlays" / f"{who}_{k:02d}_step{msg.step}.jpg").write_bytes(msg.overlay_jpeg)
                        say(f"  {who}: step {msg.step} {msg.state}"
                            + (" (centred)" if msg.centred else ""))
                    else:
                        say(f"  {who}: done - {msg.outcome} after {msg.steps} step(s)")
                return not handle.pending()

            wait_until(finished, cfg.look_timeout_s, interval=0.2)
            finished()
            t_done = time.monotonic()
            answers = []
            for who in ids:
                d = handle.done.get(who)
                ups = handle.updates.get(who, [])
                report: dict[str, Any] = {}
                if d is not None and d.detail:
                    try:
                        report = json.loads(d.detail)
                    except json.JSONDecodeError:
                        report = {}
                ok, off = score_final_view(target_X, report)
                answers.append({
                    "peer": who,
                    # an answer is a final result; updates alone (then silence) are a timeout
                    "answered": d is not None,
                    "updates": len(ups),
                    "outcome": None if d is None else d.outcome,
                    "steps": None if d is None else d.steps,
                    "success": ok,
                    "final_offset_share_of_width": off,
                    "first_update_s": handle.first_update_s.get(who),
                    "final_camera": {k: report[k] for k in ("K", "R", "t", "width", "height") if k in report},
                })
                seat = ids.index(who)
                cam0 = world.bob_cameras(seats, seed=cfg.seed)[seat]
                # same people / photometric index as the peer's own live camera (WorldSource)
                I0 = world.render(cam0, index=10_000 + seat).image
                Im = world.render(Camera.from_json(report), index=10_000 + seat).image if report else None
                # the overlay streamed from each captured view I^k (the "accepted" update has none)
                ov: dict[int, np.ndarray | None] = {}
                for u in ups:
                    if u.overlay_jpeg and u.step not in ov:
                        ov[u.step] = _decode_jpeg(u.overlay_jpeg)
                strip = _tile(
                    [I0, ov.get(0), ov.get(1), Im, img_d],
                    ["I0", "I0 + interface", "I1 + interface", "Im" + (" (success)" if ok else ""), "Id (Alice)"],
                )
                cv2.imwrite(str(out / "strips" / f"{who}.png"), strip)
            handle.close()
        summary.update({
            "photos": n_total,
            "destination": photo_id,
            "target_X": [float(v) for v in target_X],
            "answers": sum(a["answered"] for a in answers),
            "successes": sum(a["success"] for a in answers),
            "converge_s": round(t_conv - t_pub, 2),
            "look_s": round(t_done - t_conv, 2),
            "total_s": round(time.monotonic() - t_start, 2),
            "per_peer": answers,
            "centre_region": "central 20% of width and height (peer.live.overlay.in_centre_region)",
        })
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    _write_markdown(out, summary)
    return summary


def _write_markdown(out: Path, s: dict[str, Any]) -> None:
    lines = [
        "# Have a Look demo",
        "",
        f"Scene `{s['config']['scene']}`, {s.get('photos', '?')} crowd photos, Alice + {s['config']['peers']} peers "
        "as separate processes on loopback Zenoh.",
        "",
        f"- answers: {s.get('answers')} / {s['config']['peers']}; guided to success (ground truth): "
        f"{s.get('successes')}",
        f"- replicas converged {s.get('converge_s')} s after Alice published; guidance took {s.get('look_s')} s; "
        f"total {s.get('total_s')} s",
        f"- success: {s.get('centre_region', '')}",
        "",
        "| peer | outcome | steps | success | final offset (share of width) | first update (s) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for a in s.get("per_peer", []):
        off = a["final_offset_share_of_width"]
        fu = a["first_update_s"]
        lines.append(
            f"| {a['peer']} | {a['outcome']} | {a['steps']} | {'yes' if a['success'] else 'no'} | "
            f"{'' if off is None else f'{off:.3f}'} | {'' if fu is None else f'{fu:.2f}'} |"
        )
    lines += ["", "Strips (I0, I0 + interface, I1 + interface, Im, Id):", ""]
    lines += [f"![{a['peer']}](strips/{a['peer']}.png)" for a in s.get("per_peer", [])]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
