"""The web gateway: one Peer of the session plus an HTTPS + WebSocket server for phones (aiohttp).

Why aiohttp: one well-kept asyncio package gives the HTTP server, TLS through the standard ssl
module, WebSockets with a maximum message size, and static files; no ASGI server beside it.

Routes (every one needs ``?t=<join token>``; without it: 403 and a one-line reason, nothing else)
- ``GET /``: the page (peer/web/static/index.html); ``GET /static/<file>``: its JS and CSS.
- ``GET /api/status``: JSON {session, gateway, peers, photos, phones, looks}.
- ``GET /api/photos``: the store's photo ids; ``GET /api/photo/<gid>``: a photo's JPEG (thumbnails).
- ``GET /session``: who is present, the store's photos as a contact sheet, looks in progress, and
  every responder's guidance live (its latest step's state and overlay on its preview).
- ``GET /api/live``: [{responder, request_id, step, state, centred, rotation_deg, outcome, n}] of
  every look seen (newest 64 responders); ``GET /api/live/<responder>.jpg``: its latest overlay.
- ``GET /ws``: the phone's WebSocket (a member of the session while it is open).

The phone's WebSocket: binary messages are one tag byte and a JPEG (``S`` snap, ``L`` snap and
ask "have a look at what I see", ``F`` a guidance frame, ``R`` a guidance frame with the phone's
rotation: 4 little-endian float32 alpha, beta, gamma, screen angle in degrees (DeviceOrientation,
peer.web.orientation) before the JPEG, ``U`` a photo file shared from the page's
file input: its EXIF focal length gives K, and it is downscaled to max_frame_px); text messages are JSON
({"type": "accept", "request_id"}, {"type": "stop"}). The gateway answers in JSON text:
welcome, snapped, look (an incoming look with its thumbnail URL), overlay (one per frame: the
page sends its next frame only after it, so one frame is in flight), progress (answers to this
phone's own looks), look-expired (a look this phone did not accept within accept_timeout_s: the
gateway answered "not accepted" for it), error. Messages to a phone go through its own bounded
queue and sender task: a phone that stops reading (its queue of phone_queue_max full) is closed
with one log line; no sender waits for it, so the other phones go on. Bad input (not JPEG, too
large, too many phones) gets an error message or a refusal and one log line; the gateway goes on.

Threads: the Peer's (Zenoh, ingest, ...); one asyncio loop thread for the server; CPU work
(snaps' features, frames' decode and preview tracker) in a small thread pool; guidance steps on a
StepScheduler shared by every phone (peer.web.steps); one thread per look a phone asked (gathers
answers).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import os
import secrets
import struct
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from aiohttp import WSMsgType, web

from peer.config import GuidanceConfig, NetworkConfig
from peer.intrinsics.exif import read_exif_intrinsics
from peer.net.look_handle import LookHandle
from peer.net.node import Peer
from peer.sources.base import ImageSource
from peer.web.cert import server_context
from peer.web.config import WebConfig
from peer.web.frames import BadFrame, check_jpeg_start, decode_jpeg
from peer.web.orientation import check_orientation
from peer.web.phone import PhoneGuidance, PhoneMember
from peer.web.steps import StepScheduler
from peer.web.token import join_token, token_ok
from protocol import Cancelled, GuidanceDone, GuidanceUpdate, LookRequest, ProtocolError, ReplayGuard, keys

log = logging.getLogger("havealook.web")

STATIC = Path(__file__).parent / "static"
SNAP, LOOK, FRAME, UPLOAD, ROTATED = b"S", b"L", b"F", b"U", b"R"
ORIENTATION = struct.Struct("<4f")  # alpha, beta, gamma, screen angle (degrees) before an R frame's JPEG
DEFAULT_NET, DEFAULT_GUIDANCE, DEFAULT_WEB = NetworkConfig(), GuidanceConfig(), WebConfig()  # frozen


def decode_upload(data: bytes, max_px: int, max_upload_px: int) -> tuple[np.ndarray, np.ndarray | None]:
    """An uploaded photo file (JPEG bytes): ((H, W, 3) uint8 BGR, at most max_px on its longer side,
    EXIF orientation applied; K (3, 3) px of that image from the file's EXIF focal length, or None
    when it carries none). BadFrame when it is not a JPEG or larger than max_upload_px."""
    check_jpeg_start(data)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise BadFrame("JPEG does not decode")
    h, w = img.shape[:2]
    if max(h, w) > max_upload_px:
        raise BadFrame(f"photo {w}x{h} larger than {max_upload_px} px")
    with tempfile.NamedTemporaryFile(suffix=".jpg") as f:  # the EXIF reader takes a file
        f.write(data)
        f.flush()
        info = read_exif_intrinsics(f.name)
    K = None
    if info is not None and (info.width, info.height) == (w, h):
        K = np.array(info.K, float)
    s = min(1.0, max_px / max(h, w))
    if s < 1.0:
        img = cv2.resize(img, (max(1, round(w * s)), max(1, round(h * s))), interpolation=cv2.INTER_AREA)
        if K is not None:  # the project's convention: principal point at (width / 2, height / 2)
            K = np.diag([img.shape[1] / w, img.shape[0] / h, 1.0]) @ K
    return img, K


def _answer_frame(g: PhoneGuidance, data: bytes, max_px: int,
                  orientation: tuple[float, ...] | None = None) -> dict[str, Any]:
    """Frame worker: the overlay primitives of one guidance frame (JPEG bytes, decoded here, off the
    event loop: PhoneGuidance.on_jpeg), with "compute_ms": the time in the worker (decode and tracker;
    a guidance step, when one is due, runs on the StepScheduler, not here). BadFrame when the bytes
    are not a usable JPEG."""
    t0 = time.perf_counter()
    prim = g.on_jpeg(data, max_px, orientation)
    prim["compute_ms"] = round((time.perf_counter() - t0) * 1000, 2)
    return prim


@dataclass
class _Phone:
    member: PhoneMember
    ws: web.WebSocketResponse
    guidance: PhoneGuidance | None = None
    busy: bool = False  # a frame is being answered (one in flight)
    looks: dict[str, LookHandle] = field(default_factory=dict)
    transport: Any = None  # the connection's asyncio transport (aborted when the phone stops reading)
    out: asyncio.Queue | None = None  # JSON texts waiting for the sender task
    sender: asyncio.Task | None = None
    accepted: set[str] = field(default_factory=set)  # request ids this phone accepted
    stalled: bool = False


class Gateway:
    """`havealook web`: start() opens the Peer and the server; stop() closes both."""

    def __init__(
        self,
        session: str,
        secret: str,
        gateway_id: str | None = None,
        *,
        db: str | os.PathLike = ":memory:",
        zconf: Any = None,
        net: NetworkConfig = DEFAULT_NET,
        guidance: GuidanceConfig = DEFAULT_GUIDANCE,
        config: WebConfig = DEFAULT_WEB,
        cert: tuple[Path, Path] | None = None,
        source: ImageSource | None = None,
    ) -> None:
        self.config, self.net, self.guidance = config, net, guidance
        self.token = join_token(session, secret, config.token_chars)
        self.peer = Peer(session, secret, gateway_id or f"gw{secrets.token_hex(3)}", db=db, zconf=zconf, net=net,
                         guidance=guidance, name="web gateway")
        self.session = session
        self.cert = cert
        self.source = source
        self._phones: dict[str, _Phone] = {}
        self._cancelled: set[str] = set()
        # its own replay memory: the peer's responder opens the same look and cancel samples (wire.open)
        self._guard = ReplayGuard()
        self._pending_looks: dict[str, LookRequest] = {}  # looks offered to the phones (newest 256)
        self._live: dict[str, dict[str, Any]] = {}  # responder -> its latest answer (the session page)
        self._live_jpeg: dict[str, bytes] = {}  # responder -> its latest overlay JPEG
        self._live_subs: dict[str, Any] = {}  # request id -> answers subscriber (newest 32 looks)
        self._lock = threading.Lock()
        # CPU work: snaps' features and frames' overlays (decode + preview tracker) in config.cpu_workers
        # threads; guidance steps, only when a phone needs one, on one shared pool of
        # config.step_workers (peer.web.steps: fair across phones, the newest frame wins).
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=config.cpu_workers,
                                                           thread_name_prefix="web-cpu")
        self.steps = StepScheduler(config.step_workers)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.port: int | None = None
        self.refused = 0  # bad requests and bad messages (each logged once)

    @property
    def gateway_id(self) -> str:
        return self.peer.peer_id

    # --- lifecycle ---------------------------------------------------------------------------------

    def start(self) -> str:
        """Open the Peer, publish the source's photos, start the server; returns the join URL."""
        self.peer.open()
        w = self.peer.wire
        assert w is not None
        w.subscribe(keys.looks(self.session), self._on_look)
        w.subscribe(keys.cancels(self.session), self._on_cancel)
        if self.source is not None:
            for p in self.source.photos():
                self.peer.publish_photo(p.photo_id, p.image, p.K, p.meta)
        ready = threading.Event()
        errors: list[BaseException] = []
        self._thread = threading.Thread(target=self._serve, args=(ready, errors), name="web-server", daemon=True)
        self._thread.start()
        ready.wait(30)
        if errors:
            self.peer.close()
            raise errors[0]
        threading.Thread(target=self._heartbeat, name="web-heartbeat", daemon=True).start()
        return self.url()

    def url(self, host: str | None = None) -> str:
        scheme = "https" if self.config.tls else "http"
        return f"{scheme}://{host or self.config.http_host}:{self.port}/?t={self.token}"

    def _serve(self, ready: threading.Event, errors: list[BaseException]) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._start_site())
        except OSError as exc:  # port taken, address not ours
            errors.append(exc)
            ready.set()
            return
        ready.set()
        loop.run_forever()
        loop.run_until_complete(self._runner.cleanup() if self._runner else asyncio.sleep(0))
        loop.close()

    async def _start_site(self) -> None:
        app = web.Application(middlewares=[self._require_token], client_max_size=self.config.max_ws_message)
        app.router.add_get("/", self._page)
        app.router.add_get("/session", self._page)
        app.router.add_get("/api/status", self._status)
        app.router.add_get("/api/photo/{gid}", self._photo)
        app.router.add_get("/api/photos", self._photos)
        app.router.add_get("/api/live", self._live_json)
        app.router.add_get("/api/live/{responder}.jpg", self._live_image)
        app.router.add_get("/ws", self._ws)
        app.router.add_static("/static/", STATIC)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        ssl = server_context(*self.cert) if self.config.tls and self.cert else None
        if self.config.tls and ssl is None:
            raise ValueError("TLS needs a certificate and key (cert=...)")
        site = web.TCPSite(self._runner, self.config.http_host, self.config.http_port, ssl_context=ssl)
        await site.start()
        self.port = site._server.sockets[0].getsockname()[1]  # the port bound (0: any free one)

    def stop(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        loop = self._loop
        if loop is not None and loop.is_running():
            fut = asyncio.run_coroutine_threadsafe(self._close_phones(), loop)
            try:
                fut.result(10)
            except (concurrent.futures.TimeoutError, RuntimeError) as exc:
                log.warning("phones not closed cleanly: %s", exc)
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(10)
        self._pool.shutdown(wait=True, cancel_futures=True)
        self.steps.close()
        self.peer.close()

    async def _close_phones(self) -> None:
        for ph in list(self._phones.values()):
            if ph.stalled and ph.transport is not None:
                ph.transport.abort()
            else:
                await ph.ws.close()

    def __enter__(self) -> Gateway:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _heartbeat(self) -> None:
        while not self._stop.wait(self.config.status_heartbeat_s):
            for ph in list(self._phones.values()):
                ph.member.heartbeat()

    # --- HTTP ----------------------------------------------------------------------------------------

    def _refuse(self, what: str) -> None:
        self.refused += 1
        log.warning("refused: %s", what)

    @web.middleware
    async def _require_token(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if not token_ok(request.query.get("t"), self.token):
            self._refuse(f"{request.method} {request.path} from {request.remote}: no valid join token")
            return web.Response(status=403, text="403: this link has no valid join token for the session\n")
        return await handler(request)

    async def _page(self, request: web.Request) -> web.StreamResponse:
        name = "session.html" if request.path == "/session" else "index.html"
        return web.FileResponse(STATIC / name, headers={"Cache-Control": "no-store"})

    def status(self) -> dict[str, Any]:
        """{session, gateway, peers (present, phones included), photos, phones, looks}."""
        with self._lock:
            phones = sorted(self._phones)
            guiding = sum(1 for p in self._phones.values() if p.guidance is not None and p.guidance.outcome is None)
            asked = sum(1 for p in self._phones.values() for h in p.looks.values() if h.pending())
        return {
            "session": self.session,
            "gateway": self.gateway_id,
            "peers": sorted(self.peer.present() - set(phones)),
            "photos": self.peer.store_replica.count(),
            "phones": phones,
            "looks": {"asked": asked, "guiding": guiding},
            "steps": self.steps.counts(),
            "refused": self.refused,
        }

    async def _status(self, request: web.Request) -> web.StreamResponse:
        return web.json_response(self.status())

    async def _photos(self, request: web.Request) -> web.StreamResponse:
        """The global ids of the photos in the gateway's store (the session page's contact sheet)."""
        return web.json_response(self.peer.photo_ids())

    async def _photo(self, request: web.Request) -> web.StreamResponse:
        gid = request.match_info["gid"]
        try:
            keys.split_global_photo_id(gid)
        except ProtocolError:
            return web.Response(status=404, text="no such photo\n")
        jd = self.peer.jpeg_dir
        path = None if jd is None else jd / f"{gid}.jpg"
        if path is None or not path.exists():
            return web.Response(status=404, text="photo not held (yet)\n")
        return web.FileResponse(path, headers={"Content-Type": "image/jpeg"})

    async def _live_json(self, request: web.Request) -> web.StreamResponse:
        with self._lock:
            rows = [dict(v) for v in self._live.values()]
        return web.json_response(sorted(rows, key=lambda r: r["responder"]))

    async def _live_image(self, request: web.Request) -> web.StreamResponse:
        with self._lock:
            data = self._live_jpeg.get(request.match_info["responder"])
        if data is None:
            return web.Response(status=404, text="no overlay from this responder (yet)\n")
        return web.Response(body=data, content_type="image/jpeg", headers={"Cache-Control": "no-store"})

    def _watch_answers(self, req: LookRequest) -> None:
        """Zenoh thread: follow the answers of look ``req`` for the session page's live view."""
        w = self.peer.wire
        if w is None:
            return
        with self._lock:
            if req.request_id in self._live_subs:
                return
            old = list(self._live_subs)[:-31] if len(self._live_subs) >= 32 else []
            stale = [self._live_subs.pop(r) for r in old]
        for sub in stale:
            type(w).undeclare(sub)
        sub = w.subscribe(keys.answers(self.session, req.request_id), self._on_answer, keep=False)
        with self._lock:
            self._live_subs[req.request_id] = sub

    def _on_answer(self, sample: Any) -> None:
        w = self.peer.wire
        r = None if w is None else w.open_sample(sample, "answer", GuidanceUpdate | GuidanceDone, guard=self._guard)
        if r is None:
            return
        m = r[0]
        with self._lock:
            row = self._live.get(m.responder)
            if row is None or row["request_id"] != m.request_id:
                row = {"responder": m.responder, "request_id": m.request_id, "step": 0, "state": "accepted",
                       "centred": False, "rotation_deg": None, "outcome": None, "n": 0}
            row["n"] += 1
            if isinstance(m, GuidanceUpdate):
                row.update(step=m.step, state=m.state, centred=bool(m.centred), rotation_deg=m.rotation_deg)
                if m.overlay_jpeg:
                    self._live_jpeg[m.responder] = m.overlay_jpeg
            else:
                row.update(state="done", outcome=m.outcome, centred=bool(m.centred), step=m.steps)
            self._live[m.responder] = row
            while len(self._live) > 64:
                gone = next(iter(self._live))
                self._live.pop(gone)
                self._live_jpeg.pop(gone, None)

    # --- the phones' WebSocket ---------------------------------------------------------------------

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        if len(self._phones) >= self.config.max_phones:
            self._refuse(f"phone from {request.remote}: {self.config.max_phones} phones connected already")
            return web.Response(status=503, text="503: too many phones on this gateway\n")
        ws = web.WebSocketResponse(max_msg_size=self.config.max_ws_message, heartbeat=20)
        await ws.prepare(request)
        phone_id = f"{self.gateway_id}-phone-{secrets.token_hex(2)}"
        while phone_id in self._phones:
            phone_id = f"{self.gateway_id}-phone-{secrets.token_hex(2)}"
        member = PhoneMember(self.peer, phone_id, self.config)
        member.open()
        ph = _Phone(member, ws, transport=request.transport, out=asyncio.Queue(self.config.phone_queue_max))
        ph.sender = asyncio.get_running_loop().create_task(self._sender(ph))
        with self._lock:
            self._phones[phone_id] = ph
        try:
            self._enqueue(ph, {"type": "welcome", "phone_id": phone_id, "session": self.session,
                               "gateway": self.gateway_id})
            async for msg in ws:
                if msg.type == WSMsgType.BINARY:
                    await self._on_binary(ph, msg.data)
                elif msg.type == WSMsgType.TEXT:
                    await self._on_text(ph, msg.data)
                elif msg.type == WSMsgType.ERROR:
                    self._refuse(f"phone {phone_id}: {ws.exception()}")
        finally:
            with self._lock:
                self._phones.pop(phone_id, None)
            if ph.sender is not None:
                ph.sender.cancel()
            for h in list(ph.looks.values()):
                h.close()
            if ph.guidance is not None and ph.guidance.outcome is None:
                await asyncio.get_running_loop().run_in_executor(self._pool, ph.guidance._finish, "phone left")
            member.close()
        if ws.close_code not in (None, 1000, 1001):
            log.info("phone %s closed with %s", phone_id, ws.close_code)
        return ws

    async def _send(self, ph: _Phone, msg: dict[str, Any]) -> None:
        self._enqueue(ph, msg)

    def _enqueue(self, ph: _Phone, msg: dict[str, Any]) -> None:
        """Loop thread: queue ``msg`` for phone ``ph``'s sender task, never waiting. A full queue means
        the phone stopped reading: it is closed (its connection aborted) with one log line."""
        if ph.ws.closed or ph.stalled or ph.out is None:
            return
        try:
            ph.out.put_nowait(json.dumps(msg))
        except asyncio.QueueFull:
            ph.stalled = True
            self._refuse(f"phone {ph.member.phone_id} stopped reading: {ph.out.qsize()} messages queued, closed")
            if ph.transport is not None:
                ph.transport.abort()

    async def _sender(self, ph: _Phone) -> None:
        """Phone ``ph``'s sender task: its queued messages in order (waits while its link is full)."""
        assert ph.out is not None
        while True:
            text = await ph.out.get()
            if ph.ws.closed:
                return
            try:
                await ph.ws.send_str(text)
            except ConnectionError as exc:  # the phone went away meanwhile
                log.debug("phone %s: send failed: %s", ph.member.phone_id, exc)
                return

    async def _on_binary(self, ph: _Phone, data: bytes) -> None:
        tag, body = data[:1], data[1:]
        loop = asyncio.get_running_loop()
        orientation = None
        if tag == ROTATED:  # a guidance frame with the phone's rotation when it was taken
            try:
                if len(body) < ORIENTATION.size:
                    raise ValueError("no orientation before the JPEG")
                orientation = check_orientation(ORIENTATION.unpack(body[:ORIENTATION.size]))
            except ValueError as exc:
                await self._bad_frame(ph, tag, BadFrame(str(exc)))
                return
            tag, body = FRAME, body[ORIENTATION.size:]
        try:
            check_jpeg_start(body)
        except BadFrame as exc:
            await self._bad_frame(ph, tag, exc)
            return
        if tag == UPLOAD:
            try:
                img, K = await loop.run_in_executor(self._pool, decode_upload, body, self.config.max_frame_px,
                                                    self.config.max_upload_px)
            except BadFrame as exc:
                await self._bad_frame(ph, tag, exc)
                return
            gid = await loop.run_in_executor(self._pool, ph.member.snap, img, None, K)
            await self._send(ph, {"type": "snapped", "gid": gid, "exif_focal": K is not None})
        elif tag == SNAP or tag == LOOK:
            try:
                img = decode_jpeg(body, self.config.max_frame_px)
            except BadFrame as exc:
                await self._bad_frame(ph, tag, exc)
                return
            gid = await loop.run_in_executor(self._pool, ph.member.snap, img, body)
            await self._send(ph, {"type": "snapped", "gid": gid})
            if tag == LOOK:
                self._ask(ph, gid)
        elif tag == FRAME:
            if ph.guidance is None:
                await self._send(ph, {"type": "error", "message": "no look accepted"})
                return
            if ph.busy:  # the page sent a frame before the last overlay: dropped, not queued
                return
            ph.busy = True
            g = ph.guidance
            t0 = time.perf_counter()
            try:
                prim = await loop.run_in_executor(self._pool, _answer_frame, g, body, self.config.max_frame_px,
                                                  orientation)
            except BadFrame as exc:
                await self._bad_frame(ph, tag, exc)
                return
            finally:
                ph.busy = False
            # the outcome on_frame drew with (prim["outcome"]), not g.outcome now: they differ when the
            # step worker ended the guidance during this frame, and the page ends on this message
            prim.update(type="overlay", request_id=g.req.request_id, steps=g.steps,
                        gateway_ms=round((time.perf_counter() - t0) * 1000, 1))
            await self._send(ph, prim)
        else:
            self._refuse(f"phone {ph.member.phone_id}: unknown message tag {tag!r}")
            await self._send(ph, {"type": "error", "message": "unknown message"})

    async def _bad_frame(self, ph: _Phone, tag: bytes, exc: BadFrame) -> None:
        self._refuse(f"phone {ph.member.phone_id}: {exc}")
        await self._send(ph, {"type": "error", "message": str(exc), "tag": tag.decode("latin-1")})

    async def _on_text(self, ph: _Phone, text: str) -> None:
        try:
            msg = json.loads(text)
            kind = msg["type"]
        except (ValueError, KeyError, TypeError) as exc:
            self._refuse(f"phone {ph.member.phone_id}: bad JSON message: {exc}")
            await self._send(ph, {"type": "error", "message": "bad message"})
            return
        if kind == "accept":
            req = self._pending_looks.get(str(msg.get("request_id")))
            if req is None:
                await self._send(ph, {"type": "error", "message": "no such look"})
                return
            g = PhoneGuidance(ph.member, req, config=self.config, guidance=self.guidance, net=self.net,
                              cancelled=self._is_cancelled, steps=self.steps)
            if ph.guidance is not None and ph.guidance.outcome is None:
                await asyncio.get_running_loop().run_in_executor(self._pool, ph.guidance._finish, "switched look")
            ph.guidance = g
            ph.accepted.add(req.request_id)
            g.accept()
            await self._send(ph, {"type": "guiding", "request_id": req.request_id, "photo_id": req.photo_id})
        elif kind == "stop":
            if ph.guidance is not None and ph.guidance.outcome is None:
                await asyncio.get_running_loop().run_in_executor(self._pool, ph.guidance._finish, "stopped by the user")
            ph.guidance = None
            await self._send(ph, {"type": "stopped"})
        else:
            self._refuse(f"phone {ph.member.phone_id}: unknown message type {kind!r}")
            await self._send(ph, {"type": "error", "message": "unknown message"})

    # --- looks -----------------------------------------------------------------------------------

    def _is_cancelled(self, request_id: str) -> bool:
        with self._lock:
            return request_id in self._cancelled

    def _on_cancel(self, sample: Any) -> None:
        w = self.peer.wire
        r = None if w is None else w.open_sample(sample, "cancel", Cancelled, guard=self._guard)
        if r is not None:
            with self._lock:
                self._cancelled.add(r[0].request_id)

    def _on_look(self, sample: Any) -> None:
        """Zenoh thread: a look request of anyone (a phone here included) is offered to every other
        phone of this gateway."""
        w = self.peer.wire
        r = None if w is None else w.open_sample(sample, "look", LookRequest, guard=self._guard)
        if r is None:
            return
        req = r[0]
        self._pool.submit(self._watch_answers, req)  # not declared from inside Zenoh's callback
        if len(self._pending_looks) > 256:
            self._pending_looks.pop(next(iter(self._pending_looks)))
        self._pending_looks[req.request_id] = req
        msg = {"type": "look", "request_id": req.request_id, "requester": req.requester, "photo_id": req.photo_id,
               "thumb": f"/api/photo/{req.photo_id}?t={self.token}"}
        loop = self._loop
        if loop is None:
            return
        offered = [ph for ph in list(self._phones.values()) if ph.member.phone_id != req.requester]
        for ph in offered:
            loop.call_soon_threadsafe(self._enqueue, ph, msg)
        if offered:
            loop.call_soon_threadsafe(loop.call_later, self.config.accept_timeout_s, self._not_accepted, req, offered)

    def _not_accepted(self, req: LookRequest, offered: list[_Phone]) -> None:
        """Loop thread, accept_timeout_s after ``req`` was offered: each offered phone still joined
        that has not accepted it answers "not accepted" (the asker's look completes instead of
        waiting look_timeout_s for it) and its page is told the look expired."""
        for ph in offered:
            if req.request_id in ph.accepted or ph.ws.closed or self._stop.is_set():
                continue
            self._pool.submit(ph.member.decline, req, f"not accepted within {self.config.accept_timeout_s:g} s")
            self._enqueue(ph, {"type": "look-expired", "request_id": req.request_id})

    def _ask(self, ph: _Phone, gid: str) -> None:
        """Publish a look request of phone ``ph`` at its photo ``gid``; its answers go to its page."""
        h = self.peer.look(gid, requester=ph.member.phone_id)
        h.expected.discard(ph.member.phone_id)
        ph.looks[h.request_id] = h
        threading.Thread(target=self._relay, args=(ph, h), name=f"look-{h.request_id}", daemon=True).start()

    def _relay(self, ph: _Phone, h: LookHandle) -> None:
        loop = self._loop
        assert loop is not None, "the server is not running"
        end = time.monotonic() + self.net.look_timeout_s
        loop.call_soon_threadsafe(
            self._enqueue, ph, {"type": "asked", "request_id": h.request_id, "photo_id": h.request.photo_id})
        while not self._stop.is_set() and not ph.ws.closed and time.monotonic() < end:
            m = h.next(0.5)
            if m is None:
                if not h.pending() and h.done:
                    break
                continue
            out: dict[str, Any] = {"type": "progress", "request_id": h.request_id, "responder": m.responder}
            if isinstance(m, GuidanceUpdate):
                out.update(state=m.state, step=m.step, centred=m.centred, rotation_deg=m.rotation_deg)
            elif isinstance(m, GuidanceDone):
                out.update(state="done", outcome=m.outcome, steps=m.steps, centred=m.centred)
            loop.call_soon_threadsafe(self._enqueue, ph, out)
        h.close()


def watch_gateway(session: str, secret: str, connect: str, http: str, db: str | os.PathLike) -> Gateway:
    """A started gateway that joins ``session`` through Zenoh endpoint ``connect`` and serves its
    /session page (plain http on ``http`` HOST:PORT: the page needs no camera) so a user watches
    the session's guidance live (`havealook demo --web`). The caller stops it."""
    from dataclasses import replace

    from peer.net.zenoh_config import make_config

    host, _, port = http.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--web wants HOST:PORT, got {http!r}")
    cfg = replace(DEFAULT_WEB, tls=False, http_host=host, http_port=int(port))
    gw = Gateway(session, secret, "web", db=db, zconf=make_config("peer", ["tcp/127.0.0.1:0"], [connect]),
                 config=cfg)
    gw.start()
    return gw
