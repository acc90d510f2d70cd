"""Web gateway: frame -> overlay round trip over the WebSocket at 640x480, with 1 and 10 phones.

A `havealook web` gateway runs as its own process (plain http on 127.0.0.1); a Python peer of the
session (this process) publishes Alice's view of park1 and asks a look at it; N phones (aiohttp
WebSocket clients here, as the page speaks) accept it at once and stream Bob's preview frames
(640x480 JPEG, a slow pan away from the target and back, rendered from the synthetic world with
the gateway's default field of view, so the guidance goes on for the whole run), one frame in
flight each. The look case is chosen by its overlap at that camera (63 deg, 4:3): chosen by the
world's own 52 deg cameras, the earlier case overlapped Alice's view by 0.19 only at 63 deg,
25-30 F inliers at 640 px against GuidanceConfig.min_f_inliers 25, so at 640x480 it found "no
overlapping photo" (not the aspect ratio: 0.188 at 16:9, 0.194 at 4:3).

Figures printed, per N in (1, 10):
- round trip frame -> overlay, p50 / p95 ms, and overlays/s per phone, of guidance overlays (a
  state from a step, not the "searching" ones before a phone's first step) from the phone's first
  guidance overlay to DURATION_S or to the end of its guidance (the pan leaves the target: a step
  may find no overlapping photo; how many ended is printed);
- the gateway's compute per frame (compute_ms in each overlay: decode and tracker in its worker);
- guidance steps taken (the gateway's /api/status) and their median wait in the shared pool;
- look -> first overlay and -> first guidance overlay (a state from a step) on a phone: median s;
- the gateway process's resident memory (VmRSS) with the N phones joined and guiding.
Baselines in the same run (the machine is shared: absolute figures move with its load):
- the preview tracker alone on the same frames in this process, one thread: updates/s (what one
  core gives now; the 10-phone total overlays/s is printed as a ratio of it) and the load average;
- ``--baseline-tree DIR`` (e.g. /work/main): the same measurement, first with the gateway of that
  source tree (an older version), then this one; ratios this / baseline printed.
Targets (issue 16): p50 <= 100 ms and >= 15 overlays/s for one phone; >= 10 overlays/s each for 10.

Run: .venv/bin/python -m simulations.bench bench_web   (about a minute)
     .venv/bin/python -m simulations.bench.bench_web --baseline-tree /work/main
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import time
import urllib.request
from collections import Counter
from pathlib import Path
from tempfile import TemporaryDirectory

import aiohttp
import cv2
import numpy as np

from peer.config import NetworkConfig
from peer.geometry.camera import Camera
from peer.live.tracker import FrameTracker
from peer.net.node import Peer
from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import free_port, make_config
from peer.web.config import WebConfig
from peer.web.phone import default_K, preview_tracker_config
from simulations.rotating import RotatingCamera, yaw_pitch
from simulations.world import make_world

SESSION, SECRET = "benchweb", "bench secret"
W, H = 640, 480
HFOV_DEG = WebConfig().default_hfov_deg  # the frames are rendered with the K the gateway assumes
DURATION_S = 16.0
PHONES = (1, 10)


def _frames(n: int = 24) -> tuple[np.ndarray, list[bytes]]:
    """Alice's view (H, W, 3) and Bob's pan as JPEG frames (0.5 deg apart)."""
    world = make_world("park1", seed=0)
    K = default_K(W, H, HFOV_DEG)

    def overlap(c) -> float:  # at the bench's camera, not the world's
        a, b = (Camera(K, v.R, v.t, W, H) for v in (c.alice, c.bob))
        return world.overlap(b, a, grid=(16, 12), index=None)

    # the first case of >= 8 deg with 0.22 overlap at this camera: 0.24 (by the world's cameras 0.29)
    case = next(c for c in world.look_cases(60, seed=3) if c.angle_deg >= 8.0 and overlap(c) >= 0.22)
    alice = world.render(Camera(K, case.alice.R, case.alice.t, W, H), index=0).image
    bob = RotatingCamera(world, Camera(K, case.bob.R, case.bob.t, W, H), index=20_000)
    out = []
    for _ in range(n):
        ok, buf = cv2.imencode(".jpg", bob.frame(), [cv2.IMWRITE_JPEG_QUALITY, 70])
        out.append(buf.tobytes())
        bob.rotate(yaw_pitch(-0.5))  # away from the target: the guidance goes on for the whole run
    return alice, out + out[-2:0:-1]  # back and forth: no jump when the phone loops


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


async def _phone(base: str, token: str, frames: list[bytes], t_look: list[float], out: dict, stop_at: list[float]):
    async with aiohttp.ClientSession() as s:
        ws = await s.ws_connect(base + "/ws", params={"t": token}, max_msg_size=0)
        await ws.receive()  # welcome
        out["ready"] = True
        rtts, comp = [], []
        first = guided = last = None
        i = 0
        async for msg in ws:
            m = json.loads(msg.data)
            if m["type"] == "look":
                await ws.send_str(json.dumps({"type": "accept", "request_id": m["request_id"]}))
            elif m["type"] == "guiding":
                t0 = time.perf_counter()
                await ws.send_bytes(b"F" + frames[i % len(frames)])
            elif m["type"] == "overlay":
                t = time.perf_counter()
                out.setdefault("states", []).append((m["state"], m["outcome"]))
                if guided is None and m["state"] != "searching":
                    guided = t - t_look[0]
                if first is None:
                    first = t - t_look[0]
                elif m["outcome"] is None and guided is not None:  # guidance overlays (a state from a step)
                    rtts.append(t - t0)
                    last = t - t_look[0]
                    comp.append(m["compute_ms"] / 1000)
                if stop_at and t > stop_at[0]:
                    break
                i += 1
                t0 = time.perf_counter()
                await ws.send_bytes(b"F" + frames[i % len(frames)])
        await ws.close()
        ended = bool(out.get("states")) and out["states"][-1][1] is not None
        span = None
        if guided is not None and last is not None:
            span = (last if ended else DURATION_S) - guided
        out.update(rtts=rtts, comp=comp, first=first, guided=guided, ended=ended, span=span)


async def _run(n: int, base: str, token: str, peer: Peer, gid: str, frames: list[bytes], gw_pid: int) -> dict:
    outs = [dict() for _ in range(n)]
    t_look: list[float] = []
    stop_at: list[float] = []
    tasks = [asyncio.create_task(_phone(base, token, frames, t_look, o, stop_at)) for o in outs]
    while not all(o.get("ready") for o in outs):
        await asyncio.sleep(0.05)
    await asyncio.sleep(1.0)  # presence settles
    steps0 = _status(base, token).get("steps", {}).get("run", 0)
    t_look.append(time.perf_counter())
    peer.look(gid)
    await asyncio.sleep(DURATION_S / 2)
    rss = _rss_mb(gw_pid)
    stop_at.append(t_look[0] + DURATION_S)
    await asyncio.gather(*tasks)
    st = _status(base, token).get("steps", {})
    return {"outs": outs, "rss": rss, "steps": (st.get("run", 0) - steps0) if st else None,
            "wait": st.get("wait_p50_s")}


def _status(base: str, token: str) -> dict:
    with urllib.request.urlopen(f"{base}/api/status?t={token}", timeout=10) as resp:
        return json.loads(resp.read())


def tracker_baseline(frames: list[bytes], seconds: float = 3.0) -> float:
    """Preview-tracker updates per second one thread of this process does now on these frames
    (decode included): the machine's capacity for the gateway's per-frame work at this moment."""
    imgs = [cv2.imdecode(np.frombuffer(f, np.uint8), cv2.IMREAD_COLOR) for f in frames]
    tr = FrameTracker(imgs[0], preview_tracker_config(WebConfig()), K=default_K(W, H, HFOV_DEG))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        cv2.imdecode(np.frombuffer(frames[n % len(frames)], np.uint8), cv2.IMREAD_COLOR)
        tr.update(imgs[n % len(imgs)])
        n += 1
    return n / (time.perf_counter() - t0)


def run_gateway(tree: str | None, alice: np.ndarray, frames: list[bytes]) -> dict[int, dict]:
    """The measurement with a gateway process of source tree ``tree`` (None: this one); per N its
    figures (printed)."""
    label = tree or "this tree"
    res: dict[int, dict] = {}
    with TemporaryDirectory() as td:
        zep = f"tcp/127.0.0.1:{free_port()}"
        port = free_port()
        env = dict(os.environ, **{SECRET_ENV: SECRET})
        if tree is not None:
            env["PYTHONPATH"] = tree
        gw = subprocess.Popen(
            [sys.executable, "-m", "peer.cli", "web", "--session", SESSION, "--id", "gwb", "--listen", zep,
             "--http", f"127.0.0.1:{port}", "--plain-http", "--json", "--db", f"{td}/gw.sqlite"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env, cwd=tree or None)
        try:
            url = json.loads(gw.stdout.readline())["url"]
            base, token = url.split("/?t=")[0], url.split("t=")[1]
            rss0 = _rss_mb(gw.pid)
            net = NetworkConfig()
            with Peer(SESSION, SECRET, "alice", db=f"{td}/alice.sqlite",
                      zconf=make_config("peer", [f"tcp/127.0.0.1:{free_port()}"], [zep], net), net=net) as peer:
                gid = peer.publish_photo("view", alice, default_K(W, H, HFOV_DEG))
                end = time.monotonic() + 60
                while time.monotonic() < end and _status(base, token).get("photos", 0) < 1:
                    time.sleep(0.2)
                print(f"[{label}] gateway idle: VmRSS {rss0:.0f} MB; {len(frames)} frames {W}x{H}, "
                      f"{np.mean([len(f) for f in frames]) / 1000:.0f} kB JPEG each", flush=True)
                for n in PHONES:
                    load = os.getloadavg()[0]
                    r = asyncio.run(_run(n, base, token, peer, gid, frames, gw.pid))
                    rtts = np.concatenate([o["rtts"] for o in r["outs"]]) * 1000
                    comp = np.concatenate([o["comp"] for o in r["outs"]]) * 1000
                    # over the time each phone's guidance went on (a guidance that ended: until its end)
                    # (a guidance that ended at its first guidance overlay has no span: not a rate)
                    rates = [len(o["rtts"]) / o["span"] for o in r["outs"] if o.get("span") and o["span"] > 0]
                    ended = sum(bool(o.get("ended")) for o in r["outs"])
                    firsts = [o["first"] for o in r["outs"] if o["first"] is not None]
                    guided = [o["guided"] for o in r["outs"] if o.get("guided") is not None]
                    states = Counter(x[0] for o in r["outs"] for x in o["states"])
                    p50, p95 = np.percentile(rtts, [50, 95]) if len(rtts) else (float("nan"),) * 2
                    c50 = float(np.median(comp)) if len(comp) else float("nan")
                    res[n] = {"p50": p50, "p95": p95, "rate_min": min(rates, default=0.0),
                              "rate_med": float(np.median(rates)) if rates else 0.0, "load": load}
                    steps = "" if r["steps"] is None else f"; guidance steps {r['steps']} (pool wait p50 {r['wait']} s)"
                    print(f"[{label}] {n:2d} phone(s), load {load:.1f}: round trip p50 {p50:.1f} ms p95 {p95:.1f} ms;"
                          f" gateway compute p50 {c50:.1f} ms; overlays/s per phone min {res[n]['rate_min']:.1f} "
                          f"median {res[n]['rate_med']:.1f} (total {sum(rates):.1f}; {ended} guidance(s) ended)"
                          f"{steps}; look -> first overlay "
                          f"median {np.median(firsts):.2f} s, first guidance overlay "
                          f"{np.median(guided) if guided else float('nan'):.2f} s ({len(guided)}/{n}); gateway VmRSS "
                          f"{r['rss']:.0f} MB ({r['rss'] - rss0:+.0f} MB); states {dict(states)}", flush=True)
                    res[n]["total"] = sum(rates)
        finally:
            gw.terminate()
            try:
                gw.wait(20)
            except subprocess.TimeoutExpired:
                gw.kill()
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="bench_web")
    ap.add_argument("--baseline-tree", help="also measure the gateway of this source tree first (e.g. /work/main)")
    args = ap.parse_args(argv if argv is not None else [])
    alice, frames = _frames()
    base = tracker_baseline(frames)
    print(f"baseline: preview tracker alone, one thread: {base:.0f} updates/s at load {os.getloadavg()[0]:.1f}",
          flush=True)
    old = run_gateway(args.baseline_tree, alice, frames) if args.baseline_tree else None
    new = run_gateway(None, alice, frames)
    base2 = tracker_baseline(frames)
    print(f"baseline again: {base2:.0f} updates/s at load {os.getloadavg()[0]:.1f}", flush=True)
    for n in PHONES:
        r = new[n]
        cap = (base + base2) / 2
        line = f"{n:2d} phone(s): total overlays/s {r['total']:.1f} = {r['total'] / cap:.2f}x the tracker baseline"
        if old is not None:
            o = old[n]
            line += (f"; vs {args.baseline_tree}: overlays/s per phone median "
                     f"{r['rate_med'] / max(o['rate_med'], 1e-9):.1f}x, round trip p50 {r['p50'] / o['p50']:.2f}x")
        print(line, flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
