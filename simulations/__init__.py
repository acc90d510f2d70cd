"""Synthetic worlds with ground truth, simulated users, crowd scenarios, evaluation and benchmarks."""

# peer/__init__ sets one BLAS thread per process, which must happen before numpy is first imported:
# a script that imports simulations first would otherwise run with OpenBLAS threads fighting each
# other (a guidance session's setup took 22 s instead of 9 s beside another run on 2 cores).
import peer  # noqa: E402, F401
