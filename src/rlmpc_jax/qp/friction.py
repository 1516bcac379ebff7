"""The friction-pyramid structure of the MPC's constraint rows, kept with the QP code: the MPC
builds its rows from it (`mpc.friction_constraints`) and the fused ADMM kernel uses it as
arithmetic (`qp.admm_pallas`), so `qp/` needs nothing from `mpc`."""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

ROWS_PER_FOOT = 5  # f_x ∓ μf_z, f_y ∓ μf_z, f_z
# (rows, variables) of one foot's block of `friction_matrix`: the ADMMSettings.blocks of its QPs.
FOOT_BLOCK = (ROWS_PER_FOOT, 3)


def friction_block(mu: float) -> np.ndarray:
    """(5, 3) pyramid rows of one foot on its (f_x, f_y, f_z): f_x ∓ μf_z, f_y ∓ μf_z, f_z."""
    return np.array([[1.0, 0.0, -mu], [1.0, 0.0, mu], [0.0, 1.0, -mu], [0.0, 1.0, mu],
                     [0.0, 0.0, 1.0]])


def friction_matrix(feet: int, mu: float, dtype=jnp.float32):
    """(5·feet, 3·feet) pyramid rows of `feet` feet: kron(I_feet, friction_block(mu))."""
    return jnp.asarray(np.kron(np.eye(feet), friction_block(mu)), dtype)
