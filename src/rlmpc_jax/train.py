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
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import json
import pathlib
import shutil
import sys
import time
from typing import Any, Dict, List, NamedTuple

import numpy as np

from rlmpc_jax import ASSETS_DIR, cli, signals

CONFIG_DIR = ASSETS_DIR.parent / "experiments" / "train"


@dataclasses.dataclass
class PPOConfig:
    """Brax PPO hyper-parameters (authors: lr 1e-4, clip 0.2, λ 0.95, γ 0.99)."""

    learning_rate: float = cli.meaning("Adam learning rate", default=1e-4)
    entropy_cost: float = cli.meaning("weight of the policy entropy bonus", default=1e-3)
    discounting: float = cli.meaning("reward discount γ", default=0.99)
    gae_lambda: float = cli.meaning("GAE λ", default=0.95)
    clipping_epsilon: float = cli.meaning("PPO ratio clip ε", default=0.2)
    unroll_length: int = cli.meaning("policy steps per env per rollout", default=20)
    batch_size: int = cli.meaning("minibatch size (in unrolls)", default=256)
    num_minibatches: int = cli.meaning("minibatches per update epoch", default=8)
    num_updates_per_batch: int = cli.meaning("update epochs per batch of rollouts", default=4)
    reward_scaling: float = cli.meaning("scale of the reward in the loss", default=1.0)
    max_grad_norm: float = cli.meaning("gradient clip (global norm)", default=1.0)
    # distribution "normal": Gaussian around an unsquashed mean (clipped to [-1, 1] by the env),
    # state-independent std (learned in log space) starting at init_noise_std, and the mean layer
    # initialised at policy_init_scale × LeCun so that the untrained policy is the zero action
    # (the plain MPC).
    # "tanh_normal": Brax's default squashed Gaussian (std from the network; init_noise_std unused).
    distribution: str = cli.meaning(
        "normal (unsquashed mean, learned std) or tanh_normal (Brax's squashed Gaussian)",
        default="normal")
    init_noise_std: float = cli.meaning("the normal distribution's starting action std",
                                        default=0.3)
    policy_init_scale: float = cli.meaning(
        "scale of the mean layer's initialisation (small: start as the plain MPC)", default=0.01)
    policy_hidden: List[int] = cli.meaning("the policy network's hidden layer sizes",
                                           default_factory=lambda: [256, 32, 256])
    value_hidden: List[int] = cli.meaning("the value network's hidden layer sizes",
                                          default_factory=lambda: [256, 256, 256])
    num_evals: int = cli.meaning("evaluations (and checkpoints) over the run", default=10)
    num_eval_envs: int = cli.meaning("environments per evaluation", default=128)
    # False: no evaluation rollouts during training (checkpoints and exports still at every epoch;
    # evaluate the exports with `python -m rlmpc_jax.evaluate`). An evaluation is one episode of
    # sequential policy steps, latency-bound on a GPU whatever num_eval_envs is.
    run_evals: bool = cli.meaning("run evaluation rollouts (false: checkpoints and exports only)",
                                  default=True)
    # True: the evaluations run the policy's mean (what the exported policy does) instead of
    # sampling its Gaussian (Brax's deterministic_eval; false as before).
    deterministic_eval: bool = cli.meaning(
        "evaluate the policy's mean (as deploy runs it) instead of sampling", default=False)
    # Brax's metrics of the episodes that finished in the training rollouts (mean of the last 100):
    # train_reward, train_vel_error, train_episode_s in progress.csv, printed beside the evaluation.
    # The training curve when run_evals is false. train_vel_error is per step lived (episodes end
    # at falls), eval_vel_error per step of the full episode length (a fall counts as zero error).
    log_training_metrics: bool = cli.meaning(
        "log the training episodes' reward, velocity error and length", default=True)
    normalize_observations: bool = cli.meaning("keep a running observation normaliser",
                                               default=True)


@dataclasses.dataclass
class TrainConfig:
    task: str = cli.meaning("the training task (experiments/train/<task>.yaml)",
                            default="uncertainty")
    robot: str = cli.meaning("the robot model", default="a1")
    num_envs: int = cli.meaning("parallel MJX environments", default=2048)
    total_steps: int = cli.meaning("environment steps to train for", default=20_000_000)
    seed: int = cli.meaning("the run's seed", default=0)
    out: str = cli.meaning("the run directory", default="runs/default")
    preset: str = cli.meaning("a preset file experiments/train/presets/<preset>.yaml (e.g. smoke)",
                              default="")
    resume: str = cli.meaning("continue the run in this directory from its last checkpoint",
                              default="")
    # A fresh run refuses an out= that already holds a run; overwrite=true deletes that run first.
    overwrite: bool = cli.meaning("delete a run already in out= first", default=False)
    compilation_cache: str = cli.meaning("JAX's persistent compilation cache directory", default="")
    # >0: also keep every export_every-th epoch's export as exports/policy_<step>.npz, so that a
    # run's learning can be read afterwards in the CPU loop (when a capability was reached).
    export_every: int = cli.meaning("also keep every N-th epoch's export in exports/ (0: none)",
                                    default=0)
    # An exported policy (.npz) to start from (fine-tuning; the module docstring): "" from scratch.
    init_policy: str = cli.meaning("an exported policy .npz to fine-tune from", default="")
    devices: str = cli.meaning("local devices to train on: all or a number", default="1")
    coordinator: str = cli.meaning("several hosts: process 0's host:port", default="")
    num_processes: int = cli.meaning("several hosts: the number of processes (one per host)",
                                     default=1)
    process_id: int = cli.meaning("several hosts: this process's number", default=0)
    ppo: PPOConfig = dataclasses.field(default_factory=PPOConfig)
    env: Dict[str, Any] = dataclasses.field(default_factory=dict)


DISTRIBUTIONS = ("normal", "tanh_normal")


def _env_keys() -> list:
    from rlmpc_jax import envs

    return envs.override_keys()


# The dotted groups (for --help; OmegaConf parses them): PPOConfig's fields and the env overrides.
GROUPS = {"ppo.": cli.Group("ppo", None, PPOConfig, "Brax PPO hyper-parameters"),
          "env.": cli.Group("env", None, _env_keys,
                            "a field of the task's TaskConfig / EnvConfig (rlmpc_jax.envs)")}


class ConfigError(ValueError):
    """A bad key or value in the training configuration."""


# What a resume may change (everything else is the run's own and is refused by name).
RESUME_MAY_CHANGE = ("total_steps", "resume", "out", "compilation_cache", "devices",
                     "export_every", "coordinator", "num_processes", "process_id")
# The files and folders a run writes (overwrite=true deletes these, and nothing else).
RUN_FILES = ("config.yaml", "env.json", "state.json", "progress.csv", "policy.npz",
             "capability.json", "checkpoints", "exports", "tb")


def _changed_keys(a: dict, b: dict, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts."""
    keys = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            keys += _changed_keys(va, vb, f"{prefix}{k}.")
        elif va != vb:
            keys.append(f"{prefix}{k}")
    return keys


def _foreign(out: pathlib.Path) -> list[str]:
    """Paths in `out`'s run folders (RUN_FILES) that a run of this trainer does not write:
    overwrite=true must not delete a user's own files that share a name with ours."""
    import re

    ours = {"checkpoints": re.compile(r"^(\d{12}|\.partial)$"),
            "exports": re.compile(r"^policy_\d+\.npz$"),
            "tb": re.compile(r"^events\.out\.tfevents\..*")}
    found = []
    for name, pattern in ours.items():
        folder = out / name
        if folder.is_dir():
            found += [f"{name}/{p.name}" for p in sorted(folder.iterdir())
                      if not pattern.match(p.name)]
        elif folder.exists():
            found.append(name)
    config = out / "config.yaml"
    if config.is_file():
        text = config.read_text(errors="replace")
        if not all(re.search(rf"^{key}:", text, re.M) for key in ("task", "num_envs", "ppo")):
            found.append("config.yaml (not a training config)")
    return found


def prepare_run_dir(out: pathlib.Path, overwrite: bool) -> None:
    """A fresh run's directory: refused if it holds a run (naming resume= and overwrite=true);
    with overwrite, that run's files are deleted first, and refused (nothing deleted) if the
    folder also holds files a run does not write, under the run's names (`_foreign`)."""
    found = [n for n in RUN_FILES if (out / n).exists()]
    if not found:
        return
    if not overwrite:
        raise ConfigError(f"out={str(out)!r} already holds a run ({', '.join(found)}); continue it "
                          f"with resume={out}, or start over with overwrite=true (deletes it)")
    foreign = _foreign(out)
    if foreign:
        raise ConfigError(f"overwrite=true: out={str(out)!r} holds files a training run does not "
                          f"write ({', '.join(foreign[:5])}{', ...' if len(foreign) > 5 else ''})"
                          f"; nothing deleted: move them or choose another out=")
    for name in found:
        path = out / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    print(f"[train] overwrite=true: deleted the run in {out} ({', '.join(found)})", flush=True)


def _yaml(path: pathlib.Path, role: str = ""):
    """The YAML mapping in `path` (empty where the file is absent); a file that is not a readable
    YAML mapping is a ConfigError of one line naming it and `role` (e.g. "resume=runs/x: its
    config.yaml")."""
    import yaml
    from omegaconf import DictConfig, OmegaConf

    if not path.is_file():
        return OmegaConf.create({})
    try:
        loaded = OmegaConf.load(path)
    except (yaml.YAMLError, UnicodeDecodeError, OSError) as err:
        where = getattr(err, "problem_mark", None)
        at = f" at line {where.line + 1}" if where is not None else ""
        raise ConfigError(f"{role or path}: {path} is not readable YAML{at} "
                          f"({str(err).splitlines()[0]})") from None
    if not isinstance(loaded, DictConfig):
        raise ConfigError(f"{role or path}: {path} is not a mapping of key: value lines")
    return loaded


# The task registry's names (envs.TASK_NAMES; tests/test_train.py keeps them equal), known here
# so that a misspelt task is refused before JAX loads (seconds on a laptop).
TASK_NAMES = ("running", "turning", "uncertainty", "stairs", "blocks")


def _check_names(cfg) -> None:
    """task= and robot= against their names, before any JAX import (robots imports numpy only)."""
    from rlmpc_jax import robots

    if cfg.task not in TASK_NAMES:
        raise ConfigError(f"task={cfg.task!r} unknown; allowed: {', '.join(TASK_NAMES)}")
    if cfg.robot not in robots.ROBOT_NAMES:
        raise ConfigError(f"robot={cfg.robot!r} unknown; allowed: {', '.join(robots.ROBOT_NAMES)}")


def load_config(argv: list[str]):
    """Resolve defaults, task file, preset file and command line into a TrainConfig (DictConfig);
    --help or -h: the keys (TrainConfig, ppo., env.), then SystemExit(0)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    cli.answer_help(argv, TrainConfig, GROUPS)
    for item in argv:
        if "=" not in item:
            raise ConfigError(f"argument {item!r} is not key=value "
                              "(e.g. task=stairs ppo.learning_rate=3e-4)")
    try:
        given = OmegaConf.from_dotlist(argv)
        schema = OmegaConf.structured(TrainConfig)
        resume = given.get("resume", "")
        if resume and given.get("init_policy", ""):
            raise ConfigError(f"resume={resume!r} with init_policy={given.init_policy!r}: a resume "
                              "continues from its own checkpoint (its config.yaml keeps the "
                              "run's init_policy); start a fresh run (a new out=) to begin from "
                              "a policy")
        if resume:
            saved = pathlib.Path(resume) / "config.yaml"
            if not saved.is_file():
                raise ConfigError(f"resume={resume!r}: no config.yaml there (not a run directory)")
            saved_cfg = _yaml(saved, f"resume={resume!r}: its config.yaml")
            if not len(saved_cfg):
                raise ConfigError(f"resume={resume!r}: its config.yaml is empty (the run's "
                                  "settings are lost; start a fresh run with a new out=)")
            before = OmegaConf.merge(schema, saved_cfg)
            cfg = OmegaConf.merge(before, given)
            changed = [k for k in _changed_keys(OmegaConf.to_container(before),
                                                OmegaConf.to_container(cfg))
                       if k not in RESUME_MAY_CHANGE]
            if changed:
                now = ', '.join(f'{k}={OmegaConf.select(cfg, k)!r}' for k in changed)
                then = ', '.join(f'{OmegaConf.select(before, k)!r}' for k in changed)
                raise ConfigError(
                    f"resume={resume!r}: {now} differs from the run's ({then}); a resume may "
                    f"change only {', '.join(RESUME_MAY_CHANGE)}; start a fresh run instead")
            cfg.out = str(pathlib.Path(resume))
            cfg.resume = str(pathlib.Path(resume))
            return cfg
        task = given.get("task", schema.task)
        preset = given.get("preset", "")
        layers = [schema, _yaml(CONFIG_DIR / f"{task}.yaml")]
        if preset:
            preset_file = CONFIG_DIR / "presets" / f"{preset}.yaml"
            if not preset_file.is_file():
                names = sorted(p.stem for p in (CONFIG_DIR / "presets").glob("*.yaml"))
                raise ConfigError(f"preset={preset!r} unknown; allowed: {', '.join(names)}")
            layers.append(_yaml(preset_file, f"preset={preset!r}"))
        layers.append(given)
        cfg = OmegaConf.merge(*layers)
        _check_names(cfg)
        return cfg
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        first = str(err).splitlines()[0]
        raise ConfigError(f"config key {key!r}: {first}" if key else first) from None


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


def validate(cfg, device_count: int) -> None:
    from rlmpc_jax import checks

    p = cfg.ppo
    try:  # the values below the first layer: one line each, naming key, value and range
        for name, value, lo, hi, lo_open in (
                ("ppo.learning_rate", p.learning_rate, 0.0, 1.0, True),
                ("ppo.entropy_cost", p.entropy_cost, 0.0, 1.0, False),
                ("ppo.discounting", p.discounting, 0.0, 1.0, True),
                ("ppo.gae_lambda", p.gae_lambda, 0.0, 1.0, False),
                ("ppo.clipping_epsilon", p.clipping_epsilon, 0.0, 1.0, True),
                ("ppo.reward_scaling", p.reward_scaling, 0.0, 1e3, True),
                ("ppo.max_grad_norm", p.max_grad_norm, 0.0, 1e6, True)):
            checks.number(name, value, lo, hi, lo_open)
        for name, value in (("ppo.unroll_length", p.unroll_length),
                            ("ppo.batch_size", p.batch_size),
                            ("ppo.num_minibatches", p.num_minibatches),
                            ("ppo.num_updates_per_batch", p.num_updates_per_batch),
                            ("ppo.num_eval_envs", p.num_eval_envs)):
            checks.whole(name, value, 1, 1 << 20)
        for name, sizes in (("ppo.policy_hidden", p.policy_hidden),
                            ("ppo.value_hidden", p.value_hidden)):
            if not len(sizes):
                raise ValueError(f"{name}=[] needs at least one hidden layer")
            for size in sizes:
                checks.whole(name, size, 1, 8192)
        checks.whole("seed", cfg.seed, 0, 2**31 - 1)
    except ValueError as err:
        raise ConfigError(str(err)) from None

    _check_names(cfg)
    if cfg.num_envs < 1 or cfg.num_envs % device_count:
        raise ConfigError(f"num_envs={cfg.num_envs} must be a positive multiple of the device "
                          f"count ({device_count})")
    if (cfg.ppo.batch_size % device_count) or (cfg.ppo.num_eval_envs % device_count):
        raise ConfigError(f"ppo.batch_size={cfg.ppo.batch_size} and ppo.num_eval_envs="
                          f"{cfg.ppo.num_eval_envs} must be multiples of the device count "
                          f"({device_count})")
    if (p.batch_size * p.num_minibatches) % cfg.num_envs:
        raise ConfigError(f"ppo.batch_size × ppo.num_minibatches = "
                          f"{p.batch_size * p.num_minibatches} must be a multiple of "
                          f"num_envs={cfg.num_envs} (Brax PPO)")
    if cfg.total_steps <= 0:
        raise ConfigError(f"total_steps={cfg.total_steps} must be > 0")
    if p.distribution not in DISTRIBUTIONS:
        raise ConfigError(f"ppo.distribution={p.distribution!r}; allowed: "
                          f"{', '.join(DISTRIBUTIONS)}")
    if p.init_noise_std <= 0 or p.policy_init_scale <= 0:
        raise ConfigError(f"ppo.init_noise_std={p.init_noise_std} and ppo.policy_init_scale="
                          f"{p.policy_init_scale} must be > 0")
    if cfg.export_every < 0:
        raise ConfigError(f"export_every={cfg.export_every} must be >= 0 "
                          "(0: keep only the latest export)")
    if p.num_evals < 2:
        raise ConfigError(f"ppo.num_evals={p.num_evals} must be >= 2 (it sets the epochs; "
                          "checkpoints are written at every epoch)")


def config_hash(cfg) -> str:
    from omegaconf import OmegaConf

    container = OmegaConf.to_container(cfg, resolve=True)
    for key in ("out", "resume", "overwrite", "preset", "compilation_cache", "export_every",
                "devices", "coordinator", "num_processes", "process_id"):
        container.pop(key, None)
    # Keys added since the committed policies, left out at their defaults: the same hash as before.
    if not container.get("init_policy"):
        container.pop("init_policy", None)
    if not container.get("ppo", {}).get("deterministic_eval", False):
        container.get("ppo", {}).pop("deterministic_eval", None)
    return hashlib.sha256(json.dumps(container, sort_keys=True).encode()).hexdigest()[:16]


def env_settings(env) -> dict:
    """The resolved task and controller of an env (defaults included), as JSON-ready data. The
    task's controller is recorded once, as "controller" (as before it was nested in the task)."""
    task = dataclasses.asdict(env.task)
    task.pop("controller")
    return json.loads(json.dumps({"task": task,
                                  "env": dataclasses.asdict(env.env_config),
                                  "controller": dataclasses.asdict(env.controller)}))


def _field_defaults(env) -> dict:
    """{group: {field: default}} of the env's task, env and controller dataclasses, JSON-ready
    (fields without a default left out)."""
    out = {}
    for group, obj in (("task", env.task), ("env", env.env_config), ("controller", env.controller)):
        defaults = {}
        for f in dataclasses.fields(obj):
            if f.default is not dataclasses.MISSING:
                value = f.default
            elif f.default_factory is not dataclasses.MISSING:
                value = f.default_factory()
            else:
                continue
            defaults[f.name] = (dataclasses.asdict(value) if dataclasses.is_dataclass(value)
                                else value)
        out[group] = json.loads(json.dumps(defaults))
    return out


def check_env_settings(out: pathlib.Path, env, resuming: bool) -> None:
    """A fresh run writes env.json (the resolved task, env and controller settings); a resumed run
    must find the same, or the code's defaults changed under it: a ConfigError names the fields."""
    path = out / "env.json"
    now = env_settings(env)
    if not resuming:
        path.write_text(json.dumps(now, indent=1) + "\n")
        return
    if not path.is_file():
        print(f"[train] note: {out} has no env.json (a run from before it was written); the task, "
              "env and controller settings cannot be checked against the run's start", flush=True)
        return
    saved = json.loads(path.read_text())
    # A field the code added since the run started, at its default, changes nothing the run did
    # (e.g. env.twin "ideal" and env.randomize off for a run from before the robot twin).
    added_at_default = _field_defaults(env)
    changed = [f"{group}.{key}: {saved.get(group, {}).get(key)!r} -> {value!r}"
               for group, fields in now.items() for key, value in fields.items()
               if saved.get(group, {}).get(key) != value
               and not (key not in saved.get(group, {})
                        and added_at_default.get(group, {}).get(key, object()) == value)]
    if changed:
        raise ConfigError(f"resume={str(out)!r}: the run started with other settings than this "
                          f"code resolves now ({'; '.join(changed)}); start a fresh run, or pass "
                          "the saved values as env.* overrides")


def make_env(cfg):
    from omegaconf import OmegaConf

    from rlmpc_jax import envs

    # Plain containers: an OmegaConf ListConfig would reach the env's JSON record (env.json).
    overrides = OmegaConf.to_container(cfg.env, resolve=True)
    if overrides.get("physics") == "warp":
        # Brax's batched training merges every Data field per env (envs.wrappers.AutoResetWrapper)
        # and sizes no contact pool; MJX-Warp's contacts are one pool for the whole batch.
        raise ConfigError("env.physics=warp: training runs on MJX-JAX only (the auto-reset's "
                          "merge is per env, MJX-Warp pools the batch's contacts); allowed: "
                          "env.physics=jax")
    try:
        return envs.make(cfg.task, robot=cfg.robot, **overrides)
    except TypeError as err:
        raise ConfigError(f"env overrides {overrides}: {err}") from None


def network_factory(cfg):
    import jax
    from brax.training.agents.ppo import networks as ppo_networks

    p = cfg.ppo
    kwargs = dict(policy_hidden_layer_sizes=tuple(p.policy_hidden),
                  value_hidden_layer_sizes=tuple(p.value_hidden), activation=jax.nn.tanh,
                  distribution_type=p.distribution)
    if p.distribution == "normal":
        # "log": the std is exp(learned log-std), so it stays positive however PPO moves it.
        kwargs.update(noise_std_type="log", init_noise_std=float(p.init_noise_std),
                      mean_kernel_init_fn=jax.nn.initializers.variance_scaling,
                      mean_kernel_init_kwargs=dict(scale=float(p.policy_init_scale) ** 2,
                                                   mode="fan_in", distribution="uniform"))
    return functools.partial(ppo_networks.make_ppo_networks, **kwargs)


def export_policy(path, params, env, cfg, train_steps: int = -1, init_policy: str = "") -> None:
    """Write the policy mean network and normaliser of Brax PPO params to a .npz (policy.py);
    init_policy: the provenance of the policy the run started from ("": from scratch)."""
    from rlmpc_jax import policy as policy_lib

    normalizer, policy_params = params[0], params[1]
    layers = policy_params["params"]
    action_size = env.action_size
    if "MLP_0" in layers:
        # "normal": tanh hidden layers (MLP_0, the last one activated too), then the mean layer
        # Dense_0; the deterministic action is the mean, clipped to [-1, 1] by the environment.
        hidden = layers["MLP_0"]
        names = sorted(hidden, key=lambda k: int(k.split("_")[-1]))
        dense = [hidden[n] for n in names] + [layers["Dense_0"]]
        output = "clip"
    else:
        # "tanh_normal": the last layer outputs (loc, scale); the deterministic action is tanh(loc).
        names = sorted(layers, key=lambda k: int(k.split("_")[-1]))
        dense = [layers[n] for n in names]
        output = "tanh"
    kernels = [np.asarray(d["kernel"]) for d in dense]
    biases = [np.asarray(d["bias"]) for d in dense]
    kernels[-1] = kernels[-1][:, :action_size]
    biases[-1] = biases[-1][:action_size]
    if cfg.ppo.normalize_observations:
        mean, std = np.asarray(normalizer.mean), np.asarray(normalizer.std)
    else:
        mean, std = np.zeros(env.observation_size), np.ones(env.observation_size)
    bounds = env.action_bounds
    policy_lib.save_npz(path, kernels, biases, mean, std, -bounds, bounds, cfg.task, cfg.robot,
                        env.controller.gait, config_hash(cfg), output=output,
                        train_steps=train_steps,
                        ground_from_stance_feet=env.controller.ground_from_stance_feet,
                        twin=env.env_config.twin, swing_height=env.controller.swing_height,
                        init_policy=init_policy, **_provenance(cfg, env))


@functools.lru_cache(maxsize=4)
def _provenance_of(robot: str, estimator: str, randomization: str, admm_iters: int) -> tuple:
    from rlmpc_jax import policy as policy_lib

    return tuple(policy_lib.export_provenance(robot, estimator, json.loads(randomization),
                                              admm_iters).items())


def _provenance(cfg, env) -> dict:
    """The export's provenance (`policy.export_provenance`: today's controller fingerprint, the
    estimator, the randomisation, git revision, card), computed once a run: every epoch's export
    carries the same."""
    randomize = json.dumps(dataclasses.asdict(env.env_config.randomize), sort_keys=True)
    return dict(_provenance_of(cfg.robot, env.env_config.estimator, randomize,
                               env.env_config.admm_iters))


class InitPolicy(NamedTuple):
    """The policy a fine-tuning starts from: the file's NumpyPolicy, its provenance ("<path>
    sha256=<16 hex>", policy.py's init_policy key) and the observation count given to its
    normaliser's statistics."""

    policy: Any
    provenance: str
    obs_count: int


def load_init_policy(cfg, env) -> InitPolicy:
    """cfg.init_policy loaded and checked against this run (module docstring: what is refused,
    each with one ConfigError line naming the value and what was expected); a note names a
    task, robot, gait or plant other than the file's."""
    from rlmpc_jax import policy as policy_lib

    path = str(cfg.init_policy)
    name = f"init_policy={path!r}"
    try:
        initial = policy_lib.load_npz(path)
    except policy_lib.PolicyFileError as err:  # layout, shapes, finiteness, bounds' ranges
        raise ConfigError(f"init_policy: {err}") from None
    p = cfg.ppo
    if not p.normalize_observations:
        raise ConfigError(f"{name} comes with its observation normaliser, which "
                          "ppo.normalize_observations=false would drop; leave it true")
    if initial.obs_mean.shape != (env.observation_size,):
        raise ConfigError(f"{name}: {initial.obs_mean.shape[0]} observations; the env gives "
                          f"{env.observation_size}")
    actions = int(initial.kernels[-1].shape[1])
    if actions != env.action_size:
        raise ConfigError(f"{name}: {actions} actions; the env takes {env.action_size}")
    hidden = [int(w.shape[1]) for w in initial.kernels[:-1]]
    if hidden != [int(h) for h in p.policy_hidden]:
        raise ConfigError(f"{name}: hidden layers {hidden}; ppo.policy_hidden="
                          f"{[int(h) for h in p.policy_hidden]} (pass ppo.policy_hidden={hidden})")
    output = {"normal": "clip", "tanh_normal": "tanh"}[p.distribution]
    if initial.output != output:
        other = {"clip": "normal", "tanh": "tanh_normal"}[initial.output]
        raise ConfigError(f"{name}: output {initial.output!r}; ppo.distribution="
                          f"{p.distribution!r} exports {output!r} (pass ppo.distribution={other})")
    bounds = np.asarray(env.action_bounds, np.float32)
    low = initial.action_low.astype(np.float32)
    high = initial.action_high.astype(np.float32)
    differ = np.flatnonzero((low != -bounds) | (high != bounds))
    if differ.size:
        i = int(differ[0])
        group = next(g for g, rows, _ in policy_lib.BOUND_LIMITS if rows.start <= i < rows.stop)
        raise ConfigError(f"{name}: action bound {i} ({group}) is [{low[i]:g}, {high[i]:g}]; "
                          f"task {cfg.task}'s is [{-bounds[i]:g}, {bounds[i]:g}] ({differ.size} "
                          "of the bounds differ; a normalised action would act otherwise, so "
                          "they are not reconciled: start from a policy of these bounds)")
    theirs = {"task": initial.task, "robot": initial.robot, "gait": initial.gait,
              "twin": initial.twin, "ground_from_stance_feet": initial.ground_from_stance_feet}
    ours = {"task": cfg.task, "robot": cfg.robot, "gait": env.controller.gait,
            "twin": env.env_config.twin,
            "ground_from_stance_feet": env.controller.ground_from_stance_feet}
    changed = [f"{k} {theirs[k]} -> {ours[k]}" for k in theirs if theirs[k] != ours[k]]
    if changed:
        print(f"[train] note: {name} was trained otherwise than this run ({', '.join(changed)})",
              flush=True)
    digest = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest()[:16]
    count = initial.train_steps if initial.train_steps > 0 else epoch_steps(cfg)
    return InitPolicy(initial, f"{path} sha256={digest}", int(count))


def policy_params_from(fresh, kernels, biases):
    """Brax PPO policy params of the structure of `fresh` (as initialised) with the mean
    network's layers set to an exported policy's kernels (in, out) and biases (out,): the
    inverse of export_policy. The "normal" distribution's log-std and the "tanh_normal" last
    layer's scale half (the columns past the action size) stay as in `fresh`."""
    import jax.numpy as jnp

    layers = dict(fresh["params"])
    if "MLP_0" in layers:
        hidden = dict(layers["MLP_0"])
        names = sorted(hidden, key=lambda k: int(k.split("_")[-1]))
        slots = [(hidden, n) for n in names] + [(layers, "Dense_0")]
        layers["MLP_0"] = hidden
    else:
        names = sorted(layers, key=lambda k: int(k.split("_")[-1]))
        slots = [(layers, n) for n in names]
    if len(slots) != len(kernels):
        raise ConfigError(f"the policy file has {len(kernels)} layers; this run's network "
                          f"{len(slots)}")
    for (owner, key), w, b in zip(slots, kernels, biases):
        kernel, bias = np.array(owner[key]["kernel"]), np.array(owner[key]["bias"])
        if kernel.shape[0] != w.shape[0] or kernel.shape[1] < w.shape[1]:
            raise ConfigError(f"layer {key}: the file's kernel {w.shape}, the network's "
                              f"{kernel.shape}")
        kernel[:, :w.shape[1]], bias[:w.shape[1]] = w, b
        owner[key] = {**owner[key], "kernel": jnp.asarray(kernel), "bias": jnp.asarray(bias)}
    return {**fresh, "params": layers}


def initial_params(start: InitPolicy):
    """ppo_loop.train's initial_params: the fresh (policy params, normaliser) -> the file's
    mean network (`policy_params_from`) and its normaliser, mean obs_mean, std obs_std and
    summed variance count × std², at count start.obs_count (Brax's Welford state)."""
    def apply(policy_params, normalizer):
        import jax.numpy as jnp
        from brax.training import types as brax_types

        dtype = normalizer.mean.dtype
        std = np.asarray(start.policy.obs_std, dtype)
        count = int(start.obs_count)
        return (policy_params_from(policy_params, start.policy.kernels, start.policy.biases),
                normalizer.replace(
                    count=brax_types.UInt64(hi=count >> 32, lo=count & 0xFFFFFFFF),
                    mean=jnp.asarray(start.policy.obs_mean, dtype), std=jnp.asarray(std),
                    summed_variance=jnp.asarray(np.float64(count) * np.square(std.astype(
                        np.float64)), dtype)))
    return apply


def epoch_steps(cfg) -> int:
    """Env steps between two evaluations of a fresh run (Brax PPO's epoch)."""
    p = cfg.ppo
    per_training_step = int(p.batch_size) * int(p.unroll_length) * int(p.num_minibatches)
    evals_after_init = max(int(p.num_evals) - 1, 1)
    epochs = int(np.ceil(int(cfg.total_steps) / (evals_after_init * per_training_step)))
    return epochs * per_training_step


def epoch_schedule(cfg, done_steps: int, first_epoch_steps: int | None = None) -> tuple[int, int]:
    """(num_timesteps, num_evals) to pass the PPO loop (Brax's arguments) for the steps still
    to do.

    A fresh run uses total_steps and ppo.num_evals. A resumed run keeps the first run's epoch
    (`first_epoch_steps`, saved in state.json), so that the same training epoch is compiled (a
    persistent compilation cache can then serve it), checkpoints stay on the first run's grid
    and the key splits per epoch are the uninterrupted run's (exact resume); the remaining steps
    are rounded up to whole epochs.
    """
    if done_steps <= 0:
        return int(cfg.total_steps), int(cfg.ppo.num_evals)
    per_epoch = int(first_epoch_steps or epoch_steps(cfg))
    remaining = int(cfg.total_steps) - int(done_steps)
    epochs = int(np.ceil(remaining / per_epoch))
    return epochs * per_epoch, epochs + 1


# The env's reward terms (envs.rewards.TERMS, RewardWeights' fields; not imported here: this
# module loads before JAX), logged as metrics["reward/<name>"]: their episode sums go to
# progress.csv as eval_reward_<name> (mean over the evaluation's episodes) and
# train_reward_<name> (the training rollouts' finished episodes).
REWARD_TERMS = ("survival", "velocity", "energy", "height", "orientation", "termination")
PROGRESS_COLUMNS = ["step", "wall_s", "steps_per_s", "eval_reward", "eval_reward_std",
                    "eval_vel_error", "eval_survival", "train_steps_per_s", "eval_s",
                    "train_reward", "train_vel_error", "train_episode_s", "nonfinite_resets",
                    *(f"eval_reward_{name}" for name in REWARD_TERMS),
                    *(f"train_reward_{name}" for name in REWARD_TERMS)]


def reward_terms(metrics: dict, prefix: str) -> dict:
    """{name: float} of each reward term's episode sum in Brax's progress metrics, nan where
    absent. prefix: "eval/episode_" (the evaluation's) or "episode/" (the training
    episodes')."""
    return {name: float(metrics.get(f"{prefix}reward/{name}", np.nan)) for name in REWARD_TERMS}


def _terms_text(terms: dict) -> str:
    return ", ".join(f"{name} {terms[name]:+.2f}" for name in REWARD_TERMS)


def _open_progress_csv(path: pathlib.Path, keep_below: int | None = None):
    """progress.csv for appending, its header always written (and flushed) first. A file from an
    older version (fewer columns) is rewritten with today's header, its rows padded with empty
    fields. keep_below (a resume from the checkpoint at that step): rows from that step on are
    dropped (the resumed run writes them again), so that no step has two rows. A file that a
    kill left without its last newline (a cut-off row, a NUL tail) is rewritten from its whole
    rows, so the next row never lands on a damaged line."""
    rows, damaged = [], False
    if path.is_file():
        raw = path.read_bytes()
        text = raw.replace(b"\0", b"")
        clean_end = not text or text.endswith(b"\n")
        damaged = text != raw or not clean_end
        lines = text.decode("utf-8", errors="replace").splitlines(keepends=True)
        if not clean_end and lines:
            lines = lines[:-1]  # the cut-off row
        rows = [r for r in csv.reader(lines) if r]
    header = rows[0] if rows and rows[0] and rows[0][0] == "step" else PROGRESS_COLUMNS
    body = rows[1:] if rows and rows[0] is header else rows
    kept = []
    for row in body:
        by_name = dict(zip(header, row))
        try:
            step = int(float(by_name.get("step", "")))
        except ValueError:
            continue  # a row cut off by a kill
        if keep_below is None or step < keep_below:
            kept.append([by_name.get(c, "") for c in PROGRESS_COLUMNS])
    if not rows or header != PROGRESS_COLUMNS or len(kept) != len(body) or damaged:
        tmp = path.with_suffix(".csv.tmp")
        with tmp.open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(PROGRESS_COLUMNS)
            writer.writerows(kept)
        tmp.replace(path)
    return path.open("a", newline="")


CHECKPOINT_RECORD = "rlmpc_state.json"  # inside each checkpoint: its step counters
TRAINING_STATE = "training_state"  # inside each checkpoint: the full state of the training loop
KEEP_TRAINING_STATES = 2  # the newest checkpoints that keep it (older ones: params only)


def save_checkpoint(out: pathlib.Path, step: int, params, ckpt_config, record: dict,
                    save_state=None) -> pathlib.Path:
    """checkpoints/<step:012d>/ written atomically: Brax's checkpoint, our record (steps,
    wall-clock, epoch length) and, given save_state (ppo_loop's saver: directory -> None), the
    full training state in training_state/, go to checkpoints/.partial/ first and are renamed
    into place, so a kill mid-write leaves no checkpoint that looks complete. Then only the
    newest KEEP_TRAINING_STATES checkpoints keep their training_state/."""
    from brax.training import checkpoint as brax_checkpoint

    root = out / "checkpoints"
    partial = root / ".partial"
    if partial.exists():
        shutil.rmtree(partial)
    brax_checkpoint.save(str(partial.resolve()), step, params, ckpt_config)
    name = f"{step:012d}"
    if save_state is not None:
        save_state(partial / name / TRAINING_STATE)
    (partial / name / CHECKPOINT_RECORD).write_text(json.dumps(record) + "\n")
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    (partial / name).replace(final)
    partial.rmdir()
    if save_state is not None:
        with_state = sorted((p for p in root.glob("*")
                             if p.name.isdigit() and (p / TRAINING_STATE).is_dir()),
                            key=lambda p: int(p.name))
        for older in with_state[:-KEEP_TRAINING_STATES]:
            from rlmpc_jax import ppo_loop

            # The manifest first: a deletion cut off leaves a state that reads as absent.
            (older / TRAINING_STATE / ppo_loop.MANIFEST_FILE).unlink(missing_ok=True)
            shutil.rmtree(older / TRAINING_STATE)
    return final


def restorable_checkpoint(out: pathlib.Path, state: dict) -> tuple[pathlib.Path, dict, object]:
    """(newest complete, readable checkpoint, its record {steps, wall_s, epoch_steps}, its params
    as brax.training.checkpoint.load reads them: read once, to check and to restore); an
    incomplete or unreadable newer one is skipped with a note. A checkpoint from before records
    were written counts its steps from its name. ConfigError when none can be restored."""
    from brax.training import checkpoint as brax_checkpoint

    candidates = sorted((p for p in (out / "checkpoints").glob("*") if p.name.isdigit()),
                        key=lambda p: int(p.name), reverse=True)
    for path in candidates:
        record_file = path / CHECKPOINT_RECORD
        if record_file.is_file():
            record = json.loads(record_file.read_text())
        elif (path / "config.json").is_file():  # a checkpoint from before records
            same_step = int(state.get("steps", -1)) == int(path.name)
            record = {"steps": int(path.name),
                      "wall_s": state.get("wall_s") if same_step else None}
        else:
            print(f"[train] note: checkpoint {path.name} is incomplete (a write that was cut "
                  "off); falling back to the previous one", flush=True)
            continue
        try:
            params = brax_checkpoint.load(str(path.resolve()))
        except Exception as err:  # orbax raises many kinds on a damaged checkpoint
            first = (str(err).splitlines() or [type(err).__name__])[0][:160]
            print(f"[train] note: checkpoint {path.name} cannot be read ({first}); falling back "
                  "to the previous one", flush=True)
            continue
        return path, record, params
    raise ConfigError(f"resume={str(out)!r}: no complete checkpoint under {out / 'checkpoints'}")


def _fmt_time(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else f"{m}m{s:02d}s"


def _known(value: float, fmt: str, unit: str = "") -> str:
    """value formatted, or "-" where it is not known (yet)."""
    return f"{value:{fmt}}{unit}" if value is not None and np.isfinite(value) else "-"


def progress_line(global_step: int, total_steps: int, elapsed: float, rate: float,
                  train_sps: float, eval_metrics: dict | None, training: dict, eta: float) -> str:
    """One progress line, every field named; "-" for a value not known yet (the first row has
    no steps/s, the first epoch's ETA comes after it). eval_metrics: {reward, reward_std,
    vel_error, survival, seconds, and optionally terms: {name: episode sum}}, None when no
    evaluation ran. training: {reward, vel_error, episode_s, nonfinite, and optionally
    reward/<name>} of the training episodes. The reward terms shown are the evaluation's, else
    the training episodes'."""
    parts = [f"[train] step {global_step:,d}/{total_steps:,d} "
             f"({100.0 * global_step / total_steps:.1f}%)",
             f"elapsed {_fmt_time(elapsed)}",
             f"steps/s {_known(rate, '.0f')} (training epoch alone {_known(train_sps, '.0f')})"]
    if eval_metrics is None:
        parts.append("eval -")
    else:
        e = eval_metrics
        parts.append(f"eval reward {_known(e['reward'], '.2f')} ± "
                     f"{_known(e['reward_std'], '.2f')}, "
                     f"vel err {_known(e['vel_error'], '.3f', ' m/s')}, "
                     f"survival {_known(e['survival'], '.2f')}, "
                     f"eval time {_known(e['seconds'], '.1f', ' s')}")
    if np.isfinite(training["reward"]):
        text = (f"training episodes reward {training['reward']:.2f}, vel err "
                f"{_known(training['vel_error'], '.3f', ' m/s')}, length "
                f"{_known(training['episode_s'], '.2f', ' s')}")
        if training["nonfinite"] > 0:
            text += f", non-finite resets {100 * training['nonfinite']:.1f} %"
        parts.append(text)
    else:
        parts.append("training episodes -")
    terms = (eval_metrics or {}).get("terms", {})
    source = "eval"
    if not all(np.isfinite(terms.get(name, np.nan)) for name in REWARD_TERMS):
        terms = {name: training.get(f"reward/{name}", np.nan) for name in REWARD_TERMS}
        source = "training episodes"
    if all(np.isfinite(terms[name]) for name in REWARD_TERMS):
        parts.append(f"reward terms ({source}) {_terms_text(terms)}")
    parts.append(f"ETA {_fmt_time(eta) if eta is not None and np.isfinite(eta) else '-'}")
    return "  |  ".join(parts)


def _has_training_state(checkpoint: pathlib.Path) -> bool:
    from rlmpc_jax import ppo_loop

    return (checkpoint / TRAINING_STATE / ppo_loop.MANIFEST_FILE).is_file()


class _Resume(NamedTuple):
    """Where a run starts: done_steps and wall_before (s) already behind it, the checkpoint
    directory it restores (None: a fresh start), that checkpoint's record and params-only
    restore (restore_params), the epoch length of the run's first process (first_epoch_steps)
    and whether the full training state is restored (exact)."""

    done_steps: int
    wall_before: float
    restore: pathlib.Path | None
    record: dict
    restore_params: object
    first_epoch_steps: int
    exact: bool


def _resume_point(cfg, out: pathlib.Path, env) -> _Resume:
    """The run's starting point (a fresh run, or the newest complete checkpoint of a resumed
    one, with a note where state.json counts more steps than it holds)."""
    done_steps, wall_before = 0, 0.0
    restore, record, restore_params = None, {}, None
    first_epoch_steps = epoch_steps(cfg)
    if cfg.resume:
        state_file = out / "state.json"
        state = json.loads(state_file.read_text()) if state_file.is_file() else {}
        restore, record, restore_params = restorable_checkpoint(out, state)
        done_steps = int(record["steps"])
        wall_before = float(record.get("wall_s") or 0.0)
        first_epoch_steps = int(record.get("epoch_steps") or state.get("epoch_steps")
                                or first_epoch_steps)
        if int(state.get("steps", done_steps)) > done_steps:
            print(f"[train] note: state.json counts {int(state['steps']):,} steps but the newest "
                  f"complete checkpoint is at {done_steps:,}: the steps after it are redone",
                  flush=True)
        check_env_settings(out, env, resuming=True)
    exact = restore is not None and _has_training_state(restore)
    return _Resume(done_steps, wall_before, restore, record, restore_params, first_epoch_steps,
                   exact)


def _announce_restore(resume: _Resume) -> None:
    if resume.restore is None:
        return
    if resume.exact:
        print(f"[train] resuming exactly from checkpoint {resume.restore.name} (optimizer state, "
              "params, normaliser, env states and keys)", flush=True)
    else:
        print(f"[train] note: checkpoint {resume.restore.name} has no saved training state "
              "(written before exact resume, or older than the newest "
              f"{KEEP_TRAINING_STATES}): restoring the normaliser, policy and value parameters "
              "only; the optimiser moments, PRNG keys and env states restart", flush=True)


class _RunLog:
    """The run's outputs while it trains: progress.csv, TensorBoard (if installed), state.json
    and the progress line. `progress` is Brax's progress_fn."""

    def __init__(self, cfg, out: pathlib.Path, env, resume: _Resume, episode_length: int,
                 init_policy: str = ""):
        self.cfg, self.out, self.env, self.resume = cfg, out, env, resume
        self.episode_length = episode_length
        self.init_policy = init_policy  # the provenance of the policy started from, or ""
        self.state_file = out / "state.json"
        # Without evaluations a resumed run writes no row at its first step: the first run's is
        # kept.
        keep_below = (None if resume.restore is None
                      else resume.done_steps + (0 if cfg.ppo.run_evals else 1))
        self.csv_file = _open_progress_csv(out / "progress.csv", keep_below=keep_below)
        self.writer = csv.writer(self.csv_file)
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(out / "tb"))
        except ImportError:  # TensorBoard logging is optional
            self.tb = None
        self.start = time.perf_counter()
        self.last = {"step": resume.done_steps, "time": self.start, "rows": 0}
        # Training-episode metrics arrive between epochs (Brax's episode logger, every training
        # step); the latest are written with the next epoch's row.
        # nonfinite: the fraction of those episodes that ended on a fault (a NaN/inf action,
        # state or reward: the env resets it as a fall with the fall penalty).
        self.training_episodes = {"reward": np.nan, "vel_error": np.nan, "episode_s": np.nan,
                                  "nonfinite": np.nan,
                                  **{f"reward/{n}": np.nan for n in REWARD_TERMS}}
        if resume.exact:  # the restored step's row is written again, with its training episodes
            self.training_episodes.update(
                {k: float(v) for k, v in resume.record.get("training_episodes", {}).items()
                 if k in self.training_episodes})

    def wall(self) -> float:
        """The run's wall-clock so far (s), the time before a resume included."""
        return self.resume.wall_before + time.perf_counter() - self.start

    def announce(self, message: str) -> None:
        print(f"[train] {message}  (at {_fmt_time(time.perf_counter() - self.start)})",
              flush=True)

    def _training_episodes(self, metrics: dict) -> None:
        if "episode/sum_reward" in metrics:  # absent until a training episode has finished
            length = max(float(metrics["episode/length"]), 1e-9)
            self.training_episodes.update(
                reward=float(metrics["episode/sum_reward"]),
                vel_error=float(metrics.get("episode/vel_error", np.nan)) / length,
                episode_s=length * self.env.controller.mpc.dt,
                nonfinite=float(metrics.get("episode/nonfinite", np.nan)))
            self.training_episodes.update({f"reward/{name}": value for name, value
                                           in reward_terms(metrics, "episode/").items()})

    def progress(self, step, metrics) -> None:
        """Brax's progress_fn: training-episode metrics are kept for the next row; an epoch's
        metrics give a progress line, a CSV row, TensorBoard scalars and state.json."""
        if any(k.startswith("episode/") for k in metrics):
            self._training_episodes(metrics)
            return
        cfg, last, episode_length = self.cfg, self.last, self.episode_length
        now = time.perf_counter()
        global_step = int(step)  # the loop counts the run's global steps, a resume's included
        first_row = last["rows"] == 0
        rate = (np.nan if first_row
                else (global_step - last["step"]) / max(now - last["time"], 1e-9))
        overall = (global_step - self.resume.done_steps) / max(now - self.start, 1e-9)
        eta = (cfg.total_steps - global_step) / overall if overall > 0 else np.nan
        reward = float(metrics.get("eval/episode_reward", np.nan))
        reward_std = float(metrics.get("eval/episode_reward_std", np.nan))
        vel_error = float(metrics.get("eval/episode_vel_error", np.nan)) / episode_length
        survival = float(metrics.get("eval/episode_survival", np.nan)) / episode_length
        # Where the time goes: the steps/s of the training epoch alone, and the evaluation's s.
        train_sps = float(metrics.get("training/sps", np.nan))
        eval_s = float(metrics.get("eval/epoch_eval_time", np.nan))
        wall = self.resume.wall_before + now - self.start
        tr = self.training_episodes
        evaluated = "eval/episode_reward" in metrics
        eval_terms = reward_terms(metrics, "eval/episode_")
        print(progress_line(global_step, int(cfg.total_steps), wall, rate, train_sps,
                            {"reward": reward, "reward_std": reward_std, "vel_error": vel_error,
                             "survival": survival, "seconds": eval_s,
                             "terms": eval_terms} if evaluated else None,
                            tr, eta), flush=True)
        self.writer.writerow([global_step, f"{wall:.1f}", f"{0.0 if first_row else rate:.1f}",
                              reward, reward_std, vel_error, survival, f"{train_sps:.1f}",
                              f"{eval_s:.2f}", tr["reward"], tr["vel_error"], tr["episode_s"],
                              tr["nonfinite"], *(eval_terms[n] for n in REWARD_TERMS),
                              *(tr[f"reward/{n}"] for n in REWARD_TERMS)])
        self.csv_file.flush()
        if self.tb is not None:
            scalars = (("eval/episode_reward", reward), ("eval/vel_error", vel_error),
                       ("eval/survival", survival), ("train/steps_per_s", rate),
                       ("train/epoch_steps_per_s", train_sps), ("eval/seconds", eval_s),
                       ("train/episode_reward", tr["reward"]),
                       ("train/vel_error", tr["vel_error"]),
                       ("train/episode_s", tr["episode_s"]),
                       *((f"eval/reward/{n}", eval_terms[n]) for n in REWARD_TERMS),
                       *((f"train/reward/{n}", tr[f"reward/{n}"]) for n in REWARD_TERMS))
            for name, value in scalars:
                if np.isfinite(value):
                    self.tb.add_scalar(name, value, global_step)
            self.tb.flush()
        self.write_state(global_step, wall)
        last.update(step=global_step, time=now, rows=last["rows"] + 1)

    def write_state(self, global_step: int, wall: float) -> None:
        import jax

        self.state_file.write_text(json.dumps({"steps": global_step, "wall_s": wall,
                                               "total_steps": int(self.cfg.total_steps),
                                               "epoch_steps": self.resume.first_epoch_steps,
                                               "device": jax.devices()[0].device_kind,
                                               **({"init_policy": self.init_policy}
                                                  if self.init_policy else {})}))

    def close(self) -> None:
        self.csv_file.close()
        if self.tb is not None:
            self.tb.close()


class _Checkpointer:
    """Brax's policy_params_fn: at every epoch a checkpoint (with the exact training state),
    policy.npz and, every export_every epochs, a copy under exports/."""

    def __init__(self, cfg, out: pathlib.Path, env, resume: _Resume, log: _RunLog):
        from brax.training import checkpoint as brax_checkpoint

        self.cfg, self.out, self.env, self.resume, self.log = cfg, out, env, resume, log
        self.ckpt_config = brax_checkpoint.network_config(
            observation_size=env.observation_size, action_size=env.action_size,
            normalize_observations=cfg.ppo.normalize_observations,
            network_factory=network_factory(cfg))
        self.epochs_seen = 0  # calls in this process (the first one is the initial params)
        self.latest = resume.restore

    def __call__(self, step, make_policy, params, save_state) -> None:
        cfg, out, resume = self.cfg, self.out, self.resume
        global_step = int(step)
        # A resume's first call is the checkpoint it restored: left as it is.
        if not (resume.restore is not None and self.epochs_seen == 0
                and global_step == resume.done_steps):
            self.latest = save_checkpoint(
                out, global_step, params, self.ckpt_config,
                {"steps": global_step, "wall_s": self.log.wall(),
                 "epoch_steps": resume.first_epoch_steps,
                 "training_episodes": dict(self.log.training_episodes),
                 **({"init_policy": self.log.init_policy} if self.log.init_policy else {})},
                save_state=save_state)
        export_policy(out / "policy.npz", params, self.env, cfg, train_steps=global_step,
                      init_policy=self.log.init_policy)
        if cfg.export_every and self.epochs_seen % cfg.export_every == 0:
            (out / "exports").mkdir(exist_ok=True)
            shutil.copyfile(out / "policy.npz", out / "exports" / f"policy_{global_step}.npz")
        self.epochs_seen += 1
        # The evaluation follows this call: a run stopped during it resumes from here with its
        # wall-clock counted.
        if self.epochs_seen > 1:
            self.log.write_state(global_step, self.log.wall())


def _run_ppo(cfg, env, eval_env, episode_length: int, resume: _Resume, log: _RunLog,
             checkpointer: _Checkpointer, device_count: int,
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
    # The first line before the imports (jax, MuJoCo, Brax: seconds on a loaded machine).
    print(f"[train] {'resuming' if cfg.resume else 'starting'} {cfg.out}: task {cfg.task}, robot "
          f"{cfg.robot}; loading JAX and building the environment ...", flush=True)
    import jax
    from omegaconf import OmegaConf

    _setup_jax(cfg)
    init_distributed(cfg)
    device_count = resolve_devices(cfg)
    validate(cfg, device_count * max(int(cfg.num_processes), 1))
    _warn_gpu_size_on_cpu(cfg, jax.default_backend())
    out = pathlib.Path(cfg.out)
    env = make_env(cfg)  # the env.* overrides are checked before anything is written
    # The policy to start from, checked before anything is written (a resume has its own).
    start = load_init_policy(cfg, env) if cfg.init_policy and not cfg.resume else None
    if not cfg.resume:
        prepare_run_dir(out, bool(cfg.overwrite))
    out.mkdir(parents=True, exist_ok=True)
    resume = _resume_point(cfg, out, env)
    remaining = int(cfg.total_steps) - resume.done_steps
    if remaining <= 0:
        print(f"[train] {out}: {resume.done_steps} of {cfg.total_steps} steps already done; "
              "nothing to do")
        return json.loads((out / "state.json").read_text())
    _announce_restore(resume)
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
    (out / "config.yaml").write_text(OmegaConf.to_yaml(cfg))  # what runs (a resume's total_steps)
    if not cfg.resume:
        check_env_settings(out, env, resuming=False)
    eval_env = make_env(cfg)
    episode_length = int(round(env.task.episode_s / env.controller.mpc.dt))
    log = _RunLog(cfg, out, env, resume, episode_length, init_policy=provenance)
    print(f"[train] task {cfg.task}, robot {cfg.robot}, {cfg.num_envs} envs, "
          f"{remaining} steps to go (of {cfg.total_steps}), out {out}", flush=True)
    checkpointer = _Checkpointer(cfg, out, env, resume, log)
    _run_ppo(cfg, env, eval_env, episode_length, resume, log, checkpointer, device_count,
             start)
    # No export here: every epoch's params, the last one's included, went to the checkpointer,
    # so policy.npz and the latest checkpoint already hold the params the loop returns.
    log.close()
    final = json.loads((out / "state.json").read_text())
    if jax.process_index() == 0:
        print(f"[train] done: {final['steps']:,} steps in {_fmt_time(final['wall_s'])}; run "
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


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
