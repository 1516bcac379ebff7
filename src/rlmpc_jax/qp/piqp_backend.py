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


def _presolve(H, g, C, l, u, passes: int = 3):
    """Move single-variable rows into variable bounds and eliminate variables fixed by them.

    The MPC's swing feet are forced to zero by l = u = 0 rows: after the f_z row becomes the bound
    f_z = 0, the friction rows of that foot reduce to single-variable rows too, and the whole foot
    leaves the problem. Returns (free index (k,), x_fixed (n,), H, g, C, l, u, x_l, x_u) of the
    reduced problem; raises PIQPError when a row is infeasible on its own.
    """
    n = g.shape[0]
    free = np.ones(n, dtype=bool)
    x_fixed = np.zeros(n)
    x_l, x_u = np.full(n, -np.inf), np.full(n, np.inf)
    rows = np.ones(l.shape[0], dtype=bool)
    for _ in range(passes):
        # Constraint rows restricted to the free variables, bounds shifted by the fixed ones.
        Cf = C[:, free]
        shift = C[:, ~free] @ x_fixed[~free]
        nnz = (Cf != 0).sum(1)
        single = rows & (nnz == 1)
        empty = rows & (nnz == 0)
        if np.any((l[empty] - shift[empty] > 1e-9) | (u[empty] - shift[empty] < -1e-9)):
            raise PIQPError("PIQP presolve: a constraint row with no free variable is infeasible")
        rows &= ~(single | empty)
        free_idx = np.flatnonzero(free)
        for r in np.flatnonzero(single):
            j = np.flatnonzero(Cf[r])[0]
            coef = Cf[r, j]
            lo, hi = (l[r] - shift[r]) / coef, (u[r] - shift[r]) / coef
            if coef < 0:
                lo, hi = hi, lo
            var = free_idx[j]
            x_l[var], x_u[var] = max(x_l[var], lo), min(x_u[var], hi)
        if np.any(x_l > x_u + 1e-9):
            raise PIQPError("PIQP presolve: contradictory variable bounds (infeasible QP)")
        newly_fixed = free & np.isfinite(x_l) & (np.abs(x_u - x_l) <= 1e-12)
        if not np.any(newly_fixed) and not np.any(single):
            break
        x_fixed[newly_fixed] = x_l[newly_fixed]
        free &= ~newly_fixed
    shift = C[:, ~free] @ x_fixed[~free]
    g_red = g[free] + H[np.ix_(free, ~free)] @ x_fixed[~free]
    return (np.flatnonzero(free), x_fixed, H[np.ix_(free, free)], g_red, C[np.ix_(rows, free)],
            l[rows] - shift[rows], u[rows] - shift[rows], x_l[free], x_u[free])


def solve_piqp(qp: DenseQP, eps: float = 1e-9, max_iter: int = 250) -> np.ndarray:
    """Solve one QP with PIQP's dense solver.

    A small presolve (`_presolve`) turns single-variable rows into variable bounds and removes the
    variables they fix (the MPC's swing feet); of the remaining rows, those with l == u become
    equality constraints and the others double-sided inequalities, open sides passed as ±np.inf
    (a large finite bound makes PIQP run to max_iter).

    Args:
      qp: one (unbatched) DenseQP; any array type convertible to float64 numpy.
    Returns:
      x: (n,) float64.
    Raises:
      PIQPError: when PIQP's status is not solved (names the status), or presolve finds the
        problem infeasible.
    """
    import piqp

    H, g, C, l, u = (np.asarray(a, dtype=np.float64) for a in qp)
    if H.ndim != 2:
        raise ValueError(f"solve_piqp takes one QP, got H of shape {H.shape}; use solve_piqp_batch")
    n = g.shape[0]
    free, x, H_r, g_r, C_r, l_r, u_r, x_l, x_u = _presolve(0.5 * (H + H.T), g, C, l, u)
    k = free.shape[0]
    if k == 0:
        return x
    eq = np.isfinite(l_r) & np.isfinite(u_r) & (l_r == u_r)
    ineq = ~eq & (np.isfinite(l_r) | np.isfinite(u_r))
    solver = piqp.DenseSolver()
    _settings(solver, eps, max_iter)
    solver.setup(H_r, g_r, C_r[eq].reshape(-1, k), l_r[eq], C_r[ineq].reshape(-1, k),
                 l_r[ineq], u_r[ineq], x_l, x_u)
    status = solver.solve()
    if status != piqp.PIQP_SOLVED:
        raise PIQPError(f"PIQP did not solve the QP: status {status} after "
                        f"{solver.result.info.iter} iterations (n={n}, m={l.shape[0]})")
    x[free] = np.array(solver.result.x)
    return x


def solve_piqp_batch(qp: DenseQP, **kwargs) -> np.ndarray:
    """Solve a batch of QPs (leading axis) one by one. Returns (batch, n) float64."""
    batch = np.asarray(qp.g).shape[0]
    return np.stack([solve_piqp(DenseQP(*(np.asarray(a)[i] for a in qp)), **kwargs)
                     for i in range(batch)])
