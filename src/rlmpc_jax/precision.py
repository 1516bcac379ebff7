"""Full float32 matrix products for the controller, on every device.

JAX's default precision for float32 matrix products is the device's fastest: on NVIDIA GPUs from
Ampere on (A100, H100, H200) that is TensorFloat32, which rounds the operands to 10 mantissa bits
(relative error ~1e-3 a product). The CPU computes in full float32. For the MPC this is not a
detail: on an H200 the cold-started ADMM, 60 iterations, was 1.3e-2 off PIQP in median against
8e-5 on the CPU (`python -m rlmpc_jax.bench.qp`, results/bench), and the condensed QP and the leg
control would differ from the CPU loop's alike. Every controller entry point therefore traces its
matrix products at "highest" (true float32), without touching the process-wide default (the
policy network keeps the device's choice).
"""
from __future__ import annotations

import functools

import jax

# Names `jax.default_matmul_precision` accepts that this package uses.
MATMUL_PRECISIONS = ("highest", "default")
CONTROLLER_PRECISION = "highest"


def check_precision(precision: str) -> str:
    if precision not in MATMUL_PRECISIONS:
        raise ValueError(f"matmul_precision={precision!r}; allowed: {', '.join(MATMUL_PRECISIONS)}")
    return precision


def full_float32(fn):
    """Decorator: trace `fn`'s matrix products at full float32 precision ("highest")."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision(CONTROLLER_PRECISION):
            return fn(*args, **kwargs)

    return wrapped
