"""The loop of epochs (`run_epochs`) with its evaluations and saves, `train`, its entry, and
`set_up`, the run before its first epoch."""
from __future__ import annotations

import pathlib
from collections.abc import Callable
from typing import Any

import numpy as np

from rlmpc_jax.ppo_loop.epoch import EpochClock, advance_epoch, make_learner, pmapped_training_epoch
from rlmpc_jax.ppo_loop.resume import LoopState, restore
from rlmpc_jax.ppo_loop.setup import (
    Schedule,
    Topology,
    device_topology,
    episode_logger_class,
    init_training_state,
    make_evaluator,
    make_networks,
    reset_training_envs,
    schedule,
    seed_keys,
    unpmap,
)
from rlmpc_jax.ppo_loop.state import save_state


def current_params(training_state):
    """(normaliser, policy, value) of device 0 of a replicated TrainingState, as plain arrays:
    unpmap's carry the mesh they came from (compat's replicated initial state, then the
    pmapped epoch's), and the jitted evaluation, whose state takes it on, would be compiled for
    each (twice in a run, on top of the first compilation; a small host copy per epoch)."""
    import jax
    import jax.numpy as jnp

    params = unpmap((training_state.normalizer_params, training_state.params.policy,
                      training_state.params.value))
    return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), params)


def make_saver(state: LoopState, topology: Topology, episode_logger) -> Callable:
    """policy_params_fn's save_state(directory): writes `state` (replicated; device 0's
    TrainingState) and the episode logger's buffers with save_state. Called before the next
    epoch, which donates these buffers."""
    def save(directory):
        training_state = unpmap(state.training_state)
        host = {"episode_logger": episode_logger.state(),
                "devices": topology.local_devices_to_use, "processes": topology.process_count,
                "steps": int(unpmap(state.training_state.env_steps))}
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
               announce: Callable[[str], None],
               log_episodes: Callable | None = None) -> tuple[LoopState, dict]:
    """Brax's loop over epochs from a replicated state: the initial evaluation (where
    evaluate_initial), then num_evals_after_init epochs, each followed (process 0) by
    policy_params_fn (the checkpoint hook, with `make_saver`), the evaluation (evaluator not
    None) and progress_fn; each epoch's training episodes go to log_episodes (the learner's)
    before its row. Returns (state, the last metrics)."""
    # The run's global step (Brax counts from 0 after a restore; here the count is restored).
    current_step = int(unpmap(state.training_state.env_steps))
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
                                                       schedule, announce, log_episodes)
        current_step = int(unpmap(state.training_state.env_steps))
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
    assert num_envs % topology.device_count == 0
    state, learner, evaluator, make_policy, episode_logger = set_up(
        environment, eval_env, topology, steps, seed=seed, num_envs=num_envs,
        wrapping={"episode_length": episode_length, "wrap_env_fn": wrap_env_fn,
                  "randomization_fn": randomization_fn},
        network_factory=network_factory, normalize_observations=normalize_observations,
        progress_fn=progress_fn, log_training_metrics=log_training_metrics, run_evals=run_evals,
        num_eval_envs=num_eval_envs, deterministic_eval=deterministic_eval,
        initial_params=initial_params, announce=announce,
        learner_settings={
            "learning_rate": learning_rate, "max_grad_norm": max_grad_norm,
            "unroll_length": unroll_length,
            "num_unrolls": batch_size * num_minibatches // num_envs,
            "num_minibatches": num_minibatches, "num_updates_per_batch": num_updates_per_batch,
            "entropy_cost": entropy_cost, "discounting": discounting,
            "reward_scaling": reward_scaling, "gae_lambda": gae_lambda,
            "clipping_epsilon": clipping_epsilon})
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
        policy_params_fn=policy_params_fn, announce=announce, log_episodes=learner.log_episodes)
    brax_pmap.assert_is_replicated(state.training_state)
    params = current_params(state.training_state)
    brax_pmap.synchronize_hosts()
    return make_policy, params, metrics


def set_up(environment, eval_env, topology: Topology, steps: Schedule, *, seed: int,
           num_envs: int, wrapping: dict, network_factory, normalize_observations: bool,
           progress_fn: Callable, log_training_metrics: bool, run_evals: bool,
           num_eval_envs: int, deterministic_eval: bool, initial_params: Callable | None,
           announce: Callable[[str], None], learner_settings: dict):
    """The run before its first epoch, in Brax's order (its key splits unchanged): the keys, the
    training envs reset, the networks, the episode logger, the learner (`make_learner` of
    learner_settings), the training state (`initial_params` applied), the evaluator (None
    without run_evals). wrapping: episode_length, wrap_env_fn, randomization_fn.

    Returns (LoopState, learner, evaluator, make_policy, episode_logger)."""
    import jax

    global_key, local_key, key_env, eval_key = seed_keys(seed, topology.process_id)
    key_policy, key_value = jax.random.split(global_key)
    env, key_envs, env_state = reset_training_envs(environment, key_env, topology,
                                                   num_envs=num_envs, announce=announce,
                                                   **wrapping)
    ppo_network, make_policy = make_networks(network_factory, env, env_state,
                                             normalize_observations)
    episode_logger = episode_logger_class()(
        steps_between_logging=steps.env_step_per_training_step, progress_fn=progress_fn)
    learner = make_learner(
        env, ppo_network, make_policy, steps,
        log_episodes=episode_logger.update_episode_metrics if log_training_metrics else None,
        **learner_settings)
    training_state = init_training_state(ppo_network, learner.optimizer, key_policy, key_value,
                                         env_state.obs, initial_params)
    evaluator = None
    if run_evals:
        evaluator = make_evaluator(environment, eval_env, eval_key, make_policy,
                                   num_eval_envs=num_eval_envs,
                                   deterministic_eval=deterministic_eval, **wrapping)
    state = LoopState(training_state, env_state, local_key, key_envs, eval_key)
    return state, learner, evaluator, make_policy, episode_logger
