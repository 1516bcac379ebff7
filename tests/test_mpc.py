"""The SRB model, its condensation and the compensation terms, against independent truth."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rlmpc_jax import mpc, qp, robots

ROBOT = robots.get("a1")
CONFIG = mpc.MPCConfig()
# With the paper's α‖U‖² (regularize_to_support=False), α = 4e-5 and the default weights, the
# optimal plan lets the force fade towards the end of the horizon and front-loads the first step
# by about 12 %. With a vanishing α, or regularising towards the support forces (the default), the
# hover is an exact optimum and the compensation identities hold exactly. All three are checked.
EXACT = mpc.MPCConfig(alpha=1e-9)
PAPER = mpc.MPCConfig(regularize_to_support=False)


def hover_state(yaw=0.0, dtype=jnp.float64):
    return mpc.BodyState(jnp.array([0.0, 0.0, yaw], dtype),
                         jnp.array([0.0, 0.0, ROBOT.nominal_height], dtype),
                         jnp.zeros(3, dtype), jnp.zeros(3, dtype))


def feet_under(state_pos, yaw=0.0):
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    feet = ROBOT.nominal_feet @ rot.T
    feet[:, :2] += np.asarray(state_pos)[:2]
    feet[:, 2] = ROBOT.foot_radius
    return feet


def physics_rhs(x, forces, feet_rel, d_alpha, d_accel):
    """Continuous SRB dynamics written out from the equations, numpy only."""
    yaw = x[2]
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    inertia_world = rz @ ROBOT.body_inertia @ rz.T
    torque = sum(np.cross(feet_rel[i], forces[i]) for i in range(4))
    rpy_dot = rz.T @ x[6:9]
    omega_dot = np.linalg.solve(inertia_world, torque) + d_alpha
    vel_dot = forces.sum(0) / ROBOT.mass + d_accel + np.array([0, 0, -9.81])
    return np.concatenate([rpy_dot, x[9:12], omega_dot, vel_dot, [0.0]])


def test_discrete_model_matches_ode_integration():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for _ in range(5):
            yaw = rng.uniform(-np.pi, np.pi)
            state = mpc.BodyState(jnp.array([0.1, -0.05, yaw]), jnp.array([0.3, -0.2, 0.29]),
                                  jnp.asarray(rng.normal(0, 1, 3)),
                                  jnp.asarray(rng.normal(0, 1, 3)))
            feet = feet_under(state.pos, yaw) + rng.normal(0, 0.03, (4, 3))
            forces = rng.uniform(-20, 20, (CONFIG.horizon, 4, 3))
            forces[..., 2] = rng.uniform(0, 80, (CONFIG.horizon, 4))
            d_alpha, d_accel = rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
            predicted = np.asarray(mpc.predict(ROBOT, CONFIG, state, feet, forces.reshape(-1, 12),
                                               jnp.asarray(d_alpha), jnp.asarray(d_accel)))
            # Independent: integrate the ODE; the model holds yaw in R_z and the lever arms fixed
            # over the horizon, and takes the compensation in the heading frame of the start.
            c, s = np.cos(yaw), np.sin(yaw)
            rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
            x = np.asarray(mpc.state_vector(state))
            feet_rel = feet - np.asarray(state.pos)
            for k in range(CONFIG.horizon):
                def rhs(t, xx):
                    xx = xx.copy()
                    xx[2] = yaw  # rotation frozen at the measured yaw, as in the MPC
                    return physics_rhs(xx, forces[k], feet_rel, rz @ d_alpha, rz @ d_accel)
                sol = solve_ivp(rhs, (0, CONFIG.dt), x, rtol=1e-11, atol=1e-12)
                x = sol.y[:, -1]
                np.testing.assert_allclose(predicted[k], x, atol=1e-8)


def test_condensed_prediction_matches_rollout():
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        state = hover_state(0.7)
        feet = feet_under(state.pos, 0.7)
        A, B = mpc.continuous_dynamics(ROBOT, state.rpy[2], jnp.asarray(feet) - state.pos,
                                       jnp.zeros(3), jnp.zeros(3))
        Ad, Bd = mpc.discretize(A, B, CONFIG.dt)
        A_qp, B_qp = mpc.condense(Ad, Bd, CONFIG.horizon)
        U = rng.normal(0, 30, CONFIG.horizon * 12)
        X = A_qp @ mpc.state_vector(state) + B_qp @ U
        rollout = mpc.predict(ROBOT, CONFIG, state, feet, U.reshape(-1, 12))
        np.testing.assert_allclose(np.asarray(X).reshape(CONFIG.horizon, 13), rollout, atol=1e-10)


def solve_hover(d_alpha=(0, 0, 0), d_accel=(0, 0, 0), plan=None, yaw=0.0, config=EXACT):
    with jax.enable_x64(True):
        state = hover_state(yaw)
        command = mpc.Command(jnp.zeros(2), jnp.array(0.0), jnp.array(ROBOT.nominal_height))
        plan = np.ones((CONFIG.horizon, 4)) if plan is None else plan
        problem = mpc.build_qp(ROBOT, config, state, command, feet_under(state.pos, yaw), plan,
                               jnp.asarray(d_alpha, jnp.float64), jnp.asarray(d_accel, jnp.float64))
        x = qp.solve_piqp(problem)
        return np.asarray(mpc.first_forces(jnp.asarray(x))), state


def test_hover_forces_carry_the_weight():
    forces, _ = solve_hover()
    assert forces[:, 2].sum() == pytest.approx(ROBOT.weight, rel=1e-4)
    default, _ = solve_hover(config=CONFIG)
    assert default[:, 2].sum() == pytest.approx(ROBOT.weight, rel=1e-4)
    paper, _ = solve_hover(config=PAPER)
    assert 1.05 < paper[:, 2].sum() / ROBOT.weight < 1.15  # front-loaded, see above


@pytest.mark.parametrize("delta", [-3.0, 2.0, 5.0])
def test_vertical_compensation_lowers_vertical_force(delta):
    base, _ = solve_hover()
    comp, _ = solve_hover(d_accel=(0, 0, delta))
    drop = base[:, 2].sum() - comp[:, 2].sum()
    assert drop == pytest.approx(ROBOT.mass * delta, rel=1e-3)
    base, _ = solve_hover(config=CONFIG)
    comp, _ = solve_hover(d_accel=(0, 0, delta), config=CONFIG)
    drop = base[:, 2].sum() - comp[:, 2].sum()
    assert drop == pytest.approx(ROBOT.mass * delta, rel=1e-3)
    base, _ = solve_hover(config=PAPER)
    comp, _ = solve_hover(d_accel=(0, 0, delta), config=PAPER)
    drop = base[:, 2].sum() - comp[:, 2].sum()
    assert drop == pytest.approx(ROBOT.mass * delta, rel=0.15)


@pytest.mark.parametrize("config, tolerance", [(EXACT, 2e-3), (CONFIG, 2e-3), (PAPER, 0.3)])
@pytest.mark.parametrize("yaw", [0.0, 1.2])
@pytest.mark.parametrize("delta", [-4.0, 6.0])
def test_pitch_compensation_lowers_pitch_moment(delta, yaw, config, tolerance):
    # Exact with the support-force regularisation or a vanishing α; the paper's α‖U‖² front-loads
    # the moment response like the force response (here by about 26 %).
    def moment(forces, state):
        feet = feet_under(state.pos, yaw) - np.asarray(state.pos)
        return sum(np.cross(feet[i], forces[i]) for i in range(4))

    base_forces, state = solve_hover(yaw=yaw, config=config)
    comp_forces, _ = solve_hover(d_alpha=(0, delta, 0), yaw=yaw, config=config)
    c, s = np.cos(yaw), np.sin(yaw)
    rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    inertia_world = rz @ ROBOT.body_inertia @ rz.T
    expected_drop = inertia_world @ (rz @ np.array([0.0, delta, 0.0]))
    drop = moment(base_forces, state) - moment(comp_forces, state)
    np.testing.assert_allclose(drop, expected_drop, atol=tolerance * abs(expected_drop).max())


def test_swing_feet_get_no_force():
    plan = np.tile([1.0, 0.0, 0.0, 1.0], (CONFIG.horizon, 1))
    forces, _ = solve_hover(plan=plan)
    assert np.abs(forces[[1, 2]]).max() < 1e-6
    assert forces[[0, 3], 2].sum() == pytest.approx(ROBOT.weight, rel=2e-2)
    # Friction pyramid holds on the stance feet.
    assert np.all(np.abs(forces[[0, 3], :2]) <= CONFIG.mu * forces[[0, 3], 2:3] + 1e-6)


def test_reference_integrates_the_command():
    state = hover_state(0.3, jnp.float32)
    command = mpc.Command(jnp.array([1.0, 0.0]), jnp.array(2.0), jnp.array(0.3))
    ref = np.asarray(mpc.reference_trajectory(CONFIG, state, command))
    assert ref.shape == (CONFIG.horizon, 13)
    np.testing.assert_allclose(ref[:, 2], 0.3 + 2.0 * CONFIG.dt * np.arange(1, 11), rtol=1e-6)
    np.testing.assert_allclose(np.hypot(ref[:, 9], ref[:, 10]), 1.0, rtol=1e-6)
    np.testing.assert_allclose(ref[:, 5], 0.3)
    step = np.hypot(np.diff(ref[:, 3]), np.diff(ref[:, 4]))
    np.testing.assert_allclose(step, CONFIG.dt, rtol=1e-4)


def test_bad_config_is_rejected():
    with pytest.raises(ValueError, match="weights"):
        mpc.MPCConfig(weights=(1.0, 2.0))
    with pytest.raises(ValueError, match="mu"):
        mpc.MPCConfig(mu=-0.1)
