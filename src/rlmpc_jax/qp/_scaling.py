"""The equilibrated problem the ADMM iterates on, shared by its back ends (`admm.py`, the
Pallas kernel `admm_pallas.py`, which `admm_pallas_multi.py` runs too); internal to the qp package.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax.numpy as jnp

from rlmpc_jax.qp.dense import DenseQP

if TYPE_CHECKING:
    from rlmpc_jax.qp.admm import ADMMSettings, ADMMWarmStart


def _inf_norm_cols(a):
    return jnp.max(jnp.abs(a), axis=0)


def _equilibrate(H, g, C, iters: int):
    """Modified Ruiz equilibration of the KKT matrix [[H, Cᵀ], [C, 0]] plus cost scaling.

    The scaled problem is H̄ = c D H D, ḡ = c D g, C̄ = E C D. C̄ is never formed: C is usually the
    same constant for every robot of a batch, and keeping it unscaled lets XLA multiply a whole
    batch of vectors by it as one matrix product.
    Returns (D (n,), E (m,), c (), H̄, ḡ).
    """
    dtype = H.dtype
    n, m = H.shape[0], C.shape[0]
    D = jnp.ones(n, dtype)
    E = jnp.ones(m, dtype)
    c = jnp.ones((), dtype)
    abs_C = jnp.abs(C)

    def clip(s):
        return jnp.clip(s, 1e-4, 1e4)

    for _ in range(iters):  # static, small: unrolled
        scaled_abs_C = E[:, None] * abs_C * D[None, :]
        col = jnp.maximum(_inf_norm_cols(H), jnp.max(scaled_abs_C, axis=0))
        row = jnp.max(scaled_abs_C, axis=1)
        dD = 1.0 / jnp.sqrt(clip(col))
        dE = 1.0 / jnp.sqrt(clip(row))
        H = dD[:, None] * H * dD[None, :]
        g = dD * g
        D, E = D * dD, E * dE
        # Cost scaling: keep the objective's curvature and gradient of order one.
        gamma = 1.0 / clip(jnp.maximum(jnp.mean(_inf_norm_cols(H)), jnp.max(jnp.abs(g))))
        H, g, c = gamma * H, gamma * g, gamma * c
    return D, E, c, H, g


def scaled_problem(qp: DenseQP, s: ADMMSettings):
    """The equilibrated problem ADMM iterates on, shared by every ADMM back end.

    Returns D (n,), E (m,), c (): variable, row and cost scaling; H̄ (n, n), ḡ (n,); l̄, ū (m,);
    ρ (m,) per row (stiff for equalities, soft for free rows); K = H̄ + σI + C̄ᵀdiag(ρ)C̄ (n, n).
    """
    H, g, C, l, u = qp
    dtype = H.dtype
    n, m = g.shape[0], l.shape[0]
    if H.shape != (n, n) or C.shape != (m, n) or u.shape != (m,) or g.shape != (n,):
        raise ValueError(f"inconsistent QP shapes: H {H.shape}, g {g.shape}, C {C.shape}, "
                         f"l {l.shape}, u {u.shape} (expected H (n, n), g (n,), C (m, n), "
                         f"l, u (m,))")
    if s.scaling_iters > 0:
        D, E, c, Hs, gs = _equilibrate(H, g, C, s.scaling_iters)
    else:
        D, E, c = jnp.ones(n, dtype), jnp.ones(m, dtype), jnp.ones((), dtype)
        Hs, gs = H, g
    ls, us = E * l, E * u  # ±inf stays ±inf (E > 0)
    is_eq = jnp.isfinite(l) & jnp.isfinite(u) & (l == u)
    is_free = ~jnp.isfinite(l) & ~jnp.isfinite(u)
    rho = jnp.where(is_eq, s.rho * s.rho_eq_scale,
                    jnp.where(is_free, s.rho_min, s.rho)).astype(dtype)
    # K = H̄ + σI + C̄ᵀ diag(ρ) C̄, formed and factorised once per solve.
    weighted = (rho * E * E)[:, None] * C
    K = Hs + s.sigma * jnp.eye(n, dtype=dtype) + D[:, None] * (C.T @ weighted) * D[None, :]
    return D, E, c, Hs, gs, ls, us, rho, K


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
