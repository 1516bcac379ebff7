"""Brax PPO's training loop, written out so that a run can be stopped and resumed exactly.

`brax.training.agents.ppo.train.train` (brax 0.14.2) is one function: its state between epochs
(the Adam moments, the PRNG keys, the training environments' states) lives in local variables,
and its `restore_checkpoint_path` restores only the normaliser, policy and value parameters.
`train` here is the same algorithm built from Brax's own pieces (`ppo_networks`, `ppo_losses.
compute_ppo_loss`, `gradients.loss_and_pgrad`, `acting.generate_unroll`, `acting.Evaluator`,
`running_statistics`, optax, `EpisodeMetricsLogger`), line for line where our configuration uses
it (the features we never use, vision, pixel augmentation, the adaptive-KL learning rate,
bootstrap on timeout, the distributional critic, resets between evaluations, are left out), with
the same key splits in the same order: a fresh run gives Brax's parameters bit for bit.

It is cut where Brax's function has its nested functions, each a function here of explicit
arguments: the set-up (`device_topology`, `schedule`, `reset_training_envs`, `make_networks`,
`make_optimizer`, `make_loss_and_pgrad`, `init_training_state`, `make_evaluator`), the restore
(`restore_saved_state`, `restore_brax_params`), the jitted epoch over a `Learner` (its static
parts): `minibatch_step` < `sgd_step` < `training_step` (a `rollout`, the normaliser update,
the SGD epochs) < `training_epoch` (`pmapped_training_epoch` maps it over the devices), and
the host loop: `training_epoch_with_timing`, `advance_epoch`, `run_epochs` with the checkpoint
hook's `make_saver`, `evaluate`.

Its state at an epoch boundary is a `LoopState`: Brax's `TrainingState` (optimizer state, params,
normaliser, env steps), the training environments' states, the local PRNG key, key_envs, the
evaluator's key (the one the evaluation of that step will use); beside it, the training-episode
logger's buffers. `policy_params_fn(step, make_policy, params, save_state)` gets, beside Brax's
three arguments, `save_state(directory)`, which writes that state (`save_state` below); passing
the directory back as `restore_state=` continues the run exactly where it was written: the
same parameters, bit for bit, as the run that was not stopped (same device count; with another
one the state is carried over, the env batch re-split, but the per-device keys and gradient
means differ; with several processes only the TrainingState, the same on all of them, is
restored). `restore_params=` is Brax's params-only restore, for checkpoints without it.

Two departures from Brax that change no result: no evaluator is built when run_evals is off
(Brax builds one and compiles its reset), and the params handed to the evaluation are plain
arrays (Brax's carry the device mesh they came from, so its jitted evaluation is compiled again
at the second evaluation; here once). The training epoch is compiled ahead of its first call,
so that its compilation is announced and the first epoch's steps/s is the training's alone.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import pathlib
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

PMAP_AXIS_NAME = "i"  # brax.training.agents.ppo.train._PMAP_AXIS_NAME
STATE_FORMAT = 1
ARRAYS_FILE = "arrays.npz"
MANIFEST_FILE = "manifest.json"
# The groups of the saved pytree; the env-batched ones have leading axes (devices, envs/device).
GROUPS = ("training_state", "env_state", "local_key", "key_envs", "eval_key")
BATCHED_GROUPS = ("env_state", "key_envs")


class StateMismatch(ValueError):
    """A saved training state that does not fit this run's (other networks, env, batch)."""


def _keystr(path) -> str:
    import jax

    return jax.tree_util.keystr(path)


def save_state(directory: pathlib.Path, tree: dict, host: dict) -> None:
    """Write a pytree of arrays (the LoopState groups) and JSON host data to directory/:
    arrays.npz (leaf i as a{i}) and manifest.json (each leaf's key path, shape, dtype)."""
    import jax

    directory.mkdir(parents=True, exist_ok=True)
    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    arrays = {f"a{i}": np.asarray(leaf) for i, (_, leaf) in enumerate(leaves)}
    manifest = {"format": STATE_FORMAT,
                "leaves": [{"path": _keystr(path), "shape": list(arrays[f"a{i}"].shape),
                            "dtype": str(arrays[f"a{i}"].dtype)}
                           for i, (path, _) in enumerate(leaves)],
                "host": host}
    with (directory / ARRAYS_FILE).open("wb") as f:
        np.savez(f, **arrays)
    (directory / MANIFEST_FILE).write_text(json.dumps(manifest) + "\n")


def read_state(directory: pathlib.Path) -> tuple[list[np.ndarray], dict]:
    """(the leaves, manifest) of a saved state; ValueError if it is incomplete or damaged."""
    manifest_file = directory / MANIFEST_FILE
    if not manifest_file.is_file() or not (directory / ARRAYS_FILE).is_file():
        raise ValueError(f"{directory} holds no saved training state")
    manifest = json.loads(manifest_file.read_text())
    if manifest.get("format") != STATE_FORMAT:
        raise ValueError(f"{directory}: training-state format {manifest.get('format')!r}, "
                         f"this code reads {STATE_FORMAT}")
    with np.load(directory / ARRAYS_FILE) as data:
        leaves = [np.asarray(data[f"a{i}"]) for i in range(len(manifest["leaves"]))]
    for leaf, meta in zip(leaves, manifest["leaves"]):
        if list(leaf.shape) != meta["shape"] or str(leaf.dtype) != meta["dtype"]:
            raise ValueError(f"{directory}: leaf {meta['path']} is {leaf.dtype}{list(leaf.shape)}, "
                             f"the manifest says {meta['dtype']}{meta['shape']}")
    return leaves, manifest


def fit_state(template: dict, leaves: list[np.ndarray], manifest: dict) -> tuple[dict, bool]:
    """The saved leaves in the template's structure (jnp arrays of the template's dtypes), and
    whether the env batch was re-split over another device count. StateMismatch names the first
    leaf that does not fit."""
    import jax
    import jax.numpy as jnp

    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(template)
    groups = tuple(f"['{g}']" for g in template)  # only the template's groups are restored
    chosen = [i for i, meta in enumerate(manifest["leaves"]) if meta["path"].startswith(groups)]
    saved = [manifest["leaves"][i] for i in chosen]
    leaves = [leaves[i] for i in chosen]
    if len(saved) != len(paths_leaves):
        raise StateMismatch(f"the saved state has {len(saved)} arrays, "
                            f"this run's {len(paths_leaves)}")
    out, resplit = [], False
    for (path, like), meta, leaf in zip(paths_leaves, saved, leaves):
        name = _keystr(path)
        like = jnp.asarray(like)
        if meta["path"] != name:
            raise StateMismatch(f"saved array {meta['path']} where this run has {name}")
        if leaf.dtype != like.dtype:
            raise StateMismatch(f"{name}: saved {leaf.dtype}, this run's {like.dtype}")
        if leaf.shape != like.shape:
            batched = name.startswith(tuple(f"['{g}']" for g in BATCHED_GROUPS))
            if (batched and leaf.ndim >= 2 and like.ndim == leaf.ndim
                    and leaf.shape[0] * leaf.shape[1] == like.shape[0] * like.shape[1]
                    and leaf.shape[2:] == like.shape[2:]):
                leaf, resplit = leaf.reshape(like.shape), True
            else:
                raise StateMismatch(f"{name}: saved shape {leaf.shape}, this run's {like.shape}")
        out.append(jnp.asarray(leaf, dtype=like.dtype))
    return jax.tree_util.tree_unflatten(treedef, out), resplit


def _unpmap(v):  # brax ppo/train.py
    import jax

    return jax.tree_util.tree_map(lambda x: x.addressable_shards[0].data.squeeze(0), v)


def _strip_weak_type(tree):  # brax ppo/train.py
    import jax
    import jax.numpy as jnp

    def f(leaf):
        leaf = jnp.asarray(leaf)
        return jnp.astype(leaf, leaf.dtype)

    return jax.tree_util.tree_map(f, tree)


def _shard_over(devices, tree):
    """Arrays with a leading device axis, placed one slice per device (what pmap expects)."""
    import jax

    mesh = jax.sharding.Mesh(np.array(devices), ("replica",))
    sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("replica"))
    return jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)


def _episode_logger_class():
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


# --- the state between epochs, its restore --------------------------------------------------------
class LoopState(NamedTuple):
    """The loop's state at an epoch boundary, the groups `save_state` writes (GROUPS).
    training_state: Brax's TrainingState (in the epochs replicated, leading axis (devices,));
    env_state: the training envs' states, leaves (devices, envs/device, ...); local_key (2,);
    key_envs (devices, envs/device, 2); eval_key (2,): the key of this step's evaluation."""
    training_state: Any
    env_state: Any
    local_key: Any
    key_envs: Any
    eval_key: Any


def restore_saved_state(state: LoopState, directory: pathlib.Path, topology: Topology, *,
                        restore_step: int, with_eval_key: bool,
                        announce: Callable[[str], None]) -> tuple[LoopState, bool, dict | None]:
    """(state, exact, the episode logger's saved buffers or None): state with what `directory`
    (save_state's) holds. One process: all of it (the env batch re-split if the device count
    changed; the eval key where with_eval_key, an evaluator runs). Several: the TrainingState
    only, the local key folded with restore_step. exact is False, state as it was, where the
    saved state does not fit (a note says why)."""
    import jax

    # Several processes: the state was saved by process 0, whose env states and keys are its
    # own; the others' were not saved. The TrainingState (the same on every process) is
    # restored there, the env states and keys restart (the local key folded with the step, as
    # after a params-only restore).
    whole = topology.process_count == 1
    template = {"training_state": state.training_state}
    if whole:
        template.update(env_state=state.env_state, local_key=state.local_key,
                        key_envs=state.key_envs, eval_key=state.eval_key)
    try:
        leaves, manifest = read_state(directory)
        whole = whole and int(manifest["host"].get("processes", 1)) == 1
        restored, resplit = fit_state(template, leaves, manifest)
    except (StateMismatch, ValueError, OSError) as err:
        announce(f"note: the saved training state cannot be restored ({err}); restoring "
                 "the normaliser, policy and value parameters only")
        return state, False, None
    state, logger_state = state._replace(training_state=restored["training_state"]), None
    if whole:
        state = state._replace(env_state=_shard_over(topology.devices, restored["env_state"]),
                               local_key=restored["local_key"], key_envs=restored["key_envs"])
        if with_eval_key:
            state = state._replace(eval_key=restored["eval_key"])
        logger_state = manifest["host"].get("episode_logger", {})
    else:
        state = state._replace(local_key=jax.random.fold_in(state.local_key, restore_step))
        announce("note: several processes: the optimizer state, params and normaliser "
                 "are restored; each process's env states and PRNG keys restart")
    if resplit:
        announce("note: the run continues on another device count: the saved state "
                 "(optimizer, params, normaliser, env states, keys) is restored, the "
                 "env batch re-split over the devices; the result is not bit-for-bit "
                 "the one-device-count run's (per-device keys and gradient means)")
    return state, True, logger_state


def restore_brax_params(state: LoopState, restore_params, restore_step: int) -> LoopState:
    """Brax's restore_checkpoint_path: (normaliser, policy, value) into the TrainingState, the
    steps counted on from restore_step, the local key folded with it."""
    import jax
    from brax.training import types

    training_state = state.training_state.replace(
        normalizer_params=restore_params[0],
        params=state.training_state.params.replace(policy=restore_params[1],
                                                   value=restore_params[2]),
        env_steps=types.UInt64(hi=0, lo=0) + int(restore_step))
    return state._replace(training_state=training_state,
                          local_key=jax.random.fold_in(state.local_key, restore_step))


def restore(state: LoopState, restore_state: pathlib.Path | None, restore_params,
            restore_step: int, *, topology: Topology, evaluator, episode_logger,
            announce: Callable[[str], None]) -> LoopState:
    """`train`'s restore: the saved state in restore_state where it fits (the episode logger's
    buffers loaded where it is whole), else restore_params (Brax's), else state as it is."""
    exact = False
    if restore_state is not None:
        state, exact, logger_state = restore_saved_state(
            state, restore_state, topology, restore_step=restore_step,
            with_eval_key=evaluator is not None, announce=announce)
        if logger_state is not None:
            episode_logger.load(logger_state)
    if not exact and restore_params is not None:
        state = restore_brax_params(state, restore_params, restore_step)
    return state


# --- the jitted training epoch: rollouts, SGD epochs, minibatch steps -----------------------------
@dataclasses.dataclass(frozen=True, eq=False)
class Learner:
    """What the training epoch is built from (static in its trace). Shapes below are per
    device: E = envs/device, T = unroll_length, N = B * M / devices rollout rows per training
    step (B batch_size, M num_minibatches), num_unrolls = B * M / num_envs unrolls per env.
    loss_and_pgrad: `make_loss_and_pgrad`'s; log_episodes: the training-episode logger's
    update_episode_metrics (None: not logged)."""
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
    env_state (leaves (E, ...)), key (2,)). Returns (carry, metrics, each
    (num_updates_per_batch, M))."""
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
    if learner.log_episodes is not None:
        jax.debug.callback(learner.log_episodes,
                           data.extras["state_extras"]["episode_metrics"],
                           data.extras["state_extras"]["episode_done"], metrics)
    return (new_training_state, state, new_key), metrics


def training_epoch(learner: Learner, training_state, env_state, key):
    """num_training_steps_per_epoch `training_step`s, on one device (`pmapped_training_epoch`
    maps it). key (2,); returns (training_state, env_state, loss metrics averaged, each ())."""
    import jax
    import jax.numpy as jnp

    (training_state, env_state, _), loss_metrics = jax.lax.scan(
        functools.partial(training_step, learner), (training_state, env_state, key), (),
        length=learner.schedule.num_training_steps_per_epoch)
    loss_metrics = jax.tree_util.tree_map(jnp.mean, loss_metrics)
    return training_state, env_state, loss_metrics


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
                               schedule: Schedule, announce: Callable[[str], None]):
    """One pmapped epoch (epoch_fn: `pmapped_training_epoch`'s), compiled ahead at the first
    call, so that its compilation is announced and not counted; keys (devices, 2). Returns
    (training_state, env_state, metrics {training/sps, training/walltime, training/<loss>},
    clock)."""
    import jax
    import jax.numpy as jnp

    training_state, env_state = _strip_weak_type((training_state, env_state))
    compiled = clock.compiled
    if compiled is None:  # compiled ahead, so that its time is told apart
        announce("compiling the training epoch (the first epoch's row comes after it) ...")
        t = time.time()
        compiled = epoch_fn.lower(training_state, env_state, keys).compile()
        announce(f"training epoch compiled in {time.time() - t:.0f} s; training ...")
    t = time.time()
    result = compiled(training_state, env_state, keys)
    training_state, env_state, metrics = _strip_weak_type(result)
    metrics = jax.tree_util.tree_map(jnp.mean, metrics)
    jax.tree_util.tree_map(lambda x: x.block_until_ready(), metrics)
    epoch_training_time = time.time() - t
    walltime = clock.walltime + epoch_training_time
    sps = schedule.env_steps_per_epoch / epoch_training_time
    metrics = {"training/sps": sps, "training/walltime": walltime,
               **{f"training/{name}": value for name, value in metrics.items()}}
    return training_state, env_state, metrics, EpochClock(compiled, walltime)


def advance_epoch(epoch_fn, clock: EpochClock, state: LoopState, topology: Topology,
                  schedule: Schedule, announce: Callable[[str], None]):
    """The next epoch of the loop: its keys split off the local key, the timed epoch, the
    env keys split on (Brax's, for its resets between evaluations). Returns (state,
    training metrics, clock)."""
    import jax

    epoch_key, local_key = jax.random.split(state.local_key)
    epoch_keys = jax.random.split(epoch_key, topology.local_devices_to_use)
    training_state, env_state, metrics, clock = training_epoch_with_timing(
        epoch_fn, clock, state.training_state, state.env_state, epoch_keys, schedule, announce)
    key_envs = jax.vmap(lambda x, s: jax.random.split(x[0], s), in_axes=(0, None))(
        state.key_envs, state.key_envs.shape[1])
    return (LoopState(training_state, env_state, local_key, key_envs, state.eval_key),
            metrics, clock)


def current_params(training_state):
    """(normaliser, policy, value) of device 0 of a replicated TrainingState, as plain arrays:
    _unpmap's carry the mesh they came from (compat's replicated initial state, then the
    pmapped epoch's), and the jitted evaluation, whose state takes it on, would be compiled for
    each (twice in a run, on top of the first compilation; a small host copy per epoch)."""
    import jax
    import jax.numpy as jnp

    params = _unpmap((training_state.normalizer_params, training_state.params.policy,
                      training_state.params.value))
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), params)


def make_saver(state: LoopState, topology: Topology, episode_logger) -> Callable:
    """policy_params_fn's save_state(directory): writes `state` (replicated; device 0's
    TrainingState) and the episode logger's buffers with save_state. Called before the next
    epoch, which donates these buffers."""
    def save(directory):
        training_state = _unpmap(state.training_state)
        host = {"episode_logger": episode_logger.state(),
                "devices": topology.local_devices_to_use, "processes": topology.process_count,
                "steps": int(_unpmap(state.training_state.env_steps))}
        save_state(pathlib.Path(directory),
                   {**state._asdict(), "training_state": training_state}, host)
    return save


def evaluate(evaluator, eval_key, params, training_metrics: dict) -> tuple[dict, Any]:
    """(metrics, the next evaluation's key): Brax's evaluation of params with key eval_key."""
    evaluator._key = eval_key
    metrics = evaluator.run_evaluation(params, training_metrics)
    return metrics, evaluator._key


def run_epochs(state: LoopState, epoch_fn, *, topology: Topology, schedule: Schedule,
               evaluator, evaluate_initial: bool, make_policy, episode_logger,
               progress_fn: Callable, policy_params_fn: Callable,
               announce: Callable[[str], None]) -> tuple[LoopState, dict]:
    """Brax's loop over epochs from a replicated state: the initial evaluation (where
    evaluate_initial), then num_evals_after_init epochs, each followed (process 0) by
    policy_params_fn (the checkpoint hook, with `make_saver`), the evaluation (evaluator not
    None) and progress_fn. Returns (state, the last metrics)."""
    # The run's global step (Brax counts from 0 after a restore; here the count is restored).
    current_step = int(_unpmap(state.training_state.env_steps))
    metrics, next_eval_key = {}, state.eval_key
    if evaluate_initial:
        announce("evaluating the initial policy (compiling the evaluation) ...")
        metrics, next_eval_key = evaluate(evaluator, state.eval_key,
                                          current_params(state.training_state), {})
        progress_fn(current_step, metrics)
    policy_params_fn(current_step, make_policy, current_params(state.training_state),
                     make_saver(state, topology, episode_logger))
    state, clock = state._replace(eval_key=next_eval_key), EpochClock()
    for _ in range(schedule.num_evals_after_init):
        state, training_metrics, clock = advance_epoch(epoch_fn, clock, state, topology,
                                                       schedule, announce)
        current_step = int(_unpmap(state.training_state.env_steps))
        if topology.process_id != 0:
            continue
        policy_params_fn(current_step, make_policy, current_params(state.training_state),
                         make_saver(state, topology, episode_logger))
        metrics = training_metrics
        if evaluator is not None:
            metrics, eval_key = evaluate(evaluator, state.eval_key,
                                         current_params(state.training_state), training_metrics)
            state = state._replace(eval_key=eval_key)
        progress_fn(current_step, metrics)
    return state, metrics


# --- the whole run --------------------------------------------------------------------------------
def train(environment, num_timesteps: int, *, eval_env=None, num_envs: int, episode_length: int,
          learning_rate: float, entropy_cost: float, discounting: float, gae_lambda: float,
          clipping_epsilon: float, unroll_length: int, batch_size: int, num_minibatches: int,
          num_updates_per_batch: int, reward_scaling: float, max_grad_norm: float | None,
          normalize_observations: bool, num_evals: int, num_eval_envs: int, run_evals: bool,
          log_training_metrics: bool, seed: int, network_factory,
          progress_fn: Callable[[int, dict], None] = lambda *a: None,
          policy_params_fn: Callable[..., None] = lambda *a: None,
          max_devices_per_host: int | None = None, wrap_env_fn=None, randomization_fn=None,
          restore_state: pathlib.Path | None = None, restore_params: Any = None,
          restore_step: int = 0, announce: Callable[[str], None] = lambda msg: None,
          deterministic_eval: bool = False, initial_params: Callable | None = None):
    """Brax 0.14.2 `ppo.train(...)` with these arguments (and its defaults for the rest:
    action_repeat 1, normalize_advantage, vf_loss_coefficient 0.5, use_pmap_on_reset, welford
    normaliser); returns (make_policy, params, metrics) as it does.

    restore_state: a directory written by save_state (policy_params_fn's fourth argument): the
    run continues from it exactly. restore_params: (normaliser, policy, value) as Brax's
    restore_checkpoint_path loads them; used where restore_state is None or does not fit this
    run (a note says why), with the local key folded with restore_step so that the resumed
    run does not replay the first one's random numbers. announce: one-line messages on what is
    being done (resetting, compiling), for the progress output.

    deterministic_eval: the evaluations run the policy's mode (the mean, as the exported policy
    acts) instead of sampling (Brax's deterministic_eval). initial_params: (policy params,
    normaliser state) -> (policy params, normaliser state), applied to the fresh ones before
    the optimiser is initialised (the start of a fine-tuning: train.py's init_policy=); the key
    splits are unchanged, the value network stays as initialised. Both left out: Brax's run.
    """
    import jax
    from brax.training import pmap as brax_pmap

    assert batch_size * num_minibatches % num_envs == 0
    topology = device_topology(max_devices_per_host)
    steps = schedule(num_timesteps, num_evals, batch_size, unroll_length, num_minibatches)
    # The keys, split as Brax splits them.
    global_key, local_key, key_env, eval_key = seed_keys(seed, topology.process_id)
    key_policy, key_value = jax.random.split(global_key)
    assert num_envs % topology.device_count == 0
    wrapping = {"episode_length": episode_length, "wrap_env_fn": wrap_env_fn,
                "randomization_fn": randomization_fn}
    env, key_envs, env_state = reset_training_envs(environment, key_env, topology,
                                                   num_envs=num_envs, announce=announce,
                                                   **wrapping)
    ppo_network, make_policy = make_networks(network_factory, env, env_state,
                                             normalize_observations)
    episode_logger = _episode_logger_class()(
        steps_between_logging=steps.env_step_per_training_step, progress_fn=progress_fn)
    learner = make_learner(
        env, ppo_network, make_policy, steps, learning_rate=learning_rate,
        max_grad_norm=max_grad_norm, unroll_length=unroll_length,
        num_unrolls=batch_size * num_minibatches // num_envs, num_minibatches=num_minibatches,
        num_updates_per_batch=num_updates_per_batch,
        log_episodes=episode_logger.update_episode_metrics if log_training_metrics else None,
        entropy_cost=entropy_cost, discounting=discounting, reward_scaling=reward_scaling,
        gae_lambda=gae_lambda, clipping_epsilon=clipping_epsilon)
    training_state = init_training_state(ppo_network, learner.optimizer, key_policy, key_value,
                                         env_state.obs, initial_params)
    evaluator = None
    if run_evals:
        evaluator = make_evaluator(environment, eval_env, eval_key, make_policy,
                                   num_eval_envs=num_eval_envs,
                                   deterministic_eval=deterministic_eval, **wrapping)
    state = LoopState(training_state, env_state, local_key, key_envs, eval_key)

    state = restore(state, restore_state, restore_params, restore_step, topology=topology,
                    evaluator=evaluator, episode_logger=episode_logger, announce=announce)
    if num_timesteps == 0:
        ts = state.training_state
        return make_policy, (ts.normalizer_params, ts.params.policy, ts.params.value), {}

    state = state._replace(
        training_state=jax.device_put_replicated(state.training_state, topology.devices))
    state, metrics = run_epochs(
        state, pmapped_training_epoch(learner), topology=topology, schedule=steps,
        evaluator=evaluator,
        evaluate_initial=topology.process_id == 0 and num_evals > 1 and run_evals,
        make_policy=make_policy, episode_logger=episode_logger, progress_fn=progress_fn,
        policy_params_fn=policy_params_fn, announce=announce)
    brax_pmap.assert_is_replicated(state.training_state)
    params = current_params(state.training_state)
    brax_pmap.synchronize_hosts()
    return make_policy, params, metrics
