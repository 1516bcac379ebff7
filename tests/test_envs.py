"""The MJX environment against the CPU deployment loop, and its tasks."""
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import deploy, envs, observation
from rlmpc_jax.envs import commands


def test_make_rejects_unknown_names():
    with pytest.raises(ValueError, match="running, turning, uncertainty, stairs"):
        envs.make("parkour")
    with pytest.raises(ValueError, match="a1, go1, aliengo"):
        envs.make("running", robot="spot")
    with pytest.raises(ValueError, match=r"unknown override\(s\) \['speed'\]"):
        envs.make("running", speed=3)
    with pytest.raises(ValueError, match="estimator='ekf' unknown; allowed: truth, kalman"):
        envs.make("running", estimator="ekf")
    with pytest.raises(ValueError, match="env.estimator=kalman with task 'stairs'"):
        envs.make("stairs", estimator="kalman")


def test_physics_refuses_an_unknown_value(capsys):
    """env.physics=foo: one line naming the value and the allowed ones, from the env and from the
    training and evaluation command lines (exit status 2)."""
    with pytest.raises(ValueError, match=r"^physics='foo' unknown; allowed: jax, warp$"):
        envs.make("running", physics="foo")
    from rlmpc_jax import evaluate, train

    for main, argv in ((train.main, ["env.physics=foo"]),
                       (evaluate.main, ["policy=none", "task=running", "env.physics=foo"])):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "physics='foo' unknown; allowed: jax, warp" in err and err.count("\n") == 1, err


def test_physics_warp_without_warp_says_what_to_install(monkeypatch, capsys):
    """env.physics=warp where MJX finds no warp-lang (mujoco.mjx.warp.WARP_INSTALLED false, as
    its import leaves it without the package): one line saying what to install, from the env,
    evaluate and the env benchmark; training refuses MJX-Warp (its auto-reset merges per env)."""
    import mujoco.mjx.warp as mjxw

    from rlmpc_jax import evaluate, train
    from rlmpc_jax.bench import env as bench_env

    monkeypatch.setattr(mjxw, "WARP_INSTALLED", False)
    install = 'install it with pip install -e ".[warp]"'
    with pytest.raises(ValueError, match="^env.physics=warp: warp-lang is not installed") as err:
        envs.make("running", physics="warp")
    assert str(err.value).endswith(install) and "\n" not in str(err.value)
    assert evaluate.main(["policy=none", "task=running", "env.physics=warp"]) == 2
    out = capsys.readouterr().err
    assert out.startswith("evaluate: env.physics=warp: warp-lang is not installed")
    assert out.endswith(install + "\n") and out.count("\n") == 1, out
    with pytest.raises(SystemExit, match="variant task_warp runs env.physics=warp: warp-lang is "
                                         "not installed") as exit_:
        bench_env.main(["variants=task,task_warp"])
    assert str(exit_.value).endswith(install) and exit_.value.code == 2
    assert capsys.readouterr().err == f"bench: {exit_.value}\n"  # one line, as the others
    assert train.main(["env.physics=warp"]) == 2
    out = capsys.readouterr().err
    assert "env.physics=warp: training runs on MJX-JAX only" in out and out.count("\n") == 1


@pytest.mark.slow
def test_warp_physics_trots_as_the_jax_physics(mjx_trot):
    """env.physics=warp (MJX-Warp; on this machine's CPU where it has no CUDA GPU: Warp compiles
    its kernels for the CPU) against the default MJX-JAX: the baseline MPC (zero action) trotting
    at 1 m/s for 5 s keeps the same mean forward speed after the first second, within 0.05 m/s.
    Skipped where MJX cannot import Warp (warp-lang not installed)."""
    from rlmpc_jax import compat

    missing = compat.warp_missing()
    if missing:
        pytest.skip(f"env.physics=warp cannot run here: {missing}")
    late = slice(int(1.0 / 0.03), None)
    vx_jax, done_jax, _, _ = mjx_trot("truth", 5.0)
    vx_warp, done_warp, _, obs_warp = mjx_trot("truth", 5.0, physics="warp")
    print(f"mean vx after 1 s: MJX-JAX {vx_jax[late].mean():.4f}, MJX-Warp "
          f"{vx_warp[late].mean():.4f} m/s")
    assert not done_jax.any() and not done_warp.any()
    assert np.all(np.isfinite(obs_warp))
    assert abs(vx_warp[late].mean() - vx_jax[late].mean()) < 0.05


@pytest.mark.parametrize("task", envs.TASK_NAMES)
def test_every_task_traces(task):
    """Shapes of reset/step for every task (traced, not compiled: cheap on CI)."""
    env = envs.make(task)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert state.obs.shape == (observation.OBSERVATION_SIZE,) == (env.observation_size,)
    out = jax.eval_shape(env.step, state, jnp.zeros(env.action_size))
    assert out.obs.shape == state.obs.shape and out.reward.shape == ()
    assert set(out.metrics) >= {"vel_error", "energy", "survival"}
    names = {f"reward/{f.name}" for f in dataclasses.fields(envs.RewardWeights)}
    assert names <= set(out.metrics) and set(state.metrics) == set(out.metrics)


@pytest.fixture(scope="module")
def trot_env():
    """Trot at a constant 1 m/s on flat ground, no disturbance; reset and step compiled once."""
    env = envs.make("uncertainty", command_mode="constant", vx_range=(1.0, 1.0),
                    vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), disturbances=False,
                    payload_max_kg=0.0, reset_noise=0.0)
    return env, jax.jit(env.reset), jax.jit(env.step)


def test_zero_action_mjx_follows_the_cpu_loop(trot_env):
    """Trotting at 1 m/s for 5 s: MJX + ADMM here, MuJoCo C + PIQP in the deployment loop."""
    env, reset, step = trot_env
    state = reset(jax.random.PRNGKey(0))
    steps = int(round(5.0 / 0.03))

    def rollout(state, _):
        state = step(state, jnp.zeros(env.action_size))
        return state, (state.metrics["vx"], state.done, state.obs)

    state, (vx, done, obs) = jax.lax.scan(rollout, state, None, length=steps)
    vx, done = np.asarray(vx), np.asarray(done)
    assert not done.any()
    assert np.all(np.isfinite(np.asarray(obs)))
    mjx_mean = vx[int(1.0 / 0.03):].mean()

    summary, _ = deploy.run(deploy.DeployArgs(robot="a1", gait="trot", vx=1.0, ramp_s=0.0,
                                              duration=5.0, qp="piqp", progress=False))
    assert not summary["fell"]
    assert abs(mjx_mean - summary["mean_vx_body"]) < 0.05, (mjx_mean, summary["mean_vx_body"])
    assert abs(mjx_mean - 1.0) < 0.1


def test_kalman_mode_mjx_follows_the_cpu_loop(mjx_trot):
    """env.estimator=kalman: the controller and the policy see the CPU loop's Kalman estimate
    (same filter, same sensor noise model). Trotting at 1 m/s for 4 s, the estimate tracks the
    true velocity as closely as in the CPU loop, the robot keeps the same speed, and the
    observation differs from the truth-mode one (it is the estimate, not the state)."""
    vx, done, vel_err, obs = (np.asarray(a) for a in mjx_trot("kalman", 4.0))
    env = envs.make("uncertainty", estimator="kalman", **mjx_trot.kwargs)
    assert not done.any()
    late = slice(int(1.0 / 0.03), None)
    mjx_rmse = float(np.sqrt(np.mean(vel_err[late] ** 2)))
    summary, series = deploy.run(deploy.DeployArgs(robot="a1", gait="trot", vx=1.0, ramp_s=0.0,
                                                   duration=4.0, estimator="kalman",
                                                   progress=False))
    t = series["time"]
    cpu_err = series["estimated_vel"][t > 1.0] - series["base_vel_world"][t > 1.0]
    cpu_rmse = float(np.sqrt(np.mean(cpu_err ** 2)))
    assert not summary["fell"]
    print(f"velocity estimate RMSE: MJX {mjx_rmse:.4f} m/s, CPU loop {cpu_rmse:.4f} m/s; "
          f"mean vx MJX {vx[late].mean():.3f}, CPU {summary['mean_vx_body']:.3f}")
    # Measured 0.009 MJX, 0.010 CPU loop (0.041 both with the flat filter's old velocity rows).
    assert 0.7 * cpu_rmse < mjx_rmse < 1.3 * cpu_rmse, (mjx_rmse, cpu_rmse)
    assert abs(vx[late].mean() - summary["mean_vx_body"]) < 0.06
    # Truth mode from the same reset: the same state, but the first observation is already the
    # filter's (the robot senses the start readings before its first step, as in the CPU loop,
    # `onboard.sense`): its joint angles within the encoders' noise (1e-3 rad) of the truth's.
    truth_env = envs.make("uncertainty", **mjx_trot.kwargs)
    first = truth_env.reset(jax.random.PRNGKey(0))
    filtered = env.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(first.pipeline_state.qpos),
                                  np.asarray(filtered.pipeline_state.qpos))
    q_error = np.abs(np.asarray(first.obs)[:12] - np.asarray(filtered.obs)[:12])
    assert 1e-5 < q_error.max() < 5e-3, q_error
    truth_obs = np.asarray(jax.jit(truth_env.step)(first, jnp.zeros(env.action_size)).obs)
    assert np.abs(truth_obs - obs[0]).max() > 1e-4


def test_fall_terminates_with_penalty(trot_env):
    env, reset, step = trot_env
    state = reset(jax.random.PRNGKey(1))
    data = state.pipeline_state
    # Drop the trunk onto its back: the next step must end the episode with the penalty.
    tipped = data.replace(qpos=data.qpos.at[3:7].set(jnp.array([0.0, 1.0, 0.0, 0.0])))
    out = step(state.replace(pipeline_state=tipped), jnp.zeros(env.action_size))
    assert float(out.done) == 1.0
    assert float(out.reward) < -10.0
    assert float(out.metrics["reward/termination"]) == env.task.reward.termination


def test_both_loops_fall_on_the_true_terrain_not_the_estimate():
    """The fall test of the CPU loop (deploy.fall_reason) and of the MJX env (_fallen) on
    constructed states of the stairs task's 13 cm flight: the true trunk over the third tread
    (0.39 m) 0.20 m above it stands, though a ground estimate drifted 10 cm up (the rule that
    subtracted the controller's estimate) would have read 0.10 m, below the A1's 0.12 m; 0.08 m
    above it falls, though an estimate 10 cm low (or the world floor) would have read 0.18 m;
    before the flight the floor counts; a roll of 1.2 rad tips over. Both loops agree on each."""
    import mujoco
    from mujoco import mjx

    from rlmpc_jax import conditions as cond_lib
    from rlmpc_jax import scene

    env = envs.make("stairs")
    model, robot = env.mj_model, env.robot
    assert robot.fall_height == 0.12
    terrain = env.terrain
    tread_x = terrain.start_x + 2.5 * terrain.step_length
    tread = 3 * terrain.step_height
    level, rolled = [1.0, 0.0, 0.0, 0.0], cond_lib.rpy_to_quat(1.2, 0.0, 0.0)
    cases = [((tread_x, tread + 0.20), level, None),
             ((tread_x, tread + 0.08), level, "trunk too low"),
             ((0.5, 0.10), level, "trunk too low"),
             ((0.5, 0.20), level, None),
             ((tread_x, tread + 0.25), rolled, "tipped over")]
    data = mujoco.MjData(model)
    for (x, z), quat, expected in cases:
        data.qpos[:] = model.qpos0
        data.qpos[:3], data.qpos[3:7], data.qpos[7:] = [x, 0.0, z], quat, robot.nominal_q
        mujoco.mj_forward(model, data)
        boxes = scene.scene_boxes(model, data, scene.terrain_geom_ids(model))
        assert deploy.fall_reason(data, boxes, robot.fall_height) == expected, (x, z)
        assert bool(env._fallen(mjx.put_data(model, data))) == (expected is not None), (x, z)


def _rpy(quat):
    """Roll, pitch of a w, x, y, z quaternion (Z-Y-X angles), float64."""
    w, x, y, z = np.asarray(quat, np.float64)
    return (np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            np.arcsin(np.clip(2 * (w * y - z * x), -1, 1)))


def test_reward_terms_are_the_weighted_sum(trot_env):
    """metrics["reward/<name>"] are RewardWeights' terms times their weights: recomputed here in
    float64 from the state (trunk height and attitude) and the logged errors, each matches, and
    they add up to the reward in the env's own float32 order (to one ulp)."""
    from rlmpc_jax.envs import rewards

    env, reset, step = trot_env
    w = env.task.reward
    state = reset(jax.random.PRNGKey(4))
    for _ in range(3):
        state = step(state, 0.3 * jnp.ones(env.action_size))
    m = {k: float(v) for k, v in state.metrics.items()}
    assert rewards.TERMS == ("survival", "velocity", "energy", "height", "orientation",
                             "termination")
    qpos = np.asarray(state.pipeline_state.qpos, np.float64)
    roll, pitch = _rpy(qpos[3:7])
    fell = 1.0 - m["survival"]
    expected = {"survival": w.survival,
                "velocity": w.velocity * (m["vel_error"] + m["yaw_rate_error"]),
                "energy": w.energy * m["energy"],
                "height": w.height * (0.02 - abs(qpos[2] - 0.0 - env.robot.nominal_height)),
                "orientation": w.orientation * (0.1 - abs(roll) - abs(pitch)),
                "termination": w.termination * fell}
    for name, value in expected.items():
        assert m[f"reward/{name}"] == pytest.approx(value, rel=1e-5, abs=1e-6), name
    assert m["energy"] > 0 and m["vel_error"] > 0 and fell == 0.0
    assert float(state.reward) == pytest.approx(sum(expected.values()), rel=1e-5, abs=1e-6)
    total = np.float32(0.0)
    for name in rewards.TERMS:  # the env's order, float32
        total = np.float32(total + state.metrics[f"reward/{name}"])
    # Within one float32 ulp, not bit for bit: XLA may fuse a weight's product into the running
    # sum (one rounding where the logged term and the addition have two).
    assert abs(total - np.float32(state.reward)) <= np.spacing(np.float32(state.reward))


def test_velocity_term_is_worse_for_a_worse_velocity(trot_env):
    """The same step under a command 1 m/s further from what the robot does: the velocity term
    drops by about the weight times 1 m/s; the survival and termination terms do not change."""
    env, reset, step = trot_env
    state = reset(jax.random.PRNGKey(5))
    for _ in range(20):
        state = step(state, jnp.zeros(env.action_size))
    tracked = step(state, jnp.zeros(env.action_size))
    episode = state.info["episode"]
    faster = state.replace(info={**state.info, "episode": episode._replace(
        command=episode.command + jnp.array([1.0, 0.0, 0.0]))})
    lagging = step(faster, jnp.zeros(env.action_size))
    drop = float(lagging.metrics["reward/velocity"] - tracked.metrics["reward/velocity"])
    assert drop == pytest.approx(env.task.reward.velocity * 1.0, rel=0.2)
    for name in ("survival", "termination"):
        assert float(lagging.metrics[f"reward/{name}"]) == float(tracked.metrics[f"reward/{name}"])
    assert float(lagging.reward) < float(tracked.reward)


def _run(step, state, n, action_size):
    def body(s, _):
        s = step(s, jnp.zeros(action_size))
        return s, (s.pipeline_state.qvel[:3], s.info["episode"].ctrl.forces[:, 2].sum(), s.done)
    return jax.lax.scan(body, state, None, length=n)


def test_payload_and_disturbance_change_the_dynamics(trot_env):
    """A 10 kg payload makes the MPC push about 98 N harder; a 20 N side push moves the robot
    sideways; neither is seen by the controller directly."""
    env, reset, step = trot_env
    state = reset(jax.random.PRNGKey(2))
    episode = state.info["episode"]
    loaded = state.replace(info={**state.info, "episode": episode._replace(
        payload_force=jnp.array([0.0, 0.0, -98.1]), payload_offset=jnp.zeros(3))})
    pushed = state.replace(info={**state.info, "episode": episode._replace(
        disturbance=jnp.array([0.0, 20.0, 0.0, 0.0, 0.0, 0.0]))})
    n = 80
    _, (vel_free, fz_free, done_free) = _run(step, state, n, env.action_size)
    _, (vel_load, fz_load, done_load) = _run(step, loaded, n, env.action_size)
    _, (vel_push, _, done_push) = _run(step, pushed, n, env.action_size)
    assert not (np.asarray(done_free).any() or np.asarray(done_load).any()
                or np.asarray(done_push).any())
    settled = slice(n - 30, n)  # the last 0.9 s, after the robot has sagged and recovered
    extra = float(np.mean(np.asarray(fz_load)[settled]) - np.mean(np.asarray(fz_free)[settled]))
    assert extra == pytest.approx(98.1, rel=0.2)
    # The push is held: the robot drifts left (+y) against the MPC's position hold.
    drift = float(np.mean(np.asarray(vel_push)[:, 1]) - np.mean(np.asarray(vel_free)[:, 1]))
    assert drift > 0.02


def test_auto_reset_under_jit_vmap(trot_env):
    """The training wrappers: vmapped, jitted, an episode ends and the whole env state restarts
    (controller state and episode counter included, not only the MJX data)."""
    env, _, _ = trot_env
    wrapped = envs.wrap_for_training(env, episode_length=4, action_repeat=1)
    reset = jax.jit(wrapped.reset)
    step = jax.jit(wrapped.step)
    state = reset(jax.random.split(jax.random.PRNGKey(0), 2))
    steps = []
    for _ in range(6):
        state = step(state, jnp.zeros((2, env.action_size)))
        steps.append(np.asarray(state.info["episode"].step))
        assert np.all(np.isfinite(np.asarray(state.obs)))
    steps = np.stack(steps)
    # The episode counter runs 1, 2, 3, 4 = the episode length: truncated, reset to 0, then 1, 2.
    assert steps[:, 0].tolist() == [1, 2, 3, 0, 1, 2]
    assert np.asarray(state.info["truncation"]).shape == (2,)
    phase = np.asarray(state.info["episode"].ctrl.phase)
    assert np.allclose(phase, 2 * 0.03 / 0.3, atol=1e-4)  # the gait phase restarted too


def test_terrain_boxes_collide_with_feet_in_mjx():
    from mujoco import mjx

    env = envs.make("stairs", terrain="blocks")
    model = env.mj_model
    box = model.geom("terrain_0").id
    top = model.geom_pos[box, 2] + model.geom_size[box, 2]
    qpos = np.array(model.qpos0, np.float32)
    qpos[:2] = model.geom_pos[box, :2] - env.robot.nominal_feet[0, :2]  # FR foot over the block
    qpos[7:] = env.robot.nominal_q
    qpos[2] = top + env.robot.nominal_height - 0.01  # feet 1 cm below the block's top
    data = mjx.forward(env.mjx_model, mjx.make_data(env.mjx_model).replace(qpos=jnp.asarray(qpos)))
    contacts = np.asarray(env._foot_contacts(data))
    assert contacts[0] == 1.0  # the FR foot is in the block
    assert contacts[1:].sum() <= 1.0 + 1e-6  # the others hang in the air (or over another block)


def _feet_at(model, dist):
    """qpos of the nominal stance with every foot sphere `dist` (m) above the floor (negative:
    into it), from MuJoCo's own forward kinematics."""
    import mujoco

    from rlmpc_jax import robots

    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[2] = 0.5
    data.qpos[7:] = robots.get("a1").nominal_q
    mujoco.mj_kinematics(model, data)
    feet = [model.geom(g).id for g in robots.FOOT_GEOMS]
    lowest = np.min(data.geom_xpos[feet, 2] - model.geom_size[feet, 0])
    qpos = data.qpos.copy()
    qpos[2] += dist - lowest
    return qpos


def test_foot_contact_sensors_count_mujocos_active_contacts():
    """The named contact sensors (robots.FOOT_CONTACT_SENSORS) in MJX: a foot 0.5 mm into the
    floor is found, one 0.5 mm or 2 mm above it is not; the observation's contact flags (a 1 mm
    test on MJX's contacts, what the policies were trained with) read 1 at 0.5 mm above, which
    is why the env keeps them. Each sensor counts the foot's MJX contacts with distance < 0."""
    from mujoco import mjx

    env = envs.make("running")
    qpos = np.stack([_feet_at(env.mj_model, d) for d in (-5e-4, 5e-4, 2e-3)]).astype(np.float32)

    def read(q):
        data = mjx.forward(env.mjx_model, mjx.make_data(env.mjx_model).replace(qpos=q))
        con = data._impl.contact
        feet = jnp.asarray(env._foot_ids)
        mine = (con.geom[:, :1] == feet[None]) | (con.geom[:, 1:2] == feet[None])
        active = jnp.sum(mine & (con.dist < 0.0)[:, None], axis=0)
        return env.foot_contact_sensors(data), active, env._foot_contacts(data)

    found, active, flags = (np.asarray(a) for a in jax.jit(jax.vmap(read))(jnp.asarray(qpos)))
    np.testing.assert_array_equal(found, active)
    assert np.all(found[0] >= 1) and np.all(found[1:] == 0)
    np.testing.assert_array_equal(flags, [[1.0] * 4, [1.0] * 4, [0.0] * 4])


def test_foot_contact_sensors_are_the_cpu_loops_contacts():
    """On MuJoCo C, as the CPU loop steps it (deploy's foot contact flags: every contact of a
    foot MuJoCo keeps), the sensors give the same flags at every sim step of a drop onto the
    floor, the feet touching down and settling."""
    import mujoco

    from rlmpc_jax import robots, scene

    model = scene.build_model(robots.get("a1"))
    data = mujoco.MjData(model)
    data.qpos[:] = _feet_at(model, 0.01)
    feet = [model.geom(g).id for g in robots.FOOT_GEOMS]
    adr = np.array([model.sensor(n).adr[0] for n in robots.FOOT_CONTACT_SENSORS])
    sim = deploy.Sim(model, data, 0, feet, {}, adr)
    seen = set()
    for _ in range(300):
        mujoco.mj_step(model, data)
        touching, _ = deploy.foot_contacts(sim)
        np.testing.assert_array_equal(deploy.read_contact_sensors(sim) > 0, touching > 0)
        seen.add(tuple(touching))
    assert (0.0,) * 4 in seen and (1.0,) * 4 in seen


def test_terrain_randomization_gives_each_env_its_step_height():
    """Per-env stairs heights (Brax domain randomisation): each env's boxes are those the scene
    builder makes for its drawn step height, and MJX collides the feet with the lowered boxes."""
    from mujoco import mjx

    from rlmpc_jax import scene

    lo, hi = 0.04, 0.13
    env = envs.make("stairs", terrain_height_range=(lo, hi))
    assert envs.make("stairs", terrain_height_range=(hi, hi)).terrain_randomization() is None
    model = env.mj_model
    boxes = scene.terrain_geom_ids(model)
    sys_v, in_axes = env.terrain_randomization()(env.sys,
                                                 jax.random.split(jax.random.PRNGKey(3), 3))
    scales = np.asarray(sys_v.geom_size[:, boxes[0], 2]) / model.geom_size[boxes[0], 2]
    assert np.all((scales >= lo / hi - 1e-6) & (scales <= 1.0 + 1e-6)) and np.ptp(scales) > 0.01
    for k, s in enumerate(scales):
        truth = scene.build_model(env.robot, scene.TerrainConfig(kind="stairs", step_height=s * hi))
        t_boxes = scene.terrain_geom_ids(truth)
        np.testing.assert_allclose(np.asarray(sys_v.geom_size[k, boxes]), truth.geom_size[t_boxes],
                                   atol=1e-6)
        np.testing.assert_allclose(np.asarray(sys_v.geom_pos[k, boxes]), truth.geom_pos[t_boxes],
                                   atol=1e-6)
    # The FR foot 1 cm above the first tread of env 0's lowered flight: no contact there, contact
    # with the full-height step of the built model.
    box, next_box = boxes[0], boxes[1]
    low_top = 2.0 * float(sys_v.geom_size[0, box, 2])
    assert hi - low_top > 0.02
    front_edges = model.geom_pos[[box, next_box], 0] - model.geom_size[[box, next_box], 0]
    tread_centre = np.array([front_edges.mean(), 0.0])
    qpos = np.array(model.qpos0, np.float32)
    qpos[:2] = tread_centre - env.robot.nominal_feet[0, :2]
    qpos[7:] = env.robot.nominal_q
    qpos[2] = low_top + env.robot.nominal_height + 0.01

    def fr_contact(m):
        data = mjx.forward(m, mjx.make_data(env.mjx_model).replace(qpos=jnp.asarray(qpos)))
        return env._foot_contacts(data)[0]

    per_env = jax.jit(jax.vmap(fr_contact, in_axes=(in_axes,)))(sys_v)
    assert float(per_env[0]) == 0.0
    assert float(jax.jit(fr_contact)(env.sys)) == 1.0


def test_training_wrappers_with_per_env_terrain():
    """wrap_for_training with the terrain randomisation (what PPO gets for stairs): Brax's episode
    bookkeeping is kept (its DomainRandomizationVmapWrapper loses it), each env runs its own model
    and the env's own model is left as it was."""
    env = envs.make("stairs", terrain_height_range=(0.02, 0.13))
    rng = jax.random.split(jax.random.PRNGKey(1), 2)
    wrapped = envs.wrap_for_training(
        env, episode_length=3, action_repeat=1,
        randomization_fn=lambda sys: env.terrain_randomization()(sys, rng))
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    step = jax.jit(wrapped.step)
    for _ in range(4):
        state = step(state, jnp.zeros((2, env.action_size)))
        assert np.all(np.isfinite(np.asarray(state.obs)))
    assert np.asarray(state.info["steps"]).tolist() == [1, 1]  # truncated at 3, restarted
    assert "episode_metrics" in state.info and np.asarray(state.info["truncation"]).shape == (2,)
    heights = np.asarray(wrapped._sys_v.geom_size[:, env.mj_model.geom("terrain_0").id, 2])
    assert abs(heights[0] - heights[1]) > 1e-3
    assert env.sys is env.mjx_model and env.sys.geom_size.ndim == 2


def test_task_overrides_reach_the_nested_configs():
    """envs.configure: a dict changes the named fields of a nested config; the controller's
    former top-level names (gait, sim_dt, ...) still set it; a disagreement between the two
    names, an unknown nested field and a bad alias value are refused in one line."""
    base = envs.get_task("running")
    task = envs.configure(base, {"sim_dt": 0.002, "disturbance": {"fz_max": 60.0},
                                 "controller": {"mpc": {"horizon": 12}}})
    assert task.controller.sim_dt == 0.002 and task.controller.gait == "flying_trot"
    assert task.controller.mpc.horizon == 12 and task.disturbance.fz_max == 60.0
    assert task.disturbance.fxy_max == 20.0 and base.controller.sim_dt == 0.001
    same = envs.configure(base, {"gait": "trot", "controller": {"gait": "trot"}})
    assert same.controller.gait == "trot"
    with pytest.raises(ValueError, match="gait='trot' and controller.gait='flying_trot' disagree"):
        envs.configure(base, {"gait": "trot", "controller": {"gait": "flying_trot"}})
    with pytest.raises(ValueError, match=r"unknown override\(s\) \['disturbance.fz'\]"):
        envs.configure(base, {"disturbance": {"fz": 1.0}})
    with pytest.raises(ValueError, match=r"^sim_dt=0 outside the allowed range \(0, 0.01\]"):
        envs.configure(base, {"sim_dt": 0})
    with pytest.raises(ValueError, match="disturbance.redraw_prob=2"):
        envs.configure(base, {"disturbance": {"redraw_prob": 2}})


def test_disturbance_config_sets_the_draws():
    """The disturbance model's constants are DisturbanceConfig's (defaults: the authors' values,
    as the env had them): with redraw probability 1 a new wrench comes at the period's end
    (0.3 s = 10 steps), none before; with no horizontal force bound fx = fy = 0, and fz within
    its bound."""
    d = envs.DisturbanceConfig()
    assert (d.period_s, d.redraw_prob, d.zero_fz_prob, d.fz_max, d.fxy_max, d.lever_max,
            d.tx_max, d.ty_max) == (0.3, 0.5, 0.3, 80.0, 20.0, 0.1, 2.0, 3.0)
    env = envs.make("uncertainty", disturbance={"redraw_prob": 1.0, "zero_fz_prob": 0.0,
                                                "fxy_max": 0.0, "fz_max": 50.0})
    held = jnp.full(6, 7.0)
    for seed in range(4):
        key = jax.random.PRNGKey(seed)
        advance = functools.partial(commands.advance_disturbance, env.task, env.controller)
        np.testing.assert_array_equal(np.asarray(advance(held, 8, key)), held)
        fresh = np.asarray(advance(held, 9, key))
        assert fresh[0] == 0.0 and fresh[1] == 0.0 and -50.0 <= fresh[2] < 0.0
        assert abs(fresh[3]) <= 0.1 * 50.0 + 2.0 and fresh[5] == 0.0


def test_stairs_task_follows_the_ground_from_the_stance_feet():
    """Only the stairs task's controller refers heights to the stance feet, not the world floor."""
    assert envs.make("stairs").controller.ground_from_stance_feet
    assert not envs.make("running").controller.ground_from_stance_feet


@pytest.mark.parametrize("task", ["uncertainty", "stairs"])
def test_survival_weight_outweighs_the_baseline_tracking_penalty(task):
    """At the zero-action MPC's velocity + yaw-rate errors (0.59 on uncertainty, 0.56 on stairs,
    MJX evaluations) a step alive must pay, or PPO learns to fall early (it did, at survival
    0.1)."""
    w = envs.get_task(task).reward
    assert w.survival + w.velocity * 0.6 > 0.1


def test_forward_ramp_steers_to_a_yaw_target_in_its_range():
    """forward_ramp: vx and the yaw rate ramp at ramp_rate to per-episode targets in their ranges;
    with yaw_range (0, 0) the yaw command stays 0."""
    env = envs.make("running", yaw_range=[-1.0, 1.0])  # a list, as a command line gives it
    assert env.task.yaw_range == (-1.0, 1.0)
    dt = env.controller.mpc.dt
    targets = []
    for seed in range(8):
        command, target = commands.initial_command(env.task, env.controller,
                                                   jax.random.PRNGKey(seed))
        assert np.all(np.asarray(command) == 0.0)
        assert 1.0 <= float(target[0]) <= 3.5 and -1.0 <= float(target[2]) <= 1.0
        for _ in range(3):
            command, target = commands.advance_command(env.task, env.controller, command, target,
                                                       jnp.int32(0), jax.random.PRNGKey(0))
        expected_yaw = (np.sign(float(target[2]))
                        * min(abs(float(target[2])), 3 * env.task.ramp_rate * dt))
        np.testing.assert_allclose(float(command[2]), expected_yaw, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(float(command[0]), 3 * env.task.ramp_rate * dt, rtol=1e-5)
        targets.append(float(target[2]))
    assert min(targets) < -0.1 and max(targets) > 0.1  # both directions drawn
    assert envs.get_task("running").yaw_range == (-1.0, 1.0)  # the committed policy's training
    straight = envs.make("running", yaw_range=(0.0, 0.0))
    _, target = commands.initial_command(straight.task, straight.controller,
                                         jax.random.PRNGKey(3))
    assert float(target[2]) == 0.0


# --- The CPU loop's randomised conditions in MJX (evaluate.evaluate_case) ----------------------
def _deploy_qpos(robot, draw):
    """The initial qpos deploy.run sets for a draw (its own lines, restated)."""
    from rlmpc_jax import conditions

    qpos = np.zeros(19)
    qpos[:3] = [0.0, 0.0, robot.nominal_height]
    qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    qpos[7:] = robot.nominal_q
    qpos[:3] += [draw.base_xy[0], draw.base_xy[1], draw.base_dz]
    qpos[3:7] = conditions.rpy_to_quat(draw.roll, draw.pitch, draw.base_yaw)
    qpos[7:] += np.asarray(draw.joint_offsets)
    return qpos


def test_draws_reach_mjx():
    """Env i of a case starts as deploy's run seed=i: its qpos and gait phase are the draw's, its
    model has the draw's ground friction (in the contacts MJX makes) and payload place, and two
    seeds differ in all of them."""
    from rlmpc_jax import conditions, evaluate, gait, scene

    argv = ["robot=a1", "gait=trot", "duration=2", "draw=offset_load", "payload_kg=10",
            "payload_offset=0.1,0,0.05"]
    case = evaluate.build_case(argv, num_envs=2, first_seed=3)
    env = case.env
    state = case.reset()
    model = env.mj_model
    floor = model.geom("floor").id
    payload = model.body("payload").id
    qpos = np.asarray(state.pipeline_state.qpos)
    for i, seed in enumerate((3, 4)):
        d = conditions.draw(conditions.scenario_ranges("offset_load"), seed, 2.0)
        assert d == case.draws[i]
        np.testing.assert_allclose(qpos[i], _deploy_qpos(env.robot, d), atol=1e-6)
        assert float(state.info["episode"].ctrl.phase[i]) == pytest.approx(
            d.gait_phase(gait.get_gait("trot").segments))
        assert float(case.sys_v.geom_friction[i, floor, 0]) == pytest.approx(d.friction, rel=1e-6)
        np.testing.assert_allclose(np.asarray(case.sys_v.body_pos[i, payload]),
                                   np.array([0.1, 0.0, 0.05]) + d.payload_shift, atol=1e-7)
        # Everything MuJoCo derives from the payload's place is the CPU loop's scene's.
        cpu = scene.build_model(env.robot, scene.TerrainConfig(friction=d.friction),
                                scene.Payload(10.0, tuple(np.array([0.1, 0.0, 0.05])
                                                          + d.payload_shift)))
        np.testing.assert_allclose(np.asarray(case.sys_v.body_invweight0[i]), cpu.body_invweight0,
                                   rtol=1e-5)
        # MJX's foot-floor contacts (the feet a few mm above the floor or touching it) slide at
        # the draw's friction, not the feet's own 0.8.
        contact = state.pipeline_state._impl.contact
        on_floor = np.any(np.asarray(contact.geom[i]) == floor, axis=1)
        assert on_floor.sum() >= 4
        np.testing.assert_allclose(np.asarray(contact.friction[i, on_floor, 0]), d.friction,
                                   rtol=1e-6)
    assert np.abs(qpos[0] - qpos[1]).max() > 1e-3
    frictions = np.asarray(case.sys_v.geom_friction[:, floor, 0])
    assert abs(frictions[0] - frictions[1]) > 1e-3
    # Pushes on the CPU loop's sim steps: start_s <= i·dt < start_s + duration_s.
    (push,) = case.draws[0].pushes
    start, stop = int(case.conditions.push_start[0, 0]), int(case.conditions.push_stop[0, 0])
    assert (start - 1) * 0.001 < push.start_s <= start * 0.001
    assert (stop - 1) * 0.001 < push.start_s + push.duration_s <= stop * 0.001
    np.testing.assert_allclose(np.asarray(case.conditions.push_force[0, 0]), [push.fx, push.fy],
                               rtol=1e-6)
    # Training resets are untouched by it.
    assert "conditions" not in jax.eval_shape(env.reset, jax.random.PRNGKey(0)).info


def test_scene_batch_gives_each_env_its_block_layout():
    """Blocks: each env gets the layout deploy builds from its seed; a scene of another structure
    is refused."""
    from rlmpc_jax import scene

    terrains = [scene.TerrainConfig(kind="blocks", seed=s, friction=f)
                for s, f in ((0, 0.7), (5, 0.9))]
    env = envs.QuadrupedEnv(envs.get_task("stairs"), "a1", envs.EnvConfig(), terrain=terrains[0])
    sys_v, in_axes = env.scene_batch(terrains, [None, None])
    boxes = scene.terrain_geom_ids(env.mj_model)
    assert len(boxes) == 80
    for k, terrain in enumerate(terrains):
        centres, halves = zip(*scene.terrain_boxes(terrain))
        np.testing.assert_allclose(np.asarray(sys_v.geom_pos[k, boxes]), np.stack(centres),
                                   atol=1e-6)
        np.testing.assert_allclose(np.asarray(sys_v.geom_size[k, boxes]), np.stack(halves),
                                   atol=1e-6)
        assert float(sys_v.geom_friction[k, boxes[0], 0]) == pytest.approx(terrain.friction)
    assert in_axes.geom_pos == 0 and in_axes.body_mass is None
    # Envs that happen to agree keep the batched structure that a probe scene shows.
    same, same_axes = env.scene_batch(terrains[:1] * 2, [None, None], probes=[(terrains[1], None)])
    assert same_axes.geom_friction == 0 and same_axes.geom_pos == 0
    np.testing.assert_allclose(np.asarray(same.geom_friction[:, boxes[0], 0]), [0.7, 0.7],
                               rtol=1e-6)
    with pytest.raises(ValueError, match="differs in structure"):
        env.scene_batch([terrains[0], scene.TerrainConfig(kind="stairs")], [None, None])


def test_profile_command_is_deploys_ramped_command():
    """The profile command mode gives, at MPC tick k, deploy's ramped_command(k · 0.03): a linear
    ramp over ramp_s, the yaw rate over 0.5 s from yaw_start_s when that is set."""
    for ramp_s, yaw_start_s in ((3.5, 0.0), (1.0, 5.0), (0.0, 0.0)):
        env = envs.make("running", command_mode="profile", vx_range=(0.3, 0.3),
                        vy_range=(0.1, 0.1), yaw_range=(7.0, 7.0), profile_ramp_s=ramp_s,
                        profile_yaw_start_s=yaw_start_s)
        for k in (0, 1, 50, 116, 117, 167, 170, 185, 300, 10**6):
            t = (k * 30) * 0.001  # the CPU loop's clock at the tick
            ramp = 1.0 if ramp_s <= 0 else min(1.0, t / ramp_s)
            yaw = min(1.0, max(0.0, (t - yaw_start_s) / 0.5)) if yaw_start_s > 0 else ramp
            expected = np.array([0.3 * ramp, 0.1 * ramp, 7.0 * yaw], np.float32)
            profile = commands.profile_command(env.task, env.controller, k)
            np.testing.assert_array_equal(np.asarray(profile), expected)
            command, _ = commands.advance_command(env.task, env.controller, jnp.zeros(3),
                                                 jnp.zeros(3), jnp.int32(k), jax.random.PRNGKey(0))
            np.testing.assert_array_equal(np.asarray(command), expected)
    with pytest.raises(ValueError, match="profile_ramp_s=-1"):
        envs.make("running", profile_ramp_s=-1.0)


def test_the_blocks_task_draws_a_block_field_at_every_reset_and_mjx_stands_on_it():
    """Task blocks (terrain "field"): each reset key gives its own field (data.mocap_pos,
    scene.field_layout; MJX's step leaves mocap_pos alone), and MJX finds a foot pushed 1 mm
    into a box's top (its contact sensor) and not one 1 mm above it: the mocap boxes collide."""
    import mujoco
    from mujoco import mjx

    from rlmpc_jax import robots, scene

    env = envs.make("blocks")
    assert env.terrain.kind == "field" and env.terrain_randomization() is None
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    states = jax.jit(jax.vmap(env.reset))(keys)
    fields = np.asarray(states.pipeline_state.mocap_pos)
    assert fields.shape == (2, env.env_config.num_terrain_boxes, 3)
    assert np.abs(fields[0] - fields[1]).max() > 0.1
    for k in range(2):
        np.testing.assert_allclose(fields[k], np.asarray(scene.field_layout(
            jax.random.fold_in(jax.random.split(keys[k], 4)[1], 0xF1E1D), env.terrain)),
            atol=1e-5)

    half = scene.field_half_sizes(env.terrain)
    box = int(np.argmax(fields[0][:, 2]))
    top = fields[0][box, 2] + half[box, 2]
    qpos = []
    for gap in (-1e-3, 1e-3):
        q = _feet_at(env.mj_model, 0.0)
        data = mujoco.MjData(env.mj_model)
        data.qpos[:] = q
        mujoco.mj_kinematics(env.mj_model, data)
        foot = env.mj_model.geom(robots.FOOT_GEOMS[0]).id
        shift = np.array([fields[0][box, 0], fields[0][box, 1], top + gap
                          + env.mj_model.geom_size[foot, 0]]) - data.geom_xpos[foot]
        q[:3] += shift
        qpos.append(q.astype(np.float32))

    def found(q):
        data = mjx.make_data(env.mjx_model).replace(qpos=q, mocap_pos=jnp.asarray(fields[0]))
        return env.foot_contact_sensors(mjx.forward(env.mjx_model, data))

    readings = np.asarray(jax.jit(jax.vmap(found))(jnp.asarray(np.stack(qpos))))
    assert readings[0, 0] > 0 and readings[1, 0] == 0, readings


def test_payload_offset_is_drawn_in_the_tasks_box():
    """The payload's point of action comes from TaskConfig.payload_offset_low/high: a box of one
    point gives that point, and a box is refused by axis when low > high."""
    env = envs.make("uncertainty", payload_max_kg=5.0, payload_offset_low=(0.05, -0.02, 0.01),
                    payload_offset_high=(0.05, -0.02, 0.01))
    force, offset = commands.draw_payload(env.task, jax.random.PRNGKey(3))
    np.testing.assert_allclose(offset, [0.05, -0.02, 0.01], rtol=1e-6)
    assert -5.0 * 9.81 <= float(force[2]) <= 0.0
    with pytest.raises(ValueError, match=r"low/high \(y\)=\(0.1, 0.05\): low > high"):
        envs.make("uncertainty", payload_offset_low=(0.0, 0.1, 0.0))
