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

Its state at an epoch boundary is a `LoopState`: Brax's `TrainingState` (optimizer state, params,
normaliser, env steps), the training environments' states, the local PRNG key, key_envs, the
evaluator's key (the one the evaluation of that step will use) and the training-episode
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

import functools
import json
import pathlib
import time
from collections.abc import Callable
from typing import Any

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


# Long on purpose: Brax's `ppo.train` line for line, in its order of key splits (a fresh run must
# give Brax's parameters bit for bit); splitting it would hide that correspondence.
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
    import jax.numpy as jnp
    import optax
    from brax.training import acting, gradients, types
    from brax.training import pmap as brax_pmap
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import losses as ppo_losses
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    assert batch_size * num_minibatches % num_envs == 0
    action_repeat = 1
    process_count = jax.process_count()
    process_id = jax.process_index()
    local_devices_to_use = jax.local_device_count()
    if max_devices_per_host:
        local_devices_to_use = min(local_devices_to_use, max_devices_per_host)
    devices = jax.local_devices()[:local_devices_to_use]
    device_count = local_devices_to_use * process_count

    env_step_per_training_step = batch_size * unroll_length * num_minibatches * action_repeat
    num_evals_after_init = max(num_evals - 1, 1)
    num_training_steps_per_epoch = int(np.ceil(
        num_timesteps / (num_evals_after_init * env_step_per_training_step)))

    # The keys, split as Brax splits them.
    global_key, local_key, key_env, eval_key = seed_keys(seed, process_id)
    key_policy, key_value = jax.random.split(global_key)
    assert num_envs % device_count == 0

    env = brax_ppo._maybe_wrap_env(environment, True, num_envs, episode_length, action_repeat,
                                   device_count, key_env, wrap_env_fn, randomization_fn)
    key_envs = env_keys(key_env, num_envs // process_count, local_devices_to_use)
    announce(f"resetting {num_envs} training environments (compiling the reset) ...")
    env_state = jax.pmap(env.reset, axis_name=PMAP_AXIS_NAME)(key_envs)
    obs_shape = jax.tree_util.tree_map(lambda x: x.shape[2:], env_state.obs)

    normalize = running_statistics.normalize if normalize_observations else (lambda x, y: x)
    ppo_network = network_factory(obs_shape, env.action_size, preprocess_observations_fn=normalize)
    make_policy = ppo_networks.make_inference_fn(ppo_network, compute_value=False)

    base_optimizer = optax.adam(learning_rate=learning_rate)
    if max_grad_norm is not None:
        optimizer = optax.chain(optax.clip_by_global_norm(max_grad_norm), base_optimizer)
    else:
        optimizer = base_optimizer

    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss, ppo_network=ppo_network, entropy_cost=entropy_cost,
        discounting=discounting, reward_scaling=reward_scaling, gae_lambda=gae_lambda,
        clipping_epsilon=clipping_epsilon, normalize_advantage=True, vf_coefficient=0.5,
        clipping_epsilon_value=None, use_distributional_critic=False)
    loss_and_pgrad_fn = gradients.loss_and_pgrad(loss_fn, pmap_axis_name=PMAP_AXIS_NAME,
                                                 has_aux=True)
    metrics_aggregator = _episode_logger_class()(steps_between_logging=env_step_per_training_step,
                                                 progress_fn=progress_fn)

    def minibatch_step(carry, data, normalizer_params):
        optimizer_state, params, key = carry
        key, key_loss = jax.random.split(key)
        (_, metrics), grads = loss_and_pgrad_fn(params, normalizer_params, data, key_loss)
        metrics["learning_rate"] = jnp.array(learning_rate)
        params_update, optimizer_state = optimizer.update(grads, optimizer_state)
        params = optax.apply_updates(params, params_update)
        return (optimizer_state, params, key), metrics

    def sgd_step(carry, unused_t, data, normalizer_params):
        optimizer_state, params, key = carry
        key, key_perm, key_grad = jax.random.split(key, 3)

        def convert_data(x):
            x = jax.random.permutation(key_perm, x)
            return jnp.reshape(x, (num_minibatches, -1) + x.shape[1:])

        shuffled_data = jax.tree_util.tree_map(convert_data, data)
        (optimizer_state, params, _), metrics = jax.lax.scan(
            functools.partial(minibatch_step, normalizer_params=normalizer_params),
            (optimizer_state, params, key_grad), shuffled_data, length=num_minibatches)
        return (optimizer_state, params, key), metrics

    def training_step(carry, unused_t):
        training_state, state, key = carry
        key_sgd, key_generate_unroll, new_key = jax.random.split(key, 3)
        policy = make_policy((training_state.normalizer_params, training_state.params.policy,
                              training_state.params.value))

        def f(carry, unused_t):
            current_state, current_key = carry
            current_key, next_key = jax.random.split(current_key)
            next_state, data = acting.generate_unroll(
                env, current_state, policy, current_key, unroll_length,
                extra_fields=("truncation", "episode_metrics", "episode_done"))
            return (next_state, next_key), data

        (state, _), data = jax.lax.scan(f, (state, key_generate_unroll), (),
                                        length=batch_size * num_minibatches // num_envs)
        # Leading dimensions (batch_size * num_minibatches, unroll_length).
        data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 1, 2), data)
        data = jax.tree_util.tree_map(lambda x: jnp.reshape(x, (-1,) + x.shape[2:]), data)
        assert data.discount.shape[1:] == (unroll_length,)

        # The normaliser is updated before the SGD steps (Brax, without adaptive KL).
        normalizer_params = running_statistics.update(
            training_state.normalizer_params, brax_ppo._remove_pixels(data.observation),
            pmap_axis_name=PMAP_AXIS_NAME, until_count=None)
        (optimizer_state, params, _), metrics = jax.lax.scan(
            functools.partial(sgd_step, data=data, normalizer_params=normalizer_params),
            (training_state.optimizer_state, training_state.params, key_sgd), (),
            length=num_updates_per_batch)
        new_training_state = brax_ppo.TrainingState(
            optimizer_state=optimizer_state, params=params, normalizer_params=normalizer_params,
            env_steps=training_state.env_steps + env_step_per_training_step)
        if log_training_metrics:
            jax.debug.callback(metrics_aggregator.update_episode_metrics,
                               data.extras["state_extras"]["episode_metrics"],
                               data.extras["state_extras"]["episode_done"], metrics)
        return (new_training_state, state, new_key), metrics

    def training_epoch(training_state, state, key):
        (training_state, state, _), loss_metrics = jax.lax.scan(
            training_step, (training_state, state, key), (), length=num_training_steps_per_epoch)
        loss_metrics = jax.tree_util.tree_map(jnp.mean, loss_metrics)
        return training_state, state, loss_metrics

    training_epoch = jax.pmap(training_epoch, axis_name=PMAP_AXIS_NAME, donate_argnums=(0, 1))
    compiled_epoch = {}
    training_walltime = 0.0

    def training_epoch_with_timing(training_state, env_state, key):
        nonlocal training_walltime
        training_state, env_state = _strip_weak_type((training_state, env_state))
        if "fn" not in compiled_epoch:  # compiled ahead, so that its time is told apart
            announce("compiling the training epoch (the first epoch's row comes after it) ...")
            t = time.time()
            compiled_epoch["fn"] = training_epoch.lower(training_state, env_state, key).compile()
            announce(f"training epoch compiled in {time.time() - t:.0f} s; training ...")
        t = time.time()
        result = compiled_epoch["fn"](training_state, env_state, key)
        training_state, env_state, metrics = _strip_weak_type(result)
        metrics = jax.tree_util.tree_map(jnp.mean, metrics)
        jax.tree_util.tree_map(lambda x: x.block_until_ready(), metrics)
        epoch_training_time = time.time() - t
        training_walltime += epoch_training_time
        sps = num_training_steps_per_epoch * env_step_per_training_step / epoch_training_time
        metrics = {"training/sps": sps, "training/walltime": training_walltime,
                   **{f"training/{name}": value for name, value in metrics.items()}}
        return training_state, env_state, metrics

    init_params = ppo_losses.PPONetworkParams(policy=ppo_network.policy_network.init(key_policy),
                                              value=ppo_network.value_network.init(key_value))
    obs_spec = jax.tree_util.tree_map(lambda x: specs.Array(x.shape[-1:], jnp.dtype("float32")),
                                      env_state.obs)
    normalizer_params = running_statistics.init_state(brax_ppo._remove_pixels(obs_spec))
    if initial_params is not None:
        policy_params, normalizer_params = initial_params(init_params.policy, normalizer_params)
        init_params = init_params.replace(policy=policy_params)
    training_state = brax_ppo.TrainingState(
        optimizer_state=optimizer.init(init_params), params=init_params,
        normalizer_params=normalizer_params, env_steps=types.UInt64(hi=0, lo=0))

    evaluator = None
    if run_evals:
        eval_env = brax_ppo._maybe_wrap_env(eval_env or environment, True, num_eval_envs,
                                            episode_length, action_repeat, 1, eval_key,
                                            wrap_env_fn, randomization_fn)
        evaluator = acting.Evaluator(eval_env, functools.partial(make_policy,
                                                                 deterministic=deterministic_eval),
                                     num_eval_envs=num_eval_envs, episode_length=episode_length,
                                     action_repeat=action_repeat, key=eval_key)

    exact = False
    if restore_state is not None:
        # Several processes: the state was saved by process 0, whose env states and keys are
        # its own; the others' were not saved. The TrainingState (the same on every process)
        # is restored there, the env states and keys restart (the local key folded with the
        # step, as after a params-only restore).
        whole = process_count == 1
        template = {"training_state": training_state}
        if whole:
            template.update(env_state=env_state, local_key=local_key, key_envs=key_envs,
                            eval_key=eval_key)
        try:
            leaves, manifest = read_state(restore_state)
            whole = whole and int(manifest["host"].get("processes", 1)) == 1
            restored, resplit = fit_state(template, leaves, manifest)
        except (StateMismatch, ValueError, OSError) as err:
            announce(f"note: the saved training state cannot be restored ({err}); restoring "
                     "the normaliser, policy and value parameters only")
        else:
            training_state = restored["training_state"]
            exact = True
            if whole:
                env_state = _shard_over(devices, restored["env_state"])
                local_key, key_envs = restored["local_key"], restored["key_envs"]
                if evaluator is not None:
                    evaluator._key = restored["eval_key"]  # the key of this step's evaluation
                metrics_aggregator.load(manifest["host"].get("episode_logger", {}))
            else:
                local_key = jax.random.fold_in(local_key, restore_step)
                announce("note: several processes: the optimizer state, params and normaliser "
                         "are restored; each process's env states and PRNG keys restart")
            if resplit:
                announce("note: the run continues on another device count: the saved state "
                         "(optimizer, params, normaliser, env states, keys) is restored, the "
                         "env batch re-split over the devices; the result is not bit-for-bit "
                         "the one-device-count run's (per-device keys and gradient means)")
    if not exact and restore_params is not None:
        # Brax's restore_checkpoint_path, the steps counted on from the checkpoint's.
        training_state = training_state.replace(
            normalizer_params=restore_params[0],
            params=training_state.params.replace(policy=restore_params[1],
                                                 value=restore_params[2]),
            env_steps=types.UInt64(hi=0, lo=0) + int(restore_step))
        local_key = jax.random.fold_in(local_key, restore_step)

    if num_timesteps == 0:
        return make_policy, (training_state.normalizer_params, training_state.params.policy,
                             training_state.params.value), {}

    training_state = jax.device_put_replicated(training_state, devices)

    def current_params():
        """(normaliser, policy, value) of device 0, as plain arrays: _unpmap's carry the mesh
        they came from (compat's replicated initial state, then the pmapped epoch's), and the
        jitted evaluation, whose state takes it on, would be compiled for each (twice in a
        run, on top of the first compilation; a small host copy per epoch instead)."""
        params = _unpmap((training_state.normalizer_params, training_state.params.policy,
                          training_state.params.value))
        return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), params)

    def make_saver(eval_key_now):
        """save_state(directory) of the state at this moment (called before the next epoch,
        which donates these buffers); eval_key_now: the key of this step's evaluation."""
        def save(directory):
            snapshot = {"training_state": _unpmap(training_state), "env_state": env_state,
                        "local_key": local_key, "key_envs": key_envs, "eval_key": eval_key_now}
            host = {"episode_logger": metrics_aggregator.state(), "devices": local_devices_to_use,
                    "processes": process_count, "steps": int(_unpmap(training_state.env_steps))}
            save_state(pathlib.Path(directory), snapshot, host)
        return save

    training_metrics = {}
    # The run's global step (Brax counts from 0 after a restore; here the count is restored).
    current_step = int(_unpmap(training_state.env_steps))
    metrics = {}
    eval_key_now = evaluator._key if evaluator is not None else eval_key
    if process_id == 0 and num_evals > 1 and run_evals:
        announce("evaluating the initial policy (compiling the evaluation) ...")
        metrics = evaluator.run_evaluation(current_params(), training_metrics={})
        progress_fn(current_step, metrics)
    policy_params_fn(current_step, make_policy, current_params(), make_saver(eval_key_now))

    for _ in range(num_evals_after_init):
        epoch_key, local_key = jax.random.split(local_key)
        epoch_keys = jax.random.split(epoch_key, local_devices_to_use)
        training_state, env_state, training_metrics = training_epoch_with_timing(
            training_state, env_state, epoch_keys)
        current_step = int(_unpmap(training_state.env_steps))
        key_envs = jax.vmap(lambda x, s: jax.random.split(x[0], s), in_axes=(0, None))(
            key_envs, key_envs.shape[1])
        if process_id != 0:
            continue
        eval_key_now = evaluator._key if evaluator is not None else eval_key
        policy_params_fn(current_step, make_policy, current_params(), make_saver(eval_key_now))
        metrics = training_metrics
        if run_evals:
            metrics = evaluator.run_evaluation(current_params(), training_metrics)
        progress_fn(current_step, metrics)

    brax_pmap.assert_is_replicated(training_state)
    params = current_params()
    brax_pmap.synchronize_hosts()
    return make_policy, params, metrics
