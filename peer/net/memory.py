"""glibc malloc settings of a peer process (see NetworkConfig.malloc_*): set once, before the
threads start; no-ops where the C library is not glibc."""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD, M_ARENA_MAX = -1, -3, -8  # glibc's mallopt parameters (malloc.h)

_libc: ctypes.CDLL | None = None


def _glibc() -> ctypes.CDLL | None:
    global _libc
    if _libc is None:
        try:
            lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
            lib.mallopt  # noqa: B018 - absent outside glibc (musl, macOS)
            lib.malloc_trim  # noqa: B018
            _libc = lib
        except (OSError, AttributeError):
            return None
    return _libc


def configure(mmap_threshold: int, arena_max: int) -> bool:
    """mallopt: blocks of at least ``mmap_threshold`` bytes mapped apart (0: leave glibc's dynamic
    threshold), at most ``arena_max`` arenas (0: leave the default). True when applied."""
    lib = _glibc()
    if lib is None:
        return False
    ok = True
    if mmap_threshold > 0:
        ok &= bool(lib.mallopt(M_MMAP_THRESHOLD, int(mmap_threshold)))
        ok &= bool(lib.mallopt(M_TRIM_THRESHOLD, int(2 * mmap_threshold)))
    if arena_max > 0:
        ok &= bool(lib.mallopt(M_ARENA_MAX, int(arena_max)))
    if not ok:
        log.debug("mallopt refused a setting")
    return ok


def trim() -> None:
    """Give the heap's free pages back to the system (malloc_trim(0))."""
    lib = _glibc()
    if lib is not None:
        lib.malloc_trim(0)
