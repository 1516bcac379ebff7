"""Train the residual policy with Brax PPO on the MJX environment.

    python -m rlmpc_jax.train task=stairs robot=a1 num_envs=2048 total_steps=20000000 seed=0 \
        out=runs/stairs ppo.learning_rate=3e-4 env.sim_dt=0.002
    python -m rlmpc_jax.train preset=smoke                 # a few iterations on the CPU
    python -m rlmpc_jax.train resume=runs/stairs           # continue from the last checkpoint
    python -m rlmpc_jax.train task=running devices=all     # data-parallel over the local GPUs
    python -m rlmpc_jax.train task=turning init_policy=policies/a1_turning.npz  # fine-tune
    # several hosts: one process per host, the same command with
    #   coordinator=<host0:port> num_processes=<N> process_id=<0..N-1>

Configuration (OmegaConf): the structured defaults below, then experiments/train/<task>.yaml,
then experiments/train/presets/<preset>.yaml, then the command line (dot-list overrides). Unknown
keys and values of the wrong type are rejected with a message naming them. `env.*` overrides go
to the task's TaskConfig / EnvConfig (see rlmpc_jax.envs). The resolved config is saved as
<out>/config.yaml.

A run directory holds: config.yaml (what ran), env.json, progress.csv, tb/ (TensorBoard),
checkpoints/<step>/ (one per evaluation: Brax's orbax checkpoint of the observation normaliser,
policy and value parameters; training_state/, the full state of the training loop, below; and
rlmpc_state.json with the step count, wall-clock, epoch length and the training episodes'
metrics; written under checkpoints/.partial/ and renamed into place, so a cut-off write never
looks complete), policy.npz (the latest exported policy, refreshed at every evaluation) and
state.json (steps done, wall-clock). A fresh run refuses a directory that holds a run (resume=
it, or overwrite=true to delete it first).

Resuming is exact: a run stopped and resumed at an epoch boundary (a checkpoint) ends with the
same parameters, optimiser state and normaliser, bit for bit on the CPU, as the run that was not
stopped, on the same epoch grid (tests/test_train.py). On a GPU, whose XLA reductions are not
all deterministic, not even two uninterrupted runs need agree bit for bit; the state resumed
from is still exactly the one saved.

How (the way chosen, and why): Brax's `ppo.train` is one function whose state between epochs
(Adam moments, PRNG keys, environment states) lives in its local variables, and its
`restore_checkpoint_path` restores only the normaliser, policy and value parameters. So the
training loop is our own, `rlmpc_jax.ppo_loop.train`: Brax's PPO written out from Brax's pieces
(networks, loss, GAE, minibatching, normaliser update, acting.Evaluator, episode logger) with the
same key splits, so that a fresh run gives Brax's parameters bit for bit (tested). Its state at
every epoch boundary goes to checkpoints/<step>/training_state/, inside the same atomic
checkpoint directory as Brax's params checkpoint (which stays as it was:
brax.training.checkpoint.load and our export read it): Brax's TrainingState (optimizer state,
params, normaliser, env steps), the training environments' states, the local PRNG key,
key_envs, the key of that step's evaluation and the training-episode logger's buffers, as
arrays.npz (every leaf of the flattened pytree) and manifest.json (their key paths, shapes and
dtypes). A flat .npz rather than orbax: the env state is MJX's Data and our env's info, pytrees
orbax would have to be taught to rebuild; restored into this run's own freshly built state
(same key paths, shapes and dtypes, checked leaf by leaf) they are exactly the arrays saved.
The env states take ~25 kB per env, so only the newest KEEP_TRAINING_STATES checkpoints keep
their training state. A checkpoint without one (older, or from before this was written)
resumes with Brax's params-only restore and a note that the optimiser moments, PRNG keys and
env states restart. On another device count the state is restored with the env batch re-split
(not bit for bit: per-device keys and gradient means differ); with several processes only the
TrainingState is restored (each process's env states and keys restart).

Resuming takes the newest complete, readable checkpoint (an incomplete or damaged newer one is
skipped with a note), counts its steps from that checkpoint's own record, drops progress rows
from that step on (the resumed run evaluates that step again, with the same key: the same
numbers), and trains for the remaining steps. A resume may change only total_steps and where it
runs (RESUME_MAY_CHANGE); any other changed key is refused by name.

Fine-tuning (init_policy=<exported policy .npz>): a fresh run whose policy mean network and
observation normaliser start as the file's (`load_init_policy`, `initial_params`); everything
else is a fresh run's (the same key splits): the value network and, with ppo.distribution
"normal", the action noise (ppo.init_noise_std) start as initialised, since a policy file holds
neither. The normaliser's running statistics start from the file's obs_mean and obs_std with
the count of observations they averaged in the file's training (its train_steps: Brax counts
one observation per env step), so that they go on moving as the original run's would; a file
without train_steps counts one epoch of this run. Refused with one line, before anything is
written: a file whose observation layout, action size, hidden layer sizes (ppo.policy_hidden),
output mode (ppo.distribution: "normal" exports "clip", "tanh_normal" "tanh") or action bounds
(the task's) differ from this run's (other bounds would give the same normalised action another
physical meaning; they are not rescaled), and init_policy= with resume= (a resume continues
from its checkpoint; config.yaml keeps the run's init_policy). Another task, robot, gait or
plant than the file's is allowed, with a note. The file (path and SHA-256) is recorded in
state.json, every checkpoint's record and every exported policy (the key init_policy).
ppo.deterministic_eval=true evaluates the policy's mean (as deploy runs it): with it, the step-0
evaluation of a fine-tuning is the file's own (tests/test_train.py).

Output: a first line at once, then what is being compiled (the reset, the evaluation, the
training epoch: minutes on a CPU), one line per evaluation with every value named ("-" where
not known yet), and a last line naming the run directory, the latest checkpoint and policy.npz.

The package, a concept a module (lower ones first; each imports only those above it):
  config        the structured defaults, task files, presets, overrides, their checks, the env
  policy_files  export to .npz with provenance; a fine-tuning's start from one (init_policy=)
  run_log       progress.csv, state.json, TensorBoard, the line per evaluation
  run_dir       what a run writes, the checkpoints, the resume point, the folder's lock
  run           a run from the command line to its last checkpoint (`main`)
"""
from __future__ import annotations

from rlmpc_jax.train.config import (  # noqa: F401
    CONFIG_DIR,
    DISTRIBUTIONS,
    GROUPS,
    RESUME_MAY_CHANGE,
    TASK_NAMES,
    ConfigError,
    PPOConfig,
    TrainConfig,
    check_env_settings,
    config_hash,
    env_settings,
    epoch_schedule,
    epoch_steps,
    load_config,
    make_env,
    network_factory,
    validate,
)
from rlmpc_jax.train.policy_files import (  # noqa: F401
    InitPolicy,
    export_policy,
    initial_params,
    load_init_policy,
    policy_params_from,
)
from rlmpc_jax.train.run import (  # noqa: F401
    CPU_ENVS_NOTE,
    _warn_gpu_size_on_cpu,
    init_distributed,
    interrupted_note,
    main,
    resolve_devices,
    train,
)
from rlmpc_jax.train.run_dir import (  # noqa: F401
    CHECKPOINT_RECORD,
    KEEP_TRAINING_STATES,
    LOCK_FILE,
    RUN_FILES,
    TRAINING_STATE,
    Checkpointer,
    Resume,
    _foreign,
    announce_restore,
    prepare_run_dir,
    read_state_json,
    repair_export,
    restorable_checkpoint,
    resume_point,
    run_dir_lock,
    save_checkpoint,
)
from rlmpc_jax.train.run_log import (  # noqa: F401
    PROGRESS_COLUMNS,
    REWARD_TERMS,
    RunLog,
    _open_progress_csv,
    fmt_time,
    progress_line,
    reward_terms,
)

