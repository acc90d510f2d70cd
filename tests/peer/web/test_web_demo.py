"""`havealook demo --web`: the session page in headless Chromium shows the demo's peers and each
responder's guidance live, updating as its steps come (real processes, loopback Zenoh and http)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from _browser_util import BASE_ARGS, CHROMIUM, require_browser

from peer.net.zenoh_config import free_port

pytestmark = [pytest.mark.network, pytest.mark.slow]


def test_demo_web_session_page_shows_the_peers_and_their_guidance_live(tmp_path) -> None:
    sync_api = require_browser()
    port = free_port()
    cmd = [sys.executable, "-m", "peer.cli", "demo", "--peers", "1", "--photos-per-peer", "4", "--max-features",
           "1500", "--out", str(tmp_path / "demo"), "--web", f"127.0.0.1:{port}", "--web-hold", "5"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=dict(os.environ), start_new_session=True)
    seen: list[dict] = []
    try:
        first = proc.stdout.readline().strip()
        assert first.startswith("watch the demo: http://127.0.0.1:"), first
        url = first.split(": ", 1)[1]
        assert "/session?t=" in url
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=BASE_ARGS, headless=True)
            try:
                page = browser.new_page()
                page.goto(url)
                page.wait_for_function(
                    "['alice', 'bob1'].every(p => document.getElementById('present').textContent.includes(p))",
                    timeout=120_000)
                # bob1's tile appears once Alice asks, and changes as its steps arrive, until its outcome
                end = time.monotonic() + 400
                while time.monotonic() < end:
                    row = page.evaluate("""() => { const f = document.getElementById('live-bob1');
                        return f ? {n: +f.dataset.n, step: +f.dataset.step, state: f.dataset.state,
                                    outcome: f.dataset.outcome, img: f.querySelector('img').naturalWidth,
                                    text: f.textContent} : null; }""")
                    if row is not None and (not seen or row != seen[-1]):
                        seen.append(row)
                    if row is not None and row["outcome"]:
                        break
                    time.sleep(0.3)
            finally:
                browser.close()
        out, _ = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert seen, "no live tile for bob1"
    assert len({r["n"] for r in seen}) >= 2, seen  # the page updated as answers came
    assert seen[-1]["outcome"], seen[-1]
    assert any(r["img"] > 0 for r in seen), seen  # an overlay on bob1's preview was shown
    # the page shows what the demo reports at its end
    assert "bob1" in out and seen[-1]["outcome"] in out, out
