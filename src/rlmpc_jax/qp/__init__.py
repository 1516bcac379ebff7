"""Dense convex QPs and their solvers.

    min_x ½ xᵀ H x + gᵀ x   s.t.   l ≤ C x ≤ u      (±inf allowed in l, u; l = u: equality)

`DenseQP` is a pytree (a NamedTuple of arrays), so a batch of QPs is a `DenseQP` whose arrays
carry a leading batch axis. Solvers:
  solve_admm  fixed-iteration OSQP-style ADMM in JAX (jit/vmap, float32 friendly, warm start)
  solve_piqp  PIQP's dense interior-point solver on the CPU (numpy in, numpy out): the reference
and, as objects the controller is given (`QPSolver`: init + solve, the solver's own state),
`admm_solver()` and `piqp_solver()`.
"""
from rlmpc_jax.qp.admm import ADMMInfo, ADMMSettings, ADMMWarmStart, shift_warm_start, solve_admm
from rlmpc_jax.qp.dense import DenseQP, constraint_violation, objective
from rlmpc_jax.qp.piqp_backend import PIQPError, solve_piqp, solve_piqp_batch
from rlmpc_jax.qp.solvers import PIQPState, QPSolver, admm_solver, piqp_solver

__all__ = [
    "DenseQP", "objective", "constraint_violation",
    "ADMMSettings", "ADMMWarmStart", "ADMMInfo", "solve_admm", "shift_warm_start",
    "PIQPError", "solve_piqp", "solve_piqp_batch",
    "QPSolver", "PIQPState", "admm_solver", "piqp_solver",
]
