"""Web gateway: frame -> overlay round trip over the WebSocket at 640x360, with 1 and 10 phones.

A `havealook web` gateway runs as its own process (plain http on 127.0.0.1); a Python peer of the
session (this process) publishes Alice's view of park1 and asks a look at it; N phones (aiohttp
WebSocket clients here, as the page speaks) accept it at once and stream Bob's preview frames
(640x360 JPEG, a slow pan away from the target rendered from the synthetic world, so the guidance
goes on for the whole run), one frame in flight each. Why not 640x480 (the issue's figure): with
the gateway's default field of view at 4:3 this look case found no overlapping photo (the
guidance ends at once and the figures would be of "done" overlays); the page sends 16:9 from a
16:9 camera anyway.

Figures printed, per N in (1, 10):
- round trip frame -> overlay, p50 / p95 ms, and overlays/s per phone (over DURATION_S);
- the gateway's compute per frame (compute_ms in each overlay: the tracker in its worker, same
  run): the baseline; the round trip / compute ratio is what the WebSocket, JSON and queueing add;
- look -> first overlay on a phone (the phone accepts at once and sends its first frame): median s;
- the gateway process's resident memory (VmRSS) with the N phones joined and guiding.
Targets (issue 16): p50 <= 100 ms and >= 15 overlays/s for one phone; >= 10 overlays/s each for 10.

Run: .venv/bin/python -m simulations.bench bench_web   (about a minute)
"""

from __future__ import annotations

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
from peer.net.node import Peer
from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import free_port, make_config
from peer.web.phone import default_K
from simulations.rotating import RotatingCamera, yaw_pitch
from simulations.world import make_world

SESSION, SECRET = "benchweb", "bench secret"
W, H = 640, 360
DURATION_S = 8.0
PHONES = (1, 10)


def _frames(n: int = 24) -> tuple[np.ndarray, list[bytes]]:
    """Alice's view (H, W, 3) and Bob's pan as JPEG frames (0.5 deg apart)."""
    world = make_world("park1", seed=0)
    case = next(c for c in world.look_cases(30, seed=3) if c.overlap >= 0.25 and c.angle_deg >= 8.0)
    K = default_K(W, H, 63.0)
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
        first = None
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
                if first is None:
                    first = time.perf_counter() - t_look[0]
                elif m["outcome"] is None:  # overlays of a guidance going on (not after its end)
                    rtts.append(t - t0)
                    comp.append(m["compute_ms"] / 1000)
                if stop_at and t > stop_at[0]:
                    break
                i += 1
                t0 = time.perf_counter()
                await ws.send_bytes(b"F" + frames[i % len(frames)])
        await ws.close()
        out.update(rtts=rtts, comp=comp, first=first)


async def _run(n: int, base: str, token: str, peer: Peer, gid: str, frames: list[bytes], gw_pid: int) -> dict:
    outs = [dict() for _ in range(n)]
    t_look: list[float] = []
    stop_at: list[float] = []
    tasks = [asyncio.create_task(_phone(base, token, frames, t_look, o, stop_at)) for o in outs]
    while not all(o.get("ready") for o in outs):
        await asyncio.sleep(0.05)
    await asyncio.sleep(1.0)  # presence settles
    t_look.append(time.perf_counter())
    peer.look(gid)
    await asyncio.sleep(DURATION_S / 2)
    rss = _rss_mb(gw_pid)
    stop_at.append(t_look[0] + DURATION_S)
    await asyncio.gather(*tasks)
    return {"outs": outs, "rss": rss}


def main() -> None:
    alice, frames = _frames()
    with TemporaryDirectory() as td:
        zep = f"tcp/127.0.0.1:{free_port()}"
        port = free_port()
        env = dict(os.environ, **{SECRET_ENV: SECRET})
        gw = subprocess.Popen(
            [sys.executable, "-m", "peer.cli", "web", "--session", SESSION, "--id", "gwb", "--listen", zep,
             "--http", f"127.0.0.1:{port}", "--plain-http", "--json", "--db", f"{td}/gw.sqlite"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, env=env)
        try:
            url = json.loads(gw.stdout.readline())["url"]
            base, token = url.split("/?t=")[0], url.split("t=")[1]
            rss0 = _rss_mb(gw.pid)
            net = NetworkConfig()
            with Peer(SESSION, SECRET, "alice", db=f"{td}/alice.sqlite",
                      zconf=make_config("peer", [f"tcp/127.0.0.1:{free_port()}"], [zep], net), net=net) as peer:
                gid = peer.publish_photo("view", alice, default_K(W, H, 63.0))
                end = time.monotonic() + 60
                while time.monotonic() < end:
                    with urllib.request.urlopen(f"{base}/api/status?t={token}", timeout=5) as resp:
                        st = json.loads(resp.read())
                    if st.get("photos", 0) >= 1:
                        break
                    time.sleep(0.2)
                print(f"gateway idle: VmRSS {rss0:.0f} MB; {len(frames)} frames {W}x{H}, "
                      f"{np.mean([len(f) for f in frames]) / 1000:.0f} kB JPEG each", flush=True)
                for n in PHONES:
                    r = asyncio.run(_run(n, base, token, peer, gid, frames, gw.pid))
                    rtts = np.concatenate([o["rtts"] for o in r["outs"]]) * 1000
                    comp = np.concatenate([o["comp"] for o in r["outs"]]) * 1000
                    rates = [len(o["rtts"]) / (DURATION_S - o["first"]) for o in r["outs"] if o["first"] is not None]
                    firsts = [o["first"] for o in r["outs"] if o["first"] is not None]
                    states = Counter(x[0] for o in r["outs"] for x in o["states"])
                    p50, p95 = np.percentile(rtts, [50, 95])
                    c50 = float(np.median(comp))
                    print(f"{n:2d} phone(s): round trip p50 {p50:.1f} ms p95 {p95:.1f} ms; gateway compute p50 "
                          f"{c50:.1f} ms (baseline; ratio {p50 / c50:.2f}x); overlays/s per phone min "
                          f"{min(rates):.1f} median {np.median(rates):.1f}; look -> first overlay median "
                          f"{np.median(firsts):.2f} s; gateway VmRSS {r['rss']:.0f} MB ({r['rss'] - rss0:+.0f} MB); "
                          f"states {dict(states)}",
                          flush=True)
        finally:
            gw.terminate()
            try:
                gw.wait(20)
            except subprocess.TimeoutExpired:
                gw.kill()


if __name__ == "__main__":
    main()
