"""The peer's status file (what launchers and benches watch) and the process figures in it."""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

PSS_EVERY_S = 5.0  # the proportional set size is re-read at most this often (walking the mappings costs ms)


class StatusFile:
    """Writes ``status()`` as JSON to ``path`` (atomically: tmp + rename), at most once per
    ``interval_s`` unless forced. Called from the ingest thread, and once from close()."""

    def __init__(self, path: str | os.PathLike | None, interval_s: float, status: Callable[[], dict]) -> None:
        self.path = Path(path) if path else None
        self.interval_s = interval_s
        self.status = status
        self._last = 0.0  # monotonic time of the last write

    def write(self, force: bool = False) -> None:
        if self.path is None:
            return
        now = time.monotonic()
        if not force and now - self._last < self.interval_s:
            return
        self._last = now
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(to_json(self.status()))
        os.replace(tmp, self.path)


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (NaN, +-inf: not JSON) as None, tuples and sets as
    lists, numpy scalars as Python numbers, anything else unknown as its str."""
    if isinstance(value, bool) or value is None or isinstance(value, int | str):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, set | frozenset):
        return [json_safe(v) for v in sorted(value, key=str)]
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    item = getattr(value, "item", None)  # numpy scalar
    if callable(item):
        try:
            return json_safe(item())
        except (TypeError, ValueError):
            pass
    return str(value)


def to_json(status: dict[str, Any]) -> str:
    """One line of strict JSON (no NaN) for a status dict."""
    return json.dumps(json_safe(status), allow_nan=False)


def peak_rss_mb() -> float | None:
    """Peak resident memory of this process (VmHWM), MiB; None where /proc is absent."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return None


_PSS_CACHE: list[float | None] = [None, -1e9]  # (value, monotonic time read)


def pss_mb() -> float | None:
    """Proportional set size now (shared pages split among the processes mapping them), MiB; read
    at most every PSS_EVERY_S. RSS counts a page shared by 20 peers 20 times; PSS adds up to the
    machine's real use."""
    now = time.monotonic()
    if now - float(_PSS_CACHE[1] or 0.0) < PSS_EVERY_S:
        return _PSS_CACHE[0]
    val = None
    try:
        for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                val = int(line.split()[1]) / 1024.0
                break
    except OSError:
        pass
    _PSS_CACHE[0], _PSS_CACHE[1] = val, now
    return val


def process_figures() -> dict[str, Any]:
    """Memory and pid of this process for the status file."""
    return {"peak_rss_mb": peak_rss_mb(), "pss_mb": pss_mb(), "pid": os.getpid()}
