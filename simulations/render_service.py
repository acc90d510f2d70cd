"""The simulated cameras of world seats, rendered in one process shared by the seats.

A world seat (simulations.sources.WorldSource) is a phone whose camera is simulated: its photos
and live frames are renders of a synthetic World. The World (textures, mip pyramids, quads: ~180
MB for urban3) and a render's buffers (~100 MB at 1280 x 720) are the simulator's, not the
phone's, so a crowd of seats need not hold one World per peer. ``RenderServer`` holds the Worlds
and renders for every seat on a Unix socket (local only: never a network port); a seat whose
environment names the socket ($HAVEALOOK_RENDER_SOCKET) uses a ``RemoteWorld`` instead of
building its own. Renders are deterministic functions of (scene, seed, camera, moment), so a seat
gets the same images from the service as from an in-process World (tests/simulations/
test_render_service.py checks bit equality).

Requests are pickled tuples over multiprocessing.connection (authenticated with a key from
$HAVEALOOK_RENDER_KEY): ("info", scene, seed) -> n_photos; ("bob", scene, seed, n, bob_seed) ->
[Camera]; ("photo", scene, seed, i, people) -> (image (H, W, 3) uint8, Camera); ("render", scene,
seed, Camera, index, people) -> image (H, W, 3) uint8. Each reply is ("ok", value) or ("error", text).
Each connection is served by its own thread (numpy and OpenCV release the GIL while rendering).

Run one: ``python -m simulations.render_service SOCKET`` (the key from $HAVEALOOK_RENDER_KEY);
simulations.crowd starts one for a crowd of world seats and reports its peak memory apart.
"""

from __future__ import annotations

import os
import secrets
import subprocess
import sys
import tempfile
import threading
import time
from multiprocessing.connection import Client, Connection, Listener
from pathlib import Path
from typing import Any

import numpy as np

from peer.geometry.camera import Camera

SOCKET_ENV = "HAVEALOOK_RENDER_SOCKET"  # the service's Unix socket, for the seats (unset: render in-process)
KEY_ENV = "HAVEALOOK_RENDER_KEY"  # hex authkey of the service's connections


def _key() -> bytes:
    k = os.environ.get(KEY_ENV, "")
    return bytes.fromhex(k) if k else b"havealook-render"


class RenderServer:
    """Serves renders of Worlds (simulations.world.make_world, its cache) on a Unix socket."""

    def __init__(self, address: str, authkey: bytes | None = None) -> None:
        self.address = address
        self.listener = Listener(address, family="AF_UNIX", authkey=authkey if authkey is not None else _key())
        self._lock = threading.Lock()  # make_world's cache is not thread-safe while it builds

    def _world(self, scene: str, seed: int) -> Any:
        from simulations.world import make_world

        with self._lock:
            return make_world(scene, seed=int(seed))

    def handle(self, req: tuple) -> Any:
        """One request (see the module docstring) -> its reply."""
        op, scene, seed, *rest = req
        w = self._world(scene, seed)
        if op == "info":
            return w.n_photos
        if op == "bob":
            n, bob_seed = rest
            return w.bob_cameras(int(n), seed=int(bob_seed))
        if op == "photo":
            i, people = rest
            return w.photo(int(i), people=bool(people))
        if op == "render":
            cam, index, people = rest
            return w.render(cam, index=int(index), people=bool(people)).image
        raise ValueError(f"unknown request {op!r}")

    def _serve(self, conn: Connection) -> None:
        with conn:
            while True:
                try:
                    req = conn.recv()
                except (EOFError, OSError):
                    return
                try:
                    out: tuple = ("ok", self.handle(req))
                except Exception as exc:  # the seat sees the reason; the service keeps serving
                    out = ("error", f"{type(exc).__name__}: {exc}")
                try:
                    conn.send(out)
                except OSError:
                    return

    def serve_forever(self) -> None:
        while True:
            try:
                conn = self.listener.accept()
            except OSError:  # closed
                return
            except Exception:  # a client that failed authentication: keep serving the others
                continue
            threading.Thread(target=self._serve, args=(conn,), daemon=True).start()

    def close(self) -> None:
        self.listener.close()


class _Render:
    """What RotatingCamera reads of a World.render() result: ``.image``."""

    def __init__(self, image: np.ndarray) -> None:
        self.image = image


class RemoteWorld:
    """The part of a World a seat uses (n_photos, bob_cameras, photo, render), asked of a RenderServer.

    One connection, used by one thread at a time (a lock: the seat's publisher and its guidance
    may both render)."""

    def __init__(self, address: str, scene: str, seed: int = 0, authkey: bytes | None = None) -> None:
        self.name, self.seed = scene, int(seed)
        self._conn = Client(address, family="AF_UNIX", authkey=authkey if authkey is not None else _key())
        self._lock = threading.Lock()
        self.n_photos = int(self._ask("info"))

    def _ask(self, op: str, *args: Any) -> Any:
        with self._lock:
            self._conn.send((op, self.name, self.seed, *args))
            status, out = self._conn.recv()
        if status != "ok":
            raise RuntimeError(f"render service: {out}")
        return out

    def bob_cameras(self, n: int, seed: int = 0) -> list[Camera]:
        return list(self._ask("bob", int(n), int(seed)))

    def photo(self, i: int, people: bool = True) -> tuple[np.ndarray, Camera]:
        img, cam = self._ask("photo", int(i), bool(people))
        return img, cam

    def render(self, camera: Camera, index: int = 0, people: bool = True) -> _Render:
        return _Render(self._ask("render", camera, int(index), bool(people)))

    def close(self) -> None:
        with self._lock:
            self._conn.close()


def world_for_seat(scene: str, seed: int) -> Any:
    """The World a seat renders with: a RemoteWorld when $HAVEALOOK_RENDER_SOCKET names a service,
    else the in-process World (simulations.world.make_world)."""
    address = os.environ.get(SOCKET_ENV)
    if address:
        return RemoteWorld(address, scene, seed)
    from simulations.world import make_world

    return make_world(scene, seed=seed)


class RenderService:
    """A RenderServer in its own process (``python -m simulations.render_service``), for a crowd:
    ``env()`` is what its seats need in their environment; ``peak_rss_mb()`` its VmHWM."""

    def __init__(self, folder: str | os.PathLike, warm: tuple[str, int] | None = None) -> None:
        Path(folder).mkdir(parents=True, exist_ok=True)  # a crowd's --out folder may not exist yet
        self.address = str(Path(folder) / "render.sock")
        if len(self.address.encode()) > 100:  # a Unix socket path holds at most 107 bytes
            self._tmp = tempfile.mkdtemp(prefix="havealook_render_")
            self.address = str(Path(self._tmp) / "render.sock")
        self.key = secrets.token_hex(16)
        env = dict(os.environ, **{KEY_ENV: self.key})
        self.proc = subprocess.Popen([sys.executable, "-m", "simulations.render_service", self.address], env=env)
        end = time.monotonic() + 60.0
        while not Path(self.address).exists():
            if self.proc.poll() is not None or time.monotonic() > end:
                self.close()
                raise RuntimeError("the render service did not start")
            time.sleep(0.05)
        if warm is not None:  # build (or load) the world once, before the seats ask at the same time
            RemoteWorld(self.address, warm[0], warm[1], bytes.fromhex(self.key)).close()

    def env(self) -> dict[str, str]:
        return {SOCKET_ENV: self.address, KEY_ENV: self.key}

    def memory_mb(self) -> dict[str, float | None]:
        """{"peak_rss_mb": VmHWM, "rss_mb": VmRSS} of the service process, MiB (None: gone)."""
        out: dict[str, float | None] = {"peak_rss_mb": None, "rss_mb": None}
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    out["peak_rss_mb"] = int(line.split()[1]) / 1024.0
                elif line.startswith("VmRSS:"):
                    out["rss_mb"] = int(line.split()[1]) / 1024.0
        except OSError:
            pass
        return out

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        Path(self.address).unlink(missing_ok=True)


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    from peer.config import NetworkConfig
    from peer.net import memory

    net = NetworkConfig()
    memory.configure(net.malloc_mmap_threshold, net.malloc_arena_max)  # the peers' settings: a fair figure
    server = RenderServer(args[0])
    try:
        server.serve_forever()
    finally:
        server.close()


if __name__ == "__main__":
    main()
