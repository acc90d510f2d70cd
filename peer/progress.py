"""Progress of long commands on stderr: a tqdm bar on a terminal, status lines otherwise.

    for f in progress.bar(files, desc="features", enabled=not args.no_progress):
        ...

On a terminal: a tqdm bar; peer.logs' handler clears the open bars before it writes a record and
redraws them after (``clear_bars``), so a warning prints on its own line, never glued to the end
of the bar. Not a terminal (a log file, a pipe, a test): no carriage-return bar, but a status log
line (``features 4/12``) at most every ``LOG_EVERY_S`` seconds and at the end. tqdm is imported
only when a bar is made (it keeps `havealook --help` fast).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

T = TypeVar("T")
_open: list[Any] = []  # tqdm bars being drawn now (innermost last)
LOG_EVERY_S = 5.0  # not a terminal: one progress line per this many seconds at most (and the last)


def _is_terminal() -> bool:
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stderr
        return False


def _size() -> tuple[int, int]:
    """The terminal's (columns, lines); a pty that reports 0 x 0, as a fresh one does: 80 x 24
    (tqdm would draw nothing)."""
    import os

    try:
        size = os.get_terminal_size(sys.stderr.fileno())
        return size.columns or 80, size.lines or 24
    except (OSError, ValueError, AttributeError):
        return 80, 24


def _lines(items: Iterable[T], desc: str, total: int | None, unit: str) -> Iterator[T]:
    import logging
    import time

    log = logging.getLogger("havealook.cli.progress")
    total = total if total is not None else (len(items) if hasattr(items, "__len__") else None)  # type: ignore[arg-type]
    of = f"/{total}" if total is not None else ""
    t0 = last = time.monotonic()
    n = 0
    for n, item in enumerate(items, 1):
        yield item
        now = time.monotonic()
        if now - last >= LOG_EVERY_S and n != total:
            last = now
            log.info("%s %d%s %ss (%.1f s)", desc, n, of, unit, now - t0)
    log.info("%s %d%s %ss done (%.1f s)", desc, n, of, unit, time.monotonic() - t0)


def bar(items: Iterable[T], *, desc: str, total: int | None = None, unit: str = "photo",
        enabled: bool = True) -> Iterator[T]:
    """Iterate ``items`` with a tqdm bar on stderr (``desc: 40%|####  | 4/10 [00:05<00:07]``) when
    it is a terminal, else with status lines; ``enabled=False``: no output at all."""
    if not enabled:
        yield from items
        return
    if not _is_terminal():
        yield from _lines(items, desc, total, unit)
        return
    from tqdm import tqdm  # imported here: keeps `havealook --help` fast

    cols, rows = _size()

    b = tqdm(items, desc=desc, total=total, unit=unit, file=sys.stderr, ncols=cols, nrows=rows, leave=True)
    _open.append(b)
    try:
        yield from b
    finally:
        _open.remove(b)
        b.close()


@contextlib.contextmanager
def clear_bars() -> Iterator[None]:
    """Hide the open bars while the body writes a line to the terminal, then draw them again."""
    bars = list(_open)
    for b in bars:
        b.clear()
    try:
        yield
    finally:
        for b in bars:
            b.refresh()
