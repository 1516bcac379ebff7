"""The training's configuration: the structured defaults (PPOConfig, TrainConfig), the task
files and presets under experiments/train/, the command line's overrides, their checks, the
config hash, the env settings a run keeps, and the env and networks a config builds."""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import pathlib
from typing import Any, Dict, List

import numpy as np

from rlmpc_jax import ASSETS_DIR, cli, files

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



COMMAND_MODULE = "rlmpc_jax.train"  # what --help names (cli.program)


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
    try:
        cli.check_lengths(argv)
    except ValueError as err:
        raise ConfigError(str(err)) from None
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
        files.write_atomic(path, json.dumps(now, indent=1) + "\n")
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
