"""Fixed-iteration OSQP-style ADMM for dense QPs, in JAX.

The solver follows OSQP (Stellato et al. 2020) with the choices that make it a pure function of
fixed cost, usable inside `jax.jit`, `jax.vmap` and `lax.scan` on thousands of robots at once:

  * modified Ruiz equilibration of the KKT matrix plus cost scaling, a fixed number of passes;
  * per-row penalty ρ: stiff (ρ·rho_eq_scale) on equality rows (l = u), ρ_min on free rows;
  * the linear system's matrix K = H + σI + Cᵀ diag(ρ) C is constant over the iterations, so it is
    inverted once (Cholesky) and each iteration is mat-vecs only;
  * a block-diagonal C (the MPC's friction pyramid, one 5 × 3 block a foot) can be declared
    (ADMMSettings.blocks): its products then use the blocks alone;
  * over-relaxation α; no ρ adaptation, no early exit (fixed cost on every robot);
  * warm start from the unscaled (x, z, y) of a previous solve.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.scipy.linalg import cho_solve

from rlmpc_jax.precision import check_precision
from rlmpc_jax.qp._scaling import Constraints, inverse, kkt_matrix, scaled_problem, scaled_start
from rlmpc_jax.qp.dense import DenseQP, objective


@dataclasses.dataclass(frozen=True)
class ADMMSettings:
    """ADMM parameters (defaults tuned on the locomotion MPC's QPs, see tests/test_qp.py).

    iters: fixed number of ADMM iterations.
    rho: penalty of inequality rows (after scaling).
    rho_eq_scale: equality rows get rho * rho_eq_scale.
    rho_min: penalty of rows with both bounds infinite.
    sigma: proximal regularisation of x.
    alpha: over-relaxation in (0, 2).
    scaling_iters: Ruiz equilibration passes (0 disables scaling).
    linear_solver: "inverse" (K⁻¹ formed once, mat-vecs per iteration) or "cholesky" (two
      triangular solves per iteration); same iterates, different speed.
    matmul_precision: precision of the matrix products, "highest" (true float32, the default) or
      "default" (JAX's: TensorFloat32 on recent NVIDIA GPUs, no effect on the CPU), for the
      benchmark's side-by-side (rlmpc_jax.precision says why the default is "highest").
    blocks: None (C dense), or (r, c) when C is block diagonal with k blocks of r rows and c columns
      (m = k·r, n = k·c): the MPC's friction pyramid, (5, 3) a foot (`qp.friction.FOOT_BLOCK`,
      `controller.MPC_ADMM`). The products with C (scaling, K, iterations, residuals) then use the
      blocks alone and never read C's other entries, which must be zero (checked where C is
      concrete, outside jit; under a trace the caller guarantees it); the same iterates up to
      float rounding, at ~1/k of the work.
    """

    iters: int = 60
    rho: float = 0.004
    rho_eq_scale: float = 1e3
    rho_min: float = 1e-6
    sigma: float = 1e-6
    alpha: float = 1.6
    scaling_iters: int = 10
    linear_solver: str = "inverse"
    matmul_precision: str = "highest"
    blocks: tuple[int, int] | None = None

    def __post_init__(self):
        check_precision(self.matmul_precision)
        if self.blocks is not None:
            if len(self.blocks) != 2 or min(self.blocks) < 1:
                raise ValueError(f"blocks={self.blocks!r}; expected None or (rows, columns) >= 1")
            object.__setattr__(self, "blocks", tuple(int(b) for b in self.blocks))  # hashable
        if self.linear_solver not in ("inverse", "cholesky"):
            raise ValueError(f"linear_solver={self.linear_solver!r}; allowed: inverse, cholesky")
        if self.iters < 1:
            raise ValueError(f"iters={self.iters} must be >= 1")
        if not 0.0 < self.alpha < 2.0:
            raise ValueError(f"alpha={self.alpha} outside (0, 2)")
        if self.rho <= 0.0 or self.sigma <= 0.0:
            raise ValueError(f"rho={self.rho} and sigma={self.sigma} must be > 0")


class ADMMWarmStart(NamedTuple):
    """Unscaled iterates: x (n,), z (m,) = C x at the solution, y (m,) constraint multipliers."""

    x: jnp.ndarray
    z: jnp.ndarray
    y: jnp.ndarray


class ADMMInfo(NamedTuple):
    """What a solve reports (OSQP's OSQPInfo, without a status: the iteration count is fixed).

    Fields:
      primal_residual: () ‖Cx − z‖∞ (unscaled).
      dual_residual: () ‖Hx + g + Cᵀy‖∞ (unscaled).
      warm_start: ADMMWarmStart for the next solve.
      iters: () int32 iterations run.
      objective: () ½ xᵀHx + gᵀx at the returned x.
    """

    primal_residual: jnp.ndarray
    dual_residual: jnp.ndarray
    warm_start: ADMMWarmStart
    iters: jnp.ndarray
    objective: jnp.ndarray


def _solve_one(qp: DenseQP, warm_start: ADMMWarmStart | None, s: ADMMSettings):
    with jax.default_matmul_precision(s.matmul_precision):
        return _solve_one_traced(qp, warm_start, s)


def _solve_one_traced(qp: DenseQP, warm_start: ADMMWarmStart | None, s: ADMMSettings):
    C, D, E, c, Hs, gs, ls, us, rho = scaled_problem(qp, s)
    system = linear_system(C, D, E, Hs, gs, rho, s)
    start = scaled_start(warm_start, D, E, c, ls, us)
    xs, zs, ys = iterate(C, D, E, ls, us, rho, system, start, s)
    return unscaled_result(qp, C, D, E, c, xs, zs, ys, s)


def linear_system(C: Constraints, D, E, Hs, gs, rho, s: ADMMSettings):
    """What the iterations solve K x = b with, K = H̄ + σI + C̄ᵀdiag(ρ)C̄: (K⁻¹, K⁻¹ḡ) for
    linear_solver "inverse", (L, ḡ) with L K's Cholesky factor for "cholesky"."""
    chol = jnp.linalg.cholesky(kkt_matrix(C, D, E, Hs, rho, s))
    if s.linear_solver == "inverse":
        K_inv = inverse(chol)
        return K_inv, K_inv @ gs
    return chol, gs


def iterate(C: Constraints, D, E, ls, us, rho, system, start, s: ADMMSettings):
    """s.iters ADMM iterations on the scaled problem from start = (x, z, y); returns the scaled
    (x, z, y). system: `linear_system`'s."""
    matrix, rhs = system

    def scaled_C(v):  # C̄ v = E ⊙ C (D ⊙ v)
        return E * C.dot(D * v)

    def scaled_C_T(w):  # C̄ᵀ w = D ⊙ Cᵀ (E ⊙ w)
        return D * C.dot_t(E * w)

    if s.linear_solver == "inverse":
        def solve_linear(x, z, y):  # K⁻¹(σx − ḡ + C̄ᵀ(ρz − y)): one mat-vec a robot
            return matrix @ (s.sigma * x + scaled_C_T(rho * z - y)) - rhs
    else:
        def solve_linear(x, z, y):  # two triangular solves a robot
            return cho_solve((matrix, True), s.sigma * x - rhs + scaled_C_T(rho * z - y))

    alpha = s.alpha

    def body(_, carry):
        x, z, y = carry
        x_tilde = solve_linear(x, z, y)
        z_tilde = scaled_C(x_tilde)
        x_new = alpha * x_tilde + (1.0 - alpha) * x
        z_relax = alpha * z_tilde + (1.0 - alpha) * z
        z_new = jnp.clip(z_relax + y / rho, ls, us)
        y_new = y + rho * (z_relax - z_new)
        return x_new, z_new, y_new

    return jax.lax.fori_loop(0, s.iters, body, start)


def unscaled_result(qp: DenseQP, C: Constraints, D, E, c, xs, zs, ys, s: ADMMSettings):
    """The solution x of the scaled iterates and its ADMMInfo (residuals of the unscaled QP)."""
    H, g = qp.H, qp.g
    x = D * xs
    z = zs / E
    y = E * ys / c
    primal = jnp.max(jnp.abs(C.dot(x) - z))
    dual = jnp.max(jnp.abs(H @ x + g + C.dot_t(y)))
    return x, ADMMInfo(primal, dual, ADMMWarmStart(x, z, y), jnp.asarray(s.iters, jnp.int32),
                       objective(qp, x))


def solve_admm(qp: DenseQP, iters: int | None = None, warm_start: ADMMWarmStart | None = None,
               settings: ADMMSettings | None = None):
    """Solve a QP (or a batch of QPs with a leading axis) with a fixed number of ADMM iterations.

    Args:
      qp: DenseQP with H (n, n), g (n,), C (m, n), l, u (m,), or (B, ...) batched.
      iters: iteration count; overrides settings.iters.
      warm_start: ADMMWarmStart of a previous solve (same batch shape) or None (cold: zeros).
      settings: ADMMSettings; defaults when None.
    Returns:
      x: (n,) or (B, n) solution in qp's dtype.
      info: ADMMInfo (residuals () or (B,), warm_start for the next solve).
    """
    s = settings or ADMMSettings()
    if iters is not None:
        s = dataclasses.replace(s, iters=int(iters))
    H = qp.H
    if H.ndim == 3:
        # A constraint matrix shared by the batch stays unbatched (one matrix product a step).
        c_axis = 0 if qp.C.ndim == 3 else None
        axes = DenseQP(0, 0, c_axis, 0, 0)
        return jax.vmap(lambda q, w: _solve_one(q, w, s), in_axes=(axes, 0))(qp, warm_start)
    if H.ndim != 2:
        raise ValueError(f"DenseQP.H must be (n, n) or (B, n, n), got shape {H.shape}")
    return _solve_one(qp, warm_start, s)


def shift_warm_start(warm: ADMMWarmStart, horizon: int) -> ADMMWarmStart:
    """The warm start moved on by one MPC step: the first horizon step dropped, the last repeated
    (x: 12 per step; z, y: 20 rows per step). Works on (..., n) / (..., m) arrays. Closed-loop,
    the next QP's first step is this one's second: a shifted start is about 4x closer to its
    solution than the unshifted one (docs/solver_accuracy.md, `python -m
    rlmpc_jax.bench.closed_loop`)."""

    def shift(v):
        per = v.shape[-1] // horizon
        blocks = v.reshape(v.shape[:-1] + (horizon, per))
        blocks = jnp.concatenate([blocks[..., 1:, :], blocks[..., -1:, :]], axis=-2)
        return blocks.reshape(v.shape)

    return ADMMWarmStart(shift(warm.x), shift(warm.z), shift(warm.y))
