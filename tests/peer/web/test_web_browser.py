"""The page in a real browser (headless Debian Chromium through Playwright), on loopback.

- The real getUserMedia path: Chromium's fake camera plays a .y4m rendered from a synthetic world;
  Snap on the page, and the photo is in a Python peer's store, the same image (ground truth:
  the rendered frame).
"""

from __future__ import annotations

import time

import cv2
import numpy as np
import pytest
from _browser_util import BASE_ARGS, CHROMIUM, require_browser, write_y4m

pytestmark = [pytest.mark.network, pytest.mark.slow]


def _wait(cond, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.1)
    return cond()


def test_snap_through_the_fake_camera_lands_in_a_python_peers_store(tmp_path, gateway, python_peer) -> None:
    sync_api = require_browser()
    from simulations.world import make_world

    img, _ = make_world("park1", seed=0).photo(0)
    frame = cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA)
    y4m = write_y4m(tmp_path / "cam.y4m", [frame] * 5)
    args = [*BASE_ARGS, "--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream",
            f"--use-file-for-fake-video-capture={y4m}"]
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=args, headless=True)
        try:
            page = browser.new_page()
            page.goto(gateway.url("127.0.0.1"))
            page.wait_for_function("document.body.dataset.connected === 'yes'", timeout=20_000)
            page.wait_for_function("document.getElementById('video').videoWidth > 0", timeout=20_000)
            phone = page.evaluate("document.body.dataset.phone")
            assert _wait(lambda: phone in python_peer.present(), 15)
            page.click("#snap")
            page.wait_for_function("!!document.body.dataset.snapped", timeout=60_000)
            gid = page.evaluate("document.body.dataset.snapped")
        finally:
            browser.close()
    assert gid.startswith(phone + ".")
    assert _wait(lambda: gid in python_peer.photo_ids(), 30), python_peer.photo_ids()
    # the very frame the fake camera showed: the gateway's copy of the JPEG against the rendered one
    got = cv2.imread(str(gateway.peer.jpeg_dir / f"{gid}.jpg"))
    assert got.shape == frame.shape
    err = np.abs(got.astype(float) - frame.astype(float)).mean()
    assert err < 8.0, err  # y4m 4:2:0 + two JPEG passes; another world view differs by tens
    other = cv2.resize(make_world("park1", seed=0).photo(5)[0], (640, 360), interpolation=cv2.INTER_AREA)
    assert np.abs(other.astype(float) - frame.astype(float)).mean() > 3 * err
