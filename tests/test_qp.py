"""The ADMM against PIQP on realistic MPC QPs, and PIQP against known answers."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import mpc, qp, robots
from rlmpc_jax.bench import problems

CONFIG = mpc.MPCConfig()
PER_ROBOT = 100


def relative_error(x, ref):
    return np.linalg.norm(x - ref, axis=-1) / np.maximum(np.linalg.norm(ref, axis=-1), 1e-9)


@pytest.fixture(scope="module", params=robots.ROBOT_NAMES)
def mpc_qps(request):
    """Batched float64 / float32 MPC QPs of one robot and their PIQP solutions."""
    robot = robots.get(request.param)
    samples = problems.sample(robot, CONFIG, PER_ROBOT, seed=7)
    qp64, qp32 = problems.build_float64_and_float32(problems.build_batch_fn(robot, CONFIG), samples)
    reference = qp.solve_piqp_batch(qp64)
    return robot, samples, qp64, qp32, reference


def test_cold_float32_admm_matches_piqp(mpc_qps):
    robot, _, qp64, qp32, reference = mpc_qps
    assert qp32.H.dtype == jnp.float32
    x, info = jax.jit(qp.solve_admm)(qp32)
    x = np.asarray(x, np.float64)
    err = relative_error(x, reference)
    violation = np.asarray(qp.constraint_violation(qp64, x))
    assert np.median(err) <= 1e-3, np.median(err)
    assert np.percentile(err, 95) <= 1e-2, np.percentile(err, 95)
    assert violation.max() <= 0.5, violation.max()
    assert np.all(np.isfinite(np.asarray(info.primal_residual)))
    # Objective no worse than PIQP's by more than float32 noise on the forces.
    obj_admm = np.asarray(qp.objective(qp64, x))
    obj_ref = np.asarray(qp.objective(qp64, reference))
    assert np.all(obj_admm - obj_ref >= -1e-3 * (1 + np.abs(obj_ref)) - 1e-2 * violation)


def test_batched_equals_unbatched(mpc_qps):
    _, _, _, qp32, _ = mpc_qps
    batched, _ = jax.jit(qp.solve_admm)(qp32)
    single = jax.jit(qp.solve_admm)
    for i in (0, 17, 55):
        one, _ = single(qp.DenseQP(*(a[i] for a in qp32)))
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(one), rtol=1e-4, atol=1e-3)


def test_warm_start_on_a_slowly_changing_problem():
    """A trotting robot's consecutive MPC problems: warm start beats cold start at equal cost."""
    robot = robots.get("a1")
    samples = problems.sample(robot, CONFIG, 60, seed=11)
    drift = samples._replace(
        pos=samples.pos + samples.vel * 0.002,  # 2 ms later: the state has moved a little
        vel=samples.vel + 0.02,
        omega=samples.omega + 0.02,
    )
    build = problems.build_batch_fn(robot, CONFIG)
    first = build(*[jnp.asarray(a, jnp.float32) for a in samples])
    second64, second = problems.build_float64_and_float32(build, drift)
    ref = qp.solve_piqp_batch(second64)
    solve = jax.jit(qp.solve_admm, static_argnames="iters")
    _, info = solve(first)
    errors = {}
    for iters in (10, 20, 40):
        cold, _ = solve(second, iters=iters)
        warm, _ = solve(second, iters=iters, warm_start=info.warm_start)
        errors[iters] = (np.median(relative_error(np.asarray(cold, np.float64), ref)),
                         np.median(relative_error(np.asarray(warm, np.float64), ref)))
    print("median relative error (cold, warm) by iterations:", errors)
    for iters, (cold_err, warm_err) in errors.items():
        assert warm_err < cold_err, (iters, cold_err, warm_err)
    assert errors[10][1] < 1e-2  # warm-started, 10 iterations are already close


def test_piqp_known_solution():
    # min ½‖x‖² − [1, 3]·x  s.t. x1 + x2 = 1, x ≥ 0  ->  x = (0, 1), multiplier of x1 ≥ 0 is 1
    problem = qp.DenseQP(np.eye(2), np.array([-1.0, -3.0]),
                         np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]]),
                         np.array([1.0, 0.0, 0.0]), np.array([1.0, np.inf, np.inf]))
    np.testing.assert_allclose(qp.solve_piqp(problem), [0.0, 1.0], atol=1e-7)
    # The default ρ is tuned for the MPC's scaled QPs; OSQP's default suits this toy problem.
    x, _ = qp.solve_admm(qp.DenseQP(*(jnp.asarray(a, jnp.float32) for a in problem)),
                         settings=qp.ADMMSettings(iters=200, rho=0.1))
    np.testing.assert_allclose(np.asarray(x), [0.0, 1.0], atol=1e-3)


def test_piqp_reports_infeasible():
    # Caught by the presolve (single-variable rows): x ≥ 1 and x ≤ 0.
    problem = qp.DenseQP(np.eye(1), np.zeros(1), np.array([[1.0], [1.0]]),
                         np.array([1.0, -np.inf]), np.array([np.inf, 0.0]))
    with pytest.raises(qp.PIQPError, match="infeasible"):
        qp.solve_piqp(problem)
    # Reported by PIQP itself: x1 + x2 ≥ 1 and x1 + x2 ≤ 0.
    problem = qp.DenseQP(np.eye(2), np.zeros(2), np.array([[1.0, 1.0], [1.0, 1.0]]),
                         np.array([1.0, -np.inf]), np.array([np.inf, 0.0]))
    with pytest.raises(qp.PIQPError, match="status"):
        qp.solve_piqp(problem)


def test_bad_shapes_are_rejected():
    good = qp.DenseQP(jnp.eye(3), jnp.zeros(3), jnp.eye(3), -jnp.ones(3), jnp.ones(3))
    with pytest.raises(ValueError, match="inconsistent"):
        qp.solve_admm(good._replace(C=jnp.eye(2, 3)))
    with pytest.raises(ValueError, match="alpha"):
        qp.ADMMSettings(alpha=2.5)


def test_qp_package_does_not_import_the_mpc():
    """Layering: the QP solvers (qp/, the Pallas kernel included) import nothing of the MPC."""
    import subprocess
    import sys

    code = ("import sys, rlmpc_jax.qp, rlmpc_jax.qp.admm_pallas, rlmpc_jax.qp.admm_pallas_multi, "
            "rlmpc_jax.qp.friction; "
            "print(sorted(m for m in sys.modules if m.startswith('rlmpc_jax.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "JAX_PLATFORMS": "cpu"}).stdout
    assert "rlmpc_jax.qp.admm_pallas" in out and "rlmpc_jax.mpc" not in out, out


def test_each_solver_of_the_qp_benchmark_has_its_share_of_the_budget():
    """bench.qp's solvers share 80 % of budget_s equally, in order, each passing on what it
    leaves (its deadline is absolute): a slow first solver cannot skip the kernels' rows, and
    the accuracy runs keep the last 20 %."""
    from rlmpc_jax.bench import qp as bench_qp

    deadlines = [bench_qp.share_deadline(300.0, k, 4) for k in range(4)]
    assert deadlines == pytest.approx([60.0, 120.0, 180.0, 240.0])
    assert bench_qp.share_deadline(300.0, 0, 1) == pytest.approx(240.0)
