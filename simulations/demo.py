"""The main job (`havealook demo`): a crowd of simulated peers on this machine, one look request.

Alice and N other peers sit in the crowd of a synthetic world. Each other peer is a separate
process on loopback Zenoh, Alice a peer in this process; all are started and stopped by the
scenario harness (simulations.scenario). Each shares the photos its seat took, every replica of
the SOFA store converges, Alice asks "have a look at what I see" about one of her photos, and every
other peer is guided there in closed loop by a simulated user who follows the overlay. Success is
judged against the world's ground truth: the true projection of P_T (the 3D point behind the
centre of Alice's photo) lies in the centre region of the responder's final view. Outcomes are
counted generically: claimed success (outcome "success"), success by ground truth, false claims
(claimed, not true) and every other outcome by name (e.g. "unconfirmed").

Writes into OUT: peers/ (each peer's status and log; its store too with keep=True), overlays/
(every overlay JPEG a responder streamed back), strips/ (I^0, the view with the interface at
each step, I^m, I_d with Alice's target marked, per responder), destination.jpg, summary.json and
summary.md. The stores (a few MB of features per photo and replica) are deleted at the end unless
DemoConfig.keep; the peers keep no JPEGs of the others' photos (guidance needs only features).
"""

from __future__ import annotations

import json
import shutil
import time
from collections import Counter
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import asdict, replace
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Any

import cv2
import numpy as np

from peer.config import FeatureConfig, NetworkConfig
from peer.geometry.camera import Camera
from simulations.demo_config import DemoConfig
from simulations.evaluate import mark_target, strip_of
from simulations.scenario import Scenario, ScenarioConfig, ScenarioError
from simulations.sources import WorldSource, seat_indices
from simulations.world import make_world


def _decode_jpeg(data: bytes | None) -> np.ndarray | None:
    if not data:
        return None
    return cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)


def _strip(who: str, I0: np.ndarray, overlays: dict[int, np.ndarray | None], Im: np.ndarray | None,
           ok: bool | None, img_d: np.ndarray) -> np.ndarray:
    """I^0, the view with the interface at each step the responder streamed, I^m, I_d with the target
    (Alice's centre pixel) marked; a responder done at step 0 shows its step-0 view, no blank panel."""
    panels: list[tuple[np.ndarray | None, str]] = [(I0, f"{who}: I0")]
    panels += [(img, f"I{k} + interface") for k, img in sorted(overlays.items()) if img is not None]
    panels.append((Im, "Im" + (" (success, truth)" if ok else "")))
    h, w = img_d.shape[:2]
    panels.append((mark_target(img_d, (w / 2.0, h / 2.0)), "Id (Alice), target"))
    return strip_of(panels, 320)


def count_outcomes(per_peer: list[dict[str, Any]]) -> dict[str, Any]:
    """Claimed successes (outcome "success"), successes by ground truth, false claims (claimed, not
    true), and how many of each outcome (any string, e.g. "unconfirmed"; None: no answer)."""
    return {
        "answers": sum(bool(a["answered"]) for a in per_peer),
        "claimed": sum(a["outcome"] == "success" for a in per_peer),
        "successes": sum(a["success"] is True for a in per_peer),
        "false_claims": sum(a["outcome"] == "success" and a["success"] is not True for a in per_peer),
        "outcomes": dict(Counter("no answer" if a["outcome"] is None else a["outcome"] for a in per_peer)),
    }


def peer_line(a: dict[str, Any]) -> str:
    """One line of the demo's output for a responder."""
    if not a["answered"]:
        return f"{a['peer']}: no answer"
    truth = "on target (ground truth)" if a["success"] else "off target (ground truth)"
    off = a["final_offset_share_of_width"]
    return (f"{a['peer']}: {a['outcome']} after {a['steps']} step(s), {truth}"
            + ("" if off is None else f", {off:.3f} of the width from the centre"))


def total_line(s: dict[str, Any], out: str | Path) -> str:
    """The demo's last line: the totals."""
    return (f"demo: {s['answers']}/{s['config']['peers']} answers, {s['claimed']} claimed success, "
            f"{s['successes']} on target by ground truth, {s['false_claims']} false claims, {s['total_s']:.0f} s; "
            f"see {out}/summary.md")


def run_demo(cfg: DemoConfig = DemoConfig(), say: Callable[[str], None] = print,  # noqa: B008 (frozen)
             web: str | None = None, on_web: Callable[[str], None] = print, web_hold_s: float = 0.0) -> dict[str, Any]:
    """Run the whole demo; returns the summary (also written to OUT/summary.json). ``say`` gets the
    progress lines (the command prints them with -v only). ``web`` HOST:PORT: a web gateway joins the
    session and serves its /session page (every peer's guidance live); ``on_web`` gets its URL; it
    serves ``web_hold_s`` more seconds after the look."""
    t_start = time.monotonic()
    out = Path(cfg.out)
    for sub in ("peers", "overlays", "strips"):
        shutil.rmtree(out / sub, ignore_errors=True)  # a store left by an earlier run would be reused
        (out / sub).mkdir(parents=True, exist_ok=True)
    seats = cfg.peers + 1
    world = make_world(cfg.scene, seed=cfg.seed)
    # seat s shares crowd photos i with i % seats == s (WorldSource), at most photos_per_peer of them
    n_total = sum(len(seat_indices(world.n_photos, s, seats, cfg.photos_per_peer)) for s in range(seats))
    say(f"demo: scene {cfg.scene} ({n_total} crowd photos), Alice + {cfg.peers} peers, output in {out}/")
    ids = [f"bob{i + 1}" for i in range(cfg.peers)]
    # no observer: Alice (in this process) asks; bob1 is the seed the others connect to
    scfg = ScenarioConfig(scene=cfg.scene, seed=cfg.seed, seats=seats, photos_per_seat=cfg.photos_per_peer,
                          max_features=cfg.max_features, observer=False, wait_timeout_s=cfg.converge_timeout_s,
                          look_timeout_s=cfg.look_timeout_s)
    summary: dict[str, Any] = {"config": asdict(cfg)}
    with Scenario(out, scfg, name="demo", session=cfg.session) as s, ExitStack() as web_stack:
        s.start_world_peers(ids, seats)
        if web is not None:
            from peer.web.gateway import watch_gateway

            web_db = Path(web_stack.enter_context(TemporaryDirectory(prefix="demo-web-"))) / "web.sqlite"
            gw = watch_gateway(s.session, s.secret, s.seed_endpoint, web, web_db)
            web_stack.callback(gw.stop)
            web_stack.callback(time.sleep, web_hold_s)
            on_web(gw.url().replace("/?t=", "/session?t="))
        alice_src = WorldSource(cfg.scene, seat=cfg.peers, seats=seats, seed=cfg.seed,
                                photos_per_seat=cfg.photos_per_peer)
        fconf = None if cfg.max_features is None else replace(FeatureConfig(), max_features=int(cfg.max_features))
        alice = s.local("alice", source=alice_src, feature_config=fconf, net=replace(NetworkConfig(), keep_jpegs=False))
        say("alice: photographing her seat's share of the scene and publishing it ...")
        alice.publish_source_photos()
        t_pub = time.monotonic()
        last = [-1]

        def progress() -> None:
            dead = [p.peer_id for p in s.procs.values() if not p.alive()]
            if dead:
                raise RuntimeError(f"peer(s) {dead} exited early; see their logs in {out / 'peers'}")
            c = [len(s.last_status.get(pid, {}).get("photos", ())) for pid in [*ids, "alice"]]
            if sum(c) != last[0]:
                last[0] = sum(c)
                say(f"  replicas: {' '.join(f'{n}/{n_total}' for n in c)}")

        try:
            s.wait("complete", on_poll=progress)
        except ScenarioError as exc:
            raise RuntimeError(f"replicas did not converge within {cfg.converge_timeout_s:.0f} s: {exc}") from None
        t_conv = time.monotonic()
        say(f"every replica holds all {n_total} photos ({t_conv - t_pub:.1f} s after Alice published)")

        # Alice asks about her first photo whose centre sees one static surface; P_T is the 3D
        # point behind its centre (the harness chooses it and keeps it as the look's ground truth).
        look = s.look("alice", asker=alice, world_seat=cfg.peers)
        photo_id, target_X = look.photo_id, look.target_X
        img_d, _ = world.photo(int(photo_id[len("alice.c"):]))
        cv2.imwrite(str(out / "destination.jpg"), img_d)
        say(f"alice: \"have a look at what I see\" ({photo_id})")
        handle = look.handle
        seen_steps: dict[str, int] = {}

        def stream() -> None:
            while (msg := handle.next(timeout=0)) is not None:
                who = msg.responder
                if hasattr(msg, "overlay_jpeg"):
                    k = seen_steps.get(who, -1) + 1
                    seen_steps[who] = k
                    if msg.overlay_jpeg:
                        (out / "overlays" / f"{who}_{k:02d}_step{msg.step}.jpg").write_bytes(msg.overlay_jpeg)
                    say(f"  {who}: step {msg.step} {msg.state}" + (" (centred)" if msg.centred else ""))
                else:
                    say(f"  {who}: done - {msg.outcome} after {msg.steps} step(s)")

        try:
            s.wait("look_done", timeout_s=cfg.look_timeout_s, on_poll=stream)
        except ScenarioError as exc:
            say(f"alice: not every answer came within {cfg.look_timeout_s:.0f} s ({exc})")
        stream()
        t_done = time.monotonic()
        truth = {a["peer"]: a for a in look.answers()}
        answers = []
        bob_cams = world.bob_cameras(seats, seed=cfg.seed)
        for seat, who in enumerate(ids):
            d = handle.done.get(who)
            ups = handle.updates.get(who, [])
            report: dict[str, Any] = {}
            if d is not None and d.detail:
                try:
                    report = json.loads(d.detail)
                except json.JSONDecodeError:
                    report = {}
            t = truth.get(who, {})
            ok = t.get("success")
            answers.append({
                "peer": who,
                # an answer is a final result; updates alone (then silence) are a timeout
                "answered": d is not None,
                "updates": len(ups),
                "outcome": None if d is None else d.outcome,
                "steps": None if d is None else d.steps,
                "claimed": bool(d is not None and d.outcome == "success"),
                "success": bool(ok),  # ground truth: P_T in the centre region of the final view
                "final_offset_share_of_width": t.get("offset"),
                "first_update_s": handle.first_update_s.get(who),
                "final_camera": {k: report[k] for k in ("K", "R", "t", "width", "height") if k in report},
            })
            # same people / photometric index as the peer's own live camera (WorldSource)
            I0 = world.render(bob_cams[seat], index=10_000 + seat).image
            Im = world.render(Camera.from_json(report), index=10_000 + seat).image if report else None
            # the overlay streamed from each captured view I^k (the "accepted" update has none)
            ov: dict[int, np.ndarray | None] = {}
            for u in ups:
                if u.overlay_jpeg and u.step not in ov:
                    ov[u.step] = _decode_jpeg(u.overlay_jpeg)
            cv2.imwrite(str(out / "strips" / f"{who}.png"), _strip(who, I0, ov, Im, ok, img_d))
        summary.update({
            "photos": n_total,
            "destination": photo_id,
            "target_X": [float(v) for v in target_X],
            **count_outcomes(answers),
            "converge_s": round(t_conv - t_pub, 2),
            "look_s": round(t_done - t_conv, 2),
            "per_peer": answers,
            "centre_region": "central 20% of width and height (peer.live.overlay.in_centre_region)",
            "timeline": [e.as_dict() for e in s.timeline],
        })
    if not cfg.keep:
        for f in (out / "peers").glob("*.sqlite*"):
            f.unlink()
    summary["total_s"] = round(time.monotonic() - t_start, 2)
    summary["out_mb"] = round(sum(f.stat().st_size for f in out.rglob("*") if f.is_file()) / 1e6, 1)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    _write_markdown(out, summary)
    return summary


def _write_markdown(out: Path, s: dict[str, Any]) -> None:
    lines = [
        "# Have a Look demo",
        "",
        f"Scene `{s['config']['scene']}`, {s.get('photos', '?')} crowd photos, Alice + {s['config']['peers']} peers "
        "on loopback Zenoh (the peers as separate processes, Alice in the demo's process).",
        "",
        f"- answers: {s.get('answers')} / {s['config']['peers']}; claimed success: {s.get('claimed')}; "
        f"on target by ground truth: {s.get('successes')}; false claims: {s.get('false_claims')}",
        f"- outcomes: {', '.join(f'{k} x{v}' for k, v in s.get('outcomes', {}).items())}",
        f"- replicas converged {s.get('converge_s')} s after Alice published; guidance took {s.get('look_s')} s; "
        f"total {s.get('total_s')} s; output {s.get('out_mb')} MB",
        f"- success (ground truth): {s.get('centre_region', '')}",
        "",
        "| peer | outcome | steps | claimed | on target (truth) | final offset (share of width) | first update (s) |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for a in s.get("per_peer", []):
        off = a["final_offset_share_of_width"]
        fu = a["first_update_s"]
        lines.append(
            f"| {a['peer']} | {a['outcome']} | {a['steps']} | {'yes' if a['claimed'] else 'no'} | "
            f"{'yes' if a['success'] else 'no'} | {'' if off is None else f'{off:.3f}'} | "
            f"{'' if fu is None else f'{fu:.2f}'} |"
        )
    lines += ["", "Strips (I0, the view with the interface at each step, Im, Id with Alice's target marked):", ""]
    lines += [f"![{a['peer']}](strips/{a['peer']}.png)" for a in s.get("per_peer", [])]
    lines += ["", "## Timeline", "", "| t (s) | event | peer | detail |", "| --- | --- | --- | --- |"]
    lines += [f"| {e['t']:.2f} | {e['kind']} | {e['peer']} | {e['detail'].replace('|', '/')} |"
              for e in s.get("timeline", [])]
    (out / "summary.md").write_text("\n".join(lines) + "\n")
