"""Every process a scenario starts, stopped on any exit: the block's end, an exception (a failing
assertion), atexit, SIGINT / SIGTERM of the harness.

Peer processes run in their own process group (start_new_session), so stopping one stops whatever
it started too. A paused process (SIGSTOP) is continued before it is asked to leave. Peers also
run with --exit-with-parent: a harness killed with SIGKILL (no cleanup possible) leaves no peer
running, except one it had paused, which stays stopped until killed.
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import subprocess
import threading
import time
from typing import Any

log = logging.getLogger("havealook.scenario")

_LOCK = threading.Lock()
_LIVE: dict[int, subprocess.Popen] = {}  # pid -> process, every harness process not yet reaped
_INSTALLED = [False]
_PREVIOUS: dict[int, Any] = {}


def register(proc: subprocess.Popen) -> None:
    """Track a started process (its pid is its process group: start_new_session=True)."""
    _install()
    with _LOCK:
        _LIVE[proc.pid] = proc


def forget(proc: subprocess.Popen) -> None:
    with _LOCK:
        _LIVE.pop(proc.pid, None)


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError) as exc:  # already gone (or reaped and reused: not ours)
        log.debug("killpg %d %s: %s", pid, sig, exc)


def stop_processes(procs: list[subprocess.Popen], grace_s: float) -> None:
    """SIGCONT + SIGTERM to every group at once, wait up to grace_s in all, SIGKILL what is left."""
    for p in procs:
        if p.poll() is None:
            _signal_group(p.pid, signal.SIGCONT)
            _signal_group(p.pid, signal.SIGTERM)
    end = time.monotonic() + grace_s
    for p in procs:
        try:
            p.wait(timeout=max(0.0, end - time.monotonic()))
        except subprocess.TimeoutExpired:
            _signal_group(p.pid, signal.SIGKILL)
            p.wait(timeout=10)
        # anything left in its group (children of the peer) goes too
        _signal_group(p.pid, signal.SIGKILL)
        forget(p)


def stop_everything(grace_s: float = 10.0) -> None:
    with _LOCK:
        procs = list(_LIVE.values())
    if procs:
        stop_processes(procs, grace_s)


def _on_signal(signum: int, frame: Any) -> None:
    stop_everything(5.0)
    prev = _PREVIOUS.get(signum)
    if callable(prev):
        prev(signum, frame)  # e.g. Python's default SIGINT handler: KeyboardInterrupt
    elif prev == signal.SIG_DFL:
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)


def _install() -> None:
    if _INSTALLED[0]:
        return
    _INSTALLED[0] = True
    atexit.register(stop_everything)
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            _PREVIOUS[sig] = signal.getsignal(sig)
            signal.signal(sig, _on_signal)


def alive_pids() -> list[int]:
    """Pids of harness processes not yet stopped (for checks that nothing is left behind)."""
    with _LOCK:
        return [pid for pid, p in _LIVE.items() if p.poll() is None]
