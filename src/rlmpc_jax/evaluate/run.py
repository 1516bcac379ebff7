"""`python -m rlmpc_jax.evaluate`: the command line (EvalArgs), a policy or a case, its output."""
from __future__ import annotations

import dataclasses
import json
import sys

from rlmpc_jax import cli, files
from rlmpc_jax.evaluate.case_rollout import evaluate_case
from rlmpc_jax.evaluate.cases import CASE_KEYS
from rlmpc_jax.evaluate.report import format_case, format_table, jsonable
from rlmpc_jax.evaluate.task_rollout import EvalError, evaluate, parse_env_value


def whole(lo: int = 0, hi: int = 2**31 - 1) -> cli.Number:
    """A whole-number argument in [lo, hi] (this CLI's wording)."""
    return cli.Number(lo, hi, whole=True, bad="{name}={text!r} is not a whole number",
                      outside="{name}={value} outside the allowed range [{lo}, {hi}]")


@dataclasses.dataclass(frozen=True)
class EvalArgs:
    """`python -m rlmpc_jax.evaluate` arguments: a policy on its task (policy=, task=, robot=,
    episode_s=, env.<field>=), or a CPU-loop case in MJX (case=, `evaluate_case`)."""

    policy: str | None = cli.arg(None, cli.Text(about="a .npz file or none"),
                                 help="the exported policy (none: the baseline alone); required "
                                      "without case=")
    task: str = cli.arg("", cli.Text(), help="the task (unset: the policy file's)")
    robot: str = cli.arg("", cli.Text(), help="the robot (unset: the policy file's)")
    envs: int = cli.arg(256, whole(1, 65536), help="environments rolled out in parallel")
    episode_s: float = cli.arg(0.0, cli.Number(
        0.0, 600.0, bad="{name}={text!r} is not a number",
        outside="{name}={value:g} outside the allowed range [0, 600] (0: the task's)"),
        help="episode length (s; 0: the task's)")
    seed: int = cli.arg(0, whole(), help="seed of the reset keys (with case=: env i is seed + i)")
    out: str | None = cli.arg(None, cli.Path("", output=True),
                              help="write the results here (JSON; checked before the rollouts)")
    chunk: int = cli.arg(25, whole(1, 10000), help="policy steps per compiled rollout chunk")
    case: str | None = cli.arg(None, cli.Text(about="deploy's key=value arguments, no seed="),
                               help="a CPU-loop case (python -m rlmpc_jax.deploy) run in MJX")
    env_overrides: tuple = ()  # (field, value) pairs of env.<field>=<value>

    def __post_init__(self):
        cli.check_fields(self)



COMMAND_MODULE = "rlmpc_jax.evaluate"  # what --help names (cli.program)


_BAD = "bad argument {item!r}; allowed keys: {keys}, env.<field>"
MESSAGES = cli.Messages(not_pair=_BAD, unknown=_BAD, empty=_BAD)


def _env_item(field: str, text: str) -> tuple:
    """(field, value) of an env.<field>=<value> argument (value a Python literal)."""
    if not field or not text:
        keys = ", ".join(cli.rules(EvalArgs))
        raise EvalError(_BAD.format(item=f"env.{field}={text}", keys=keys))
    return field, parse_env_value(text)


def _env_keys() -> list:
    from rlmpc_jax import envs

    return envs.override_keys()


GROUPS = {"env.": cli.Group("env_overrides", _env_item, _env_keys,
                            "a field of the task's TaskConfig / EnvConfig (a Python literal)")}


def parse_args(argv) -> tuple[EvalArgs, dict]:
    """key=value arguments -> (EvalArgs, the {key: value} given); ValueError with one line."""
    given = cli.parse_values(argv, EvalArgs, MESSAGES, GROUPS)
    return EvalArgs(**given), {k: v for k, v in given.items() if k != "env_overrides"}


def main_case(args: EvalArgs, given: dict) -> int:
    """`case="<deploy arguments>" envs=N [seed=S] [chunk=C] [out=file.json]`."""
    import shlex

    extra = sorted(set(given) - set(CASE_KEYS))
    if extra:
        raise EvalError(f"with case=, allowed keys: {', '.join(CASE_KEYS)}; got {', '.join(extra)}")
    result = evaluate_case(shlex.split(args.case), args.envs, args.seed, args.chunk)
    print(format_case(result))
    out = args.out
    if out:
        # Per-env metrics and the run's facts; the per-tick series stay out (B × steps × 6).
        path = files.write_atomic(out, json.dumps(
            jsonable({k: v for k, v in result.items() if k != "series"}), indent=1))
        print(f"wrote {path}")
    return 0


def _say_stale_policy(args: EvalArgs) -> None:
    """The one line of `policy.controller_mismatch` for the policy of policy= or of case=."""
    import shlex

    from rlmpc_jax import policy as policy_lib

    path = args.policy
    if args.case is not None:
        path = next((a[len("policy="):] for a in shlex.split(args.case)
                     if a.startswith("policy=")), None)
    if path in (None, "", "none"):
        return
    stale = policy_lib.controller_mismatch(policy_lib.load_npz(path), path)
    if stale:
        print(f"[evaluate] {stale}", file=sys.stderr)


def main(argv=None) -> int:
    """`python -m rlmpc_jax.evaluate key=value ...` (`rlmpc-evaluate`): the exit status (0; 2 bad
    arguments or files, one line on stderr)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args, given = parse_args(argv)
        _say_stale_policy(args)
        if args.case is not None:
            if args.env_overrides:
                raise EvalError("env.<field> overrides do not apply to case= (the case's deploy "
                                "arguments set the env)")
            return main_case(args, given)
        if args.policy is None:
            raise EvalError("policy=<file.npz|none> is required")
        result = evaluate(args.policy, args.task, args.robot, args.envs, args.episode_s,
                          args.seed, args.chunk, dict(args.env_overrides))
    except ValueError as err:  # EvalError, PolicyFileError, unknown task/robot
        print(f"evaluate: {err}", file=sys.stderr)
        return 2
    print(format_table(result))
    out = args.out
    if out:
        path = files.write_atomic(out, json.dumps(result, indent=1))
        print(f"wrote {path}")
    return 0
