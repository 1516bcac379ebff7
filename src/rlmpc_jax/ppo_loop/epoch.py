"""One training epoch as Brax writes it: the rollout, the SGD steps over minibatches, the
epoch pmapped over the devices and timed (`advance_epoch`)."""
from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from rlmpc_jax.ppo_loop.resume import LoopState
from rlmpc_jax.ppo_loop.setup import (
    Schedule,
    Topology,
    make_loss_and_pgrad,
    make_optimizer,
    strip_weak_type,
)
from rlmpc_jax.ppo_loop.state import PMAP_AXIS_NAME


# --- the jitted training epoch: rollouts, SGD epochs, minibatch steps -----------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Learner:
    """What the training epoch is built from (static in its trace). Shapes below are per
    device: E = envs/device, T = unroll_length, N = B * M / devices rollout rows per training
    step (B batch_size, M num_minibatches), num_unrolls = B * M / num_envs unrolls per env.
    loss_and_pgrad: `make_loss_and_pgrad`'s; log_episodes: the training-episode logger's
    update_episode_metrics (None: not logged), called after each epoch with each of its
    training steps' rollout episodes (`log_training_episodes`)."""
    env: Any
    make_policy: Callable
    optimizer: Any
    loss_and_pgrad: Callable
    learning_rate: float
    unroll_length: int
    num_unrolls: int
    num_minibatches: int
    num_updates_per_batch: int
    schedule: Schedule
    log_episodes: Callable | None


def make_learner(env, ppo_network, make_policy, schedule: Schedule, *, learning_rate: float,
                 max_grad_norm: float | None, unroll_length: int, num_unrolls: int,
                 num_minibatches: int, num_updates_per_batch: int,
                 log_episodes: Callable | None, **loss_settings) -> Learner:
    """The Learner of these settings: `make_optimizer`'s optimiser, `make_loss_and_pgrad`'s
    loss of loss_settings (entropy_cost, discounting, reward_scaling, gae_lambda,
    clipping_epsilon)."""
    return Learner(env=env, make_policy=make_policy,
                   optimizer=make_optimizer(learning_rate, max_grad_norm),
                   loss_and_pgrad=make_loss_and_pgrad(ppo_network, **loss_settings),
                   learning_rate=learning_rate, unroll_length=unroll_length,
                   num_unrolls=num_unrolls, num_minibatches=num_minibatches,
                   num_updates_per_batch=num_updates_per_batch, schedule=schedule,
                   log_episodes=log_episodes)


def minibatch_step(learner: Learner, carry, data, normalizer_params):
    """One Adam step on one minibatch (Brax's minibatch_step). carry: (optimizer_state, params,
    key (2,)); data: Transition, leaves (N / M, T, ...). Returns (carry, metrics {loss terms,
    learning_rate}, each ())."""
    import jax
    import jax.numpy as jnp
    import optax

    optimizer_state, params, key = carry
    key, key_loss = jax.random.split(key)
    (_, metrics), grads = learner.loss_and_pgrad(params, normalizer_params, data, key_loss)
    metrics["learning_rate"] = jnp.array(learner.learning_rate)
    params_update, optimizer_state = learner.optimizer.update(grads, optimizer_state)
    params = optax.apply_updates(params, params_update)
    return (optimizer_state, params, key), metrics


def sgd_step(learner: Learner, carry, unused_t, data, normalizer_params):
    """One pass over a training step's data (Brax's sgd_step): shuffled, cut into M minibatches
    of `minibatch_step`. carry: (optimizer_state, params, key (2,)); data: leaves (N, T, ...).
    Returns (carry, metrics, each (M,))."""
    import jax
    import jax.numpy as jnp

    optimizer_state, params, key = carry
    key, key_perm, key_grad = jax.random.split(key, 3)

    def convert_data(x):
        x = jax.random.permutation(key_perm, x)
        return jnp.reshape(x, (learner.num_minibatches, -1) + x.shape[1:])

    shuffled_data = jax.tree_util.tree_map(convert_data, data)
    (optimizer_state, params, _), metrics = jax.lax.scan(
        functools.partial(minibatch_step, learner, normalizer_params=normalizer_params),
        (optimizer_state, params, key_grad), shuffled_data, length=learner.num_minibatches)
    return (optimizer_state, params, key), metrics


def rollout(learner: Learner, env_state, policy, key):
    """num_unrolls unrolls of T steps of every env from env_state (leaves (E, ...)), each with
    a key split off the previous one's (Brax's training_step). Returns (env_state, data): data
    a Transition with the truncation and episode metrics, leaves (N, T, ...)."""
    import jax
    import jax.numpy as jnp
    from brax.training import acting

    def f(carry, unused_t):
        current_state, current_key = carry
        current_key, next_key = jax.random.split(current_key)
        next_state, data = acting.generate_unroll(
            learner.env, current_state, policy, current_key, learner.unroll_length,
            extra_fields=("truncation", "episode_metrics", "episode_done"))
        return (next_state, next_key), data

    (env_state, _), data = jax.lax.scan(f, (env_state, key), (), length=learner.num_unrolls)
    # Leading dimensions (batch_size * num_minibatches, unroll_length).
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 1, 2), data)
    data = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (-1,) + x.shape[2:]), data)
    assert data.discount.shape[1:] == (learner.unroll_length,)
    return env_state, data


def training_step(learner: Learner, carry, unused_t):
    """One PPO update (Brax's training_step): a `rollout` with the current policy, the normaliser
    updated with its observations, num_updates_per_batch `sgd_step`s. carry: (TrainingState,
    env_state (leaves (E, ...)), key (2,)). Returns (carry, (metrics, each
    (num_updates_per_batch, M); episodes)): episodes, where learner.log_episodes is set, the
    rollout's (episode_metrics {name: (N, T)}, episode_done (N, T)) for the episode logger,
    else (). Brax hands them to its logger here, through `jax.debug.callback`; they leave the
    epoch as outputs instead, so that the epoch has no host callback (JAX writes no program with
    one to its persistent compilation cache, and every training run would compile it anew)."""
    import jax
    from brax.training.acme import running_statistics
    from brax.training.agents.ppo import train as brax_ppo

    training_state, state, key = carry
    key_sgd, key_generate_unroll, new_key = jax.random.split(key, 3)
    policy = learner.make_policy((training_state.normalizer_params, training_state.params.policy,
                                  training_state.params.value))
    state, data = rollout(learner, state, policy, key_generate_unroll)
    # The normaliser is updated before the SGD steps (Brax, without adaptive KL).
    normalizer_params = running_statistics.update(
        training_state.normalizer_params, brax_ppo._remove_pixels(data.observation),
        pmap_axis_name=PMAP_AXIS_NAME, until_count=None)
    (optimizer_state, params, _), metrics = jax.lax.scan(
        functools.partial(sgd_step, learner, data=data, normalizer_params=normalizer_params),
        (training_state.optimizer_state, training_state.params, key_sgd), (),
        length=learner.num_updates_per_batch)
    new_training_state = brax_ppo.TrainingState(
        optimizer_state=optimizer_state, params=params, normalizer_params=normalizer_params,
        env_steps=training_state.env_steps + learner.schedule.env_step_per_training_step)
    episodes = ()
    if learner.log_episodes is not None:
        episodes = (data.extras["state_extras"]["episode_metrics"],
                    data.extras["state_extras"]["episode_done"])
    return (new_training_state, state, new_key), (metrics, episodes)


def training_epoch(learner: Learner, training_state, env_state, key):
    """num_training_steps_per_epoch `training_step`s, on one device (`pmapped_training_epoch`
    maps it). key (2,); returns (training_state, env_state, loss metrics averaged, each (),
    logged): logged, where learner.log_episodes is set, (episodes, loss metrics) of every
    training step, leaves (S, ...) with S = num_training_steps_per_epoch (`training_step`'s),
    for `log_training_episodes`; else ()."""
    import jax
    import jax.numpy as jnp

    (training_state, env_state, _), (loss_metrics, episodes) = jax.lax.scan(
        functools.partial(training_step, learner), (training_state, env_state, key), (),
        length=learner.schedule.num_training_steps_per_epoch)
    logged = (episodes, loss_metrics) if learner.log_episodes is not None else ()
    loss_metrics = jax.tree_util.tree_map(jnp.mean, loss_metrics)
    return training_state, env_state, loss_metrics, logged


def log_training_episodes(log_episodes: Callable | None, logged) -> None:
    """Hands each training step's rollout episodes and loss metrics to the episode logger
    (log_episodes(episode_metrics, episode_done, metrics), Brax's update_episode_metrics), in
    the order the steps ran, device by device: what Brax's callback does from inside the epoch.
    logged: the pmapped `training_epoch`'s, leaves (devices, S, ...)."""
    if log_episodes is None:
        return
    import jax

    (episode_metrics, episode_done), loss_metrics = jax.device_get(logged)
    devices, steps = episode_done.shape[:2]
    for d in range(devices):
        for s in range(steps):
            def pick(x):
                return x[d, s]
            log_episodes(jax.tree_util.tree_map(pick, episode_metrics), episode_done[d, s],
                         jax.tree_util.tree_map(pick, loss_metrics))


def pmapped_training_epoch(learner: Learner):
    """`training_epoch` over the devices: (training_state, env_state, keys (devices, 2)) ->
    the same with a leading device axis; the training and env states' buffers are donated."""
    import jax

    return jax.pmap(functools.partial(training_epoch, learner), axis_name=PMAP_AXIS_NAME,
                    donate_argnums=(0, 1))


# --- the host loop: timed epochs, evaluations, the checkpoint hook --------------------------------
class EpochClock(NamedTuple):
    """The training epoch compiled (None before the first one) and the epochs' time so far."""
    compiled: Any = None
    walltime: float = 0.0


def training_epoch_with_timing(epoch_fn, clock: EpochClock, training_state, env_state, keys,
                               schedule: Schedule, announce: Callable[[str], None],
                               log_episodes: Callable | None = None):
    """One pmapped epoch (epoch_fn: `pmapped_training_epoch`'s), compiled ahead at the first
    call, so that its compilation is announced and not counted; keys (devices, 2); then its
    training episodes to log_episodes (`log_training_episodes`, after the clock: the epoch's
    time is the device's). Returns (training_state, env_state, metrics {training/sps,
    training/walltime, training/<loss>}, clock)."""
    import jax
    import jax.numpy as jnp

    training_state, env_state = strip_weak_type((training_state, env_state))
    compiled = clock.compiled
    if compiled is None:  # compiled ahead, so that its time is told apart
        announce("compiling the training epoch (the first epoch's row comes after it) ...")
        t = time.time()
        compiled = epoch_fn.lower(training_state, env_state, keys).compile()
        announce(f"training epoch compiled in {time.time() - t:.0f} s; training ...")
    t = time.time()
    result = compiled(training_state, env_state, keys)
    training_state, env_state, metrics = strip_weak_type(result[:3])
    metrics = jax.tree_util.tree_map(jnp.mean, metrics)
    jax.tree_util.tree_map(lambda x: x.block_until_ready(), metrics)
    epoch_training_time = time.time() - t
    log_training_episodes(log_episodes, result[3])
    walltime = clock.walltime + epoch_training_time
    sps = schedule.env_steps_per_epoch / epoch_training_time
    metrics = {"training/sps": sps, "training/walltime": walltime,
               **{f"training/{name}": value for name, value in metrics.items()}}
    return training_state, env_state, metrics, EpochClock(compiled, walltime)


def advance_epoch(epoch_fn, clock: EpochClock, state: LoopState, topology: Topology,
                  schedule: Schedule, announce: Callable[[str], None],
                  log_episodes: Callable | None = None):
    """The next epoch of the loop: its keys split off the local key, the timed epoch (its
    training episodes to log_episodes), the env keys split on (Brax's, for its resets between
    evaluations). Returns (state, training metrics, clock)."""
    import jax

    epoch_key, local_key = jax.random.split(state.local_key)
    epoch_keys = jax.random.split(epoch_key, topology.local_devices_to_use)
    training_state, env_state, metrics, clock = training_epoch_with_timing(
        epoch_fn, clock, state.training_state, state.env_state, epoch_keys, schedule, announce,
        log_episodes)
    key_envs = jax.vmap(lambda x, s: jax.random.split(x[0], s), in_axes=(0, None))(
        state.key_envs, state.key_envs.shape[1])
    return (LoopState(training_state, env_state, local_key, key_envs, state.eval_key),
            metrics, clock)
