"""A training run from the command line to the last checkpoint: devices, the run folder, the PPO
loop (`rlmpc_jax.ppo_loop`), signals; `main` is `python -m rlmpc_jax.train`."""
from __future__ import annotations

import json
import pathlib
import sys

from rlmpc_jax import files, signals
from rlmpc_jax.train.config import (
    ConfigError,
    check_env_settings,
    epoch_schedule,
    load_config,
    make_env,
    network_factory,
    validate,
)
from rlmpc_jax.train.policy_files import InitPolicy, initial_params, load_init_policy
from rlmpc_jax.train.run_dir import (
    TRAINING_STATE,
    Checkpointer,
    Resume,
    announce_restore,
    prepare_run_dir,
    read_state_json,
    repair_export,
    resume_point,
    run_dir_lock,
)
from rlmpc_jax.train.run_log import RunLog, fmt_time


def resolve_devices(cfg) -> int:
    """Local devices to train on: devices=all or a number (at most the local device count)."""
    import jax

    available = jax.local_device_count()
    if str(cfg.devices) == "all":
        return available
    try:
        count = int(cfg.devices)
    except ValueError:
        raise ConfigError(f"devices={cfg.devices!r}; allowed: all or 1..{available}") from None
    if not 1 <= count <= available:
        raise ConfigError(f"devices={count} outside 1..{available} "
                          f"(local {jax.devices()[0].platform} devices)")
    return count


def init_distributed(cfg) -> None:
    """Multi-host training: one process per host, all started with the same coordinator."""
    if cfg.num_processes <= 1:
        return
    import jax

    if not cfg.coordinator:
        raise ConfigError("num_processes > 1 needs coordinator=<host:port> of process 0")
    jax.distributed.initialize(coordinator_address=cfg.coordinator,
                               num_processes=int(cfg.num_processes), process_id=int(cfg.process_id))


def _run_ppo(cfg, env, eval_env, episode_length: int, resume: Resume, log: RunLog,
             checkpointer: Checkpointer, device_count: int,
             start: InitPolicy | None = None) -> None:
    """The PPO loop (`ppo_loop.train`) with the run's settings, resumed where `resume` says,
    or started from the policy `start` (init_policy=)."""
    from rlmpc_jax import ppo_loop
    from rlmpc_jax.envs import wrap_for_training

    p = cfg.ppo
    num_timesteps, num_evals = epoch_schedule(
        cfg, resume.done_steps if resume.restore is not None else 0, resume.first_epoch_steps)
    ppo_loop.train(
        env, num_timesteps, eval_env=eval_env, num_envs=cfg.num_envs,
        episode_length=episode_length, learning_rate=p.learning_rate, entropy_cost=p.entropy_cost,
        discounting=p.discounting, gae_lambda=p.gae_lambda, clipping_epsilon=p.clipping_epsilon,
        unroll_length=p.unroll_length, batch_size=p.batch_size, num_minibatches=p.num_minibatches,
        num_updates_per_batch=p.num_updates_per_batch, reward_scaling=p.reward_scaling,
        max_grad_norm=p.max_grad_norm, normalize_observations=p.normalize_observations,
        num_evals=num_evals, num_eval_envs=p.num_eval_envs, run_evals=bool(p.run_evals),
        log_training_metrics=bool(p.log_training_metrics),
        # The run's own seed, a resume's too: its keys come from the checkpoint (exact), or are
        # the seed's folded with the restored step (params-only restore).
        seed=int(cfg.seed),
        network_factory=network_factory(cfg), progress_fn=log.progress,
        policy_params_fn=checkpointer, max_devices_per_host=device_count,
        wrap_env_fn=wrap_for_training,
        # Per-env terrain heights (stairs, blocks) across task.terrain_height_range and, with
        # env.randomize on the twin, per-env friction, trunk mass and COM; None when neither.
        randomization_fn=env.randomization(),
        restore_state=resume.restore / TRAINING_STATE if resume.exact else None,
        restore_params=resume.restore_params, restore_step=resume.done_steps,
        announce=log.announce, deterministic_eval=bool(p.deterministic_eval),
        initial_params=None if start is None else initial_params(start))


def _setup_jax(cfg) -> None:
    """JAX's compatibility shims and the persistent compilation cache, before any compile."""
    import jax

    from rlmpc_jax import compat

    compat.install()
    if cfg.compilation_cache:
        jax.config.update("jax_compilation_cache_dir", cfg.compilation_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


# Above this many environments a CPU run gets a note naming the CPU presets.
CPU_ENVS_NOTE = 512


def _warn_gpu_size_on_cpu(cfg, backend: str) -> None:
    """One line when a GPU-sized training (the defaults: 2048 envs, 20 M steps) starts on a CPU."""
    if backend == "cpu" and int(cfg.num_envs) > CPU_ENVS_NOTE:
        print(f"[train] note: {cfg.num_envs} envs and {int(cfg.total_steps):,} steps on a CPU "
              "(JAX found no GPU) is a GPU machine's size and takes days here; preset=cpu "
              "(128 envs, 3 M steps: about 2 h on 2 cores) or preset=smoke (a few minutes) is "
              "sized for a CPU", flush=True)


def train(cfg) -> dict:
    """Run (or resume) a training; returns the final state.json contents."""
    # The run folder probed by writing before anything else (ValueError, one line: /proc, a
    # read-only mount, a 300-character name), as every command's out= is.
    files.check_writable_dir(cfg.out, "resume" if cfg.resume else "out")
    # The first line before the imports (jax, MuJoCo, Brax: seconds on a loaded machine).
    print(f"[train] {'resuming' if cfg.resume else 'starting'} {cfg.out}: task {cfg.task}, robot "
          f"{cfg.robot}; loading JAX and building the environment ...", flush=True)
    import jax

    _setup_jax(cfg)
    init_distributed(cfg)
    device_count = resolve_devices(cfg)
    validate(cfg, device_count * max(int(cfg.num_processes), 1))
    _warn_gpu_size_on_cpu(cfg, jax.default_backend())
    out = pathlib.Path(cfg.out)
    env = make_env(cfg)  # the env.* overrides are checked before anything is written
    # The policy to start from, checked before anything is written (a resume has its own).
    start = load_init_policy(cfg, env) if cfg.init_policy and not cfg.resume else None
    if not cfg.resume:  # a refused fresh run touches nothing, not even the lock file
        prepare_run_dir(out, bool(cfg.overwrite), check_only=True)
    with run_dir_lock(out):
        return _train_in(cfg, out, env, start, device_count)


def _train_in(cfg, out: pathlib.Path, env, start, device_count: int) -> dict:
    """`train` once its run folder is locked (`run_dir_lock`)."""
    import jax
    from omegaconf import OmegaConf

    if not cfg.resume:
        prepare_run_dir(out, bool(cfg.overwrite))
    out.mkdir(parents=True, exist_ok=True)
    from rlmpc_jax import scene

    scene.log_mujoco_into(out)
    resume = resume_point(cfg, out, env)
    remaining = int(cfg.total_steps) - resume.done_steps
    if remaining <= 0:
        print(f"[train] {out}: {resume.done_steps} of {cfg.total_steps} steps already done; "
              "nothing to do")
        repair_export(out, resume, env, cfg)
        return read_state_json(out / "state.json")
    announce_restore(resume)
    if start is not None:
        noise = (f", the action noise (std {float(cfg.ppo.init_noise_std):g})"
                 if cfg.ppo.distribution == "normal" else "")
        print(f"[train] starting from {start.provenance}: its policy network and observation "
              f"normaliser (statistics counted as {start.obs_count:,} observations, its "
              f"training's); the value network{noise} and the optimiser start fresh",
              flush=True)
    # The provenance of a resumed fine-tuning: its checkpoint's record.
    provenance = (start.provenance if start is not None
                  else str(resume.record.get("init_policy", cfg.init_policy)))
    # What runs (a resume's total_steps).
    files.write_atomic(out / "config.yaml", OmegaConf.to_yaml(cfg))
    if not cfg.resume:
        check_env_settings(out, env, resuming=False)
    eval_env = make_env(cfg)
    episode_length = int(round(env.task.episode_s / env.controller.mpc.dt))
    log = RunLog(cfg, out, env, resume, episode_length, init_policy=provenance)
    print(f"[train] task {cfg.task}, robot {cfg.robot}, {cfg.num_envs} envs, "
          f"{remaining} steps to go (of {cfg.total_steps}), out {out}", flush=True)
    checkpointer = Checkpointer(cfg, out, env, resume, log)
    _run_ppo(cfg, env, eval_env, episode_length, resume, log, checkpointer, device_count,
             start)
    # No export here: every epoch's params, the last one's included, went to the checkpointer,
    # so policy.npz and the latest checkpoint already hold the params the loop returns.
    log.close()
    final = json.loads((out / "state.json").read_text())
    if jax.process_index() == 0:
        print(f"[train] done: {final['steps']:,} steps in {fmt_time(final['wall_s'])}; run "
              f"directory {out}, latest checkpoint {checkpointer.latest}, policy "
              f"{out / 'policy.npz'}", flush=True)
    return final


def main(argv=None) -> int:
    """`python -m rlmpc_jax.train key=value ...` (`rlmpc-train`): exit status 2 on a bad config,
    130/143 when SIGINT/SIGTERM stops it."""
    argv = sys.argv[1:] if argv is None else argv
    cfg = None
    try:
        with signals.interruptible():
            cfg = load_config(argv)
            train(cfg)
    except ConfigError as err:
        print(f"train: {err}", file=sys.stderr)
        return 2
    except ValueError as err:  # e.g. an env override the task does not have
        print(f"train: {err}", file=sys.stderr)
        return 2
    except signals.Interrupted as sig:
        print(f"train: {interrupted_note(sig, cfg)}", file=sys.stderr)
        return sig.exit_code
    return 0


def interrupted_note(sig, cfg) -> str:
    """The line a training stopped by SIGINT/SIGTERM ends with: what is kept, how to go on."""
    out = pathlib.Path(str(cfg.out)) if cfg is not None else None
    if out is None or not (out / "config.yaml").is_file():
        return f"{sig.name}: stopped before the run directory was written; nothing to resume"
    try:
        done = f"at {int(json.loads((out / 'state.json').read_text())['steps']):,} steps "
    except (OSError, ValueError, KeyError, TypeError):  # no epoch finished yet, or unreadable
        done = ""
    return (f"{sig.name}: stopped {done}(each finished epoch's checkpoint, policy.npz "
            f"and progress.csv row are kept; the epoch in flight is lost); go on with: python -m "
            f"rlmpc_jax.train resume={out}")
