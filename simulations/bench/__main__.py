"""Run every benchmark module in simulations/bench (each has main())."""

from __future__ import annotations

import importlib
import pkgutil
import sys

import simulations.bench as pkg


def main() -> int:
    only = sys.argv[1:]
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if not info.name.startswith("bench_") or (only and info.name not in only):
            continue
        print(f"== {info.name}", flush=True)
        importlib.import_module(f"simulations.bench.{info.name}").main()
    return 0


if __name__ == "__main__":
    sys.exit(main())
