"""Evaluate exported policies in batched MJX rollouts of their task, against the baseline (zero
action).

    python -m rlmpc_jax.evaluate policy=policies/a1_running.npz [task=<from file>]
        [robot=<from file>] [envs=256] [episode_s=<task's>] [seed=0]
        [out=results/eval/a1_running.json]
    python -m rlmpc_jax.evaluate policy=none task=stairs          # the baseline alone
    python -m rlmpc_jax.evaluate policy=none task=uncertainty env.disturbances=false
        env.payload_max_kg=0

    python -m rlmpc_jax.evaluate case="robot=a1 gait=flying_trot yaw_rate=7 ramp_s=3.5 duration=10 \
        draw=turning policy=policies/a1_turning.npz" envs=1024 [seed=0]
        [out=results/mjx/turning.json]
        # a CPU-loop case (deploy's key=value arguments, no seed=) in MJX: env i is deploy's run
        # seed=<seed + i> (same draw, command, scene), reported as deploy's summary keys per env and
        # the survival rate with its 95 % Wilson interval (`evaluate_case`)

`env.<field>=<value>` overrides a field of the task's TaskConfig / EnvConfig (rlmpc_jax/envs/),
as `env.*` does in training; values are Python literals (true/false accepted).

Both controllers run the same environments (same reset keys, commands, disturbances, payloads and
terrain): the policy's action versus the zero action (plain MPC). Per environment the rollout
stops counting at the first fall (no auto-reset). Reported, as mean over environments:
  episode_reward   sum of the task reward up to the end or the fall (the fall penalty included)
  vel_error        mean ‖v_cmd − v‖ (m/s) over the steps alive;  yaw_rate_error likewise (rad/s)
  survival         fraction of environments that did not fall
  late_vx, late_abs_yaw_rate   mean forward speed (heading frame) and |yaw rate| (trunk z) over
                   the last 2 s (alive envs)
  distance_x       forward distance made (m)
  reward/<name>    the episode's sum of each weighted reward term (envs.rewards.TERMS: survival,
                   velocity, energy, height, orientation, termination); they add up to
                   episode_reward

The package, a concept a module (lower ones first; each imports only those above it):
  task_rollout  a policy against the baseline on its task (`evaluate`)
  cases         a CPU-loop case's arguments as MJX conditions, one env per seed (`build_case`)
  case_rollout  a case's batched rollout, deploy's summary keys per env (`evaluate_case`)
  report        the case summary and the task table
  run           the command line (`main`)
"""
from __future__ import annotations

from rlmpc_jax.evaluate.case_rollout import (  # noqa: F401
    CASE_ARRAYS,
    N_AVG,
    evaluate_case,
)
from rlmpc_jax.evaluate.cases import (  # noqa: F401
    CASE_KEYS,
    CASE_REJECTED,
    Case,
    _case_scenes,
    build_case,
    case_argv,
)
from rlmpc_jax.evaluate.report import (  # noqa: F401
    format_case,
    format_table,
    jsonable,
)
from rlmpc_jax.evaluate.run import (  # noqa: F401
    GROUPS,
    MESSAGES,
    EvalArgs,
    _say_stale_policy,
    main,
    main_case,
    parse_args,
    whole,
)
from rlmpc_jax.evaluate.task_rollout import (  # noqa: F401
    EvalError,
    check_chunk,
    evaluate,
    parse_env_value,
    rollout_metrics,
    summarise,
)
