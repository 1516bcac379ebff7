import os

os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")

import tempfile  # noqa: E402

import jax  # noqa: E402
import pytest  # noqa: E402

# Many tests compile the same jitted controller and environment functions: a persistent
# compilation cache (per machine, outside the repository) turns the repeats into loads.
jax.config.update("jax_compilation_cache_dir",
                  os.environ.get("RLMPC_JAX_CACHE",
                                 os.path.join(tempfile.gettempdir(), "rlmpc_jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)


def pytest_collection_modifyitems(config, items):
    has_gpu = any(d.platform == "gpu" for d in jax.devices())
    if has_gpu:
        return
    skip = pytest.mark.skip(reason="needs a GPU")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def constant_policy():
    """write(path, action): a policy file whose output is `action` (normalised, 'clip' output, unit
    bounds) for every observation, trained-for task running on A1 (flying trot)."""
    import numpy as np

    from rlmpc_jax import controller as ctl
    from rlmpc_jax import observation, policy

    def write(path, action):
        sizes = (observation.OBSERVATION_SIZE, 8, ctl.ACTION_SIZE)
        kernels = [np.zeros((a, b)) for a, b in zip(sizes[:-1], sizes[1:])]
        biases = [np.zeros(8), np.asarray(action, float)]
        bounds = np.ones(ctl.ACTION_SIZE)
        policy.save_npz(path, kernels, biases, np.zeros(observation.OBSERVATION_SIZE),
                        np.ones(observation.OBSERVATION_SIZE), -bounds, bounds, "running", "a1",
                        "flying_trot", output="clip")
    return write


@pytest.fixture
def mjx_trot():
    """run(estimator, seconds, **overrides) -> (vx, done, vel_err, obs) per policy step of the
    uncertainty task's MJX env trotting at a constant 1 m/s on flat ground with the zero action
    (no disturbance, payload or reset noise: run.kwargs; overrides: more EnvConfig fields), one
    jitted scan from PRNGKey(0): the trunk-frame forward speed, done, the estimate's velocity
    minus the true one (3,) and the observation."""
    import jax.numpy as jnp

    from rlmpc_jax import envs

    def run(estimator, seconds, **overrides):
        env = envs.make("uncertainty", estimator=estimator, **MJX_TROT, **overrides)

        def rollout(state, _):
            state = env.step(state, jnp.zeros(env.action_size))
            seen = env.estimate(state)
            return state, (state.metrics["vx"], state.done,
                           seen.vel - state.pipeline_state.qvel[:3], state.obs)

        steps = int(round(seconds / 0.03))
        scan = jax.jit(lambda key: jax.lax.scan(rollout, env.reset(key), None, length=steps)[1])
        return tuple(jax.device_get(scan(jax.random.PRNGKey(0))))

    run.kwargs = MJX_TROT
    return run


# The MJX trot of `mjx_trot`: a constant 1 m/s, nothing random.
MJX_TROT = dict(command_mode="constant", vx_range=(1.0, 1.0), vy_range=(0.0, 0.0),
                yaw_range=(0.0, 0.0), disturbances=False, payload_max_kg=0.0, reset_noise=0.0)
