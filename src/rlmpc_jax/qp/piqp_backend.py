"""The exact reference solver: PIQP's dense interior-point method, on the CPU."""
from __future__ import annotations

import numpy as np

from rlmpc_jax.qp.dense import DenseQP


class PIQPError(RuntimeError):
    """PIQP did not report the problem solved."""


def _settings(solver, eps: float, max_iter: int):
    solver.settings.eps_abs = eps
    solver.settings.eps_rel = eps
    solver.settings.max_iter = max_iter
    solver.settings.verbose = False


def solve_piqp(qp: DenseQP, eps: float = 1e-9, max_iter: int = 250) -> np.ndarray:
    """Solve one QP with PIQP's dense solver.

    Rows with l == u become equality constraints; the others are double-sided inequalities with
    open sides passed as ±np.inf (a large finite bound makes PIQP run to max_iter).

    Args:
      qp: one (unbatched) DenseQP; any array type convertible to float64 numpy.
    Returns:
      x: (n,) float64.
    Raises:
      PIQPError: when PIQP's status is not solved (names the status).
    """
    import piqp

    H, g, C, l, u = (np.asarray(a, dtype=np.float64) for a in qp)
    if H.ndim != 2:
        raise ValueError(f"solve_piqp takes one QP, got H of shape {H.shape}; use solve_piqp_batch")
    n = g.shape[0]
    eq = np.isfinite(l) & np.isfinite(u) & (l == u)
    ineq = ~eq & (np.isfinite(l) | np.isfinite(u))
    A, b = C[eq], l[eq]
    G, h_l, h_u = C[ineq], l[ineq], u[ineq]
    solver = piqp.DenseSolver()
    _settings(solver, eps, max_iter)
    solver.setup(0.5 * (H + H.T), g, A if A.size else np.zeros((0, n)), b,
                 G if G.size else np.zeros((0, n)), h_l, h_u,
                 np.full(n, -np.inf), np.full(n, np.inf))
    status = solver.solve()
    if status != piqp.PIQP_SOLVED:
        raise PIQPError(f"PIQP did not solve the QP: status {status} after "
                        f"{solver.result.info.iter} iterations (n={n}, m={l.shape[0]})")
    return np.array(solver.result.x)


def solve_piqp_batch(qp: DenseQP, **kwargs) -> np.ndarray:
    """Solve a batch of QPs (leading axis) one by one. Returns (batch, n) float64."""
    batch = np.asarray(qp.g).shape[0]
    return np.stack([solve_piqp(DenseQP(*(np.asarray(a)[i] for a in qp)), **kwargs)
                     for i in range(batch)])
