"""The fixed-iteration ADMM of `rlmpc_jax.qp.admm` with its iterations in one Pallas kernel.

Optional GPU path (Pallas, Triton backend) for the locomotion MPC's QPs, whose constraint matrix
is the friction pyramid C = kron(I_F, block) of `mpc.friction_constraints` (F = 4·horizon feet,
variables foot-major: foot k's force is x[3k:3k+3]; rows foot-major: foot k's five pyramid rows
are 5k..5k+4). Everything before and after the iterations — Ruiz equilibration, the ρ vector,
K = H̄ + σI + C̄ᵀdiag(ρ)C̄, its Cholesky factor and K⁻¹, warm-start scaling, the final unscaling
and residuals — is the plain JAX of `admm.py` (`scaled_problem`, `linear_system`,
`scaled_start`, with C's products per foot: ADMMSettings.blocks = `friction.FOOT_BLOCK`). Only the
`settings.iters` ADMM iterations run inside a single `pl.pallas_call` with grid=(B,): one program
per robot, which loads that robot's K⁻¹ once and keeps it on chip for all iterations, where the
XLA path re-reads it from HBM every iteration.

Inside the kernel every tensor has a power-of-two shape (Triton requires it): with P the next
power of two ≥ F (64 for the default horizon 10),
  x, K⁻¹ḡ, D     three (P,) vectors, one per force component (x, y, z), zero padded;
  z, y, ρ, l, u, E five (P,) vectors, one per pyramid row type;
  K⁻¹            3×3 blocks K_cd (P, P): K_cd[k, j] = K⁻¹[3k+c, 3j+d], zero padded.
C̄x and C̄ᵀw are per-foot arithmetic on these vectors (no matrix). The pad entries stay exactly zero
through the iterations: padded rows have l = u = 0, ρ = 1, E = 1, padded K rows and K⁻¹ḡ are 0.

C is checked against the friction matrix when it is concrete (a plain array, outside `jax.jit`);
under a trace the caller guarantees it (a C of the right shape but other entries gives wrong
answers silently). The solver never reads qp.C beyond that check: it uses the rebuilt constant.

Register budget per program (float32, horizon 10: F = 40, P = 64). The nine K blocks are
9·64² = 36 864 values (2.56× the 14 400 of K⁻¹, from padding 40 to 64), 72 registers a thread at
num_warps=16 (512 threads; the SM's 65 536 registers cap a 512-thread program at 128 a thread, so
one robot per SM at a time). Triton lays the (64, 64) blocks out as sizePerThread [1, 4],
threadsPerWarp [2, 16], warpsPerCTA [16, 1]: each (64,) vector lives in a slice layout
replicated over 16 lanes, 2 registers a thread, and the 13 iterate vectors plus 26 constant
vectors take ~78 more: ~150 wanted, 128 allowed. Compiled offline (Triton 3.9 and ptxas 13.0 for
sm_90a, not the Triton inside XLA, whose heuristics may differ), per thread and iteration:
  num_warps=16 (default): 128 registers, 200 B spilled, ~465 instructions (~72 of them the K
    products; the replicated vector work dominates), ~50 local (L1) loads, 6 barriers;
  num_warps=8: 255 registers, 348 B spilled; num_warps=32: 64 registers, 156 B spilled;
  symmetric=True (six blocks): 164 B spilled at 16 warps, but ~600 instructions, 22 barriers;
  reload_k=True (K re-read from L1/L2 each iteration): 312 B spilled, its hoisted addresses.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.experimental import pallas as pl
from jax.experimental.pallas import triton as plgpu

from rlmpc_jax.qp._scaling import scaled_problem, scaled_start
from rlmpc_jax.qp.admm import ADMMInfo, ADMMSettings, ADMMWarmStart, linear_system
from rlmpc_jax.qp.dense import DenseQP, objective
from rlmpc_jax.qp.friction import FOOT_BLOCK, friction_matrix

COMPONENTS = 3  # force components per foot (fx, fy, fz)
ROWS = 5        # pyramid rows per foot
DEFAULT_NUM_WARPS = 16


def _check_friction_C(C, feet: int, mu: float):
    """Raise ValueError unless C (m, n) or (B, m, n) is friction_matrix(feet, mu); skipped when C is
    traced (under jit / vmap the caller guarantees it)."""
    shape = (ROWS * feet, COMPONENTS * feet)
    if tuple(C.shape[-2:]) != shape or C.ndim not in (2, 3):
        raise ValueError(f"solve_admm_pallas: C has shape {tuple(C.shape)}, expected the friction "
                         f"pyramid's {shape} (or batched (B, {shape[0]}, {shape[1]})) for "
                         f"{feet} feet")
    if isinstance(C, jax.core.Tracer):
        return
    expected = friction_matrix(feet, mu, C.dtype)
    err = float(jnp.max(jnp.abs(jnp.asarray(C) - expected)))  # reduced where C lives
    tol = 1e-6 * (1.0 + abs(mu))
    if not err <= tol:  # also catches NaN
        raise ValueError(
            f"solve_admm_pallas: C is not the friction-pyramid matrix kron(I_{feet}, block(mu)) of "
            f"mpc.friction_constraints with feet={feet}, mu={mu} "
            f"(max |C - C_friction| = {err:.3g}); "
            "this kernel applies C per foot without reading it. Use qp.solve_admm for other "
            "constraint matrices, or pass the mu the QP was built with.")


def _next_pow2(k: int) -> int:
    return 1 << max(0, (k - 1).bit_length())


def _prepare_one(H, g, l, u, C, warm, s: ADMMSettings):
    """The scaled problem, ρ, K⁻¹, K⁻¹ḡ and the scaled start of one QP, as solve_admm forms them
    (matrix products at s.matmul_precision; the kernel itself multiplies in plain float32)."""
    with jax.default_matmul_precision(s.matmul_precision):
        return _prepare_one_traced(H, g, l, u, C, warm, s)


def _prepare_one_traced(H, g, l, u, C, warm, s: ADMMSettings):
    s = dataclasses.replace(s, linear_solver="inverse", blocks=FOOT_BLOCK)
    C, D, E, c, Hs, gs, ls, us, rho = scaled_problem(DenseQP(H, g, C, l, u), s)
    K_inv, K_inv_g = linear_system(C, D, E, Hs, gs, rho, s)
    x0, z0, y0 = scaled_start(warm, D, E, c, ls, us)
    return D, E, c, ls, us, rho, K_inv, K_inv_g, x0, z0, y0


def _to_lanes(v, per_foot: int, P: int, pad: float = 0.0):
    """(B, feet·per_foot) foot-major -> (B, per_foot, P) component-major, padded with `pad`."""
    B, size = v.shape
    feet = size // per_foot
    v = v.reshape(B, feet, per_foot).transpose(0, 2, 1)
    return jnp.pad(v, ((0, 0), (0, 0), (0, P - feet)), constant_values=pad)


def _from_lanes(v, feet: int):
    """(B, per_foot, P) -> (B, feet·per_foot) foot-major."""
    B, per_foot, _ = v.shape
    return v[:, :, :feet].transpose(0, 2, 1).reshape(B, feet * per_foot)


# The upper blocks (c ≤ d) of the symmetric K⁻¹, in the order the symmetric layout stores them.
UPPER = tuple((c, d) for c in range(COMPONENTS) for d in range(c, COMPONENTS))


def _block_matvec(K, a, symmetric: bool):
    """Σ_d K_cd a_d for c = 0, 1, 2 on (P, P) blocks, as elementwise products and row sums.

    K: nine blocks K_cd (row-major in c, d), or the six upper ones (UPPER order) when symmetric,
    the lower K_dc = K_cdᵀ then entering as column sums.
    """
    if not symmetric:
        return [jnp.sum(K[3 * c] * a[0][None, :] + K[3 * c + 1] * a[1][None, :]
                        + K[3 * c + 2] * a[2][None, :], axis=1)
                for c in range(COMPONENTS)]
    rows = [None] * COMPONENTS   # Σ_{d ≥ c} K_cd a_d: row sums
    cols = [None] * COMPONENTS   # Σ_{d < c} K_dcᵀ a_d: column sums
    for block, (c, d) in zip(K, UPPER):
        term = block * a[d][None, :]
        rows[c] = term if rows[c] is None else rows[c] + term
        if d != c:
            term = block * a[c][:, None]
            cols[d] = term if cols[d] is None else cols[d] + term
    return [jnp.sum(rows[c], axis=1) if cols[c] is None
            else jnp.sum(rows[c], axis=1) + jnp.sum(cols[c], axis=0)
            for c in range(COMPONENTS)]


def _make_kernel(mu: float, sigma: float, alpha: float, iters: int, reload_k: bool,
                 symmetric: bool):

    def kernel(k_ref, kg_ref, d_ref, row_ref, x_ref, z_ref, y_ref, x_out, z_out, y_out):
        P = k_ref.shape[-1]

        # Triton hoists loop-invariant loads out of the loop; an index that depends on the loop
        # counter (always 0) keeps a re-read inside it (served by L1 after the first iteration).
        def load_k(off):
            rows = slice(None) if off is None else pl.ds(off, P)
            return [k_ref[b, rows, :] for b in range(k_ref.shape[0])]

        K_held = None if reload_k else load_k(None)  # (P, P) blocks, loaded once: on chip
        kg = [kg_ref[c] for c in range(COMPONENTS)]
        D = [d_ref[c] for c in range(COMPONENTS)]
        E, rho, lo, hi = ([row_ref[q, r] for r in range(ROWS)] for q in range(4))

        def body(i, carry):
            x, z, y = carry
            K = load_k(jnp.minimum(i, 0)) if reload_k else K_held
            # a = σx + C̄ᵀ(ρz − y), C̄ᵀw = D ⊙ Cᵀ(E ⊙ w);
            # Cᵀ per foot: (w0 + w1, w2 + w3, μ(w1 − w0 + w3 − w2) + w4).
            w = [E[r] * (rho[r] * z[r] - y[r]) for r in range(ROWS)]
            ct_w = (w[0] + w[1], w[2] + w[3], mu * ((w[1] - w[0]) + (w[3] - w[2])) + w[4])
            a = [sigma * x[c] + D[c] * ct_w[c] for c in range(COMPONENTS)]
            # x̃_c = Σ_d K_cd a_d − (K⁻¹ḡ)_c: elementwise products and one row reduction per c.
            x_tilde = _block_matvec(K, a, symmetric)
            x_tilde = [x_tilde[c] - kg[c] for c in range(COMPONENTS)]
            # z̃ = C̄x̃ = E ⊙ C(D ⊙ x̃); C per foot: (fx − μfz, fx + μfz, fy − μfz, fy + μfz, fz).
            p = [D[c] * x_tilde[c] for c in range(COMPONENTS)]
            mfz = mu * p[2]
            cz = (p[0] - mfz, p[0] + mfz, p[1] - mfz, p[1] + mfz, p[2])
            x_new, z_new, y_new = [], [], []
            for c in range(COMPONENTS):
                x_new.append(alpha * x_tilde[c] + (1.0 - alpha) * x[c])
            for r in range(ROWS):
                z_relax = alpha * (E[r] * cz[r]) + (1.0 - alpha) * z[r]
                zr = jnp.minimum(jnp.maximum(z_relax + y[r] / rho[r], lo[r]), hi[r])
                z_new.append(zr)
                y_new.append(y[r] + rho[r] * (z_relax - zr))
            return tuple(x_new), tuple(z_new), tuple(y_new)

        start = (tuple(x_ref[c] for c in range(COMPONENTS)), tuple(z_ref[r] for r in range(ROWS)),
                 tuple(y_ref[r] for r in range(ROWS)))
        x, z, y = jax.lax.fori_loop(0, iters, body, start)
        for c in range(COMPONENTS):
            x_out[c] = x[c]
        for r in range(ROWS):
            z_out[r] = z[r]
            y_out[r] = y[r]

    return kernel


@functools.partial(jax.jit, static_argnames=("mu", "s", "interpret", "num_warps", "num_stages",
                                             "reload_k", "symmetric"))
def _solve_batch(H, g, l, u, warm, *, mu, s, interpret, num_warps, num_stages, reload_k,
                 symmetric):
    dtype = H.dtype
    B, n = g.shape
    feet = n // COMPONENTS
    P = _next_pow2(feet)
    C = friction_matrix(feet, mu, dtype)  # the constant, shared by the batch

    prep = jax.vmap(lambda H, g, l, u, w: _prepare_one(H, g, l, u, C, w, s))
    D, E, c, ls, us, rho, K_inv, K_inv_g, x0, z0, y0 = prep(H, g, l, u, warm)

    # Component-major, power-of-two layout (see the module docstring).
    k_blocks = K_inv.reshape(B, feet, COMPONENTS, feet, COMPONENTS).transpose(0, 2, 4, 1, 3)
    k_blocks = jnp.pad(k_blocks, ((0, 0), (0, 0), (0, 0), (0, P - feet), (0, P - feet)))
    if symmetric:
        k_blocks = jnp.stack([k_blocks[:, c, d] for c, d in UPPER], axis=1)  # (B, 6, P, P)
    else:
        k_blocks = k_blocks.reshape(B, COMPONENTS * COMPONENTS, P, P)
    kg = _to_lanes(K_inv_g, COMPONENTS, P)
    d = _to_lanes(D, COMPONENTS, P, 1.0)
    rows = jnp.stack([_to_lanes(E, ROWS, P, 1.0), _to_lanes(rho, ROWS, P, 1.0),
                      _to_lanes(ls, ROWS, P), _to_lanes(us, ROWS, P)], axis=1)  # (B, 4, 5, P)
    xs, zs, ys = _to_lanes(x0, COMPONENTS, P), _to_lanes(z0, ROWS, P), _to_lanes(y0, ROWS, P)

    def spec(*shape):
        return pl.BlockSpec((None, *shape), lambda b: (b,) + (0,) * len(shape))

    vec3, vec5 = spec(COMPONENTS, P), spec(ROWS, P)
    compiler_params = plgpu.CompilerParams(num_warps=num_warps, num_stages=num_stages)
    xs, zs, ys = pl.pallas_call(
        _make_kernel(float(mu), float(s.sigma), float(s.alpha), int(s.iters), reload_k,
                     symmetric),
        out_shape=(jax.ShapeDtypeStruct((B, COMPONENTS, P), dtype),
                   jax.ShapeDtypeStruct((B, ROWS, P), dtype),
                   jax.ShapeDtypeStruct((B, ROWS, P), dtype)),
        grid=(B,),
        in_specs=[spec(k_blocks.shape[1], P, P), vec3, vec3, spec(4, ROWS, P), vec3, vec5, vec5],
        out_specs=(vec3, vec5, vec5),
        compiler_params=compiler_params,
        interpret=interpret,
        name="admm_friction_iterations",
    )(k_blocks, kg, d, rows, xs, zs, ys)
    xs, zs, ys = _from_lanes(xs, feet), _from_lanes(zs, feet), _from_lanes(ys, feet)

    x = D * xs
    z = zs / E
    y = E * ys / c[:, None]
    with jax.default_matmul_precision(s.matmul_precision):
        primal = jnp.max(jnp.abs(x @ C.T - z), axis=-1)
        dual = jnp.max(jnp.abs(jnp.einsum("bij,bj->bi", H, x) + g + y @ C), axis=-1)
    return x, ADMMInfo(primal, dual, ADMMWarmStart(x, z, y), jnp.full(B, s.iters, jnp.int32),
                       objective(DenseQP(H, g, C, l, u), x))


def solve_admm_pallas(qp: DenseQP, mu: float, settings: ADMMSettings | None = None,
                      warm_start: ADMMWarmStart | None = None, interpret: bool = False, *,
                      iters: int | None = None, num_warps: int = DEFAULT_NUM_WARPS,
                      num_stages: int = 1, reload_k: bool = False,
                      symmetric: bool = False):
    """`solve_admm` for friction-pyramid QPs, the iterations in one Pallas kernel.

    Args:
      qp: DenseQP with H (B, n, n), g (B, n), l, u (B, m), C (m, n) or (B, m, n) equal to
        `friction_matrix(n // 3, mu)` (checked when concrete; guaranteed by the caller under jit).
        Unbatched (n, n) ... problems are accepted too.
      mu: the friction coefficient C was built with (a Python float: it is compiled in).
      settings: ADMMSettings (linear_solver is ignored: K⁻¹ is always formed); defaults when None.
      warm_start: ADMMWarmStart of a previous solve (same batch shape) or None (cold: zeros).
      interpret: run the kernel in the Pallas interpreter (required off GPU).
      iters: overrides settings.iters.
      num_warps, num_stages: Triton compiler parameters of the kernel (GPU only).
      reload_k: re-read K⁻¹ from memory (L1 / L2) every iteration instead of holding it in
        registers.
      symmetric: hold only the six upper 3×3 blocks of K⁻¹ (the lower ones enter as column sums):
        a third fewer registers for K⁻¹, more reductions and barriers an iteration.
    Returns:
      x (B, n) and ADMMInfo, exactly as `solve_admm` (same iterates up to float rounding).
    """
    s = settings or ADMMSettings()
    if iters is not None:
        s = dataclasses.replace(s, iters=int(iters))
    H, g, C, l, u = qp
    unbatched = H.ndim == 2
    if unbatched:
        H, g, l, u = H[None], g[None], l[None], u[None]
        if warm_start is not None:
            warm_start = ADMMWarmStart(*(a[None] for a in warm_start))
    if H.ndim != 3:
        raise ValueError(f"DenseQP.H must be (n, n) or (B, n, n), got shape {qp.H.shape}")
    B, n = g.shape
    m = l.shape[1]
    if (H.shape != (B, n, n) or u.shape != (B, m) or n % COMPONENTS
            or m != ROWS * (n // COMPONENTS)):
        raise ValueError(f"solve_admm_pallas: inconsistent QP shapes H {qp.H.shape}, "
                         f"g {qp.g.shape}, l {qp.l.shape}, u {qp.u.shape}: expected "
                         f"n = 3·feet variables and m = 5·feet friction rows")
    _check_friction_C(C, n // COMPONENTS, float(mu))
    if not interpret and jax.default_backend() != "gpu":
        raise ValueError(f"solve_admm_pallas: the kernel lowers through Triton for GPUs only "
                         f"(default backend {jax.default_backend()!r}); pass interpret=True")
    x, info = _solve_batch(H, g, l, u, warm_start, mu=float(mu), s=s, interpret=bool(interpret),
                           num_warps=int(num_warps), num_stages=int(num_stages),
                           reload_k=bool(reload_k), symmetric=bool(symmetric))
    if unbatched:
        x, info = jax.tree_util.tree_map(lambda a: a[0], (x, info))
    return x, info
