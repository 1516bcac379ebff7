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

The kernel is written for any `KernelLayout`: the feet split into several power-of-two lane
groups (a vector is then one (g,) piece per group, K⁻¹ one (g, g') tile per pair of segments),
and R robots a program (a leading (R,) axis on every tensor; idle robots pad the batch).
`solve_admm_pallas` uses one group of P lanes and R = 1, the layout described here;
`admm_pallas_multi.solve_admm_pallas_multi` runs the same kernel with several robots a program
and unpadded lane groups. The generalised kernel's jaxpr for this layout was compared with the
one-robot kernel's before the generalisation: identical for the default and symmetric variants;
with reload_k each K block is now loaded where its product uses it, not all nine at the top of
the iteration, so the reload_k line below was measured on the earlier order.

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
import operator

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


def _check_friction_C(C, feet: int, mu: float, caller: str = "solve_admm_pallas"):
    """Raise ValueError unless C (m, n) or (B, m, n) is friction_matrix(feet, mu); skipped when C is
    traced (under jit / vmap the caller guarantees it). caller: named in the message."""
    shape = (ROWS * feet, COMPONENTS * feet)
    if tuple(C.shape[-2:]) != shape or C.ndim not in (2, 3):
        raise ValueError(f"{caller}: C has shape {tuple(C.shape)}, expected the friction "
                         f"pyramid's {shape} (or batched (B, {shape[0]}, {shape[1]})) for "
                         f"{feet} feet")
    if isinstance(C, jax.core.Tracer):
        return
    expected = friction_matrix(feet, mu, C.dtype)
    err = float(jnp.max(jnp.abs(jnp.asarray(C) - expected)))  # reduced where C lives
    tol = 1e-6 * (1.0 + abs(mu))
    if not err <= tol:  # also catches NaN
        raise ValueError(
            f"{caller}: C is not the friction-pyramid matrix kron(I_{feet}, block(mu)) of "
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


def _offsets(lanes) -> list[int]:
    """The first lane of each lane group."""
    return [sum(lanes[:p]) for p in range(len(lanes))]


def _to_lanes(v, per_foot: int, lanes, pad: float = 0.0):
    """(B, feet·per_foot) foot-major -> per lane group p a (B, per_foot, lanes[p]) component-major
    array; the lanes past the last foot are `pad`."""
    B, size = v.shape
    feet = size // per_foot
    v = v.reshape(B, feet, per_foot).transpose(0, 2, 1)
    v = jnp.pad(v, ((0, 0), (0, 0), (0, sum(lanes) - feet)), constant_values=pad)
    return [v[..., o:o + width] for o, width in zip(_offsets(lanes), lanes)]


def _from_lanes(parts, feet: int):
    """Per lane group (B, per_foot, lanes[p]) -> (B, feet·per_foot) foot-major."""
    v = jnp.concatenate(parts, axis=-1)[..., :feet] if len(parts) > 1 else parts[0][..., :feet]
    B, per_foot, _ = v.shape
    return v.transpose(0, 2, 1).reshape(B, feet * per_foot)


@dataclasses.dataclass(frozen=True)
class KernelLayout:
    """How the kernel lays a batch out (static: compiled into the kernel).

    lanes: the lane groups the feet are split into: powers of two (Triton's shapes) whose sum is
      at least the number of feet; the lanes past the last foot are zero padding. The one-robot
      kernel has one group of next_pow2(feet) lanes (40 feet: (64,)); the several-robot kernel
      the binary digits of feet (40: (32, 8), no padding).
    robots: robots a program solves, R (a power of two: it is a tensor axis in the kernel); 1
      squeezes the axis away (the one-robot kernel's shapes).
    num_warps, num_stages: Triton compiler parameters.
    reload_k: re-read the K⁻¹ tiles in every iteration instead of loading them once before it.
    symmetric: store only the tiles of the upper segment pairs (`k_pairs`).
    eviction_policy: of the per-iteration K⁻¹ loads (reload_k): "evict_last" asks the cache to
      keep them; None: Triton's default.
    """

    lanes: tuple[int, ...]
    robots: int = 1
    num_warps: int = DEFAULT_NUM_WARPS
    num_stages: int = 1
    reload_k: bool = False
    symmetric: bool = False
    eviction_policy: str | None = None

    def __post_init__(self):
        for name, value in (("robots", self.robots), *(("lanes", g) for g in self.lanes)):
            if value < 1 or value & (value - 1):
                raise ValueError(f"KernelLayout: {name} {value} must be a power of two >= 1")


def k_pairs(groups: int, symmetric: bool) -> dict[tuple[int, int], tuple[tuple[int, int], ...]]:
    """The segment pairs (s, t) of K⁻¹ that each lane-group pair's tile array holds, in order.

    Segment s = c·groups + p is force component c on lane group p (with one group: s = c); the
    tile (s, t) is K⁻¹[component c, feet of group p; component d, feet of group q]. Keys (p, q):
    the tile arrays, row-major in the groups. Dense: all nine (c, d) of each group pair,
    row-major; symmetric: only s ≤ t (K_ts = K_stᵀ enters as column sums).
    """
    S = COMPONENTS * groups
    pairs = [(s, t) for s in range(S) for t in range(s if symmetric else 0, S)]
    return {(p, q): tuple((s, t) for s, t in pairs if s % groups == p and t % groups == q)
            for p in range(groups) for q in range(groups)}


def k_values(lanes, symmetric: bool) -> int:
    """The number of K⁻¹ values one robot's tiles hold in a layout with these lane groups."""
    return sum(len(pairs) * lanes[p] * lanes[q]
               for (p, q), pairs in k_pairs(len(lanes), symmetric).items())


def _k_tiles(K_inv, feet: int, lanes, symmetric: bool):
    """K⁻¹ (B, n, n) foot-major -> per lane-group pair (p, q), in `k_pairs` order, an array
    (B, pairs, lanes[p], lanes[q]) of its tiles, zero padded."""
    B = K_inv.shape[0]
    groups, L = len(lanes), sum(lanes)
    blocks = K_inv.reshape(B, feet, COMPONENTS, feet, COMPONENTS).transpose(0, 2, 4, 1, 3)
    blocks = jnp.pad(blocks, ((0, 0), (0, 0), (0, 0), (0, L - feet), (0, L - feet)))
    starts = _offsets(lanes)
    tiles = []
    for (p, q), pairs in k_pairs(groups, symmetric).items():
        tile = blocks[..., starts[p]:starts[p] + lanes[p], starts[q]:starts[q] + lanes[q]]
        tiles.append(jnp.stack([tile[:, s // groups, t // groups] for s, t in pairs], axis=1))
    return tiles


def _block_matvec(tile, a, groups: int, symmetric: bool):
    """Σ_t K_st a_t for every segment s, as elementwise products and row sums.

    tile(s, t): the (..., lanes of s, lanes of t) tile of K⁻¹ (s ≤ t only when symmetric, the
    lower K_ts = K_stᵀ then entering as column sums); a: the segments' vectors (..., lanes).
    Products of one segment and lane group are summed before their one reduction.
    """
    S = len(a)
    if not symmetric:
        out = []
        for s in range(S):
            total = None
            for q in range(groups):
                acc = None
                for t in range(q, S, groups):
                    term = tile(s, t) * a[t][..., None, :]
                    acc = term if acc is None else acc + term
                row_sum = jnp.sum(acc, axis=-1)
                total = row_sum if total is None else total + row_sum
            out.append(total)
        return out
    rows, cols = {}, {}  # (s, group): Σ K_st a_t (row sums) / Σ K_tsᵀ a_t (column sums)
    for s in range(S):
        for t in range(s, S):
            block = tile(s, t)
            term = block * a[t][..., None, :]
            key = (s, t % groups)
            rows[key] = term if key not in rows else rows[key] + term
            if t != s:
                term = block * a[s][..., :, None]
                key = (t, s % groups)
                cols[key] = term if key not in cols else cols[key] + term
    out = []
    for s in range(S):
        sums = [jnp.sum(rows[s, q], axis=-1) for q in range(groups) if (s, q) in rows]
        sums += [jnp.sum(cols[s, p], axis=-2) for p in range(groups) if (s, p) in cols]
        out.append(functools.reduce(operator.add, sums))
    return out


def _admm_rhs(x, z, y, E, rho, D, mu: float, sigma: float) -> list:
    """One lane group's right-hand side a = σx + C̄ᵀ(ρz − y), with C̄ᵀw = D ⊙ Cᵀ(E ⊙ w) and Cᵀ
    per foot (w0 + w1, w2 + w3, μ(w1 − w0 + w3 − w2) + w4). x, D: COMPONENTS arrays (lanes,);
    z, y, E, rho: ROWS arrays (lanes,). Returns COMPONENTS arrays."""
    w = [E[r] * (rho[r] * z[r] - y[r]) for r in range(ROWS)]
    ct_w = (w[0] + w[1], w[2] + w[3], mu * ((w[1] - w[0]) + (w[3] - w[2])) + w[4])
    return [sigma * x[c] + D[c] * ct_w[c] for c in range(COMPONENTS)]


def _admm_update(x_tilde, x, z, y, E, rho, lo, hi, D, mu: float, alpha: float) -> tuple:
    """One lane group's relaxed x, z (projected on [l̄, ū]) and y updates from x̃ = K⁻¹(a − ḡ):
    z̃ = C̄x̃ = E ⊙ C(D ⊙ x̃), C per foot (fx − μfz, fx + μfz, fy − μfz, fy + μfz, fz). Shapes as
    `_admm_rhs`'s; returns (x (COMPONENTS,), z (ROWS,), y (ROWS,)) tuples of (lanes,)."""
    f = [D[c] * x_tilde[c] for c in range(COMPONENTS)]
    mfz = mu * f[2]
    cz = (f[0] - mfz, f[0] + mfz, f[1] - mfz, f[1] + mfz, f[2])
    x_new = tuple(alpha * x_tilde[c] + (1.0 - alpha) * x[c] for c in range(COMPONENTS))
    zs, ys = [], []
    for r in range(ROWS):
        z_relax = alpha * (E[r] * cz[r]) + (1.0 - alpha) * z[r]
        zr = jnp.minimum(jnp.maximum(z_relax + y[r] / rho[r], lo[r]), hi[r])
        zs.append(zr)
        ys.append(y[r] + rho[r] * (z_relax - zr))
    return x_new, tuple(zs), tuple(ys)


def _make_kernel(mu: float, sigma: float, alpha: float, iters: int, layout: KernelLayout):
    groups = len(layout.lanes)
    pairs = k_pairs(groups, layout.symmetric)
    where = {st: (pq, b) for pq, sts in pairs.items() for b, st in enumerate(sts)}
    n_in = groups * groups + 6 * groups

    def kernel(*refs):
        # Operands: the tile arrays (k_pairs order), then per lane group K⁻¹ḡ (3, g), D (3, g),
        # rows (4, 5, g) = E, ρ, l̄, ū, and the start x (3, g), z (5, g), y (5, g); outputs per
        # group x, z, y. Every ref has a leading (R,) robot axis unless R = 1.
        k_refs = dict(zip(pairs, refs[:groups * groups]))
        kg_refs, d_refs, row_refs, x_refs, z_refs, y_refs = (
            refs[groups * groups + i:n_in:6] for i in range(6))

        # Triton hoists loop-invariant loads out of the loop; an index that depends on the loop
        # counter (always 0) keeps a re-read inside it (served by L1 after the first iteration).
        def load_tile(st, off):
            pq, b = where[st]
            ref = k_refs[pq]
            rows = slice(None) if off is None else pl.ds(off, ref.shape[-2])
            if layout.eviction_policy is None:
                return ref[..., b, rows, :]
            # (an array index: the interpreter's discharge of plgpu.load takes no Python int)
            return plgpu.load(ref.at[..., jnp.int32(b), rows, :],
                              eviction_policy=layout.eviction_policy)

        held = None if layout.reload_k else {st: load_tile(st, None) for st in where}  # on chip
        kg = [[r[..., c, :] for c in range(COMPONENTS)] for r in kg_refs]
        D = [[r[..., c, :] for c in range(COMPONENTS)] for r in d_refs]
        E, rho, lo, hi = ([[ref[..., q, r, :] for r in range(ROWS)] for ref in row_refs]
                          for q in range(4))

        def body(i, carry):
            x, z, y = carry  # per lane group p: x[p][c], z[p][r], y[p][r]
            off = jnp.minimum(i, 0) if layout.reload_k else None

            def tile(s, t):
                return load_tile((s, t), off) if held is None else held[s, t]

            a = [_admm_rhs(x[p], z[p], y[p], E[p], rho[p], D[p], mu, sigma)
                 for p in range(groups)]
            # x̃ = K⁻¹a − K⁻¹ḡ: elementwise products and one row reduction per segment and group.
            ka = _block_matvec(tile, [a[s % groups][s // groups]
                                      for s in range(COMPONENTS * groups)],
                               groups, layout.symmetric)
            new = [_admm_update([ka[c * groups + p] - kg[p][c] for c in range(COMPONENTS)],
                                x[p], z[p], y[p], E[p], rho[p], lo[p], hi[p], D[p], mu, alpha)
                   for p in range(groups)]
            return tuple(tuple(g[i] for g in new) for i in range(3))

        start = (tuple(tuple(ref[..., c, :] for c in range(COMPONENTS)) for ref in x_refs),
                 tuple(tuple(ref[..., r, :] for r in range(ROWS)) for ref in z_refs),
                 tuple(tuple(ref[..., r, :] for r in range(ROWS)) for ref in y_refs))
        x, z, y = jax.lax.fori_loop(0, iters, body, start)
        for p in range(groups):
            x_out, z_out, y_out = refs[n_in + 3 * p:n_in + 3 * p + 3]
            for c in range(COMPONENTS):
                x_out[..., c, :] = x[p][c]
            for r in range(ROWS):
                z_out[..., r, :] = z[p][r]
                y_out[..., r, :] = y[p][r]

    return kernel


@functools.partial(jax.jit, static_argnames=("mu", "s", "interpret", "layout"))
def _solve_batch(H, g, l, u, warm, *, mu, s, interpret, layout: KernelLayout):
    dtype = H.dtype
    B, n = g.shape
    feet = n // COMPONENTS
    lanes, R = layout.lanes, layout.robots
    C = friction_matrix(feet, mu, dtype)  # the constant, shared by the batch

    prep = jax.vmap(lambda H, g, l, u, w: _prepare_one(H, g, l, u, C, w, s))
    D, E, c, ls, us, rho, K_inv, K_inv_g, x0, z0, y0 = prep(H, g, l, u, warm)

    # Each program solves R robots: the batch is padded to a multiple of R with idle robots
    # (K⁻¹ = 0, start 0, l = u = 0, ρ = E = D = 1), whose iterates stay exactly zero.
    padded = -(-B // R) * R

    def robots(a, value=0.0):
        return a if padded == B else jnp.pad(a, ((0, padded - B),) + ((0, 0),) * (a.ndim - 1),
                                             constant_values=value)

    # Component-major, power-of-two lane groups (see the module docstring).
    k_tiles = _k_tiles(robots(K_inv), feet, lanes, layout.symmetric)
    kg = _to_lanes(robots(K_inv_g), COMPONENTS, lanes)
    d = _to_lanes(robots(D, 1.0), COMPONENTS, lanes, 1.0)
    rows = [jnp.stack(parts, axis=1) for parts in zip(  # (B, 4, 5, g) a group
        _to_lanes(robots(E, 1.0), ROWS, lanes, 1.0), _to_lanes(robots(rho, 1.0), ROWS, lanes, 1.0),
        _to_lanes(robots(ls), ROWS, lanes), _to_lanes(robots(us), ROWS, lanes))]
    xs = _to_lanes(robots(x0), COMPONENTS, lanes)
    zs, ys = _to_lanes(robots(z0), ROWS, lanes), _to_lanes(robots(y0), ROWS, lanes)

    def spec(*shape):
        robot_block = (None,) if R == 1 else (R,)
        return pl.BlockSpec(robot_block + shape, lambda b: (b,) + (0,) * len(shape))

    operands, in_specs = list(k_tiles), [spec(*t.shape[1:]) for t in k_tiles]
    out_shape, out_specs = [], []
    for p, width in enumerate(lanes):
        vec3, vec5 = spec(COMPONENTS, width), spec(ROWS, width)
        operands += [kg[p], d[p], rows[p], xs[p], zs[p], ys[p]]
        in_specs += [vec3, vec3, spec(4, ROWS, width), vec3, vec5, vec5]
        out_shape += [jax.ShapeDtypeStruct((padded, k, width), dtype)
                      for k in (COMPONENTS, ROWS, ROWS)]
        out_specs += [vec3, vec5, vec5]
    compiler_params = plgpu.CompilerParams(num_warps=layout.num_warps,
                                           num_stages=layout.num_stages)
    outs = pl.pallas_call(
        _make_kernel(float(mu), float(s.sigma), float(s.alpha), int(s.iters), layout),
        out_shape=tuple(out_shape),
        grid=(padded // R,),
        in_specs=in_specs,
        out_specs=tuple(out_specs),
        compiler_params=compiler_params,
        interpret=interpret,
        name="admm_friction_iterations",
    )(*operands)
    xs, zs, ys = (_from_lanes(outs[i::3], feet)[:B] for i in range(3))

    x = D * xs
    z = zs / E
    y = E * ys / c[:, None]
    with jax.default_matmul_precision(s.matmul_precision):
        primal = jnp.max(jnp.abs(x @ C.T - z), axis=-1)
        dual = jnp.max(jnp.abs(jnp.einsum("bij,bj->bi", H, x) + g + y @ C), axis=-1)
    return x, ADMMInfo(primal, dual, ADMMWarmStart(x, z, y), jnp.full(B, s.iters, jnp.int32),
                       objective(DenseQP(H, g, C, l, u), x))


def solve_batched(qp: DenseQP, mu: float, settings: ADMMSettings | None,
                  warm_start: ADMMWarmStart | None, interpret: bool, iters: int | None,
                  layout_for, caller: str):
    """The checks, batching and settings the kernels' entry points share.

    layout_for(feet, batch, dtype) -> the KernelLayout to solve with; caller: the entry point's
    name, for the messages. Returns x and ADMMInfo as `solve_admm_pallas`.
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
        raise ValueError(f"{caller}: inconsistent QP shapes H {qp.H.shape}, "
                         f"g {qp.g.shape}, l {qp.l.shape}, u {qp.u.shape}: expected "
                         f"n = 3·feet variables and m = 5·feet friction rows")
    _check_friction_C(C, n // COMPONENTS, float(mu), caller)
    if not interpret and jax.default_backend() != "gpu":
        raise ValueError(f"{caller}: the kernel lowers through Triton for GPUs only "
                         f"(default backend {jax.default_backend()!r}); pass interpret=True")
    layout = layout_for(n // COMPONENTS, B, H.dtype)
    x, info = _solve_batch(H, g, l, u, warm_start, mu=float(mu), s=s, interpret=bool(interpret),
                           layout=layout)
    if unbatched:
        x, info = jax.tree_util.tree_map(lambda a: a[0], (x, info))
    return x, info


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
    def layout_for(feet, batch, dtype):  # one robot a program, all feet in one lane group
        return KernelLayout((_next_pow2(feet),), 1, int(num_warps), int(num_stages),
                            bool(reload_k), bool(symmetric))

    return solve_batched(qp, mu, settings, warm_start, interpret, iters, layout_for,
                         "solve_admm_pallas")
