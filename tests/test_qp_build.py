"""The MPC QP's build and ADMM set-up after issue 34's cuts against the formulas of before
(`bench.qp_reference`, a dense C) and an independent numpy / scipy construction: the closed-form
condensing (`mpc.condensed_cost`), the equilibration that reads H once a pass and the
block-diagonal products with C (`ADMMSettings.blocks`) change H, g and the solutions by float32
rounding alone, several times less than float32 itself moves them from float64."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from rlmpc_jax import controller, mpc, qp, robots
from rlmpc_jax.bench import problems
from rlmpc_jax.bench import qp_reference as reference
from rlmpc_jax.qp import admm
from rlmpc_jax.qp.friction import FOOT_BLOCK, friction_matrix

CONFIG = mpc.MPCConfig()
COUNT = 40


def build_fn(robot, condensing):
    def one(rpy, pos, omega, vel, vel_cmd, yaw_rate, height, feet, plan, d_alpha, d_accel):
        return mpc.build_qp(robot, CONFIG, mpc.BodyState(rpy, pos, omega, vel),
                            mpc.Command(vel_cmd, yaw_rate, height), feet, plan, d_alpha, d_accel,
                            condensing=condensing)
    return jax.jit(jax.vmap(one))


def rel_max(a, b):
    """Per QP: max |a − b| / max |b| (largest over the batch)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    a, b = a.reshape(len(a), -1), b.reshape(len(b), -1)
    return float(np.max(np.max(np.abs(a - b), 1) / np.max(np.abs(b), 1)))


def rel_norm(a, b):
    """Per QP: ‖a − b‖ / ‖b‖ (largest over the batch)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)))


def numpy_condensed_cost(A, B, x0, x_ref, w):
    """H, g from scratch: scipy's expm of [[A, B], [0, 0]]·dt, B_qp block by block."""
    n, k, N, dt = 13, 12, CONFIG.horizon, CONFIG.dt
    block = np.zeros((n + k, n + k))
    block[:n, :n], block[:n, n:] = A * dt, B * dt
    e = scipy.linalg.expm(block)
    Ad, Bd = e[:n, :n], e[:n, n:]
    A_qp = np.zeros((N * n, n))
    B_qp = np.zeros((N * n, N * k))
    for i in range(N):
        A_qp[i * n:(i + 1) * n] = np.linalg.matrix_power(Ad, i + 1)
        for j in range(i + 1):
            B_qp[i * n:(i + 1) * n, j * k:(j + 1) * k] = np.linalg.matrix_power(Ad, i - j) @ Bd
    L = np.diag(np.tile(w, N))
    H = 2.0 * (B_qp.T @ L @ B_qp + CONFIG.alpha * np.eye(N * k))
    g = 2.0 * B_qp.T @ L @ (A_qp @ x0 - x_ref)
    return H, g


@pytest.mark.parametrize("robot_name", robots.ROBOT_NAMES)
def test_closed_form_condensing_is_the_matrix_exponential_route(robot_name):
    """float64: `condensed_cost` equals a numpy / scipy construction (expm, B_qp block by block)
    and the pre-cut formula to ~1e-15 on realistic models (compensation, yaw, lever arms), and
    its H is exactly symmetric."""
    robot = robots.get(robot_name)
    s = problems.sample(robot, CONFIG, 6, seed=21)
    with jax.enable_x64(True):
        for i in range(6):
            def a(x, i=i):
                return jnp.asarray(x[i], jnp.float64)
            yaw = a(s.rpy)[2]
            Rz = mpc.rot_z(yaw)
            state = mpc.BodyState(a(s.rpy), a(s.pos), a(s.omega), a(s.vel))
            A, B = mpc.continuous_dynamics(robot, yaw, a(s.feet_world) - state.pos,
                                           Rz @ a(s.d_alpha), Rz @ a(s.d_accel))
            x0 = mpc.state_vector(state)
            command = mpc.Command(a(s.vel_cmd), a(s.yaw_rate_cmd), a(s.height_cmd))
            x_ref = mpc.reference_trajectory(CONFIG, state, command).reshape(-1)
            w = jnp.asarray(CONFIG.weights, jnp.float64)
            H, g = mpc.condensed_cost(CONFIG, A, B, x0, x_ref, w)
            H_np, g_np = numpy_condensed_cost(*(np.asarray(v) for v in (A, B, x0, x_ref, w)))
            H_ref, g_ref = reference.condensed_cost_reference(CONFIG, A, B, x0, x_ref, w)
            for got, want in ((H, H_np), (g, g_np), (H, H_ref), (g, g_ref)):
                scale = np.max(np.abs(want))
                assert np.max(np.abs(np.asarray(got) - want)) <= 1e-12 * scale
            assert np.array_equal(np.asarray(H), np.asarray(H).T)


@pytest.fixture(scope="module")
def built():
    """float32 QPs of A1 built both ways, and the float64 build (the rounding's reference)."""
    robot = robots.get("a1")
    s = problems.sample(robot, CONFIG, COUNT, seed=3)
    fast = build_fn(robot, mpc.condensed_cost)
    old = build_fn(robot, reference.condensed_cost_reference)
    a32 = [jnp.asarray(x, jnp.float32) for x in s]
    with jax.enable_x64(True):
        q64 = fast(*[jnp.asarray(x, jnp.float64) for x in s])
        q64 = qp.DenseQP(*(np.asarray(v) for v in q64))
    return fast(*a32), old(*a32), q64


def test_float32_build_equals_the_old_one_to_rounding(built):
    """H and g of the closed form against the pre-cut formula, both float32: ~4e-7 and ~1e-6
    of their largest entries, where float32 itself is ~1e-6 and ~6e-6 off float64; and no farther
    from float64 than before. H exactly symmetric; the constraints are the same arrays."""
    fast, old, q64 = built
    assert rel_max(fast.H, old.H) <= 2e-6
    assert np.array_equal(np.asarray(fast.H), np.asarray(fast.H).transpose(0, 2, 1))
    assert rel_max(fast.g, old.g) <= 1e-5
    assert rel_max(fast.H, q64.H) <= 1.5 * rel_max(old.H, q64.H) + 1e-7
    assert rel_max(fast.g, q64.g) <= 1.5 * rel_max(old.g, q64.g) + 1e-7
    for a, b in ((fast.C, old.C), (fast.l, old.l), (fast.u, old.u)):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_piqp_solution_of_the_build_unchanged(built):
    """PIQP (float64) on the float32 QPs built both ways: ~4e-6 apart, against ~3e-5 between
    either and the float64 build's solution."""
    fast, old, q64 = built
    def cast(q):
        return qp.DenseQP(*(np.asarray(v, np.float64) for v in q))
    x_fast, x_old = qp.solve_piqp_batch(cast(fast)), qp.solve_piqp_batch(cast(old))
    x64 = qp.solve_piqp_batch(q64)
    assert rel_norm(x_fast, x_old) <= 2e-5
    assert rel_norm(x_fast, x64) <= 1.5 * rel_norm(x_old, x64) + 1e-6


def old_admm(problem, s):
    """The ADMM's set-up of before: C dense, H rescaled at every pass (`equilibrate_reference`)."""
    s = dataclasses.replace(s, blocks=None)

    def one(q):
        C, D, E, c, Hs, gs, ls, us, rho = admm.scaled_problem(
            q, s, equilibrate=reference.equilibrate_reference)
        system = admm.linear_system(C, D, E, Hs, gs, rho, s)
        start = admm.scaled_start(None, D, E, c, ls, us)
        xs, _, _ = admm.iterate(C, D, E, ls, us, rho, system, start, s)
        return D * xs
    return jax.vmap(one, in_axes=(qp.DenseQP(0, 0, None, 0, 0),))(problem)


def test_admm_solution_unchanged(built):
    """controller.MPC_ADMM (C's blocks, H read once a pass) on today's build against the solver and
    build of before: ~6e-6 apart, against ~3e-5 between either and the float64 ADMM."""
    fast, old, q64 = built
    s = controller.MPC_ADMM
    x_new, info = jax.jit(lambda q: qp.solve_admm(q, settings=s))(fast)
    x_old = jax.jit(lambda q: old_admm(q, s))(old._replace(C=old.C[0]))
    with jax.enable_x64(True):
        x64, _ = jax.jit(lambda q: qp.solve_admm(q, settings=s))(
            qp.DenseQP(*(jnp.asarray(v) for v in q64)))
    assert rel_norm(x_new, x_old) <= 2e-5
    assert rel_norm(x_new, x64) <= 1.5 * rel_norm(x_old, x64) + 1e-6
    assert np.all(np.isfinite(np.asarray(info.primal_residual)))


def test_blocked_products_equal_the_dense_ones(built):
    """C's blocks against C dense, same QPs: the scaling bit for bit (its maxima drop zeros only),
    K to rounding, the products with C and Cᵀ to rounding."""
    fast, _, _ = built
    dense, blocked = qp.ADMMSettings(), qp.ADMMSettings(blocks=FOOT_BLOCK)
    q1 = fast._replace(C=fast.C[0])

    def setup(s):
        def one(q):
            C, D, E, c, Hs, gs, ls, us, rho = admm.scaled_problem(q, s)
            K = admm.kkt_matrix(C, D, E, Hs, rho, s)
            v = jnp.arange(q.g.shape[0], dtype=q.g.dtype) - 50.0
            w = jnp.arange(q.l.shape[0], dtype=q.g.dtype) - 80.0
            return D, E, c, Hs, K, C.dot(v), C.dot_t(w)
        return jax.jit(jax.vmap(one, in_axes=(qp.DenseQP(0, 0, None, 0, 0),)))(q1)

    a, b = setup(dense), setup(blocked)
    for x, y in zip(a[:4], b[:4]):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    for x, y in zip(a[4:], b[4:]):
        assert rel_max(y, x) <= 1e-6


def test_equilibration_equals_the_old_one_to_rounding(built):
    """Reading H once a pass (column norms c D_j max_i |H_ij| D_i) against rescaling it every
    pass: D, E, c, H̄, ḡ ~1e-7 apart."""
    fast, _, _ = built
    s = qp.ADMMSettings(blocks=FOOT_BLOCK)
    q1 = fast._replace(C=fast.C[0])

    def scaled(**equilibrate):
        def one(q):
            return admm.scaled_problem(q, s, **equilibrate)[1:6]  # D, E, c, H̄, ḡ
        return jax.jit(jax.vmap(one, in_axes=(qp.DenseQP(0, 0, None, 0, 0),)))(q1)

    new, old = scaled(), scaled(equilibrate=reference.equilibrate_reference)
    for x, y in zip(new, old):
        assert rel_max(x, y) <= 2e-6


def test_blocks_must_tile_C():
    problem = qp.DenseQP(jnp.eye(6), jnp.zeros(6), friction_matrix(2, 0.4), -jnp.ones(10),
                         jnp.ones(10))
    with pytest.raises(ValueError, match="does not tile"):
        qp.solve_admm(problem, settings=qp.ADMMSettings(blocks=(5, 2)))
    with pytest.raises(ValueError, match="blocks"):
        qp.ADMMSettings(blocks=(0, 3))
    x, _ = qp.solve_admm(problem, settings=qp.ADMMSettings(blocks=(5, 3)))  # 2 blocks of 5 × 3
    assert x.shape == (6,)
    with pytest.raises(ValueError, match="outside"):  # an entry off the blocks
        qp.solve_admm(problem._replace(C=problem.C.at[7, 0].set(1.0)),
                      settings=qp.ADMMSettings(blocks=(5, 3)))


def test_sampled_contact_plans_equal_one_call_a_robot():
    """`problems._contact_plans` (one call a gait) against the loop it replaced, one
    `gait.contact_plan` call a robot on the same draws: equal, and every gait drawn."""
    from rlmpc_jax import gait

    batch = 48
    rng = np.random.default_rng(4)
    expected = []
    for _ in range(batch):
        g = gait.get_gait(problems.PLAN_GAITS[rng.integers(len(problems.PLAN_GAITS))])
        expected.append(np.asarray(gait.contact_plan(g, rng.uniform(0, 1), CONFIG.horizon,
                                                     CONFIG.dt)))
    plans = problems._contact_plans(np.random.default_rng(4), batch, CONFIG)
    np.testing.assert_array_equal(plans, np.stack(expected).astype(np.float64))
    patterns = {p.tobytes() for p in plans}
    assert len(patterns) > len(problems.PLAN_GAITS)  # phases and gaits differ between robots
