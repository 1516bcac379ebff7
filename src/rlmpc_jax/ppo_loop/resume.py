"""A training's start from a checkpoint: the full saved state where there is one, Brax's
params-only restore where not (`restore`)."""
from __future__ import annotations

import pathlib
from collections.abc import Callable
from typing import Any, NamedTuple

from rlmpc_jax.ppo_loop.setup import Topology, shard_over
from rlmpc_jax.ppo_loop.state import StateMismatch, fit_state, read_state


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
        state = state._replace(env_state=shard_over(topology.devices, restored["env_state"]),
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
