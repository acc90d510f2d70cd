"""Start `havealook peer` processes on this machine (loopback), watch them, stop them.

For scripted multi-peer runs (integration tests, demos, crowd runs): each peer is a separate
process (subprocess of ``python -m peer.cli peer``), its store a SQLite file, its status a JSON
file it rewrites as photos arrive, its log a file. The first peer is the seed (listens on a free
port chosen now); the others listen on any free loopback port and connect to the seed; gossip
makes them a mesh. Every process is bounded: ``stop()`` sends SIGTERM, then SIGKILL after a grace.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import RENDEZVOUS_ENV, free_port


@dataclass
class PeerProcess:
    peer_id: str  # peer id on the session
    db: Path  # its store's SQLite file
    status_path: Path  # JSON status it rewrites
    log_path: Path  # stdout + stderr
    endpoint: str | None  # where it listens when it is a seed, else None
    proc: subprocess.Popen = field(repr=False)
    _terminated: bool = field(default=False, repr=False)

    def status(self) -> dict[str, Any] | None:
        """Its last status (None before the first write)."""
        try:
            return json.loads(self.status_path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            return None

    def photos(self) -> set[str]:
        st = self.status()
        return set(st["photos"]) if st else set()

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL: the process gets no chance to clean up."""
        if self.alive():
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait(timeout=10)

    def terminate(self) -> None:
        """Send SIGTERM once (a second one could hit the interpreter while it exits)."""
        if self.alive() and not self._terminated:
            self._terminated = True
            self.proc.send_signal(signal.SIGTERM)

    def stop(self, grace_s: float = 60.0) -> int | None:
        """SIGTERM, wait up to grace_s, then SIGKILL; returns the exit code."""
        if self.alive():
            self.terminate()
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        return self.proc.returncode


def start_peer(
    session: str,
    secret: str,
    peer_id: str,
    workdir: str | os.PathLike,
    source_args: Sequence[str],
    *,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] = (),
    mode: str = "peer",
    extra_args: Sequence[str] = (),
    verbose: int = 1,
    env: dict[str, str] | None = None,
) -> PeerProcess:
    """Start one `havealook peer` process; source_args e.g. ["--photos", DIR] or ["--world", "urban1"].

    The secret goes through the environment (not the command line, which other users can read).
    """
    wd = Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    db, status, logp = wd / f"{peer_id}.sqlite", wd / f"{peer_id}.status.json", wd / f"{peer_id}.log"
    cmd = (
        [sys.executable, "-m", "peer.cli"]
        + ["-v"] * verbose
        + [
            "peer",
            "--session",
            session,
            "--id",
            peer_id,
            "--db",
            str(db),
            "--status",
            str(status),
            "--mode",
            mode,
            "--exit-with-parent",
        ]
    )
    for e in listen or ():
        cmd += ["--listen", e]
    for e in connect:
        cmd += ["--connect", e]
    cmd += list(source_args) + list(extra_args)
    full_env = dict(os.environ)
    full_env.update(env or {})
    full_env[SECRET_ENV] = secret
    full_env.setdefault(RENDEZVOUS_ENV, "off")  # scripted peers never take the machine's local rendezvous
    full_env.setdefault("PYTHONUNBUFFERED", "1")
    with open(logp, "ab") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=full_env, start_new_session=True)
    endpoint = listen[0] if listen else None
    return PeerProcess(peer_id, db, status, logp, endpoint, proc)


def start_mesh(
    session: str,
    secret: str,
    workdir: str | os.PathLike,
    sources: Sequence[Sequence[str]],
    *,
    ids: Sequence[str] | None = None,
    extra_args: Sequence[str] = (),
    seed_endpoint: str | None = None,
) -> list[PeerProcess]:
    """Start len(sources) peers: the first is the seed on a free loopback port, the rest connect to it."""
    ids = list(ids) if ids is not None else [f"peer{i:02d}" for i in range(len(sources))]
    seed = seed_endpoint or f"tcp/127.0.0.1:{free_port()}"
    procs: list[PeerProcess] = []
    try:
        for i, (pid, src) in enumerate(zip(ids, sources, strict=True)):
            if i == 0:
                procs.append(start_peer(session, secret, pid, workdir, src, listen=[seed], extra_args=extra_args))
            else:
                procs.append(
                    start_peer(
                        session,
                        secret,
                        pid,
                        workdir,
                        src,
                        listen=["tcp/127.0.0.1:0"],
                        connect=[seed],
                        extra_args=extra_args,
                    )
                )
    except BaseException:
        stop_all(procs)
        raise
    return procs


def stop_all(procs: Sequence[PeerProcess], grace_s: float = 60.0) -> None:
    """SIGTERM every process at once, then wait for each (SIGKILL after the grace)."""
    for p in procs:
        p.terminate()
    for p in procs:
        p.stop(grace_s)


def wait_until(pred: Callable[[], bool], timeout: float, interval: float = 0.1) -> bool:
    """Poll pred until it is true (True) or timeout seconds pass (False)."""
    end = time.monotonic() + timeout
    while True:
        if pred():
            return True
        if time.monotonic() > end:
            return False
        time.sleep(interval)
