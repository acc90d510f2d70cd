"""Zenoh routers for an event on one machine: N router processes on 127.0.0.1, connected to each other.

    routers = start_routers(2, workdir)        # router 0 listens on a free port, router k also connects to 0..k-1
    routers[i % len(routers)].endpoint          # where the i-th phone (a Zenoh client) connects
    stop_routers(routers)

Each router is ``python -m simulations.routers --listen E [--connect E ...]``: a zenoh-python session
in mode "router" (eclipse-zenoh 1.10 from PyPI ships no ``zenohd`` binary: its wheel holds only the
Python module) that holds no replica and routes for its clients and for the other routers
(link-state routing among routers, Zenoh's default). Its configuration comes from
peer.net.zenoh_config.make_config: loopback endpoints, multicast scouting off, gossip on, shared
memory off. It exits when its parent does (polled once a second) or on SIGTERM / SIGINT.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger("havealook.routers")


@dataclass
class RouterProcess:
    """One router process: its index, the loopback endpoint it listens on, its log file."""

    index: int
    endpoint: str  # tcp/127.0.0.1:PORT
    log_path: Path
    proc: subprocess.Popen = field(repr=False)

    def alive(self) -> bool:
        return self.proc.poll() is None


def _port(endpoint: str) -> int:
    return int(endpoint.rsplit(":", 1)[1])


def listening(endpoint: str) -> bool:
    """Whether a socket listens on the port of a tcp/127.0.0.1:PORT endpoint now (read from
    /proc/net/tcp, so the check opens no connection: a relay would forward one to its router)."""
    port = f":{_port(endpoint):04X}"
    try:
        lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    except OSError:  # no /proc: connect instead
        try:
            with socket.create_connection(("127.0.0.1", _port(endpoint)), timeout=0.5):
                return True
        except OSError:
            return False
    # fields: sl local_address rem_address st ...; st 0A = LISTEN
    return any(f[1].endswith(port) and f[1].startswith("0100007F") and f[3] == "0A"
               for f in (ln.split() for ln in lines) if len(f) > 3)


def start_routers(n: int, workdir: str | os.PathLike, ready_timeout_s: float = 30.0) -> list[RouterProcess]:
    """Start n router processes on free loopback ports (router k connects to routers 0..k-1) and
    wait until each listens; RuntimeError (naming its log) when one does not within the timeout."""
    from peer.net.zenoh_config import free_port

    if n < 1:
        raise ValueError(f"need at least one router, got {n}")
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    routers: list[RouterProcess] = []
    try:
        for k in range(n):
            ep = f"tcp/127.0.0.1:{free_port()}"
            cmd = [sys.executable, "-m", "simulations.routers", "--listen", ep]
            for r in routers:
                cmd += ["--connect", r.endpoint]
            logp = wd / f"router{k}.log"
            with open(logp, "ab") as logf:
                proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, start_new_session=True,
                                        env=dict(os.environ, PYTHONUNBUFFERED="1"))
            routers.append(RouterProcess(k, ep, logp, proc))
            end = time.monotonic() + ready_timeout_s
            while not listening(ep):
                if proc.poll() is not None or time.monotonic() > end:
                    raise RuntimeError(f"router {k} did not listen on {ep} (see {logp})")
                time.sleep(0.05)
    except BaseException:
        stop_routers(routers)
        raise
    return routers


def stop_routers(routers: Sequence[RouterProcess], grace_s: float = 10.0) -> None:
    """SIGTERM every router, SIGKILL what is left after the grace."""
    for r in routers:
        if r.alive():
            r.proc.send_signal(signal.SIGTERM)
    end = time.monotonic() + grace_s
    for r in routers:
        try:
            r.proc.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            r.proc.kill()
            r.proc.wait(timeout=10)


def serve(listen: Sequence[str], connect: Sequence[str], stop: threading.Event) -> None:
    """Run one router session until ``stop`` is set or the parent process goes."""
    import zenoh

    from peer.net.zenoh_config import make_config

    for e in (*listen, *connect):
        if not e.startswith("tcp/127.0.0.1:"):
            raise ValueError(f"a simulated router uses loopback endpoints only (tcp/127.0.0.1:PORT), not {e}")
    conf = make_config("router", list(listen), list(connect))
    parent = os.getppid()
    with zenoh.open(conf) as z:
        log.info("router %s listens on %s, connects to %s", z.zid(), ", ".join(listen), ", ".join(connect) or "-")
        while not stop.wait(1.0):
            if os.getppid() != parent:
                log.info("parent gone: router exits")
                break


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m simulations.routers", description="one loopback Zenoh router")
    p.add_argument("--listen", action="append", required=True, help="tcp/127.0.0.1:PORT (repeatable)")
    p.add_argument("--connect", action="append", default=[], help="other routers' endpoints (repeatable)")
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        serve(a.listen, a.connect, stop)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
