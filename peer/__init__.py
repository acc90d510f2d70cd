"""The phone side of Have a Look: features, two-view geometry, guidance, live overlay, Zenoh node, CLI."""

import os as _os

# Our sparse solves and small matrix products lose ~100x when OpenBLAS threads fight each other on
# a 2-core phone/laptop running several peers; one BLAS thread per process is the right default.
# Set before numpy is first imported (every entry point imports this package first).
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
