"""The MJX environment against the CPU deployment loop, and its tasks."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import deploy, envs, observation


def test_make_rejects_unknown_names():
    with pytest.raises(ValueError, match="running, turning, uncertainty, stairs"):
        envs.make("parkour")
    with pytest.raises(ValueError, match="a1, go1, aliengo"):
        envs.make("running", robot="spot")
    with pytest.raises(ValueError, match=r"unknown override\(s\) \['speed'\]"):
        envs.make("running", speed=3)


@pytest.mark.parametrize("task", envs.TASK_NAMES)
def test_every_task_traces(task):
    """Shapes of reset/step for every task (traced, not compiled: cheap on CI)."""
    env = envs.make(task)
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert state.obs.shape == (observation.OBSERVATION_SIZE,) == (env.observation_size,)
    out = jax.eval_shape(env.step, state, jnp.zeros(env.action_size))
    assert out.obs.shape == state.obs.shape and out.reward.shape == ()
    assert set(out.metrics) >= {"vel_error", "energy", "survival"}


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

    summary, _ = deploy.run(deploy.parse_args(
        ["robot=a1", "gait=trot", "vx=1.0", "ramp_s=0", "duration=5", "qp=piqp", "progress=false"]))
    assert not summary["fell"]
    assert abs(mjx_mean - summary["mean_vx_body"]) < 0.05, (mjx_mean, summary["mean_vx_body"])
    assert abs(mjx_mean - 1.0) < 0.1


def test_fall_terminates_with_penalty(trot_env):
    env, reset, step = trot_env
    state = reset(jax.random.PRNGKey(1))
    data = state.pipeline_state
    # Drop the trunk onto its back: the next step must end the episode with the penalty.
    tipped = data.replace(qpos=data.qpos.at[3:7].set(jnp.array([0.0, 1.0, 0.0, 0.0])))
    out = step(state.replace(pipeline_state=tipped), jnp.zeros(env.action_size))
    assert float(out.done) == 1.0
    assert float(out.reward) < -10.0
