"""What a training builds before its first epoch: PRNG keys, the device topology, the schedule,
the training envs, the networks, optimiser, loss and the evaluator (Brax's pieces)."""
from __future__ import annotations

import functools
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from rlmpc_jax.ppo_loop.state import PMAP_AXIS_NAME


def unpmap(v):  # brax ppo/train.py
    import jax

    return jax.tree_util.tree_map(lambda x: x.addressable_shards[0].data.squeeze(0), v)


def strip_weak_type(tree):  # brax ppo/train.py
    import jax
    import jax.numpy as jnp

    def f(leaf):
        leaf = jnp.asarray(leaf)
        return jnp.astype(leaf, leaf.dtype)

    return jax.tree_util.tree_map(f, tree)


def shard_over(devices, tree):
    """Arrays with a leading device axis, placed one slice per device (what pmap expects)."""
    import jax

    mesh = jax.sharding.Mesh(np.array(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)


def episode_logger_class():
    from brax.training import logger as metric_logger

    class EpisodeMetricsLogger(metric_logger.EpisodeMetricsLogger):
        """Brax's logger of the training rollouts' finished episodes, with its state saved."""

        def state(self) -> dict:
            return {"episode": {k: list(v) for k, v in self._ep_metrics_buffer.items()},
                    "train": {k: list(v) for k, v in self._train_metrics_buffer.items()},
                    "num_steps": int(self._num_steps), "last_log_steps": int(self._last_log_steps),
                    "log_count": int(self._log_count)}

        def load(self, state: dict) -> None:
            for name, values in state.get("episode", {}).items():
                self._ep_metrics_buffer[name].extend(values)
            for name, values in state.get("train", {}).items():
                self._train_metrics_buffer[name].extend(values)
            self._num_steps = int(state.get("num_steps", 0))
            self._last_log_steps = int(state.get("last_log_steps", 0))
            self._log_count = int(state.get("log_count", 0))

    return EpisodeMetricsLogger


def seed_keys(seed: int, process_id: int = 0):
    """`train`'s first keys from the run's seed, split as Brax's `ppo.train` splits them:
    (global_key, local_key, key_env, eval_key), the last three the process's."""
    import jax

    key = jax.random.PRNGKey(seed)
    global_key, local_key = jax.random.split(key)
    local_key = jax.random.fold_in(local_key, process_id)
    local_key, key_env, eval_key = jax.random.split(local_key, 3)
    return global_key, local_key, key_env, eval_key


def env_keys(key_env, num_envs: int, devices: int):
    """(devices, num_envs / devices, 2) the reset keys of a process's `num_envs` training envs
    (Brax's split of key_env): env i of the process gets the i-th key of one split, whatever the
    device count, so that everything its episodes draw at their resets (commands, the twin's
    `draw_episode` and `draw_body`; the auto-reset's keys follow from the env's own) is a
    function of the run's seed and the env's index alone: devices=1 and devices=2 draw the
    same, and a resume that changes devices keeps each env's."""
    import jax

    keys = jax.random.split(key_env, num_envs)
    return keys.reshape((devices, -1) + keys.shape[1:])


# --- set-up: devices, schedule, environments, networks, optimiser ---------------------------------
ACTION_REPEAT = 1  # Brax's default; `train` takes no action_repeat


class Topology(NamedTuple):
    """Where the loop runs: this process among process_count, the first local_devices_to_use
    of its local devices (`devices`), device_count = local_devices_to_use * process_count."""
    process_count: int
    process_id: int
    local_devices_to_use: int
    devices: list
    device_count: int


def device_topology(max_devices_per_host: int | None) -> Topology:
    """This process's Topology, the local devices capped at max_devices_per_host (Brax's)."""
    import jax

    process_count = jax.process_count()
    process_id = jax.process_index()
    local_devices_to_use = jax.local_device_count()
    if max_devices_per_host:
        local_devices_to_use = min(local_devices_to_use, max_devices_per_host)
    return Topology(process_count, process_id, local_devices_to_use,
                    jax.local_devices()[:local_devices_to_use],
                    local_devices_to_use * process_count)


class Schedule(NamedTuple):
    """Brax's counts of a run: env steps per training step (batch_size * unroll_length *
    num_minibatches), epochs after the initial evaluation, training steps per epoch."""
    env_step_per_training_step: int
    num_evals_after_init: int
    num_training_steps_per_epoch: int

    @property
    def env_steps_per_epoch(self) -> int:
        return self.num_training_steps_per_epoch * self.env_step_per_training_step


def schedule(num_timesteps: int, num_evals: int, batch_size: int, unroll_length: int,
             num_minibatches: int) -> Schedule:
    """The Schedule of num_timesteps env steps in num_evals evaluations, rounded up to whole
    training steps per epoch as Brax rounds them."""
    env_step_per_training_step = batch_size * unroll_length * num_minibatches * ACTION_REPEAT
    num_evals_after_init = max(num_evals - 1, 1)
    num_training_steps_per_epoch = int(np.ceil(
        num_timesteps / (num_evals_after_init * env_step_per_training_step)))
    return Schedule(env_step_per_training_step, num_evals_after_init,
                    num_training_steps_per_epoch)


def reset_training_envs(environment, key_env, topology: Topology, *, num_envs: int,
                        episode_length: int, wrap_env_fn, randomization_fn,
                        announce: Callable[[str], None]):
    """(env, key_envs, env_state): the environment wrapped for training as Brax wraps it
    (episode_length, auto-reset, the devices' randomisation), the reset keys (devices,
    envs/device, 2) of `env_keys` and the pmapped reset's states, leaves (devices, envs/device,
    ...); envs/device = num_envs / device_count."""
    import jax
    from brax.training.agents.ppo import train as brax_ppo

    env = brax_ppo._maybe_wrap_env(environment, True, num_envs, episode_length, ACTION_REPEAT,
                                   topology.device_count, key_env, wrap_env_fn, randomization_fn)
    key_envs = env_keys(key_env, num_envs // topology.process_count,
                        topology.local_devices_to_use)
    announce(f"resetting {num_envs} training environments (compiling the reset) ...")
    env_state = jax.pmap(env.reset, axis_name=PMAP_AXIS_NAME)(key_envs)
    return env, key_envs, env_state


def make_networks(network_factory, env, env_state, normalize_observations: bool):
    """(ppo_network, make_policy) for env's observations (env_state.obs leaves (devices,
    envs/device, *obs_shape)), the normaliser in front when normalize_observations."""
    import jax
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import networks as ppo_networks

    obs_shape = jax.tree_util.tree_map(lambda x: x.shape[2:], env_state.obs)
    normalize = running_statistics.normalize if normalize_observations else (lambda x, y: x)
    ppo_network = network_factory(obs_shape, env.action_size, preprocess_observations_fn=normalize)
    return ppo_network, ppo_networks.make_inference_fn(ppo_network, compute_value=False)


def make_optimizer(learning_rate: float, max_grad_norm: float | None):
    """Adam, after clipping the gradients' global norm to max_grad_norm (None: no clipping)."""
    import optax

    base_optimizer = optax.adam(learning_rate=learning_rate)
    if max_grad_norm is not None:
        return optax.chain(optax.clip_by_global_norm(max_grad_norm), base_optimizer)
    return base_optimizer


def make_loss_and_pgrad(ppo_network, *, entropy_cost: float, discounting: float,
                        reward_scaling: float, gae_lambda: float, clipping_epsilon: float):
    """Brax's PPO loss (normalised advantages, value loss weight 0.5, no value clipping) and its
    gradient, averaged over the devices: (params, normalizer_params, data, key) ->
    ((loss, metrics), grads)."""
    from brax.training import gradients
    from brax.training.agents.ppo import losses as ppo_losses

    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss, ppo_network=ppo_network, entropy_cost=entropy_cost,
        discounting=discounting, reward_scaling=reward_scaling, gae_lambda=gae_lambda,
        clipping_epsilon=clipping_epsilon, normalize_advantage=True, vf_coefficient=0.5,
        clipping_epsilon_value=None, use_distributional_critic=False)
    return gradients.loss_and_pgrad(loss_fn, pmap_axis_name=PMAP_AXIS_NAME, has_aux=True)


def init_training_state(ppo_network, optimizer, key_policy, key_value, obs,
                        initial_params: Callable | None = None):
    """Brax's fresh TrainingState: the networks initialised from key_policy and key_value, the
    normaliser for obs's last axis (obs leaves (..., obs_size)), Adam's state, env_steps 0.
    initial_params, if given, replaces the policy params and normaliser before Adam's init."""
    import jax
    import jax.numpy as jnp
    from brax.training import types
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import losses as ppo_losses
    from brax.training.agents.ppo import train as brax_ppo

    init_params = ppo_losses.PPONetworkParams(policy=ppo_network.policy_network.init(key_policy),
                                              value=ppo_network.value_network.init(key_value))
    obs_spec = jax.tree_util.tree_map(lambda x: specs.Array(x.shape[-1:], jnp.dtype("float32")),
                                      obs)
    normalizer_params = running_statistics.init_state(brax_ppo._remove_pixels(obs_spec))
    if initial_params is not None:
        policy_params, normalizer_params = initial_params(init_params.policy, normalizer_params)
        init_params = init_params.replace(policy=policy_params)
    return brax_ppo.TrainingState(
        optimizer_state=optimizer.init(init_params), params=init_params,
        normalizer_params=normalizer_params, env_steps=types.UInt64(hi=0, lo=0))


def make_evaluator(environment, eval_env, eval_key, make_policy, *, num_eval_envs: int,
                   episode_length: int, wrap_env_fn, randomization_fn,
                   deterministic_eval: bool):
    """Brax's Evaluator of num_eval_envs episodes of episode_length steps on eval_env (the
    training environment if None), wrapped as Brax wraps it, its first key eval_key."""
    from brax.training import acting
    from brax.training.agents.ppo import train as brax_ppo

    eval_env = brax_ppo._maybe_wrap_env(eval_env or environment, True, num_eval_envs,
                                        episode_length, ACTION_REPEAT, 1, eval_key,
                                        wrap_env_fn, randomization_fn)
    return acting.Evaluator(eval_env, functools.partial(make_policy,
                                                        deterministic=deterministic_eval),
                            num_eval_envs=num_eval_envs, episode_length=episode_length,
                            action_repeat=ACTION_REPEAT, key=eval_key)
