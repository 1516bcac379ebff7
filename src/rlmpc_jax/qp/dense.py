"""The dense QP container."""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class DenseQP(NamedTuple):
    """min ½ xᵀHx + gᵀx  s.t.  l ≤ Cx ≤ u.

    H: (n, n) symmetric positive semidefinite; g: (n,); C: (m, n); l, u: (m,), ±inf allowed.
    Any leading batch axes are shared by all fields.
    """

    H: jnp.ndarray
    g: jnp.ndarray
    C: jnp.ndarray
    l: jnp.ndarray
    u: jnp.ndarray

    @property
    def num_variables(self) -> int:
        return self.g.shape[-1]

    @property
    def num_constraints(self) -> int:
        return self.l.shape[-1]


def objective(qp: DenseQP, x):
    """½ xᵀHx + gᵀx. x: (..., n) -> (...)."""
    return (0.5 * jnp.einsum("...i,...ij,...j->...", x, qp.H, x)
            + jnp.einsum("...i,...i->...", qp.g, x))


def constraint_violation(qp: DenseQP, x):
    """max over rows of the distance of Cx from [l, u]. x: (..., n) -> (...)."""
    cx = jnp.einsum("...ij,...j->...i", qp.C, x)
    return jnp.max(jnp.maximum(qp.l - cx, 0.0) + jnp.maximum(cx - qp.u, 0.0), axis=-1)
