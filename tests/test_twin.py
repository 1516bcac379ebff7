"""The robot twin (rlmpc_jax.twin): drives, latency, the nominal model, sensors; both loops."""
import functools
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import deploy, envs, robots, scene, twin

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENVELOPE = twin.TwinConfig(name="envelope only", motor_envelope=True)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_envelope_full_peak_at_stall_and_nothing_at_no_load_speed(name):
    robot = robots.get(name)
    motor = robot.motor
    peak, no_load = np.asarray(motor.peak_torque), np.asarray(motor.no_load_speed)
    big = jnp.asarray(10 * peak, jnp.float32)
    at_stall = twin.motor_torque(robot, ENVELOPE, big, jnp.zeros(12))
    np.testing.assert_allclose(at_stall, peak, rtol=1e-6)
    np.testing.assert_allclose(twin.motor_torque(robot, ENVELOPE, -big, jnp.zeros(12)), -peak,
                               rtol=1e-6)
    # Driving at the no-load speed: about nothing; braking there: the full peak.
    at_no_load = twin.motor_torque(robot, ENVELOPE, big, jnp.asarray(no_load, jnp.float32))
    np.testing.assert_allclose(at_no_load, 0.0, atol=1e-4 * peak.max())
    braking = twin.motor_torque(robot, ENVELOPE, -big, jnp.asarray(no_load, jnp.float32))
    np.testing.assert_allclose(braking, -peak, rtol=1e-6)
    # Half the no-load speed: half the peak (the line from stall, Isaac Lab's DC-motor shape).
    half = twin.motor_torque(robot, ENVELOPE, big, jnp.asarray(0.5 * no_load, jnp.float32))
    np.testing.assert_allclose(half, 0.5 * peak, rtol=1e-5)
    # Beyond the no-load speed the motor cannot drive, nor is it forced to brake.
    beyond = twin.motor_torque(robot, ENVELOPE, big, jnp.asarray(1.5 * no_load, jnp.float32))
    np.testing.assert_allclose(beyond, 0.0, atol=1e-6)
    small = twin.motor_torque(robot, ENVELOPE, jnp.full(12, 0.1),
                              jnp.asarray(0.2 * no_load, jnp.float32))
    np.testing.assert_allclose(small, 0.1, rtol=1e-6)  # inside the envelope: untouched


def test_go1_knee_differs_from_its_hip_and_thigh():
    motor = robots.get("go1").motor
    assert motor.peak_torque[2] == pytest.approx(1.5 * motor.peak_torque[0])
    assert motor.no_load_speed[2] == pytest.approx(motor.no_load_speed[0] / 1.5, rel=1e-3)
    assert motor.armature[2] > motor.armature[0]


def test_motor_strength_scales_the_peak():
    robot = robots.get("a1")
    weak = twin.TwinConfig(name="weak", motor_strength=0.8)
    out = twin.motor_torque(robot, weak, jnp.full(12, 100.0), jnp.zeros(12))
    np.testing.assert_allclose(out, 0.8 * 33.5, rtol=1e-6)


def test_motor_strength_acts_at_stall_in_mujoco_c_and_mjx():
    """At stall a command far above the rated torque, and one at it (the leg controller's clip),
    gives the actuators strength × the rated stall torque in MuJoCo C (deploy's scene) and in MJX
    (the env's): nothing clips after the twin's envelope. The ideal plant keeps the MJCF's clip
    at the rated torque, and robot.torque_limits stays the rated one."""
    import dataclasses

    import mujoco
    from mujoco import mjx

    robot = robots.get("a1")
    rated = np.asarray(robot.motor.peak_torque)
    np.testing.assert_array_equal(robot.torque_limits, 33.5)
    env = envs.make("running", twin="realistic")
    acts = [mujoco.mj_name2id(env.mj_model, mujoco.mjtObj.mjOBJ_ACTUATOR, j)
            for j in robots.JOINT_NAMES]
    mjx_forward = jax.jit(mjx.forward)

    def forces_c(plant, ctrl):
        sim = deploy.build_sim(robot, plant, scene.TerrainConfig(), None, None)
        sim.data.ctrl[acts] = ctrl
        mujoco.mj_forward(sim.model, sim.data)
        assert not sim.data.qvel.any()  # stall
        return sim.data.actuator_force[acts]

    def forces_mjx(ctrl):
        data = mjx.make_data(env.mjx_model)
        data = data.replace(qpos=jnp.asarray(env.mj_model.qpos0, jnp.float32),
                            ctrl=data.ctrl.at[np.array(acts)].set(ctrl))
        return np.asarray(mjx_forward(env.mjx_model, data).actuator_force)[acts]

    for strength in (1.0, 1.2):
        plant = dataclasses.replace(twin.REALISTIC, motor_strength=strength)
        for command in (10.0 * rated, rated):
            tau = twin.motor_torque(robot, plant, jnp.asarray(command, jnp.float32),
                                    jnp.zeros(12))
            # The env's twin runs a drawn strength (randomisation): plant_torque's path.
            plant_state = twin.plant_init(twin.REALISTIC, None, draw=twin.fixed_draw(plant))
            for _ in range(2):  # through the one-step torque delay
                drawn, plant_state = twin.plant_torque(robot, twin.REALISTIC, plant_state,
                                                       jnp.asarray(command, jnp.float32),
                                                       jnp.zeros(12))
            np.testing.assert_allclose(drawn, tau)
            np.testing.assert_allclose(forces_c(plant, np.asarray(tau)), strength * rated,
                                       rtol=1e-6)
            np.testing.assert_allclose(forces_mjx(drawn), strength * rated, rtol=1e-6)
    ideal = forces_c(twin.TwinConfig(), 10.0 * rated)
    np.testing.assert_allclose(ideal, rated, rtol=1e-12)


@pytest.mark.parametrize("k", [0, 1, 3])
def test_torque_delay_shifts_the_applied_torque_by_exactly_k_steps(k):
    robot = robots.get("a1")
    config = twin.TwinConfig(name="delay", torque_delay_steps=k)
    est = None
    plant = twin.plant_init(config, est)
    commands = np.random.default_rng(0).uniform(-20, 20, (12, 12)).astype(np.float32)
    applied = []
    for tau in commands:
        out, plant = twin.plant_torque(robot, config, plant, jnp.asarray(tau), jnp.zeros(12))
        applied.append(np.asarray(out))
    applied = np.array(applied)
    np.testing.assert_array_equal(applied[k:], commands[:len(commands) - k])
    np.testing.assert_array_equal(applied[:k], 0.0)


def test_sensor_delays_and_quantisation():
    config = twin.TwinConfig(name="sensors", imu_delay_steps=2, encoder_delay_steps=1,
                             encoder_resolution=0.01)
    plant = twin.plant_init(config, None, jnp.zeros(34))
    zeros = jnp.zeros(34)
    seen = []
    for i in range(1, 6):
        vec = jnp.full(34, float(i)).at[10:22].set(i + 0.0123)
        out, plant = twin.corrupt_sensors(config, plant, vec, zeros, zeros, zeros, 0.001)
        seen.append(np.asarray(out))
    seen = np.array(seen)
    np.testing.assert_array_equal(seen[:, 0], [0, 0, 1, 2, 3])        # IMU: 2 steps old
    np.testing.assert_array_equal(seen[:, 30], [0, 1, 2, 3, 4])       # joint rates: 1 step old
    np.testing.assert_allclose(seen[1:, 10], [1.01, 2.01, 3.01, 4.01], atol=1e-6)  # quantised


def test_bias_walk_moves_only_the_gyro_and_accelerometer():
    config = twin.REALISTIC
    std = twin.bias_walk_std(config, 0.001)
    assert np.all(std[4:10] > 0) and np.all(std[:4] == 0) and np.all(std[10:] == 0)


def test_capture_step():
    assert twin.capture_step(twin.TwinConfig(), 30) == 0
    assert twin.capture_step(twin.REALISTIC, 30) == 30 - twin.REALISTIC.compute_delay_steps
    with pytest.raises(ValueError, match="compute_delay_steps=29 must be below"):
        twin.capture_step(twin.TwinConfig(compute_delay_steps=29), 20)


def test_nominal_model_is_what_a_roboticist_types_in():
    exact, nominal = robots.get("a1"), robots.nominal_model("a1")
    assert nominal.mass == 12.0 and exact.mass == pytest.approx(12.453)
    np.testing.assert_array_equal(nominal.com_offset, 0.0)
    np.testing.assert_allclose(np.diag(nominal.body_inertia), (0.0792, 0.2085, 0.2265))
    # Everything else is the robot's own.
    np.testing.assert_array_equal(nominal.hip_offsets, exact.hip_offsets)
    np.testing.assert_array_equal(nominal.link_masses, exact.link_masses)
    assert twin.controller_robot(exact, twin.REALISTIC) is nominal
    assert twin.controller_robot(exact, twin.TwinConfig()) is exact


@pytest.mark.parametrize("kwargs, message", [
    (dict(motor_strength=0.0), r"twin.motor_strength=0.0 outside the allowed range \[0.1, 2\]"),
    (dict(torque_delay_steps=-1), r"twin.torque_delay_steps=-1"),
    (dict(compute_delay_steps=2.5), r"twin.compute_delay_steps=2.5"),
    (dict(mpc_model="guess"), r"twin.mpc_model='guess'.*exact, nominal"),
    (dict(gyro_bias_walk=-1e-3), r"twin.gyro_bias_walk=-0.001"),
])
def test_bad_twin_values_are_refused_in_one_line(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        twin.TwinConfig(**kwargs)
    assert "\n" not in str(err.value)


def test_unknown_twin_names_are_refused():
    with pytest.raises(ValueError, match="twin='real'.*ideal, realistic"):
        twin.get("real")
    with pytest.raises(ValueError, match="twin=.real. unknown; allowed: ideal, realistic"):
        deploy.parse_args(["twin=real"])
    with pytest.raises(ValueError, match="twin='real'"):
        envs.EnvConfig(twin="real")


def test_drive_train_sets_the_scene():
    robot = robots.get("aliengo")
    model = twin.apply_to_model(scene.build_model(robot), robot, twin.REALISTIC)
    np.testing.assert_allclose(model.dof_frictionloss[6:18], robot.motor.frictionloss)
    np.testing.assert_allclose(model.dof_armature[6:18], robot.motor.armature)
    ideal = twin.apply_to_model(scene.build_model(robot), robot, twin.TwinConfig())
    assert np.all(ideal.dof_frictionloss == 0.0)


def test_ideal_twin_reproduces_a_committed_row():
    """twin=ideal is the plant of the committed tables: one committed CPU-loop run, replayed.

    Bit-exact only on the machine that made the table: XLA's float32 CPU kernels round by the
    CPU (and by the intra-op thread pool), and over a 10-s run at 2.6 m/s that moves the mean
    speed and the distance by up to 1.2e-3 (relative; seeds 0-2 of this row replayed on a second
    machine, with and without one intra-op thread). The tolerance, 3e-3, is below what the
    smallest departure from the ideal plant does to this run (one 1-ms torque delay: +1.5e-2;
    the drive train: -1.9e-2; 4-ms compute delay's first step: -7.7e-3; 2 % weaker motors:
    +4.6e-3 on the mean speed); that the plant is the ideal one is checked exactly first."""
    rows = json.loads((ROOT / "results/paper/running.json").read_text())["rows"]
    run = next(r for r in rows if r["controller"] == "baseline" and r["seed"] == 0)
    argv = [a for a in run["argv"] if not a.startswith(("out=", "log=", "progress="))]
    args = deploy.parse_args(argv + ["progress=false", "twin=ideal"])
    plant = deploy.run_twin(args)
    assert twin.is_ideal(plant)
    a1 = robots.get("a1")
    bare = scene.build_model(a1)
    built = twin.apply_to_model(scene.build_model(a1), a1, plant)
    for field in ("dof_armature", "dof_damping", "dof_frictionloss", "body_mass", "body_ipos",
                  "body_inertia", "actuator_gainprm", "actuator_ctrlrange"):
        np.testing.assert_array_equal(getattr(built, field), getattr(bare, field), err_msg=field)
    summary, _ = deploy.run(args)
    assert summary["fell"] == run["fell"]
    for key in ("mean_vx_body", "distance_m"):
        assert summary[key] == pytest.approx(run[key], rel=3e-3), key


def test_twin_mjx_follows_the_cpu_loop():
    """On twin=realistic, trotting at 1 m/s for 5 s: MJX + ADMM against MuJoCo C + PIQP."""
    env = envs.make("uncertainty", command_mode="constant", vx_range=(1.0, 1.0),
                    vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), disturbances=False,
                    payload_max_kg=0.0, reset_noise=0.0, twin="realistic")
    assert env.ctl_robot.model == "nominal"
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))

    def rollout(state, _):
        state = step(state, jnp.zeros(env.action_size))
        return state, (state.metrics["vx"], state.done)

    _, (vx, done) = jax.lax.scan(rollout, state, None, length=int(round(5.0 / 0.03)))
    assert not np.asarray(done).any()
    mjx_mean = float(np.asarray(vx)[int(1.0 / 0.03):].mean())
    summary, _ = deploy.run(deploy.DeployArgs(robot="a1", gait="trot", vx=1.0, ramp_s=0.0,
                                              duration=5.0, qp="piqp", progress=False,
                                              twin="realistic"))
    assert not summary["fell"] and summary["twin"]["mpc_model"] == "nominal"
    assert abs(mjx_mean - summary["mean_vx_body"]) < 0.05, (mjx_mean, summary["mean_vx_body"])


@pytest.mark.parametrize("name", ["kalman", "kalman_uneven"])
def test_twin_traces_with_the_kalman_filter(name):
    """estimator=kalman(_uneven) on the twin: the sensor model's delay line and biases ride in
    the state."""
    env = envs.make("uncertainty", estimator=name, twin="realistic")
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert state.info["episode"].plant.sensor_line.shape == (twin.REALISTIC.sensor_delay_steps, 34)
    out = jax.eval_shape(env.step, state, jnp.zeros(env.action_size))
    assert out.info["episode"].plant.bias.shape == (34,)


# --- Domain randomisation (twin.RandomizeConfig, QuadrupedEnv.randomization) ------------------
@pytest.mark.parametrize("kwargs, message", [
    (dict(friction=(0.0, 1.0)), r"randomize.friction=0.0 outside the allowed range \[0.05, 3\]"),
    (dict(motor_strength=(1.2, 0.8)), r"randomize.motor_strength=\(1.2, 0.8\): low > high"),
    (dict(compute_delay_steps=(1.5, 3)), r"randomize.compute_delay_steps=\(1.5, 3\) must be whole"),
    (dict(com_shift=(0.01, 0.01)), r"randomize.com_shift=\(0.01, 0.01\) must be 3 numbers"),
    (dict(trunk_mass_kg=(-5.0, 1.0)), r"randomize.trunk_mass_kg=-5.0 outside"),
])
def test_bad_randomisation_ranges_are_refused_in_one_line(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        twin.RandomizeConfig(enabled=True, **kwargs)
    assert "\n" not in str(err.value)


def test_randomisation_needs_the_twin_and_known_keys():
    with pytest.raises(ValueError, match="randomize.enabled=true with twin=ideal"):
        envs.EnvConfig(randomize={"enabled": True})
    with pytest.raises(ValueError, match="randomize.mass unknown; allowed: com_shift"):
        envs.EnvConfig(twin="realistic", randomize={"enabled": True, "mass": [0, 1]})
    config = envs.EnvConfig(twin="realistic", randomize={"enabled": True, "friction": [0.3, 0.5]})
    assert config.randomize.friction == (0.3, 0.5)


def test_episode_draws_are_reproducible_and_in_range():
    r = twin.RandomizeConfig(enabled=True)
    draws = [twin.draw_episode(twin.REALISTIC, r, jax.random.PRNGKey(k)) for k in range(40)]
    again = twin.draw_episode(twin.REALISTIC, r, jax.random.PRNGKey(3))
    assert all(np.array_equal(a, b) for a, b in zip(draws[3], again))
    strengths = np.array([d.motor_strength for d in draws])
    delays = np.array([d.compute_delay for d in draws])
    assert strengths.min() >= 0.9 and strengths.max() <= 1.1 and len(set(strengths)) == 40
    assert set(delays) <= set(range(2, 9)) and len(set(delays)) > 3
    fixed = twin.draw_episode(twin.REALISTIC, twin.RandomizeConfig(), jax.random.PRNGKey(0))
    assert float(fixed.motor_strength) == 1.0 and int(fixed.compute_delay) == 4


@functools.lru_cache(maxsize=None)
def _randomised_env():
    r = twin.RandomizeConfig(enabled=True)
    env = envs.make("uncertainty", twin="realistic", randomize=r)
    return env, jax.jit(jax.vmap(env.reset))


def _reset_bodies(keys):
    """(friction (B,), trunk_mass_kg (B,), com_shift (B, 3)) the reset of the keys (B, 2) drew."""
    body = _randomised_env()[1](keys).info["episode"].plant.body
    return tuple(np.asarray(v) for v in body)


def test_body_draws_follow_the_seed_and_the_env_index_and_change_at_each_reset():
    """The episode's friction, trunk mass and COM come from the env's reset key: training's
    keys (ppo_loop.env_keys) give env i the same key whatever the device count (devices=1 and
    devices=2 draw the same per global env index), other seeds other keys; a reset with a new
    key draws anew, and an env's draw does not depend on its place in the batch."""
    from rlmpc_jax import ppo_loop

    n = 4
    key_env = ppo_loop.seed_keys(0)[2]
    one, two = ppo_loop.env_keys(key_env, n, 1), ppo_loop.env_keys(key_env, n, 2)
    assert one.shape == (1, n, 2) and two.shape == (2, n // 2, 2)
    np.testing.assert_array_equal(one.reshape(n, 2), two.reshape(n, 2))
    other_seed = ppo_loop.env_keys(ppo_loop.seed_keys(1)[2], n, 1).reshape(n, 2)
    keys = one.reshape(n, 2)
    drawn = _reset_bodies(keys)
    r = twin.RandomizeConfig(enabled=True)
    assert len(set(drawn[0])) == n and len(set(drawn[1])) == n
    assert r.friction[0] <= drawn[0].min() and drawn[0].max() <= r.friction[1]
    assert r.trunk_mass_kg[0] <= drawn[1].min() and drawn[1].max() <= r.trunk_mass_kg[1]
    assert np.all(np.abs(drawn[2]) <= np.asarray(r.com_shift))
    # The second device's half of the batch, alone in the batch's first places: the same draws.
    halves = np.concatenate([two[1], two[0]])
    swapped = _reset_bodies(halves)
    for a, b in zip(drawn, swapped):
        np.testing.assert_array_equal(np.concatenate([a[n // 2:], a[:n // 2]]), b)
    # Another seed, and the keys the auto-reset hands a finished episode: other draws.
    for fresh in (other_seed, jax.vmap(lambda k: jax.random.split(k)[1])(keys)):
        again = _reset_bodies(fresh)
        assert not np.any(again[0] == drawn[0]) and not np.any(again[1] == drawn[1])


def test_an_episode_model_is_the_cpu_loops_replay_of_its_draw():
    """The MJX model an episode steps (`QuadrupedEnv.episode_model`) has the friction, trunk
    mass and COM that deploy's friction= and twin.apply_body_draw give the CPU loop's model."""
    from rlmpc_jax import scene

    env = _randomised_env()[0]
    assert env.randomization() is None  # nothing batched in the model (flat ground)
    assert env.episode_model(None) is env.sys
    friction, mass, com = _reset_bodies(jax.random.split(jax.random.PRNGKey(5), 2))
    for k in range(2):
        model = env.episode_model(twin.BodyDraw(*(jnp.asarray(v[k]) for v in (friction, mass,
                                                                                com))))
        cpu = env._build_scene(scene.TerrainConfig(friction=float(friction[k])), None)
        twin.apply_body_draw(cpu, float(mass[k]), com[k])
        np.testing.assert_allclose(model.body_mass, cpu.body_mass, rtol=1e-6)
        np.testing.assert_allclose(model.body_ipos, cpu.body_ipos, atol=1e-7)
        np.testing.assert_allclose(model.body_subtreemass, cpu.body_subtreemass, rtol=1e-6)
        np.testing.assert_allclose(model.geom_friction, cpu.geom_friction, rtol=1e-6)
        assert not np.allclose(model.body_mass, env.sys.body_mass)


def test_deploy_twin_values_are_typed_and_checked():
    args = deploy.parse_args(["twin=realistic", "twin.motor_strength=0.9",
                              "twin.compute_delay_steps=6", "twin.com_shift=0.01,0,0",
                              "twin.drive_train=false"])
    config = deploy.run_twin(args)
    assert (config.motor_strength, config.compute_delay_steps, config.com_shift,
            config.drive_train) == (0.9, 6, (0.01, 0.0, 0.0), False)
    for argv, message in ((["twin.motor_strength=5"], r"twin.motor_strength=5.0 outside"),
                          (["twin.compute_delay_steps=2.5"], "must be a whole number"),
                          (["twin.speed=1"], "twin.speed unknown; allowed: twin.motor_envelope")):
        with pytest.raises(ValueError, match=message):
            deploy.parse_args(argv)


def test_a_randomised_draw_replays_in_the_cpu_loop():
    """One MJX training env with a degenerate randomisation (every range one value) and the CPU
    loop given those values as twin.<field>= and friction=: the same 1 m/s trot within 0.05 m/s."""
    from rlmpc_jax.envs import wrap_for_training

    r = twin.RandomizeConfig(enabled=True, motor_strength=(0.85, 0.85), kp_scale=(0.8, 0.8),
                             kd_scale=(1.2, 1.2), torque_delay_steps=(2, 2),
                             compute_delay_steps=(7, 7), friction=(0.6, 0.6),
                             trunk_mass_kg=(1.5, 1.5), com_shift=(0.0, 0.0, 0.0))
    env = envs.make("uncertainty", command_mode="constant", vx_range=(1.0, 1.0),
                    vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), disturbances=False,
                    payload_max_kg=0.0, reset_noise=0.0, twin="realistic", randomize=r)
    steps = int(round(5.0 / 0.03))
    assert env.randomization() is None  # the draws are the episode's (flat ground)
    wrapped = wrap_for_training(env, episode_length=steps + 10)
    step = jax.jit(wrapped.step)
    state = jax.jit(wrapped.reset)(jax.random.PRNGKey(0)[None])
    assert float(state.info["episode"].plant.draw.compute_delay[0]) == 7

    def rollout(state, _):
        state = step(state, jnp.zeros((1, env.action_size)))
        return state, (state.metrics["vx"][0], state.done[0])

    _, (vx, done) = jax.lax.scan(rollout, state, None, length=steps)
    assert not np.asarray(done).any()
    mjx_mean = float(np.asarray(vx)[int(1.0 / 0.03):].mean())
    summary, _ = deploy.run(deploy.DeployArgs(
        gait="trot", vx=1.0, ramp_s=0.0, duration=5.0, progress=False, twin="realistic",
        twin_set=(("motor_strength", 0.85), ("kp_scale", 0.8), ("kd_scale", 1.2),
                  ("torque_delay_steps", 2), ("compute_delay_steps", 7), ("trunk_mass_kg", 1.5)),
        friction=0.6))
    assert not summary["fell"]
    assert abs(mjx_mean - summary["mean_vx_body"]) < 0.05, (mjx_mean, summary["mean_vx_body"])


def test_deploy_takes_the_policys_swing_height_and_names_its_plant(tmp_path):
    """A policy file records its training swing height and twin: deploy uses the swing height when
    swing_height= is not given, and a note names a different swing height or twin."""
    from rlmpc_jax import controller as ctl
    from rlmpc_jax import observation, policy

    sizes = (observation.OBSERVATION_SIZE, 8, ctl.ACTION_SIZE)
    kernels = [np.zeros((a, b)) for a, b in zip(sizes[:-1], sizes[1:])]
    biases = [np.zeros(8), np.zeros(ctl.ACTION_SIZE)]
    bounds = np.ones(ctl.ACTION_SIZE)
    path = tmp_path / "p.npz"
    policy.save_npz(path, kernels, biases, np.zeros(sizes[0]), np.ones(sizes[0]), -bounds, bounds,
                    "stairs", "a1", "trot", output="clip", twin="realistic", swing_height=0.11)
    args, loaded, notes = deploy.with_policy(deploy.DeployArgs(policy=str(path), twin="realistic"))
    assert ((loaded.twin, loaded.swing_height, args.swing_height, notes)
            == ("realistic", 0.11, 0.11, []))
    args, _, notes = deploy.with_policy(deploy.DeployArgs(policy=str(path), swing_height=0.08))
    assert args.swing_height == 0.08
    assert notes == [f"{path} was trained with swing_height=0.11; it runs with "
                     "swing_height=0.08 here",
                     f"{path} was trained on twin=realistic; it runs on twin=ideal here"]
    # The ideal plant's stairs policy records neither: the defaults (0.08 m, ideal), no note.
    args, loaded, notes = deploy.with_policy(deploy.DeployArgs(
        policy=str(ROOT / "policies/a1_stairs_ideal.npz")))
    assert (loaded.swing_height, loaded.twin, args.swing_height, notes) == (None, "ideal", 0.08, [])
    assert deploy.with_policy(deploy.DeployArgs())[0].swing_height == 0.08
