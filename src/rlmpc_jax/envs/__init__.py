"""Batched MJX environments of the paper's tasks.

    # overrides: EnvConfig / TaskConfig fields
    env = envs.make("stairs", robot="a1", admm_iters=20)
"""
from __future__ import annotations

import dataclasses

from rlmpc_jax import compat

compat.import_mjx_quietly()  # before brax and the env import mujoco.mjx

from rlmpc_jax.envs.env_config import EnvConfig  # noqa: E402
from rlmpc_jax.envs.per_env import EpisodeConditions  # noqa: E402
from rlmpc_jax.envs.quadruped_env import EpisodeState, QuadrupedEnv  # noqa: E402
from rlmpc_jax.envs.tasks import (  # noqa: E402
    CONTROLLER_ALIASES,
    TASK_NAMES,
    TASKS,
    DisturbanceConfig,
    RewardWeights,
    TaskConfig,
    configure,
    get_task,
)
from rlmpc_jax.envs.wrappers import wrap_for_training  # noqa: E402
from rlmpc_jax.robots import ROBOT_NAMES  # noqa: E402


def make(task: str, robot: str = "a1", **overrides) -> QuadrupedEnv:
    """The environment of `task` on `robot`; keyword overrides go to TaskConfig or EnvConfig
    (`tasks.configure`: a dict changes the named fields of a nested config, e.g.
    disturbance={"fz_max": 60.0}; gait=, swing_height=, sim_dt= and ground_from_stance_feet=
    are the task's controller's)."""
    config = get_task(task)
    if robot not in ROBOT_NAMES:
        raise ValueError(f"unknown robot {robot!r}; valid robots: {', '.join(ROBOT_NAMES)}")
    task_fields = {f.name for f in dataclasses.fields(TaskConfig)} | set(CONTROLLER_ALIASES)
    env_fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = set(overrides) - task_fields - env_fields
    if unknown:
        raise ValueError(f"unknown override(s) {sorted(unknown)}; allowed: "
                         f"{', '.join(sorted(task_fields | env_fields))}")
    # Lists (from a command line or a config file) as the tuples the config fields hold.
    overrides = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    config = configure(config, {k: v for k, v in overrides.items() if k in task_fields})
    env_config = EnvConfig(**{k: v for k, v in overrides.items() if k in env_fields})
    return QuadrupedEnv(config, robot, env_config)


def override_keys() -> list:
    """The env.<field>= keys (--help of train and evaluate), as `make` accepts them: TaskConfig's
    fields (the defaults shown are TaskConfig's; each task sets its own), the controller fields
    named directly (CONTROLLER_ALIASES), EnvConfig's."""
    from rlmpc_jax import cli
    from rlmpc_jax.controller import ControllerConfig

    controller = ControllerConfig()
    aliases = [cli.Key(name, cli.describe_value(getattr(controller, name)),
                       cli.format_value(getattr(controller, name)), f"the controller's {name}")
               for name in CONTROLLER_ALIASES]
    return cli.keys(TaskConfig, nested=True) + aliases + cli.keys(EnvConfig, nested=True)


__all__ = ["make", "wrap_for_training", "QuadrupedEnv", "EnvConfig", "EpisodeConditions",
           "EpisodeState",
           "TaskConfig", "RewardWeights", "DisturbanceConfig", "TASKS",
           "TASK_NAMES", "get_task", "configure"]
