"""The Pallas ADMM kernels (interpreted on the CPU) against qp.solve_admm on realistic MPC QPs,
and the several-robot kernel's block sizes.

Collected only in a process of its own (tests/test_admm_pallas_process.py runs this file with
RLMPC_PALLAS_ISOLATED=1, tests/conftest.py): in fresh-clone suite runs on the 2-core machine XLA
killed the test worker while compiling or caching the interpreted kernels' programs, in two of
these tests, never when the module ran alone."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import deploy, mpc, qp, robots
from rlmpc_jax.bench import problems
from rlmpc_jax.qp import admm_pallas_multi as multi
from rlmpc_jax.qp.admm_pallas import friction_matrix, k_values, solve_admm_pallas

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


# ---- several robots a program (qp.admm_pallas_multi) ----

H100_LIMITS = multi.H100.limits()


def within_budget(sizes, limits=H100_LIMITS):
    threads = 32 * sizes.num_warps
    return (sizes.bytes_on_chip <= limits["shared_memory_per_block"]
            and sizes.registers_per_thread <= min(limits["max_registers_per_thread"],
                                                  limits["registers_per_sm"] // threads))


def test_block_sizes_of_the_h100_at_horizon_10():
    sizes = multi.block_sizes(10, 4)
    assert sizes == multi.BlockSizes(robots_per_program=4, lanes=(32, 8), num_warps=8,
                                     bytes_on_chip=232320, registers_per_thread=235,
                                     programs_per_sm=1)
    assert within_budget(sizes)
    # Its K⁻¹ tiles are K⁻¹ itself (no lane padding): 14 400 values a robot, 57.6 KB.
    assert k_values(sizes.lanes, False) == 120 * 120
    assert sizes.bytes_on_chip == 4 * (120 * 120 + 3 * 40) * 4
    # Maximal: twice the robots is over the budget.
    assert multi._fit(8, sizes.lanes, 4, False, H100_LIMITS)[0] is None


def test_block_sizes_follow_the_horizon_and_the_budget():
    previous = None
    for horizon in range(1, 21):
        for symmetric in (False, True):
            sizes = multi.block_sizes(horizon, symmetric=symmetric)
            assert sizes.robots_per_program >= 1 and within_budget(sizes), (horizon, sizes)
            assert sum(sizes.lanes) == 4 * horizon
            assert multi._fit(2 * sizes.robots_per_program, sizes.lanes, 4, symmetric,
                              H100_LIMITS)[0] is None
        r = multi.block_sizes(horizon).robots_per_program
        assert previous is None or r <= previous  # a longer horizon never gets more robots
        previous = r
    assert multi.block_sizes(3).robots_per_program == 32
    assert multi.block_sizes(20).robots_per_program == 1
    # Less shared memory, fewer registers or wider values: fewer robots; more memory: more.
    base = multi.block_sizes(5).robots_per_program
    smaller = {"shared_memory_per_block": 64 * 1024, "registers_per_sm": 16 * 1024}
    for name, value in smaller.items():
        limits = {**H100_LIMITS, name: value}
        sizes = multi.block_sizes(5, **limits)
        assert 1 <= sizes.robots_per_program < base and within_budget(sizes, limits), name
    assert multi.block_sizes(5, 8).robots_per_program < base
    bigger = {**H100_LIMITS, "shared_memory_per_block": 4 * H100_LIMITS["shared_memory_per_block"],
              "registers_per_sm": 4 * H100_LIMITS["registers_per_sm"]}
    assert multi.block_sizes(5, **bigger).robots_per_program > base


def test_block_sizes_refuse_what_does_not_fit_in_one_line():
    cases = [(dict(horizon=21), r"horizon=21 does not fit one robot on chip \(255024 B .* "
                                r"allowed: horizon 1\.\.20 "),
             (dict(horizon=10, registers_per_sm=8192), r"registers a thread .*allowed: horizon "
                                                       r"1\.\.7 "),
             (dict(horizon=1, shared_memory_per_block=512), "allowed: no horizon"),
             (dict(horizon=0), r"horizon=0 must be an integer >= 1"),
             (dict(horizon=10, dtype_bytes=3), "dtype_bytes=3 must be one of 2, 4, 8")]
    for kwargs, message in cases:
        with pytest.raises(ValueError, match=message) as err:
            multi.block_sizes(**kwargs)
        assert "\n" not in str(err.value)
    # The solver refuses the same way, before compiling anything.
    feet = 4 * 21
    long = qp.DenseQP(jnp.eye(3 * feet)[None], jnp.zeros((1, 3 * feet)),
                      friction_matrix(feet, CONFIG.mu), jnp.zeros((1, 5 * feet)),
                      jnp.ones((1, 5 * feet)))
    with pytest.raises(ValueError, match="horizon=21 does not fit one robot"):
        multi.solve_admm_pallas_multi(long, CONFIG.mu, interpret=True)


def test_device_budget_off_a_gpu_and_when_the_query_fails(monkeypatch):
    budget = multi.device_budget()  # the CPU here
    assert budget.limits() == H100_LIMITS and "H100 defaults" in budget.source

    def no_driver(name):
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(multi.ctypes, "CDLL", no_driver)
    failed = multi._device_budget.__wrapped__("gpu", 0, "some GPU")
    assert failed.limits() == H100_LIMITS and "device query failed: libcuda" in failed.source


def test_lane_groups_are_the_binary_digits_of_the_feet():
    assert multi.lane_groups(40) == (32, 8) and multi.lane_groups(32) == (32,)
    for feet in range(1, 90):
        lanes = multi.lane_groups(feet)
        assert sum(lanes) == feet and all(g & (g - 1) == 0 for g in lanes)
        assert k_values(lanes, False) == 9 * feet * feet
        # Symmetric: the six upper 3×3 blocks, the diagonal ones' group pairs p ≤ q only.
        diagonal = sum(a * b for i, a in enumerate(lanes) for b in lanes[i:])
        assert k_values(lanes, True) == 3 * feet * feet + 3 * diagonal


def random_friction_qps(batch, seed):
    """Friction QPs of the MPC's shape (horizon 10: n = 120, m = 200) with its bounds (swing feet
    as equality rows), a random SPD H of its scale and a random g."""
    rng = np.random.default_rng(seed)
    n = 12 * CONFIG.horizon
    H, l, u = [], [], []
    for _ in range(batch):
        A = rng.normal(size=(n, n)) / np.sqrt(n)
        H.append(1e-3 * (A @ A.T) + np.diag(rng.uniform(1e-5, 1e-3, n)))
        plan = rng.uniform(size=(CONFIG.horizon, 4)) < 0.7
        C, lo, hi = mpc.friction_constraints(CONFIG, ROBOT, plan)
        l.append(lo)
        u.append(hi)
    g = rng.normal(0.0, 0.1, (batch, n))
    return qp.DenseQP(*(jnp.asarray(np.asarray(a), jnp.float32)
                        for a in (np.stack(H), g, np.broadcast_to(C, (batch,) + C.shape),
                                  np.stack(l), np.stack(u))))


@pytest.mark.parametrize("variant", [dict(), dict(symmetric=True, robots_per_program=2)])
def test_several_robots_a_program_match_solve_admm_on_random_qps(variant):
    """5 QPs, cold, 40 iterations: with R = 4 (block_sizes' at horizon 10) three idle robots pad
    the last program, with R = 2 one."""
    problems_ = random_friction_qps(5, seed=11)
    settings = qp.ADMMSettings(iters=40)
    reference = jax.jit(qp.solve_admm, static_argnames="settings")(problems_, settings=settings)
    assert_matches(multi.solve_admm_pallas_multi(problems_, CONFIG.mu, settings, interpret=True,
                                                 **variant), reference)


@pytest.fixture(scope="module")
def recorded_qps():
    """The QPs and warm starts the ADMM met in the MuJoCo control loop (deploy, A1 trotting at
    0.5 m/s, MPC_ADMM), captured from inside its jitted MPC step: (DenseQP (B, ...), the
    shifted warm starts it was handed (B, ...), the loop's solutions (B, n))."""
    captured = []
    solver_of = qp.admm_solver

    def spying(settings=None):
        solver = solver_of(settings)

        def solve(problem, warm):
            x, state = solver.solve(problem, warm)
            jax.debug.callback(lambda *a: captured.append([np.asarray(v) for v in a]),
                               *problem, *warm, x)
            return x, state

        return solver._replace(solve=solve)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(qp, "admm_solver", spying)
        patch.setattr(deploy.loop, "_LOOPS", {})  # a loop of its own, built with the spy
        summary, _ = deploy.run(deploy.DeployArgs(robot="a1", gait="trot", vx=0.5, ramp_s=0.1,
                                                  duration=0.2, qp="admm", estimator="truth",
                                                  progress=False))
        jax.effects_barrier()
    assert not summary["fell"] and len(captured) >= 7
    arrays = [jnp.asarray(np.stack(a)) for a in zip(*captured[-7:])]  # 7: not a multiple of R
    return qp.DenseQP(*arrays[:5]), qp.ADMMWarmStart(*arrays[5:8]), arrays[8]


def test_several_robots_a_program_match_solve_admm_on_recorded_qps(recorded_qps):
    problems_, warm, loop_x = recorded_qps
    settings = ctl.MPC_ADMM
    reference = jax.jit(qp.solve_admm, static_argnames="settings")(
        problems_, warm_start=warm, settings=settings)
    # The replay is the loop's own solve (same QPs, warm starts and settings).
    np.testing.assert_allclose(reference[0], loop_x, rtol=0, atol=1e-3)
    result = multi.solve_admm_pallas_multi(problems_, CONFIG.mu, settings, warm, interpret=True)
    assert_matches(result, reference)
    # Distinct QPs: the batch is not one QP seven times (stance and swing plans both in it).
    assert np.abs(np.asarray(problems_.g[0] - problems_.g[-1])).max() > 1e-2
