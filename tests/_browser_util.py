"""Headless Debian Chromium through Playwright for the web gateway tests (skipped when absent).

Playwright's own browser download is not reachable here: the system's /usr/bin/chromium is used.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
BASE_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--no-first-run", "--disable-sync",
]


def require_browser():
    """The playwright.sync_api module; skips the test when Playwright or Chromium is missing."""
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright for Python is not installed")
    if not Path(CHROMIUM).exists():
        pytest.skip("no chromium at /usr/bin/chromium (apt-get install chromium)")
    return sync_api


def write_y4m(path: Path, frames: list[np.ndarray], fps: int = 10) -> Path:
    """A .y4m (4:2:0, FRAME markers) of (H, W, 3) BGR frames with even H and W, for Chromium's fake camera."""
    h, w = frames[0].shape[:2]
    with open(path, "wb") as f:
        f.write(f"YUV4MPEG2 W{w} H{h} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        for fr in frames:
            f.write(b"FRAME\n")
            f.write(cv2.cvtColor(fr, cv2.COLOR_BGR2YUV_I420).tobytes())
    return path


# A page whose camera is a canvas stream the test paints (the closed loop): app.js waits for it.
CANVAS_CAMERA_INIT = "window.haveALookManual = true;"
CANVAS_CAMERA_START = """async ([w, h, b64]) => {
  const c = document.createElement('canvas'); c.width = w; c.height = h;
  const g = c.getContext('2d'); const img = new Image();
  // paintCamera(b64, angles, wait): draw a frame; with wait, resolve once the page's video has shown
  // two frames since (so any frame the page grabs later is this one); angles [alpha, beta, gamma]:
  // a deviceorientation event dispatched when the video first shows the new frame (the sensor of
  // the simulated phone, in step with its camera)
  window.paintCamera = (data, angles, wait = true) => new Promise(res => { const i = new Image();
      i.onload = () => {
        window._cam = i; g.drawImage(i, 0, 0);
        const v = document.getElementById('video');
        const orient = () => { if (angles) window.dispatchEvent(new DeviceOrientationEvent('deviceorientation',
            { alpha: angles[0], beta: angles[1], gamma: angles[2], absolute: false })); };
        if (!wait || !v.requestVideoFrameCallback) { orient(); res(); return; }
        let n = 0; const timer = setTimeout(() => { orient(); res(); }, 2000);  // no frame callback: go on
        const tick = () => { n += 1; if (n === 1) orient();
                             if (n >= 2) { clearTimeout(timer); res(); } else v.requestVideoFrameCallback(tick); };
        v.requestVideoFrameCallback(tick);
      }; i.src = 'data:image/jpeg;base64,' + data; });
  await window.paintCamera(b64, null, false);
  setInterval(() => { if (window._cam) g.drawImage(window._cam, 0, 0); }, 100);  // keep the stream alive
  window.haveALookStream = c.captureStream(10);
  await window.haveALook.start();
}"""


def jpeg_b64(img: np.ndarray, quality: int = 92) -> str:
    import base64

    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return base64.b64encode(buf.tobytes()).decode()


def sensor_angles(R_world_cam: np.ndarray, rng: np.random.Generator | None, noise_deg: float = 0.5) -> list[float]:
    """[alpha, beta, gamma] a phone held upright (screen angle 0) would report for a virtual camera of
    rotation R (world -> camera), in an earth frame turned from the world's by a fixed rotation (the
    heading's zero is arbitrary: only differences may matter), with noise_deg of sensor noise."""
    from peer.geometry.rotation import axis_angle_matrix
    from peer.web.orientation import device_angles, device_to_camera

    M = axis_angle_matrix(np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2]), np.radians(37.0))
    a = np.array(device_angles(M @ np.asarray(R_world_cam, float).T @ device_to_camera(0.0)))
    if rng is not None:
        a = a + rng.normal(0.0, noise_deg, 3)
    return [float(a[0] % 360.0), float((a[1] + 180.0) % 360.0 - 180.0), float(np.clip(a[2], -90, 90))]
