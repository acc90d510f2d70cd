"""Intrinsics of phones' photos: an uploaded photo's EXIF focal length (through the page's file
input, headless Chromium), and the focal length a guiding phone's preview refines (real gateway,
frames rendered with a known K the gateway does not know)."""

from __future__ import annotations

import asyncio
import json
import math
import time

import aiohttp
import cv2
import numpy as np
import pytest
from _browser_util import BASE_ARGS, CHROMIUM, require_browser, write_y4m
from PIL import ExifTags, Image

from peer.geometry.camera import Camera
from peer.intrinsics.exif import DIAGONAL_35MM
from peer.net.launch import wait_until
from peer.web.phone import default_K
from simulations.rotating import RotatingCamera, yaw_pitch
from simulations.world import make_world

pytestmark = [pytest.mark.network]


def _photo_file(path, img_bgr: np.ndarray, f35: int | None) -> None:
    exif = Image.Exif()
    if f35 is not None:
        exif.get_ifd(ExifTags.IFD.Exif)[ExifTags.Base.FocalLengthIn35mmFilm] = f35
    Image.fromarray(cv2.cvtColor(img_bgr, cv2.COLOR_BGR2RGB)).save(
        path, exif=exif.tobytes() if f35 is not None else b"", quality=92)


@pytest.mark.slow
def test_uploaded_photo_gets_its_exif_focal_and_a_plain_one_the_default(tmp_path, gateway, python_peer) -> None:
    sync_api = require_browser()
    img, _ = make_world("park1", seed=0).photo(2)
    big = cv2.resize(img, (2000, 1500), interpolation=cv2.INTER_CUBIC)  # a phone's file: larger than frames
    _photo_file(tmp_path / "exif.jpg", big, 28)
    _photo_file(tmp_path / "plain.jpg", big, None)
    y4m = write_y4m(tmp_path / "cam.y4m", [cv2.resize(img, (640, 360))] * 3)
    args = [*BASE_ARGS, "--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream",
            f"--use-file-for-fake-video-capture={y4m}"]
    gids = {}
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=args, headless=True)
        try:
            page = browser.new_page()
            page.goto(gateway.url("127.0.0.1"))
            page.wait_for_function("document.body.dataset.connected === 'yes'", timeout=20_000)
            for name in ("exif", "plain"):
                page.evaluate("delete document.body.dataset.snapped")
                page.set_input_files("#upload", str(tmp_path / f"{name}.jpg"))
                page.wait_for_function("!!document.body.dataset.snapped", timeout=60_000)
                gids[name] = (page.evaluate("document.body.dataset.snapped"),
                              page.evaluate("document.body.dataset.exifFocal"))
        finally:
            browser.close()
    assert gids["exif"][1] == "yes" and gids["plain"][1] == "no"
    for gid, _ in gids.values():
        assert wait_until(lambda g=gid: g in python_peer.photo_ids(), 30), python_peer.photo_ids()
    view = python_peer.store_replica.read_view()
    K_exif, K_plain = view.photo_K(gids["exif"][0]), view.photo_K(gids["plain"][0])
    w, h = 1280, 960  # downscaled to max_frame_px
    f_true = 28 * math.hypot(w, h) / DIAGONAL_35MM  # 35 mm equivalent on the diagonal, at the size stored
    assert K_exif[0, 0] == pytest.approx(f_true, rel=1e-3) and K_exif[0, 2] == pytest.approx(w / 2, abs=0.5)
    assert np.allclose(K_plain, default_K(w, h, gateway.config.default_hfov_deg))


def test_a_guiding_phone_refines_the_focal_length_from_its_preview(tmp_path, gateway, python_peer) -> None:
    """Frames of a camera with a 55 deg field of view (the gateway assumes 63 deg) turning about its
    centre: after a few guidance steps the phone's K is the true one within 3%."""
    W, H = 640, 480
    world = make_world("park1", seed=0)
    K_true = default_K(W, H, 55.0)
    def overlap(c) -> float:
        a, b = (Camera(K_true, v.R, v.t, W, H) for v in (c.alice, c.bob))
        return world.overlap(b, a, grid=(16, 12), index=None)

    case = next(c for c in world.look_cases(60, seed=3) if overlap(c) >= 0.28)  # Bob's view overlaps Alice's
    alice = world.render(Camera(K_true, case.alice.R, case.alice.t, W, H), index=0).image
    gid = python_peer.publish_photo("view", alice, K_true)
    assert wait_until(lambda: gateway.peer.store_replica.has(gid), 30)
    bob = RotatingCamera(world, Camera(K_true, case.bob.R, case.bob.t, W, H), index=20_000)
    px, _ = bob.camera.project(case.target[None])
    away = -1.0 if px[0, 0] > W / 2 else 1.0  # the user turns away from the target and back, never onto it
    frames = []
    for i in range(60):
        frames.append(cv2.imencode(".jpg", bob.frame(), [cv2.IMWRITE_JPEG_QUALITY, 85])[1].tobytes())
        # back and forth, 12 deg each way (a step after each 8 deg turn: WebConfig.step_turn_deg)
        bob.rotate(yaw_pitch(away * (0.8 if (i // 15) % 2 == 0 else -0.8), 0.3 * math.cos(i / 6)))

    async def go() -> list[float]:
        async with aiohttp.ClientSession() as s:
            ws = await s.ws_connect(f"http://127.0.0.1:{gateway.port}/ws", params={"t": gateway.token})
            pid = json.loads((await ws.receive(timeout=10)).data)["phone_id"]
            assert await asyncio.to_thread(wait_until, lambda: pid in python_peer.present(), 15)
            python_peer.look(gid)
            i, focals = 0, []
            end = time.monotonic() + 120
            async for msg in ws:
                m = json.loads(msg.data)
                if m["type"] == "look":
                    await ws.send_str(json.dumps({"type": "accept", "request_id": m["request_id"]}))
                elif m["type"] in ("guiding", "overlay"):
                    ph = gateway._phones[pid]
                    g = ph.guidance
                    if g is not None and g.focal_estimate is not None:
                        focals.append(g.K[0, 0])
                    if (m.get("outcome") is not None or len(focals) >= 1 and g.steps >= 4
                            or time.monotonic() > end):
                        break
                    await asyncio.sleep(0.05)  # a phone's frame rate, about 15/s
                    await ws.send_bytes(b"F" + frames[i % len(frames)])
                    i += 1
            await ws.close()
            return focals

    focals = asyncio.run(go())
    assert focals, "no focal estimate"
    err = abs(focals[-1] - K_true[0, 0]) / K_true[0, 0]
    f0 = default_K(W, H, 63.0)[0, 0]
    print(f"refined focal {focals[-1]:.1f} px, truth {K_true[0, 0]:.1f}, default {f0:.1f} "
          f"({abs(f0 - K_true[0, 0]) / K_true[0, 0]:.1%} off): error {err:.2%}")
    assert err < 0.03
