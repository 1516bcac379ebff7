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
the host loop: `training_epoch_with_timing` (with `log_training_episodes`), `advance_epoch`,
`run_epochs` with the checkpoint hook's `make_saver`, `evaluate`.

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

Three departures from Brax that change no result: no evaluator is built when run_evals is off
(Brax builds one and compiles its reset); the params handed to the evaluation are plain
arrays (Brax's carry the device mesh they came from, so its jitted evaluation is compiled again
at the second evaluation; here once); the training steps' rollout episodes reach the episode
logger after the epoch, as its outputs (`log_training_episodes`), not from inside it through
`jax.debug.callback`: the logger gets the same arrays in the same order, and the epoch, with no
host callback, goes into JAX's persistent compilation cache (a program with one is never
written there, so each run compiled its epoch anew). The training epoch is compiled ahead of
its first call, so that its compilation is announced and the first epoch's steps/s is the
training's alone.

The package, a concept a module (lower ones first; each imports only those above it):
  state    the training state on disk (arrays.npz + manifest.json) and its fit
  setup    keys, devices, schedule, envs, networks, optimiser, loss, evaluator
  resume   the start from a checkpoint (the full state, or Brax's params)
  epoch    the rollout, the SGD steps, one epoch pmapped and timed
  loop     the loop of epochs with its evaluations and saves, and `train`
"""
from __future__ import annotations

from rlmpc_jax.ppo_loop.epoch import (  # noqa: F401
    EpochClock,
    Learner,
    advance_epoch,
    log_training_episodes,
    make_learner,
    minibatch_step,
    pmapped_training_epoch,
    rollout,
    sgd_step,
    training_epoch,
    training_epoch_with_timing,
    training_step,
)
from rlmpc_jax.ppo_loop.loop import (  # noqa: F401
    current_params,
    evaluate,
    make_saver,
    run_epochs,
    train,
)
from rlmpc_jax.ppo_loop.resume import (  # noqa: F401
    LoopState,
    restore,
    restore_brax_params,
    restore_saved_state,
)
from rlmpc_jax.ppo_loop.setup import (  # noqa: F401
    ACTION_REPEAT,
    Schedule,
    Topology,
    device_topology,
    env_keys,
    episode_logger_class,
    init_training_state,
    make_evaluator,
    make_loss_and_pgrad,
    make_networks,
    make_optimizer,
    reset_training_envs,
    schedule,
    seed_keys,
    shard_over,
    strip_weak_type,
    unpmap,
)
from rlmpc_jax.ppo_loop.state import (  # noqa: F401
    ARRAYS_FILE,
    BATCHED_GROUPS,
    GROUPS,
    MANIFEST_FILE,
    PMAP_AXIS_NAME,
    STATE_FORMAT,
    StateMismatch,
    fit_state,
    read_state,
    save_state,
    state_damage,
)
