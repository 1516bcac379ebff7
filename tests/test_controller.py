"""The locomotion controller in the CPU loop, against MuJoCo's own contact forces and motion."""
import jax
import jax.extend
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rlmpc_jax import controller as ctl
from rlmpc_jax import deploy, estimator, mpc, observation, qp, robots, scene, twin


def run(**fields):
    return deploy.run(deploy.DeployArgs(**fields, progress=False))


@pytest.fixture(scope="module")
def trot_piqp():
    return run(robot="a1", gait="trot", vx=0.5, ramp_s=0.5, duration=3.0, qp="piqp",
               estimator="truth")


def test_stance_forces_reach_the_ground():
    """Standing: the ground reaction MuJoCo measures at each foot equals the MPC's force."""
    summary, series = run(robot="go1", gait="stand", duration=1.5)
    assert not summary["fell"]
    late = series["time"] > 1.0
    measured = series["contact_forces"][late].mean(0)
    planned = series["mpc_forces"][late].mean(0)
    np.testing.assert_allclose(measured, planned, atol=2.0)  # N, every foot and axis
    weight = robots.get("go1").weight
    assert measured[:, 2].sum() == pytest.approx(weight, rel=0.02)


def test_a1_trots_at_the_commanded_speed(trot_piqp):
    summary, series = trot_piqp
    assert not summary["fell"]
    assert abs(summary["mean_vx_body"] - 0.5) < 0.1
    assert abs(summary["height_mean"] - summary["nominal_height"]) < 0.03
    # Diagonal pairs alternate: FR with RL, FL with RR.
    planned = series["planned_contacts"]
    np.testing.assert_array_equal(planned[:, 0], planned[:, 3])
    np.testing.assert_array_equal(planned[:, 1], planned[:, 2])
    assert np.all(planned[:, 0] != planned[:, 1])
    # Swing feet lift clear of the ground: the feet leave it (contacts open) in swing phases.
    actual = series["actual_contacts"][series["time"] > 1.0]
    swing = planned[series["time"] > 1.0] < 0.5
    assert actual[swing].mean() < 0.2
    assert actual[~swing].mean() > 0.8


def test_admm_backend_matches_piqp(trot_piqp):
    piqp_summary, _ = trot_piqp
    summary, _ = run(robot="a1", gait="trot", vx=0.5, ramp_s=0.5, duration=3.0, qp="admm",
                     estimator="truth")
    assert not summary["fell"]
    assert abs(summary["mean_vx_body"] - piqp_summary["mean_vx_body"]) < 0.05


def test_kalman_estimator_keeps_the_robot_up():
    summary, series = run(robot="a1", gait="trot", vx=0.5, ramp_s=0.5, duration=3.0,
                          estimator="kalman")
    assert not summary["fell"]
    late = series["time"] > 1.0
    vel_err = series["estimated_vel"][late] - series["base_vel_world"][late]
    # m/s, against ground truth: 0.032 measured, 0.041 with full trust in every planned stance
    # (KalmanConfig.suspect_scale=0: the touchdown and lift-off instants count as firmly as
    # mid-stance).
    assert np.sqrt(np.mean(vel_err**2)) < 0.036
    pos_err = series["estimated_pos"][late] - series["base_pos"][late]
    assert np.abs(pos_err[:, 2]).max() < 0.03
    # The filter's position and velocity agree: the stance feet's centres roll forward in the
    # prediction (held still, the position advanced 3 % slower than the velocity said at 0.5 m/s).
    t = series["time"][late]
    pos_rate = ((series["estimated_pos"][late][-1, 0] - series["estimated_pos"][late][0, 0])
                / (t[-1] - t[0]))
    assert abs(pos_rate - series["estimated_vel"][late][:, 0].mean()) < 0.006  # 0.016 without


def test_contact_trust_ramps_over_the_stance_ends():
    trust = estimator.contact_trust(jnp.array([0.0, 0.1, 0.5, 0.9, 0.99]))
    np.testing.assert_allclose(trust, [0.0, 0.5, 1.0, 0.5, 0.05], atol=1e-6)


def test_controller_vmaps_with_admm():
    """The controller the MJX env will vmap: batched equals unbatched."""
    robot = robots.get("a1")
    config = ctl.ControllerConfig()
    model = scene.build_model(robot)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    qpos = []
    for _ in range(3):
        data.qpos[:3] = [0, 0, robot.nominal_height + rng.uniform(-0.01, 0.01)]
        data.qpos[3:7] = [1, 0, 0, 0]
        data.qpos[7:] = robot.nominal_q + rng.uniform(-0.05, 0.05, 12)
        qpos.append(data.qpos.astype(np.float32).copy())
    qpos = jnp.asarray(np.stack(qpos))
    qvel = jnp.zeros((3, 18), jnp.float32)
    command = mpc.Command(jnp.array([0.5, 0.0]), jnp.array(0.0), jnp.array(robot.nominal_height))
    solver = qp.admm_solver()

    def one(qpos, qvel):
        e = estimator.truth(qpos, qvel)
        state = ctl.init_state(robot, config, e, solver)
        state = ctl.mpc_update(robot, config, state, e, command, ctl.Action.zeros(), solver)
        tau, state = ctl.low_level(robot, config, state, e)
        return tau, state.forces

    batched_tau, batched_forces = jax.jit(jax.vmap(one))(qpos, qvel)
    for i in range(3):
        tau, forces = jax.jit(one)(qpos[i], qvel[i])
        np.testing.assert_allclose(batched_tau[i], tau, rtol=1e-4, atol=1e-3)
        np.testing.assert_allclose(batched_forces[i], forces, rtol=1e-4, atol=1e-2)
    assert float(batched_forces[:, :, 2].sum(-1).mean()) == pytest.approx(robot.weight, rel=0.2)


def _standing_estimate(robot, lift):
    """The robot at its nominal stance, raised by `lift` (m): trunk and feet alike."""
    return ctl.Estimate(pos=jnp.array([0.0, 0.0, robot.nominal_height + lift], jnp.float32),
                        rot=jnp.eye(3, dtype=jnp.float32), rpy=jnp.zeros(3, jnp.float32),
                        vel=jnp.zeros(3, jnp.float32), omega=jnp.zeros(3, jnp.float32),
                        q=jnp.asarray(robot.nominal_q, jnp.float32), qd=jnp.zeros(12, jnp.float32))


def test_stance_ground_height_from_the_stance_feet():
    robot = robots.get("a1")
    feet = jnp.array([[0.2, 0.1, 0.15], [0.2, -0.1, 0.17], [-0.2, 0.1, 0.02], [-0.2, -0.1, 0.04]])
    in_stance = jnp.array([True, False, True, False])
    ground = ctl.stance_ground_height(robot, feet, in_stance, jnp.asarray(-1.0))
    assert float(ground) == pytest.approx((0.15 + 0.02) / 2 - robot.foot_radius, abs=1e-6)
    # In flight (no foot in stance) the previous estimate is held.
    held = ctl.stance_ground_height(robot, feet, jnp.zeros(4, bool), jnp.asarray(0.3))
    assert float(held) == pytest.approx(0.3)


@pytest.mark.parametrize("follow", [False, True])
def test_standing_on_a_raised_floor(follow):
    """The robot stands in its nominal pose on ground 0.2 m above the world floor. Following the
    ground from its stance feet, the MPC holds its weight with the footholds on that ground;
    referred to the world floor, it sees itself 0.2 m too high and lets itself drop."""
    robot = robots.get("a1")
    lift = 0.2
    config = ctl.ControllerConfig(gait="stand", ground_from_stance_feet=follow)
    estimate = _standing_estimate(robot, lift)
    command = mpc.Command(jnp.zeros(2), jnp.asarray(0.0), jnp.asarray(robot.nominal_height))
    solver = qp.piqp_solver()
    state = ctl.init_state(robot, config, estimate, solver)
    state = ctl.mpc_update(robot, config, state, estimate, command, ctl.Action.zeros(), solver)
    feet_z = ctl.feet_world(robot, estimate)[:, 2]
    total_fz = float(state.forces[:, 2].sum())
    if follow:
        assert float(state.ground_height) == pytest.approx(float(feet_z.mean()) - robot.foot_radius,
                                                           abs=1e-5)
        np.testing.assert_allclose(state.footholds[:, 2], state.ground_height + robot.foot_radius,
                                   atol=1e-5)
        # The nominal pose stands at about the nominal height above its feet.
        assert total_fz == pytest.approx(robot.weight, rel=0.1)
    else:
        assert float(state.ground_height) == 0.0
        np.testing.assert_allclose(state.footholds[:, 2], robot.foot_radius, atol=1e-6)
        assert total_fz < 0.5 * robot.weight


def _dot_precisions(jaxpr):
    """Precision of every dot_general in a closed jaxpr, sub-jaxprs (loops, conds) included."""
    found = []
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "dot_general":
            found.append(eqn.params["precision"])
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            found += _dot_precisions(sub)
    return found


def test_controller_matrix_products_are_full_float32():
    """Every matrix product of the controller (state, QP build, ADMM, leg control, observation) is
    traced at HIGHEST:
    JAX's default is TensorFloat32 on recent NVIDIA GPUs, which left the ADMM 1.3e-2 off PIQP in
    median on an H200 against 8e-5 on the CPU. The structure is checked here, on any device."""
    robot = robots.get("a1")
    config = ctl.ControllerConfig()
    e = _standing_estimate(robot, 0.0)
    command = mpc.Command(jnp.array([0.5, 0.0]), jnp.array(0.0), jnp.array(robot.nominal_height))
    solver = qp.admm_solver()

    def one(qpos, qvel):
        e = estimator.truth(qpos, qvel)
        state = ctl.init_state(robot, config, e, solver)
        state = ctl.mpc_update(robot, config, state, e, command, ctl.Action.zeros(), solver)
        tau, state = ctl.low_level(robot, config, state, e)
        obs = observation.frame(robot, e, state, command, jnp.ones(4), jnp.zeros(ctl.ACTION_SIZE))
        return tau, state.forces, obs

    qpos = jnp.concatenate([e.pos, jnp.array([1.0, 0, 0, 0]), e.q])
    precisions = _dot_precisions(jax.make_jaxpr(one)(qpos, jnp.zeros(18)).jaxpr)
    assert len(precisions) > 20
    highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
    assert all(p == highest for p in precisions), set(map(str, precisions))
    # The switch is local: outside the controller JAX's default is left as it was.
    outside = _dot_precisions(jax.make_jaxpr(lambda a: a @ a)(jnp.eye(3)).jaxpr)
    assert outside == [None]


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_sensors_from_state_match_mujoco_sensors(name):
    """The IMU the MJX env computes (estimator.sensors_from_state) against MuJoCo's own
    framequat, gyro and accelerometer sensors of the model, on a tumbling, actuated robot."""
    robot = robots.get(name)
    model = scene.build_model(robot)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    data.qpos[2] = robot.nominal_height + 0.1
    quat = np.array([0.98, 0.1, -0.1, 0.12])
    data.qpos[3:7] = quat / np.linalg.norm(quat)
    data.qpos[7:] = robot.nominal_q
    data.qvel[:] = rng.normal(0.0, 1.0, 18)
    data.ctrl[:] = rng.normal(0.0, 5.0, 12)
    for _ in range(3):
        mujoco.mj_step(model, data)
    mujoco.mj_forward(model, data)  # sensors, qacc and the state at one instant
    adr = {n: model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, n)]
           for n in ("trunk_quat", "trunk_gyro", "trunk_acc")}
    ours = estimator.sensors_from_state(jnp.asarray(data.qpos, jnp.float32),
                                        jnp.asarray(data.qvel, jnp.float32),
                                        jnp.asarray(data.qacc, jnp.float32))
    np.testing.assert_allclose(ours.quat, data.sensordata[adr["trunk_quat"]:][:4], atol=1e-6)
    np.testing.assert_allclose(ours.gyro, data.sensordata[adr["trunk_gyro"]:][:3], atol=1e-5)
    np.testing.assert_allclose(ours.accel, data.sensordata[adr["trunk_acc"]:][:3], atol=1e-3)
    assert np.linalg.norm(ours.accel) > 1.0  # not a trivial state


def test_mpc_reference_starts_one_period_ahead_of_the_measurement():
    """The QP's first reference point is v·dt ahead of where the robot is (not 2·v·dt): the QP that
    mpc_update solves equals build_qp with the reference started at the measured COM and yaw."""
    robot = robots.get("a1")
    config = ctl.ControllerConfig(gait="trot")
    qpos = np.zeros(19, np.float32)
    qpos[2], qpos[3], qpos[7:] = robot.nominal_height, 1.0, robot.nominal_q
    est = estimator.truth(jnp.asarray(qpos), jnp.zeros(18, jnp.float32))
    command = mpc.Command(jnp.array([1.0, 0.3], jnp.float32), jnp.float32(0.8),
                          jnp.float32(robot.nominal_height))
    seen = {}

    def capture(problem, warm):
        seen["qp"] = problem
        return jnp.zeros_like(problem.g), warm

    solver = qp.QPSolver("capture", qp.admm_solver().init, capture)
    state = ctl.init_state(robot, config, est, solver)
    after = ctl.mpc_update(robot, config, state, est, command, ctl.Action.zeros(), solver)
    com = est.pos + est.rot @ jnp.asarray(robot.com_offset, jnp.float32)
    plan = after.contact_plan  # the plan mpc_update used
    feet = ctl.feet_world(robot, est)
    lever = jnp.where(plan[0][:, None] > 0.5, feet, after.footholds)
    body = mpc.BodyState(est.rpy, com, est.omega, est.vel)
    com_command = command._replace(height=command.height + robot.com_offset[2])
    expected = mpc.build_qp(robot, config.mpc, body, com_command, lever, plan, jnp.zeros(3),
                            jnp.zeros(3), ref_xy0=com[:2], ref_yaw0=est.rpy[2])
    np.testing.assert_allclose(seen["qp"].g, expected.g, rtol=1e-5, atol=1e-4)
    # and the reference for the next tick is one period on
    dt = config.mpc.dt
    np.testing.assert_allclose(after.ref_xy, com[:2] + dt * np.array([1.0, 0.3]), atol=1e-6)
    np.testing.assert_allclose(after.ref_yaw, est.rpy[2] + 0.8 * dt, atol=1e-6)


@pytest.fixture(scope="module")
def uncertainty_env():
    from rlmpc_jax import envs

    return envs.make("uncertainty")


def test_training_and_the_cpu_loop_run_one_admm_setting(uncertainty_env):
    """The MJX env (training) and the CPU loop's qp=admm solve with the same ADMM, from one
    constant (controller.MPC_ADMM), and both shift the warm start by one MPC step."""
    robot = robots.get("a1")
    env = uncertainty_env
    assert env.env_config.admm_iters == ctl.MPC_ADMM.iters
    assert env._solver.settings is ctl.MPC_ADMM
    qpos0 = np.concatenate([[0.0, 0.0, robot.nominal_height, 1.0, 0.0, 0.0, 0.0],
                            robot.nominal_q]).astype(np.float32)
    loop = deploy.Loop(robot, ctl.ControllerConfig(), "truth", "admm", qpos0, [])
    assert loop.solver.settings is ctl.MPC_ADMM
    assert loop.solver.shift is env._solver.shift is qp.shift_warm_start


def test_mpc_update_starts_the_admm_from_its_last_solution_shifted():
    """mpc_update hands the ADMM its previous solution shifted by one MPC step: its solution is
    solve_admm's from the shifted start, not the unshifted one's (told apart at 10 iterations,
    where the start still shows), and with MPC_ADMM it is within the open-loop bounds of PIQP's
    (float64) on the same QP (relative error <= 1e-2, violation <= 0.5 N)."""
    import dataclasses

    robot = robots.get("a1")
    config = ctl.ControllerConfig(gait="trot")
    est = _standing_estimate(robot, 0.0)._replace(vel=jnp.array([0.4, 0.0, 0.0], jnp.float32))
    command = mpc.Command(jnp.array([0.5, 0.0]), jnp.array(0.3), jnp.array(robot.nominal_height))
    solver = qp.admm_solver(ctl.MPC_ADMM)
    state = ctl.init_state(robot, config, est, solver)
    state = ctl.mpc_update(robot, config, state, est, command, ctl.Action.zeros(), solver)
    leg_control = jax.jit(lambda s: ctl.low_level(robot, config, s, est)[1])
    for _ in range(config.substeps):  # one MPC period: the next segment of the gait
        state = leg_control(state)
    seen = {}

    def capture(problem, warm):
        seen["qp"] = problem
        return jnp.zeros_like(problem.g), warm

    ctl.mpc_update(robot, config, state, est, command, ctl.Action.zeros(),
                   qp.QPSolver("capture", solver.init, capture))
    problem = seen["qp"]
    few = dataclasses.replace(ctl.MPC_ADMM, iters=10)
    x_few = np.asarray(ctl.mpc_update(robot, config, state, est, command, ctl.Action.zeros(),
                                      qp.admm_solver(few)).warm_start.x)
    shifted, _ = qp.solve_admm(problem, settings=few, warm_start=qp.shift_warm_start(
        state.warm_start, config.mpc.horizon))
    unshifted, _ = qp.solve_admm(problem, warm_start=state.warm_start, settings=few)
    np.testing.assert_allclose(x_few, shifted, rtol=0, atol=1e-3)
    assert np.abs(x_few - np.asarray(unshifted)).max() > 0.1  # N
    after = ctl.mpc_update(robot, config, state, est, command, ctl.Action.zeros(), solver)
    x = np.asarray(after.warm_start.x)
    ref = qp.solve_piqp(qp.DenseQP(*(np.asarray(a, np.float64) for a in problem)))
    assert np.linalg.norm(x - ref) / np.linalg.norm(ref) < 1e-2
    assert float(qp.constraint_violation(problem, jnp.asarray(x))) < 0.5


def test_mjx_physics_step_is_full_float32(uncertainty_env):
    """The MJX env's physics step traces its matrix products at HIGHEST, as the controller (JAX's
    default would run them in TensorFloat32 on an H100/H200, MuJoCo C runs float64)."""
    from mujoco import mjx

    env = uncertainty_env
    data = mjx.make_data(env.mjx_model)
    precisions = _dot_precisions(jax.make_jaxpr(env._mjx_step)(env.mjx_model, data).jaxpr)
    assert len(precisions) > 10
    highest = (jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)
    assert all(p == highest for p in precisions), set(map(str, precisions))
    plain = _dot_precisions(jax.make_jaxpr(mjx.step)(env.mjx_model, data).jaxpr)
    assert highest not in plain  # the switch is what makes the difference


def test_both_loops_step_with_one_plant_solver(uncertainty_env):
    """MuJoCo C (the CPU loop's scene) and MJX (the env) run MuJoCo's solver at the same
    iterations and line-search iterations, scene.SOLVER_ITERATIONS / LS_ITERATIONS (before,
    the MJCF's 4/8 against the env's 2/6)."""
    robot = robots.get("a1")
    sim = deploy.build_sim(robot, twin.get("ideal"), scene.TerrainConfig(),
                           scene.Payload(), None)
    cpu = (sim.model.opt.iterations, sim.model.opt.ls_iterations)
    mjx_model = uncertainty_env.mjx_model
    assert cpu == (scene.SOLVER_ITERATIONS, scene.LS_ITERATIONS)
    assert (int(mjx_model.opt.iterations), int(mjx_model.opt.ls_iterations)) == cpu
    # stairs, payload: every scene alike
    stairs = scene.build_model(robot, scene.TerrainConfig(kind="stairs"), scene.Payload(mass=2.0))
    assert (stairs.opt.iterations, stairs.opt.ls_iterations) == cpu
