"""One lock for parsing .npy / .npz headers in this process.

numpy parses an .npy header with ``ast.literal_eval``. On CPython 3.11.7 (the Python these
machines and CI run) the AST constructor keeps one recursion-depth counter per interpreter, and
it can be left inconsistent (CPython gh-106905, an error path that skips the decrement; reported
mostly from threaded programs): a later parse then raises "SystemError: AST constructor recursion
depth mismatch". A store is read from several threads (ingest, guidance, serving copies), and that
error killed a replica's ingest thread once in CI. So every header this package parses is parsed
under NPY_LOCK, one parse at a time: np.load of bytes, lazy npz member reads, np.lib.format
header reads.
The work under it is microseconds (a header); array bytes are copied or viewed outside it where
the call allows.
"""

from __future__ import annotations

import threading

NPY_LOCK = threading.RLock()  # re-entrant: a locked decoder may call another one
