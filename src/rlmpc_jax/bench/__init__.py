"""Benchmarks: `python -m rlmpc_jax.bench.qp` (MPC QP build + solve, ADMM against PIQP)."""
from __future__ import annotations

import os


def one_blas_thread() -> str | None:
    """OPENBLAS_NUM_THREADS=1 unless given; call before the first computation that loads LAPACK
    (scipy's OpenBLAS, read once when it loads). Returns the value in force.

    With OpenBLAS's own threads on top of XLA's, a small Cholesky runs 5-20x slower on a loaded
    2-core machine (0.7 against 3-17 ms per ADMM solve of a batch of 8 QPs), and the triangular
    solves of K⁻¹ (120 × 120 against the identity) ~100x (16 against 0.15 ms CPU time).
    """
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    return os.environ.get("OPENBLAS_NUM_THREADS")
