"""Where a peer's memory goes: an opt-in tracemalloc sampler (diagnostics, off by default).

With $HAVEALOOK_MEMPROFILE=FILE a peer traces Python allocations (numpy arrays included: numpy
reports them to tracemalloc) and every ``interval_s`` takes a snapshot when the traced total is
the highest seen so far; at close it writes FILE: the peak traced MiB, the process's VmHWM, and
the 25 biggest allocation sites (file:line, MiB, count) of the highest snapshot and of what is
still allocated at close, as JSON. Tracing
slows the peer and adds its own memory: figures from a traced run are for finding sites, never
for quoting peak memory.
"""

from __future__ import annotations

import json
import os
import threading
import tracemalloc
from pathlib import Path

ENV = "HAVEALOOK_MEMPROFILE"


class MemProfile:
    def __init__(self, path: str, interval_s: float = 0.2, frames: int = 6) -> None:
        self.path = Path(path)
        self.interval_s = interval_s
        self._stop = threading.Event()
        self._best: tuple[int, tracemalloc.Snapshot | None] = (0, None)
        tracemalloc.start(frames)
        self._thread = threading.Thread(target=self._loop, name="memprofile", daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            cur, _ = tracemalloc.get_traced_memory()
            if cur > self._best[0]:
                self._best = (cur, tracemalloc.take_snapshot())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        cur, peak = tracemalloc.get_traced_memory()
        best, snap = self._best

        def top_of(sn: tracemalloc.Snapshot | None) -> list[dict]:
            if sn is None:
                return []
            return [{"mb": round(st.size / 2**20, 2), "count": st.count,
                     "where": [f"{f.filename.split('/work/')[-1]}:{f.lineno}" for f in st.traceback][-6:]}
                    for st in sn.statistics("traceback")[:25]]

        top, end = top_of(snap), top_of(tracemalloc.take_snapshot())
        hwm = None
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                hwm = int(line.split()[1]) / 1024.0
        self.path.write_text(json.dumps({"traced_peak_mb": peak / 2**20, "snapshot_total_mb": best / 2**20,
                                         "vmhwm_mb": hwm, "end_mb": cur / 2**20, "top": top, "end": end},
                                        indent=1))
        tracemalloc.stop()


def start_from_environment() -> MemProfile | None:
    path = os.environ.get(ENV)
    return MemProfile(path.replace("{pid}", str(os.getpid()))) if path else None
