"""The web gateway over real loopback HTTP/WebSocket (aiohttp's client) and real Zenoh: join
token, status, a phone as a session member whose snap lands in another peer's store, bad input."""

from __future__ import annotations

import asyncio
import base64
import json
import logging
import os
import socket
import ssl
import threading
import time

import aiohttp
import cv2
import numpy as np
import pytest
from _web_util import SECRET, SESSION, make_gateway

from peer.config import NetworkConfig
from peer.net.launch import wait_until
from peer.net.node import Peer
from peer.net.zenoh_config import free_port, make_config
from peer.web.cert import ensure_certificate
from peer.web.gateway import Gateway
from peer.web.token import join_token, token_ok

pytestmark = [pytest.mark.network]


def _textured(seed: int = 1, w: int = 640, h: int = 480) -> bytes:
    """A JPEG with enough texture for SIFT."""
    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 8, w // 8, 3), dtype=np.uint8), (w, h), interpolation=cv2.INTER_CUBIC)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def _base(gw: Gateway) -> str:
    return f"http://127.0.0.1:{gw.port}"


def test_token_is_hmac_of_session_and_secret() -> None:
    t = join_token(SESSION, SECRET)
    assert len(t) == 32 and t == join_token(SESSION, SECRET)
    assert t != join_token(SESSION, SECRET + "x") and t != join_token(SESSION + "x", SECRET)
    assert token_ok(t, t) and not token_ok(t[:-1] + ("0" if t[-1] != "0" else "1"), t)
    assert not token_ok(None, t) and not token_ok("", t) and not token_ok(t[:8], t)


def test_no_or_wrong_token_is_refused_with_nothing_else(gateway, caplog) -> None:
    async def go() -> list[tuple[int, str]]:
        out = []
        async with aiohttp.ClientSession() as s:
            for path in ["/", "/api/status", "/static/app.js", "/ws", "/session"]:
                for q in ["", "?t=wrong", "?t=" + gateway.token[:-1] + "x"]:
                    async with s.get(_base(gateway) + path + q) as r:
                        out.append((r.status, await r.text()))
        return out

    with caplog.at_level(logging.WARNING, logger="havealook.web"):
        res = asyncio.run(go())
    assert all(status == 403 for status, _ in res), res
    assert all(body == "403: this link has no valid join token for the session\n" for _, body in res)
    assert gateway.refused == len(res)
    assert len([r for r in caplog.records if "no valid join token" in r.getMessage()]) == len(res)  # one line each


def test_status_and_page_with_the_token(gateway, python_peer) -> None:
    assert wait_until(lambda: "alice" in gateway.peer.present(), 15)

    async def go():
        async with aiohttp.ClientSession() as s:
            async with s.get(_base(gateway) + "/api/status", params={"t": gateway.token}) as r:
                st = await r.json()
            async with s.get(_base(gateway) + "/", params={"t": gateway.token}) as r:
                page = await r.text()
        return st, page

    st, page = asyncio.run(go())
    assert st["session"] == SESSION and st["gateway"] == "gw"
    assert st["peers"] == ["alice"] and st["photos"] == 0 and st["phones"] == []
    assert st["looks"] == {"asked": 0, "guiding": 0}
    assert 'id="overlay"' in page and 'data-state="searching"' in page


async def _phone(s: aiohttp.ClientSession, gw: Gateway):
    ws = await s.ws_connect(_base(gw) + "/ws", params={"t": gw.token}, max_msg_size=0)
    hello = json.loads((await ws.receive()).data)
    assert hello["type"] == "welcome"
    return ws, hello["phone_id"]


def test_phone_is_a_member_and_its_snap_lands_in_a_python_peers_store(gateway, python_peer) -> None:
    jpeg = _textured()

    async def go():
        async with aiohttp.ClientSession() as s:
            ws, pid = await _phone(s, gateway)
            assert await asyncio.to_thread(wait_until, lambda: pid in python_peer.present(), 15)
            await ws.send_bytes(b"S" + jpeg)
            snapped = json.loads((await ws.receive(timeout=60)).data)
            got = await asyncio.to_thread(wait_until, lambda: snapped["gid"] in python_peer.photo_ids(), 30)
            status = gateway.status()
            q = {"t": gateway.token}
            async with s.get(_base(gateway) + "/api/photos", params=q) as r:
                ids = await r.json()
            async with s.get(_base(gateway) + f"/api/photo/{snapped['gid']}", params=q) as r:
                jpeg_back = (r.status, r.content_type, await r.read())
            async with s.get(_base(gateway) + "/session", params=q) as r:
                session_page = await r.text()
            await ws.close()
            gone = await asyncio.to_thread(wait_until, lambda: pid not in python_peer.present(), 15)
            return pid, snapped, got, status, gone, ids, jpeg_back, session_page

    pid, snapped, got, status, gone, ids, jpeg_back, session_page = asyncio.run(go())
    assert snapped["gid"] in ids
    assert jpeg_back[:2] == (200, "image/jpeg") and jpeg_back[2] == jpeg  # the very bytes the phone sent
    assert 'id="sheet"' in session_page
    assert pid.startswith("gw-phone-")
    assert snapped["type"] == "snapped" and snapped["gid"].startswith(pid + ".")
    assert got, python_peer.photo_ids()
    assert status["phones"] == [pid] and "alice" in status["peers"]
    assert gone
    # the photo is that member's: features in alice's replica, JPEG in the gateway's folder
    assert gateway.peer.jpeg_dir is not None and (gateway.peer.jpeg_dir / f"{snapped['gid']}.jpg").exists()


def test_bad_input_one_line_each_and_the_others_go_on(tmp_path, caplog) -> None:
    gw, _ = make_gateway(tmp_path, max_ws_message=200_000, max_phones=60)
    gw.start()
    try:
        async def go():
            async with aiohttp.ClientSession() as s:
                good, _ = await _phone(s, gw)
                # a frame that is not a JPEG: an error message, the socket stays open
                await good.send_bytes(b"F" + b"GIF89a not a jpeg")
                err = json.loads((await good.receive(timeout=10)).data)
                await good.send_bytes(b"S" + b"\xff\xd8 truncated")
                err2 = json.loads((await good.receive(timeout=10)).data)
                await good.send_str("{not json")
                err3 = json.loads((await good.receive(timeout=10)).data)
                # an oversized message closes that socket only
                big, _ = await _phone(s, gw)
                await big.send_bytes(b"S" + b"\xff\xd8" + bytes(300_000))
                closed = await big.receive(timeout=10)
                # 50 connections at once
                many = await asyncio.gather(*[_phone(s, gw) for _ in range(50)])
                n_phones = len(gw.status()["phones"])
                for ws, _ in many:
                    await ws.close()
                # the first phone goes on: a snap still works
                await good.send_bytes(b"S" + _textured(2))
                ok = json.loads((await good.receive(timeout=60)).data)
                await good.close()
                return err, err2, err3, closed, n_phones, ok

        with caplog.at_level(logging.WARNING, logger="havealook.web"):
            err, err2, err3, closed, n_phones, ok = asyncio.run(go())
        assert err == {"type": "error", "message": "not a JPEG", "tag": "F"}
        assert err2["type"] == "error" and err2["message"] == "JPEG does not decode"
        assert err3 == {"type": "error", "message": "bad message"}
        assert closed.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
        assert n_phones == 51  # the first phone and the 50 (the oversized one was closed)
        assert ok["type"] == "snapped"
        lines = [r.getMessage() for r in caplog.records if r.name == "havealook.web" and r.levelno >= logging.WARNING]
        assert sum("not a JPEG" in m for m in lines) == 1
        assert sum("does not decode" in m for m in lines) == 1
        assert sum("bad JSON" in m for m in lines) == 1
        assert sum("Message size" in m or "too big" in m.lower() for m in lines) == 1, lines
        assert wait_until(lambda: gw.status()["phones"] == [], 10)
    finally:
        gw.stop()


def test_too_many_phones_are_refused(tmp_path) -> None:
    gw, _ = make_gateway(tmp_path, max_phones=2)
    gw.start()
    try:
        async def go():
            async with aiohttp.ClientSession() as s:
                a, _ = await _phone(s, gw)
                b, _ = await _phone(s, gw)
                with pytest.raises(aiohttp.WSServerHandshakeError) as e:
                    await s.ws_connect(_base(gw) + "/ws", params={"t": gw.token})
                await a.close()
                await b.close()
                return e.value.status

        assert asyncio.run(go()) == 503
    finally:
        gw.stop()


def test_certificate_is_made_once_and_serves_tls(tmp_path) -> None:
    c1 = ensure_certificate(tmp_path / "tls", ["127.0.0.1"])
    mtime = c1[0].stat().st_mtime_ns
    c2 = ensure_certificate(tmp_path / "tls", ["127.0.0.1"])
    assert c1 == c2 and c2[0].stat().st_mtime_ns == mtime  # kept, not remade
    gw, _ = make_gateway(tmp_path, tls=True)
    gw.cert = c1
    gw.start()
    try:
        assert gw.url().startswith("https://127.0.0.1:")
        ctx = ssl.create_default_context(cafile=str(c1[0]))  # the self-signed certificate verifies for 127.0.0.1

        async def go():
            async with aiohttp.ClientSession() as s:
                async with s.get(f"https://127.0.0.1:{gw.port}/api/status", params={"t": gw.token}, ssl=ctx) as r:
                    return r.status, await r.json()

        status, st = asyncio.run(go())
        assert status == 200 and st["session"] == SESSION
    finally:
        gw.stop()


def _stalled_phone(gw: Gateway, n_messages: int) -> socket.socket:
    """A raw WebSocket client with a tiny receive buffer that sends ``n_messages`` requests, each
    answered by the gateway ("no such look"), and never reads a byte after the handshake."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect(("127.0.0.1", gw.port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET /ws?t={gw.token} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)  # the handshake only: the welcome and the rest are never read
    assert head.startswith(b"HTTP/1.1 101"), head
    payload = json.dumps({"type": "accept", "request_id": "nope"}).encode()
    mask = os.urandom(4)
    frame = bytes([0x81, 0x80 | len(payload)]) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload))

    def pump() -> None:
        try:
            for _ in range(n_messages):
                s.sendall(frame)
        except OSError:  # closed by the gateway: what the test expects
            pass

    threading.Thread(target=pump, daemon=True).start()
    return s


def test_a_phone_that_stops_reading_is_closed_and_the_others_go_on(tmp_path, caplog) -> None:
    gw, _ = make_gateway(tmp_path)
    gw.start()
    try:
        async def go():
            async with aiohttp.ClientSession() as s:
                good, good_id = await _phone(s, gw)
                stalled = _stalled_phone(gw, 200_000)  # ~9 MB of answers it never reads
                answers = 0
                for _ in range(50):  # meanwhile the good phone asks and is answered, each time
                    await good.send_str(json.dumps({"type": "accept", "request_id": "nope"}))
                    m = json.loads((await good.receive(timeout=10)).data)
                    answers += m == {"type": "error", "message": "no such look"}
                dropped = await asyncio.to_thread(wait_until, lambda: gw.status()["phones"] == [good_id], 60)
                await good.send_bytes(b"S" + _textured(3))  # and after: a snap still works
                ok = json.loads((await good.receive(timeout=60)).data)
                stalled.close()
                await good.close()
                return answers, dropped, ok, good_id

        with caplog.at_level(logging.WARNING, logger="havealook.web"):
            answers, dropped, ok, good_id = asyncio.run(go())
        assert answers == 50
        assert dropped, gw.status()["phones"]
        assert ok["type"] == "snapped"
        lines = [r.getMessage() for r in caplog.records if r.name == "havealook.web" and r.levelno >= logging.WARNING]
        assert sum("stopped reading" in m for m in lines) == 1, lines
        line = next(m for m in lines if "stopped reading" in m)
        assert f"{gw.config.phone_queue_max} messages queued" in line and good_id not in line
    finally:
        gw.stop()


def test_phones_that_do_not_accept_a_look_answer_not_accepted(tmp_path, caplog) -> None:
    """A Python peer's look completes after accept_timeout_s: the phone that accepted answers for
    itself, the one that did not is answered for ("not accepted"), the gateway (no camera) says so
    as a Python peer without a camera does."""
    gw, ep = make_gateway(tmp_path, accept_timeout_s=1.5)
    gw.start()
    net = NetworkConfig()
    alice = Peer(SESSION, SECRET, "alice", db=tmp_path / "alice.sqlite",
                 zconf=make_config("peer", [f"tcp/127.0.0.1:{free_port()}"], [ep], net), net=net)
    alice.open()
    try:
        async def go():
            async with aiohttp.ClientSession() as s:
                taker, taker_id = await _phone(s, gw)
                idle, idle_id = await _phone(s, gw)
                assert await asyncio.to_thread(
                    wait_until, lambda: {"gw", taker_id, idle_id} <= alice.verified_present(), 20)
                h = alice.look("alice.p0001")
                offer = json.loads((await taker.receive(timeout=10)).data)
                offer_idle = json.loads((await idle.receive(timeout=10)).data)
                await taker.send_str(json.dumps({"type": "accept", "request_id": offer["request_id"]}))
                guiding = json.loads((await taker.receive(timeout=10)).data)
                expired = json.loads((await idle.receive(timeout=10)).data)  # after accept_timeout_s
                t_expired = time.monotonic() - h.t0
                await taker.send_str(json.dumps({"type": "stop"}))
                stopped = json.loads((await taker.receive(timeout=10)).data)
                complete = await asyncio.to_thread(h.wait, 20)
                await taker.close()
                await idle.close()
                return h, offer, offer_idle, guiding, expired, t_expired, stopped, complete, taker_id, idle_id

        h, offer, offer_idle, guiding, expired, t_expired, stopped, complete, taker_id, idle_id = asyncio.run(go())
        assert offer["type"] == offer_idle["type"] == "look" and offer["request_id"] == h.request_id
        assert guiding["type"] == "guiding" and stopped["type"] == "stopped"
        assert expired == {"type": "look-expired", "request_id": h.request_id}
        assert t_expired >= 1.5
        assert complete and h.expected == {"gw", taker_id, idle_id}
        outcomes = {r: d.outcome for r, d in h.done.items()}
        assert outcomes == {"gw": "cannot help: this peer has no camera", taker_id: "stopped by the user",
                            idle_id: "not accepted within 1.5 s"}
    finally:
        alice.close()
        gw.stop()


def test_phone_queryables_answer_verified_queries_only(gateway) -> None:
    """A phone member's queryables (its photos, features, info; served by the gateway) answer an
    outsider's get (no payload, a Query sealed with a guessed secret's key, a member's Query naming
    another key) with nothing, and a member's sealed Query naming what it asks with the photo."""
    from _net_util import raw_session

    from protocol import PhotoPublished, Query, Sealer, decode, keys, open_envelope, session_key

    jpeg = _textured(4)

    async def go():
        async with aiohttp.ClientSession() as s:
            ws, pid = await _phone(s, gateway)
            await ws.send_bytes(b"S" + jpeg)
            snapped = json.loads((await ws.receive(timeout=60)).data)
            z = raw_session(gateway.endpoint)

            def get(selector: str, payload: bytes | None) -> list[bytes]:
                return [r.ok.payload.to_bytes() for r in z.get(selector, payload=payload, timeout=3.0)
                        if r.ok is not None]

            rejected0 = gateway.peer.counters.copy()["rejected_queries"]
            try:
                sel = f"havealook/{SESSION}/photo/{pid}/**"
                key = session_key(SESSION, SECRET)
                ok: list[bytes] = []
                end = time.monotonic() + 20
                while not ok and time.monotonic() < end:  # until the route to the phone's queryable is up
                    ok = await asyncio.to_thread(get, sel, Sealer().seal(key, Query(sel)))
                refused = []
                for ask in (sel, f"havealook/{SESSION}/features/{pid}/**", f"havealook/{SESSION}/info/{pid}"):
                    for payload in (None, Sealer().seal(session_key(SESSION, "guess"), Query(ask)),
                                    Sealer().seal(key, Query(f"havealook/{SESSION}/info/nobody"))):
                        refused += await asyncio.to_thread(get, ask, payload)
            finally:
                z.close()
            await ws.close()
            return snapped, refused, ok, key, rejected0

    snapped, refused, ok, key, rejected0 = asyncio.run(go())
    assert snapped["type"] == "snapped"
    assert sum(map(len, refused)) == 0
    assert gateway.peer.counters.copy()["rejected_queries"] >= rejected0 + 9
    assert len(ok) == 1
    msg = decode(open_envelope(key, ok[0]).body)
    assert isinstance(msg, PhotoPublished) and msg.jpeg == jpeg
    assert keys.global_photo_id(msg.peer_id, msg.photo_id) == snapped["gid"]


def test_a_frame_with_a_bad_orientation_is_refused_and_the_phone_goes_on(gateway, caplog) -> None:
    """An R frame (the phone's rotation before the JPEG) with NaN, out-of-range angles or too few
    bytes gets an error and one log line each; a good one reaches the frame path (no look accepted)."""
    import struct

    jpeg = _textured(5)

    async def go():
        async with aiohttp.ClientSession() as s:
            ws, _ = await _phone(s, gateway)
            out = []
            for head in (struct.pack("<4f", float("nan"), 0, 0, 0), struct.pack("<4f", 10, 20, 95, 0), b"\x00" * 7,
                         struct.pack("<4f", 10, 80, -5, 90)):
                await ws.send_bytes(b"R" + head + (jpeg if len(head) == 16 else b""))
                out.append(json.loads((await ws.receive(timeout=20)).data))
            await ws.close()
            return out

    with caplog.at_level(logging.WARNING, logger="havealook.web"):
        nan, far, short, good = asyncio.run(go())
    assert nan["type"] == "error" and nan["tag"] == "R" and "finite" in nan["message"]
    assert far["type"] == "error" and "out of range" in far["message"]
    assert short["type"] == "error" and "no orientation" in short["message"]
    assert good == {"type": "error", "message": "no look accepted"}
    lines = [r.getMessage() for r in caplog.records if r.name == "havealook.web" and r.levelno >= logging.WARNING]
    assert sum("orientation" in m for m in lines) == 3, lines
