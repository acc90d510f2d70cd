"""The page in a real browser (headless Debian Chromium through Playwright), on loopback.

- The real getUserMedia path: Chromium's fake camera plays a .y4m rendered from a synthetic world;
  Snap on the page, and the photo is in a Python peer's store, the same image (ground truth:
  the rendered frame).
- The closed loop: a phone guided to a look (asked by another phone or by a Python peer), and over
  several pairs with the success count by ground truth.
"""

from __future__ import annotations

import json
import os
import time

import cv2
import numpy as np
import pytest
from _browser_util import (
    BASE_ARGS,
    CANVAS_CAMERA_INIT,
    CANVAS_CAMERA_START,
    CHROMIUM,
    jpeg_b64,
    require_browser,
    sensor_angles,
    write_y4m,
)

from peer.net.launch import wait_until

pytestmark = [pytest.mark.network, pytest.mark.slow]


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
            assert wait_until(lambda: phone in python_peer.present(), 15)
            page.click("#snap")
            page.wait_for_function("!!document.body.dataset.snapped", timeout=60_000)
            gid = page.evaluate("document.body.dataset.snapped")
        finally:
            browser.close()
    assert gid.startswith(phone + ".")
    assert wait_until(lambda: gid in python_peer.photo_ids(), 30), python_peer.photo_ids()
    # the very frame the fake camera showed: the gateway's copy of the JPEG against the rendered one
    got = cv2.imread(str(gateway.peer.jpeg_dir / f"{gid}.jpg"))
    assert got.shape == frame.shape
    err = np.abs(got.astype(float) - frame.astype(float)).mean()
    assert err < 8.0, err  # y4m 4:2:0 + two JPEG passes; another world view differs by tens
    other = cv2.resize(make_world("park1", seed=0).photo(5)[0], (640, 360), interpolation=cv2.INTER_AREA)
    assert np.abs(other.astype(float) - frame.astype(float)).mean() > 3 * err


W, H = 640, 360
MAX_TURN_DEG = 6.0  # the simulated user's most per look at the overlay


def _case(world, skip: int = 0, n_try: int = 80):
    """The (skip+1)-th look case of park1 whose Bob view overlaps Alice's (a direct guidance)."""
    cases = [c for c in world.look_cases(n_try, seed=3) if c.overlap >= 0.25 and c.angle_deg >= 8.0]
    assert len(cases) > skip, "no overlapping look case"
    return cases[skip]


def _guide(sync_api, browser, gateway, python_peer, world, case, asker: str, *, orientation: bool = False,
           max_turn_deg: float | None = None, seed: int = 0) -> dict:
    """One closed loop in the browser: a look at Alice's view of ``case`` asked by phone A ("phone")
    or by the Python peer ("python"); phone B accepts; a simulated user turns B's virtual camera
    reading only B's overlay (data-state, circle, arrow), at most max_turn_deg per overlay it acts
    on (default MAX_TURN_DEG). orientation: B's page also gets deviceorientation events of its
    virtual camera's rotation (``sensor_angles``, 0.5 deg noise of ``seed``), in step with its frames.
    Returns {states, hint, progress, handle, bob, start_centred, turns, errors, orientation}
    (``bob``: B's virtual camera at the end, for ground truth; ``errors``: px at 640 between each
    overlay's circle and the target's true projection in the frame it was drawn for; ``orientation``:
    the overlays' orientation field). HAVEALOOK_SCREENSHOT=FILE keeps a screenshot of B's page during guidance."""
    from peer.geometry.camera import Camera
    from peer.live.overlay import in_centre_region
    from peer.web.phone import default_K
    from simulations.ground_truth import target_centred
    from simulations.rotating import RotatingCamera
    from simulations.user import rodrigues, turn_along_direction, turn_towards_pixel

    K = default_K(W, H, gateway.config.default_hfov_deg)  # the phone's camera is what the gateway assumes
    max_turn = MAX_TURN_DEG if max_turn_deg is None else max_turn_deg
    rng = np.random.default_rng(seed)
    alice = Camera(K, case.alice.R, case.alice.t, W, H)
    bob = RotatingCamera(world, Camera(K, case.bob.R, case.bob.t, W, H), index=20_000)
    start_centred = bool(target_centred(bob.camera, case.target))
    states: list[str] = []
    pages = []
    alice_view = world.render(alice, index=0).image
    for img in (alice_view, bob.frame()):
        page = browser.new_context(viewport={"width": 412, "height": 760}).new_page()  # a phone's
        page.add_init_script(CANVAS_CAMERA_INIT)
        page.goto(gateway.url("127.0.0.1"))
        page.evaluate(CANVAS_CAMERA_START, [W, H, jpeg_b64(img)])
        page.wait_for_function("document.body.dataset.connected === 'yes'", timeout=20_000)
        pages.append(page)
    pa, pb = pages
    pa.wait_for_function("document.getElementById('video').videoWidth > 0", timeout=20_000)
    handle = None
    if asker == "phone":
        pa.click("#ask")
    else:
        gid = python_peer.publish_photo(f"view{len(python_peer.photo_ids())}", alice_view, K)
        assert wait_until(lambda: gateway.peer.store_replica.has(gid), 30)
        handle = python_peer.look(gid)
    pb.wait_for_selector("#look-list li button", timeout=60_000)
    pb.click("#look-list li button")
    pb.wait_for_selector("#stop:not([hidden])", timeout=20_000)  # guiding
    if orientation:
        pb.evaluate("(a) => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', "
                    "{alpha: a[0], beta: a[1], gamma: a[2], absolute: false}))", sensor_angles(bob.camera.R, rng))
        pb.wait_for_function("document.body.dataset.orientation === 'yes'", timeout=20_000)
    end = time.monotonic() + 150
    seen = 0
    turns, errors, orient = 0, [], []
    while time.monotonic() < end:
        try:
            pb.wait_for_function(f"Number(document.getElementById('overlay').dataset.count || 0) > {seen}"
                                 " || document.getElementById('stop').hidden", timeout=60_000)
        except sync_api.TimeoutError as exc:
            raise AssertionError(f"no overlay: B shows {pb.inner_text('#hint')!r}, "
                                 f"A {pa.inner_text('body')!r}") from exc
        ended = pb.evaluate("document.getElementById('stop').hidden")  # before reading: no race
        seen = int(pb.evaluate("document.getElementById('overlay').dataset.count || 0"))
        ov = json.loads(pb.evaluate("document.getElementById('overlay').dataset.overlay"))
        states.append(ov["state"])
        orient.append(ov.get("orientation"))
        if ov["circle"] is not None and ov["state"] in ("turn", "centred"):  # against the true projection
            uv, z = bob.camera.project(case.target[None])
            if z[0] > 0:
                errors.append(float(np.linalg.norm(np.array(ov["circle"]) * [W / ov["w"], H / ov["h"]] - uv[0])))
        shot = os.environ.get("HAVEALOOK_SCREENSHOT")
        if shot and ov["state"] == "turn" and ov["circle"] is not None:
            pb.evaluate("window.scrollTo(0, 0)")
            pb.screenshot(path=shot)
        if ov["state"] == "centred":  # only a final answer in the centre region is "centred"
            assert ov["final"] and ov["circle"] is not None
            assert in_centre_region(np.array(ov["circle"]), ov["w"], ov["h"])
        if ended:  # guidance ended (the overlay read is its last)
            break
        if ov["state"] == "turn" and ov["circle"] is not None:
            p = np.array(ov["circle"]) * [W / ov["w"], H / ov["h"]]
            axis, ang = turn_towards_pixel(K, W, H, p)
            bob.rotate(rodrigues(axis, min(ang, np.radians(max_turn))))
        elif ov["state"] == "turn" and ov["arrow"] is not None:
            bob.rotate(rodrigues(turn_along_direction(np.array(ov["arrow"])), np.radians(max_turn)))
        else:
            continue  # searching / centred: hold still
        turns += 1
        angles = sensor_angles(bob.camera.R, rng) if orientation else None
        pb.evaluate("([b, a]) => window.paintCamera(b, a)", [jpeg_b64(bob.frame()), angles])
        # the page's video shows the new view now: the frame in flight may be of the old one, so the
        # overlay read next is the one after it (of a frame grabbed after this point)
        seen = int(pb.evaluate("document.getElementById('overlay').dataset.count || 0")) + 1
    hint = pb.inner_text("#hint")
    phone_b = pb.evaluate("document.body.dataset.phone")
    progress = pa.evaluate("[...document.querySelectorAll('#progress-list li')].map(li => "
                           "[li.dataset.responder || '', li.dataset.state])")
    for page in pages:
        page.context.close()
    return {"states": states, "hint": hint, "progress": progress, "handle": handle, "bob": bob,
            "start_centred": start_centred, "turns": turns, "errors": errors, "orientation": orient,
            "phone_b": phone_b}


@pytest.mark.parametrize("asker", ["phone", "python"])
def test_closed_loop_a_phone_is_guided_to_a_look(tmp_path, gateway, python_peer, asker) -> None:
    """A look at Alice's view, asked by phone A (its canvas camera shows that view: "phone") or by
    a Python peer ("python"); phone B accepts and is guided (``_guide``); success is judged by
    ground truth: the target projects into the centre region of B's final view."""
    sync_api = require_browser()
    from simulations.ground_truth import target_centred
    from simulations.world import make_world

    world = make_world("park1", seed=0)
    case = _case(world)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=BASE_ARGS, headless=True)
        try:
            r = _guide(sync_api, browser, gateway, python_peer, world, case, asker)
        finally:
            browser.close()
    states, hint, progress, handle, bob = r["states"], r["hint"], r["progress"], r["handle"], r["bob"]
    assert not r["start_centred"]
    print(f"closed loop ({asker}): hint {hint!r}: {len(states)} overlays, states {sorted(set(states))}")
    assert states[-1] == "done", states[-20:]
    assert target_centred(bob.camera, case.target), (states[-5:], bob.camera.project(case.target[None]))
    if handle is None:  # the asking phone's page shows B's progress and its end
        phone_b = [r for r, s in progress if r.startswith("gw-phone-")]
        assert phone_b and dict(progress)[phone_b[0]] == "success", progress
    else:  # the Python asker got B's answers as from any peer
        b = r["phone_b"]  # B's answer (phone A, offered the look too, answers "not accepted" after 30 s)
        assert wait_until(lambda: b in handle.done, 30), handle.summary()
        assert handle.done[b].outcome == "success", handle.summary()


N_PAIRS = 3


def test_closed_loop_over_several_pairs_success_by_ground_truth(tmp_path, gateway, python_peer) -> None:
    """The closed loop over the first N_PAIRS overlapping look cases of park1 (a Python peer asks,
    a phone is guided), each judged by ground truth: success (claimed and the target centred in
    B's final view), false claim (success claimed, target not centred), "no overlapping photo"
    (counted apart), other failures (with their outcome). Prints the counts. Asserts only what
    must hold whatever the guidance achieves: every run ended, none is a false claim."""
    sync_api = require_browser()
    from simulations.ground_truth import target_centred
    from simulations.world import make_world

    world = make_world("park1", seed=0)
    rows = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=BASE_ARGS, headless=True)
        try:
            for i in range(N_PAIRS):
                case = _case(world, skip=i)
                r = _guide(sync_api, browser, gateway, python_peer, world, case, "python")
                h, b = r["handle"], r["phone_b"]
                wait_until(lambda h=h, b=b: b in h.done, 30)
                outcome = h.done[b].outcome if b in h.done else "no answer"  # B's (A declines the look)
                centred = bool(target_centred(r["bob"].camera, case.target))
                kind = ("success" if outcome == "success" and centred else
                        "false claim" if outcome == "success" else
                        "no overlapping photo" if outcome == "no overlapping photo" else "failure")
                rows.append((i, kind, outcome, centred, len(r["states"]), r["start_centred"]))
                h.close()
        finally:
            browser.close()
    kinds = ("success", "false claim", "no overlapping photo", "failure")
    counts = {k: sum(row[1] == k for row in rows) for k in kinds}
    print(f"closed loop in the browser over {N_PAIRS} pairs: {counts}")
    for row in rows:
        print(f"  pair {row[0]}: {row[1]} (outcome {row[2]!r}, target centred by ground truth: {row[3]}, "
              f"{row[4]} overlays, centred at the start: {row[5]})")
    assert len(rows) == N_PAIRS
    assert counts["false claim"] == 0, rows


def test_closed_loop_with_the_phones_rotation_sensor(tmp_path, gateway, python_peer) -> None:
    """The closed loop of the first pair with deviceorientation events of B's virtual camera (0.5 deg
    noise) and a quicker user (10 deg per overlay): the page sends its rotation with each frame, the
    gateway uses it (every guidance overlay says "used"), and B is led to the target judged by ground
    truth (the target in the centre region of its final view)."""
    sync_api = require_browser()
    from simulations.ground_truth import target_centred
    from simulations.world import make_world

    world = make_world("park1", seed=0)
    case = _case(world)
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=BASE_ARGS, headless=True)
        try:
            r = _guide(sync_api, browser, gateway, python_peer, world, case, "python", orientation=True,
                       max_turn_deg=10.0)
        finally:
            browser.close()
    h, b = r["handle"], r["phone_b"]
    wait_until(lambda: b in h.done, 30)
    outcomes = [h.done[b].outcome] if b in h.done else []  # B's (phone A, offered the look too, declines)
    h.close()
    guided = [o for o, s in zip(r["orientation"], r["states"], strict=True) if s in ("turn", "centred")]
    print(f"closed loop with orientation: {outcomes}, {len(r['states'])} overlays, {r['turns']} turns, "
          f"overlay error p50 {np.median(r['errors']) if r['errors'] else float('nan'):.1f} px")
    assert guided and all(o == "used" for o in guided), r["orientation"]
    assert len(outcomes) == 1 and r["states"][-1] in ("done", "unconfirmed"), (outcomes, r["states"][-10:])
    # judged by ground truth: B was led to the target; a success it claims is true. (With a store of
    # only Alice's view the guidance may not confirm a centred target: it answers "unconfirmed".)
    assert target_centred(r["bob"].camera, case.target), (outcomes, r["states"][-10:])


@pytest.mark.skipif(not os.environ.get("HAVEALOOK_WEB_ORIENTATION_PAIRS"),
                    reason="a measurement (minutes): set HAVEALOOK_WEB_ORIENTATION_PAIRS=N to run it")
@pytest.mark.parametrize("max_turn", [6.0, 12.0])
def test_what_the_rotation_sensor_buys(tmp_path, gateway, python_peer, max_turn) -> None:
    """Measurement: the first N overlapping pairs of park1, each guided with and without the phone's
    rotation, at max_turn degrees per overlay; per run success by ground truth, overlays and user
    turns to the end, overlay error (circle vs the target's true projection). Prints a table; asserts
    no false claim."""
    sync_api = require_browser()
    from simulations.ground_truth import target_centred
    from simulations.world import make_world

    n = int(os.environ["HAVEALOOK_WEB_ORIENTATION_PAIRS"])
    world = make_world("park1", seed=0)
    rows = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=BASE_ARGS, headless=True)
        try:
            for i in range(n):
                case = _case(world, skip=i)
                for orient in (False, True):
                    r = _guide(sync_api, browser, gateway, python_peer, world, case, "python", orientation=orient,
                               max_turn_deg=max_turn, seed=i)
                    h, b = r["handle"], r["phone_b"]
                    wait_until(lambda h=h, b=b: b in h.done, 30)
                    outcomes = [h.done[b].outcome] if b in h.done else []
                    h.close()
                    centred = bool(target_centred(r["bob"].camera, case.target))
                    rows.append((i, orient, outcomes[0] if outcomes else "no answer", centred, len(r["states"]),
                                 r["turns"], r["errors"]))
        finally:
            browser.close()
    print(f"\nrotation sensor, park1, {n} pairs, {max_turn:g} deg per overlay:")
    for orient in (False, True):
        rs = [x for x in rows if x[1] == orient]
        ok = [x for x in rs if x[2] == "success" and x[3]]
        errs = np.concatenate([x[6] for x in rs if x[6]]) if any(x[6] for x in rs) else np.array([np.nan])
        print(f"  {'with' if orient else 'without'} orientation: success by ground truth {len(ok)}/{len(rs)}, "
              f"false claims {sum(x[2] == 'success' and not x[3] for x in rs)}; overlays to the end median "
              f"{np.median([x[4] for x in rs]):.0f}, turns median {np.median([x[5] for x in rs]):.0f} "
              f"(successes: overlays {[x[4] for x in ok]}, turns {[x[5] for x in ok]}); overlay error p50 "
              f"{np.nanmedian(errs):.1f} px p90 {np.nanpercentile(errs, 90):.1f} px")
        for x in rs:
            print(f"    pair {x[0]}: {x[2]!r}, centred by ground truth {x[3]}, {x[4]} overlays, {x[5]} turns, "
                  f"error p50 {np.median(x[6]) if x[6] else float('nan'):.1f} px")
    assert not any(x[2] == "success" and not x[3] for x in rows), rows


def test_self_signed_certificate_refused_until_accepted_then_wss_works(tmp_path) -> None:
    """Chromium refuses the gateway's self-signed certificate; once the user accepts it (here the
    context's ignore_https_errors, on a phone "Advanced - Proceed"), the page and its wss:// work."""
    sync_api = require_browser()
    from _web_util import make_gateway

    from peer.web.cert import ensure_certificate

    gw, _ = make_gateway(tmp_path, tls=True)
    gw.cert = ensure_certificate(tmp_path / "tls", ["127.0.0.1"])
    gw.start()
    try:
        with sync_api.sync_playwright() as pw:
            args = [*BASE_ARGS, "--use-fake-device-for-media-stream", "--use-fake-ui-for-media-stream"]
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=args)
            try:
                with pytest.raises(sync_api.Error, match="ERR_CERT"):
                    browser.new_page().goto(gw.url("127.0.0.1"))
                page = browser.new_context(ignore_https_errors=True).new_page()
                page.goto(gw.url("127.0.0.1"))
                page.wait_for_function("document.body.dataset.connected === 'yes'", timeout=20_000)
                phone = page.evaluate("document.body.dataset.phone")
            finally:
                browser.close()
        assert phone.startswith("gw-phone-")
    finally:
        gw.stop()
