"""The equilibrated problem the ADMM iterates on, shared by its back ends (`admm.py`, the
Pallas kernel `admm_pallas.py`, which `admm_pallas_multi.py` runs too); internal to the qp package.
"""
from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.linalg import cho_solve

from rlmpc_jax.qp.dense import DenseQP

if TYPE_CHECKING:
    from rlmpc_jax.qp.admm import ADMMSettings, ADMMWarmStart


class Constraints:
    """C as the solver multiplies it: the dense (m, n) matrix, or, when ADMMSettings.blocks says
    that C is block diagonal, its k diagonal blocks (k, r, c) (entries outside them are never
    read; a concrete C, outside jit, is checked to have none). Products with the blocks drop the
    zeros of the dense ones; their nonzero terms are the same, so the results agree to rounding.
    They are written as sums (and maxima) of r or c elementwise terms, unrolled, which XLA fuses
    into one loop over the batch: on the CPU that is ~5x faster than the dense product at batch
    256 and 10x at 16, where an einsum over the blocks (k tiny matrix products) or a reduction
    over the block's minor axis is slower than unrolled.
    """

    def __init__(self, C, blocks: tuple[int, int] | None):
        m, n = C.shape
        self.shape = (m, n)
        self.blocks = blocks
        if blocks is None:
            self.matrix = C
            return
        r, c = blocks
        k = m // r
        if r < 1 or c < 1 or m != k * r or n != k * c:
            raise ValueError(f"ADMMSettings.blocks={blocks} does not tile C of shape {(m, n)} "
                             f"into diagonal blocks (need m = k·{r} and n = k·{c})")
        if not isinstance(C, jax.core.Tracer):  # concrete: check the promise
            off = np.abs(np.asarray(C)).reshape(k, r, k, c) * (1.0 - np.eye(k))[:, None, :, None]
            if off.max(initial=0.0) > 0.0:
                raise ValueError(f"ADMMSettings.blocks={blocks}: C has nonzero entries outside "
                                 f"its diagonal {r} × {c} blocks")
        four = C.reshape(k, r, k, c)
        self.matrix = jnp.moveaxis(jnp.diagonal(four, axis1=0, axis2=2), -1, 0)  # (k, r, c)

    def dot(self, v):
        """C v: (n,) -> (m,)."""
        if self.blocks is None:
            return self.matrix @ v
        k, r, c = self.matrix.shape
        v = v.reshape(k, 1, c)
        return _sum(self.matrix[:, :, j] * v[:, :, j] for j in range(c)).reshape(-1)

    def dot_t(self, w):
        """Cᵀ w: (m,) -> (n,)."""
        if self.blocks is None:
            return self.matrix.T @ w
        k, r, c = self.matrix.shape
        w = w.reshape(k, r, 1)
        return _sum(self.matrix[:, i, :] * w[:, i, :] for i in range(r)).reshape(-1)

    def scaled_abs_max(self, E, D):
        """Column (n,) and row (m,) maxima of |E C D| (E (m,), D (n,) positive)."""
        if self.blocks is None:
            scaled = E[:, None] * jnp.abs(self.matrix) * D[None, :]
            return jnp.max(scaled, axis=0), jnp.max(scaled, axis=1)
        k, r, c = self.matrix.shape
        scaled = E.reshape(k, r, 1) * jnp.abs(self.matrix) * D.reshape(k, 1, c)
        col = functools.reduce(jnp.maximum, (scaled[:, i, :] for i in range(r)))
        row = functools.reduce(jnp.maximum, (scaled[:, :, j] for j in range(c)))
        return col.reshape(-1), row.reshape(-1)

    def gram(self, w):
        """Cᵀ diag(w) C (n, n) for w (m,)."""
        if self.blocks is None:
            return self.matrix.T @ (w[:, None] * self.matrix)
        k, r, c = self.matrix.shape
        weighted = w.reshape(k, r, 1) * self.matrix
        blocks = _sum(self.matrix[:, i, :, None] * weighted[:, i, None, :]
                      for i in range(r))  # (k, c, c)
        eye = jnp.eye(k, dtype=blocks.dtype)
        return (blocks[:, :, None, :] * eye[:, None, :, None]).reshape(k * c, k * c)


def _sum(terms):
    return functools.reduce(lambda a, b: a + b, terms)


def equilibrate(H, g, C: Constraints, iters: int):
    """Modified Ruiz equilibration of the KKT matrix [[H, Cᵀ], [C, 0]] plus cost scaling.

    The scaled problem is H̄ = c D H D, ḡ = c D g, C̄ = E C D. C̄ is never formed: C is usually the
    same constant for every robot of a batch, and keeping it unscaled lets XLA multiply a whole
    batch of vectors by it as one matrix product. Nor is H̄ but at the end: the column norms of
    the scaled H are c D_j max_i |H_ij| D_i (D, c > 0), one read of H a pass where rescaling H
    each pass wrote it twice and read it three times.
    Returns (D (n,), E (m,), c (), H̄, ḡ).
    """
    dtype = H.dtype
    n, m = H.shape[0], C.shape[0]
    D = jnp.ones(n, dtype)
    E = jnp.ones(m, dtype)
    c = jnp.ones((), dtype)
    abs_H = jnp.abs(H)
    col_H = jnp.max(abs_H, axis=0)  # column norms of the scaled H, c D H D

    def clip(s):
        return jnp.clip(s, 1e-4, 1e4)

    for _ in range(iters):  # static, small: unrolled
        col_C, row = C.scaled_abs_max(E, D)
        dD = 1.0 / jnp.sqrt(clip(jnp.maximum(col_H, col_C)))
        dE = 1.0 / jnp.sqrt(clip(row))
        g = dD * g
        D, E = D * dD, E * dE
        col_H = c * D * jnp.max(abs_H * D[:, None], axis=0)
        # Cost scaling: keep the objective's curvature and gradient of order one.
        gamma = 1.0 / clip(jnp.maximum(jnp.mean(col_H), jnp.max(jnp.abs(g))))
        col_H, g, c = gamma * col_H, gamma * g, gamma * c
    return D, E, c, c * (D[:, None] * H * D[None, :]), g


def scaled_problem(qp: DenseQP, s: ADMMSettings, equilibrate=equilibrate):
    """The equilibrated problem ADMM iterates on, shared by every ADMM back end. (equilibrate: the
    benchmark passes the formula of before, `bench.qp_reference.equilibrate_reference`.)

    Returns C (`Constraints` of qp.C), D (n,), E (m,), c (): variable, row and cost scaling;
    H̄ (n, n), ḡ (n,); l̄, ū (m,); ρ (m,) per row (stiff for equalities, soft for free rows).
    """
    H, g, C, l, u = qp
    dtype = H.dtype
    n, m = g.shape[0], l.shape[0]
    if H.shape != (n, n) or C.shape != (m, n) or u.shape != (m,) or g.shape != (n,):
        raise ValueError(f"inconsistent QP shapes: H {H.shape}, g {g.shape}, C {C.shape}, "
                         f"l {l.shape}, u {u.shape} (expected H (n, n), g (n,), C (m, n), "
                         f"l, u (m,))")
    C = Constraints(C, s.blocks)
    if s.scaling_iters > 0:
        D, E, c, Hs, gs = equilibrate(H, g, C, s.scaling_iters)
    else:
        D, E, c = jnp.ones(n, dtype), jnp.ones(m, dtype), jnp.ones((), dtype)
        Hs, gs = H, g
    ls, us = E * l, E * u  # ±inf stays ±inf (E > 0)
    is_eq = jnp.isfinite(l) & jnp.isfinite(u) & (l == u)
    is_free = ~jnp.isfinite(l) & ~jnp.isfinite(u)
    rho = jnp.where(is_eq, s.rho * s.rho_eq_scale,
                    jnp.where(is_free, s.rho_min, s.rho)).astype(dtype)
    return C, D, E, c, Hs, gs, ls, us, rho


def kkt_matrix(C: Constraints, D, E, Hs, rho, s: ADMMSettings):
    """K = H̄ + σI + C̄ᵀ diag(ρ) C̄ (n, n), formed and factorised once per solve."""
    n = Hs.shape[0]
    return (Hs + s.sigma * jnp.eye(n, dtype=Hs.dtype)
            + D[:, None] * C.gram(rho * E * E) * D[None, :])


def inverse(chol):
    """K⁻¹ from K's Cholesky factor L (lower): L's solve against the identity. (K⁻¹ = L⁻ᵀL⁻¹ from
    one triangular solve and a matrix product is no faster on the CPU, ~10 % slower at batch 1
    and 256 with OpenBLAS on one thread, and its rounding error is about twice as large.)"""
    return cho_solve((chol, True), jnp.eye(chol.shape[0], dtype=chol.dtype))


def scaled_start(warm_start: ADMMWarmStart | None, D, E, c, ls, us):
    """The scaled (x, z, y) to start the iterations from: zeros, or a warm start's, z clipped."""
    n, m = D.shape[0], E.shape[0]
    dtype = D.dtype
    if warm_start is None:
        return jnp.zeros(n, dtype), jnp.zeros(m, dtype), jnp.zeros(m, dtype)
    x0 = warm_start.x.astype(dtype) / D
    z0 = E * warm_start.z.astype(dtype)
    y0 = c * warm_start.y.astype(dtype) / E
    # The bounds may have moved since the warm start: start from a feasible z.
    return x0, jnp.clip(z0, ls, us), y0
