"""Render time of one 1280x720 crowd photo (median over 20) and photos per second for a whole scene.

One core (cv2.setNumThreads(1)). Target: under 0.2 s per photo. Baseline run in the same process:
a full-frame cv2.remap of a 1280x720 BGR image (one texture lookup per pixel), so the ratio says how
many "full-frame texture passes" a render costs on this (noisy, shared) machine.
"""

from __future__ import annotations

import os
import statistics
import sys
import time

import cv2
import numpy as np

from simulations.world import make_world

TARGET_S = 0.2


def _median_time(fn, n: int, cpu: bool = False) -> float:
    """Median wall time (or CPU time of this process, which a loaded machine inflates less)."""
    clock = time.process_time if cpu else time.perf_counter
    ts = []
    for _ in range(n):
        t = clock()
        fn()
        ts.append(clock() - t)
    return statistics.median(ts)


def _load() -> str:
    try:
        return " ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "n/a"


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    scene = argv[0] if argv and not argv[0].startswith("bench_") else "urban1"
    whole = argv[1] if len(argv) > 1 else "park1"
    cv2.setNumThreads(1)
    rng = np.random.default_rng(0)
    src = rng.integers(0, 255, (720, 1280, 3), dtype=np.uint8)
    mx, my = np.meshgrid(np.arange(1280, dtype=np.float32) * 0.93 + 20, np.arange(720, dtype=np.float32) * 0.93 + 10)
    base = _median_time(lambda: cv2.remap(src, mx, my, cv2.INTER_LINEAR), 20)

    t = time.perf_counter()
    w = make_world(scene, 0)
    build = time.perf_counter() - t
    cams = w.crowd_cameras()
    w.render(cams[0], index=0)  # warm-up
    k = iter(range(10**6))
    one = _median_time(lambda: w.render(cams[next(k) % 20], index=0), 20)
    one_cpu = _median_time(lambda: w.render(cams[next(k) % 20], index=0), 20, cpu=True)
    base_cpu = _median_time(lambda: cv2.remap(src, mx, my, cv2.INTER_LINEAR), 20, cpu=True)
    clean = _median_time(lambda: w.render(cams[3], index=0, people=False, photometric=False), 10)
    print(
        f"render 1280x720 ({scene}, one core): median over 20 photos {one * 1000:.0f} ms "
        f"(target {TARGET_S * 1000:.0f} ms: {'met' if one < TARGET_S else 'NOT met'}); "
        f"without people/photometric {clean * 1000:.0f} ms; world build {build:.1f} s"
    )
    print(
        f"  CPU time of this process: median {one_cpu * 1000:.0f} ms per photo "
        f"({'met' if one_cpu < TARGET_S else 'NOT met'}); load average now {_load()}"
    )
    print(
        f"  baseline full-frame cv2.remap {base * 1000:.1f} ms wall, {base_cpu * 1000:.1f} ms CPU; "
        f"render/baseline ratio {one / base:.1f} (wall), {one_cpu / max(base_cpu, 1e-9):.1f} (CPU)"
    )

    t = time.perf_counter()
    w2 = make_world(whole, 0)
    build2 = time.perf_counter() - t
    t = time.perf_counter()
    c = time.process_time()
    n = w2.n_photos
    for i in range(n):
        w2.photo(i)
    dt = time.perf_counter() - t
    dc = time.process_time() - c
    print(
        f"whole scene {whole}: {n} photos (render + JPEG) in {dt:.1f} s = {n / dt:.1f} photos/s "
        f"({dt / n * 1000:.0f} ms each) after a {build2:.1f} s world build; "
        f"ratio per photo / baseline {dt / n / base:.1f}; CPU time {dc:.1f} s = {n / dc:.1f} photos per CPU-second"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
