"""The Pallas ADMM kernel (interpreted on the CPU) against qp.solve_admm on realistic MPC QPs."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import mpc, qp, robots
from rlmpc_jax.bench import problems
from rlmpc_jax.qp.admm_pallas import friction_matrix, solve_admm_pallas

CONFIG = mpc.MPCConfig()  # horizon 10: 40 feet, padded to 64 lanes in the kernel
ROBOT = robots.get("a1")
BATCH = 5


def relative_error(x, ref):
    x, ref = np.asarray(x, np.float64), np.asarray(ref, np.float64)
    return np.linalg.norm(x - ref, axis=-1) / np.maximum(np.linalg.norm(ref, axis=-1), 1e-6)


def build(config, samples):
    return problems.build_batch_fn(ROBOT, config)(*[jnp.asarray(a, jnp.float32) for a in samples])


@pytest.fixture(scope="module")
def mpc_qps():
    """Two consecutive batches of float32 MPC QPs (the second 2 ms later) of horizon 10."""
    samples = problems.sample(ROBOT, CONFIG, BATCH, seed=5)
    drift = samples._replace(pos=samples.pos + samples.vel * 0.002, vel=samples.vel + 0.02,
                             omega=samples.omega + 0.02)
    return build(CONFIG, samples), build(CONFIG, drift)


def assert_matches(result, reference, tol=1e-4):
    x, info = result
    x_ref, info_ref = reference
    assert x.shape == x_ref.shape and x.dtype == x_ref.dtype
    assert relative_error(x, x_ref).max() <= tol
    for name in ("x", "z", "y"):
        err = relative_error(getattr(info.warm_start, name), getattr(info_ref.warm_start, name))
        assert err.max() <= tol, (name, err)
    scale = 1.0 + np.abs(np.asarray(info_ref.dual_residual))
    np.testing.assert_allclose(info.primal_residual, info_ref.primal_residual, rtol=1e-2, atol=1e-3)
    np.testing.assert_allclose(info.dual_residual, info_ref.dual_residual, rtol=1e-2,
                               atol=1e-3 * scale.max())


def test_friction_matrix_is_the_mpcs():
    C, _, _ = mpc.friction_constraints(CONFIG, ROBOT, np.ones((CONFIG.horizon, 4)))
    np.testing.assert_array_equal(np.asarray(friction_matrix(4 * CONFIG.horizon, CONFIG.mu)),
                                  np.asarray(C))


def test_cold_start_matches_solve_admm(mpc_qps):
    first, _ = mpc_qps
    assert first.C.shape == (BATCH, 20 * CONFIG.horizon, 12 * CONFIG.horizon)
    reference = jax.jit(qp.solve_admm)(first)
    assert_matches(solve_admm_pallas(first, CONFIG.mu, interpret=True), reference)
    # Three iterations, far from converged: the iterates themselves agree (a loop body that is
    # slightly off, e.g. α = 1.59 for 1.6, is 3e-3 away here but only 3e-5 after 60 iterations).
    reference = jax.jit(qp.solve_admm, static_argnames="iters")(first, iters=3)
    assert_matches(solve_admm_pallas(first, CONFIG.mu, iters=3, interpret=True), reference)


def test_warm_start_matches_solve_admm(mpc_qps):
    first, second = mpc_qps
    settings = qp.ADMMSettings(iters=20)
    _, info = jax.jit(qp.solve_admm)(first)
    reference = jax.jit(qp.solve_admm, static_argnames="settings")(
        second, warm_start=info.warm_start, settings=settings)
    result = solve_admm_pallas(second, CONFIG.mu, settings, warm_start=info.warm_start,
                               interpret=True)
    assert_matches(result, reference)
    # Warm from its own previous solve, under jit with a traced C (the caller's guarantee).
    _, own = solve_admm_pallas(first, CONFIG.mu, interpret=True)
    solve = jax.jit(lambda q, w: solve_admm_pallas(q, CONFIG.mu, settings, w, interpret=True))
    assert_matches(solve(second, own.warm_start), reference)


@pytest.mark.parametrize("variant", [dict(symmetric=True), dict(reload_k=True)])
def test_kernel_variants_match(mpc_qps, variant):
    _, second = mpc_qps
    settings = qp.ADMMSettings(iters=30)
    reference = jax.jit(qp.solve_admm, static_argnames="settings")(second, settings=settings)
    assert_matches(solve_admm_pallas(second, CONFIG.mu, settings, interpret=True, **variant),
                   reference)


def test_other_horizons_and_an_unbatched_problem():
    """Horizon 8 (32 feet: no lane padding) and 3 (12 feet -> 16 lanes), other mu and settings."""
    settings = qp.ADMMSettings(iters=25, rho=0.01, alpha=1.4)
    for horizon in (8, 3):
        config = dataclasses.replace(CONFIG, horizon=horizon, mu=0.6)
        qps = build(config, problems.sample(ROBOT, config, 3, seed=horizon))
        reference = jax.jit(qp.solve_admm, static_argnames="settings")(qps, settings=settings)
        assert_matches(solve_admm_pallas(qps, config.mu, settings, interpret=True), reference)
    one = qp.DenseQP(*(a[0] for a in qps))
    x, info = solve_admm_pallas(one, config.mu, settings, interpret=True)
    assert x.shape == (12 * horizon,) and info.warm_start.y.shape == (20 * horizon,)
    np.testing.assert_allclose(x, reference[0][0], rtol=1e-4, atol=1e-4 * np.abs(x).max())


def test_rejects_a_C_that_is_not_the_friction_matrix(mpc_qps):
    first, _ = mpc_qps
    with pytest.raises(ValueError, match="not the friction-pyramid matrix.*mu=0.5"):
        solve_admm_pallas(first, 0.5, interpret=True)  # built with mu = 0.4
    other = first._replace(C=first.C.at[:, 3, 7].set(1.0))
    with pytest.raises(ValueError, match=r"not the friction-pyramid .*max \|C - C_friction\| = 1"):
        solve_admm_pallas(other, CONFIG.mu, interpret=True)
    with pytest.raises(ValueError, match=r"C has shape \(5, 200, 119\)"):
        solve_admm_pallas(first._replace(C=first.C[..., :-1]), CONFIG.mu, interpret=True)
    box = qp.DenseQP(jnp.eye(3)[None], jnp.ones((1, 3)), jnp.eye(3)[None], -jnp.ones((1, 3)),
                     jnp.ones((1, 3)))
    with pytest.raises(ValueError, match="expected n = 3·feet variables and m = 5·feet"):
        solve_admm_pallas(box, CONFIG.mu, interpret=True)
