"""One lock for parsing .npy / .npz headers in this process.

numpy parses an .npy header with ``ast.literal_eval``. On CPython 3.11.7 (the Python these
machines and CI run) the AST validation behind it is not thread-safe: two threads parsing at
once can raise "SystemError: AST constructor recursion depth mismatch" (CPython gh-106905, fixed
in later releases). A store is read from several threads (ingest, guidance, serving copies), and
that error killed a replica's ingest thread once in CI. So every header this package parses is
parsed under NPY_LOCK: np.load of bytes, lazy npz member reads, np.lib.format header reads.
The work under it is microseconds (a header); array bytes are copied or viewed outside it where
the call allows.
"""

from __future__ import annotations

import threading

NPY_LOCK = threading.RLock()  # re-entrant: a locked decoder may call another one
