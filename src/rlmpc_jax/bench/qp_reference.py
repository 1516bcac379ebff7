"""The MPC QP's build and ADMM set-up as they were before issue 34's cuts, kept callable so that
the stage benchmark (`python -m rlmpc_jax.bench.qp stages=true`) times them against today's in the
same run and the tests check today's against them (tests/test_build_cuts.py).

  condensed_cost_reference  H, g through the matrix exponential (`mpc.discretize`), the stacked
                            prediction matrices (`mpc.condense`) and dense products with B_qp;
                            today's `mpc.condensed_cost` is its closed form
  equilibrate_reference     the Ruiz equilibration rescaling H at every pass (today's reads H once
                            a pass and forms H̄ at the end)

K⁻¹ and the iterations of before are today's with a dense C (`qp.ADMMSettings(blocks=None)`, the
default), not copies.
"""
from __future__ import annotations

import jax.numpy as jnp

from rlmpc_jax import mpc


def condensed_cost_reference(config: mpc.MPCConfig, A, B, x0, x_ref, weights):
    """`mpc.condensed_cost`'s H, g as `mpc.build_qp` formed them before: B_qp (13N, 12N) built,
    H = 2(B_qpᵀ L B_qp + αI), g = 2 B_qpᵀ L (A_qp x0 − X_ref)."""
    dtype = B.dtype
    Ad, Bd = mpc.discretize(A, B, config.dt)
    A_qp, B_qp = mpc.condense(Ad, Bd, config.horizon)
    L = jnp.tile(weights, config.horizon)  # diagonal (13N,)
    LB = L[:, None] * B_qp
    H = 2.0 * (B_qp.T @ LB + config.alpha * jnp.eye(config.num_variables, dtype=dtype))
    H = 0.5 * (H + H.T)
    g = 2.0 * LB.T @ (A_qp @ x0 - x_ref)
    return H, g



def equilibrate_reference(H, g, C, iters: int):
    """`qp._scaling._equilibrate` as it was: H rescaled in place at every pass. C: the solver's
    `Constraints`. Returns (D, E, c, H̄, ḡ)."""
    dtype = H.dtype
    D = jnp.ones(H.shape[0], dtype)
    E = jnp.ones(C.shape[0], dtype)
    c = jnp.ones((), dtype)

    def clip(s):
        return jnp.clip(s, 1e-4, 1e4)

    for _ in range(iters):
        col_C, row = C.scaled_abs_max(E, D)
        col = jnp.maximum(jnp.max(jnp.abs(H), axis=0), col_C)
        dD = 1.0 / jnp.sqrt(clip(col))
        dE = 1.0 / jnp.sqrt(clip(row))
        H = dD[:, None] * H * dD[None, :]
        g = dD * g
        D, E = D * dD, E * dE
        gamma = 1.0 / clip(jnp.maximum(jnp.mean(jnp.max(jnp.abs(H), axis=0)), jnp.max(jnp.abs(g))))
        H, g, c = gamma * H, gamma * g, gamma * c
    return D, E, c, H, g
