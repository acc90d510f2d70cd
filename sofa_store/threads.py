"""An ordered parallel map for the rebuild's independent per-item work (pair fits, bridges)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

_T = TypeVar("_T")
_R = TypeVar("_R")


def ordered_map(fn: Callable[[_T], _R], items: Sequence[_T], threads: int) -> list[_R]:
    """[fn(x) for x in items], computed on up to ``threads`` threads (1: in this thread). The
    results come in the items' order, so a caller that folds them in order gets the same result
    whatever the thread count; ``fn`` must not share mutable state between items."""
    if threads <= 1 or len(items) <= 1:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=min(threads, len(items)), thread_name_prefix="rebuild-work") as ex:
        return list(ex.map(fn, items))
