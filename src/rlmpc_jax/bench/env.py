"""Benchmark of the MJX environment: policy and physics steps per second, against the plain MJX
step of the same model under joint PD (no MPC, no gait), in the same run.

    python -m rlmpc_jax.bench.env [task=uncertainty] [robot=a1] [envs=1024,2048,4096,8192]
        [steps=10] [repeats=5] [budget_s=400] [out=results/bench] [breakdown=4096]
        [variants=trained,trained_admm20,...]

Each timed call is one jitted `lax.scan` of `steps` env steps (each 30 physics substeps) over a
vmapped batch; medians over `repeats` calls, compile time apart. Writes
<out>/env_<device>.json and .md (env_<device>_<task>.* for a task other than uncertainty) after
every measurement. Terrain against flat ground on one machine, one command:
`... bench.env task=running envs=4096 && ... bench.env task=blocks envs=4096`.

breakdown=N (0 = off) first times the pieces of one env step at N envs, each alone and jitted:
the MPC update (build + warm-started ADMM), `substeps` calls of the leg control without physics,
`substeps` MJX steps under joint PD, and the fresh reset that the training auto-reset runs every
step. Their sum against the whole env step says what bounds it.

variants=a,b,... (empty = off) times the env's rollout at each size for each named variant of
the env instead of the task's own (VARIANTS: the terrain training's env, then that env with one
change undone at a time), and plain MJX + PD once per distinct plant (terrain, MuJoCo solver
iterations, physics precision, MJX's broad phase, MJX's implementation), all in one run, so that
a slowdown is traced to its cause on one card. Writes <out>/env_<device>_<task>_variants.json and
.md after every measurement. MJX-JAX against MJX-Warp (env.physics=warp; pip install -e
".[warp]") on one card: variants=task,task_warp (or trained,trained_warp).
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import cli, compat, envs, robots
from rlmpc_jax.bench import cli as bench_cli
from rlmpc_jax.bench.qp import device_description, device_tag


@dataclasses.dataclass(frozen=True)
class EnvBenchArgs:
    """`python -m rlmpc_jax.bench.env` arguments."""

    task: str = cli.arg("uncertainty", bench_cli.choice(envs.TASK_NAMES),
                        help="the task whose environment is stepped")
    robot: str = cli.arg("a1", bench_cli.choice(robots.ROBOT_NAMES), help="the robot model")
    envs: tuple[int, ...] = cli.arg((1024, 2048, 4096, 8192), bench_cli.wholes(),
                                    help="batch sizes (parallel environments) to time")
    steps: int = cli.arg(10, bench_cli.whole(1, 100000), help="policy steps per timed rollout")
    repeats: int = cli.arg(5, bench_cli.whole(1, 10000),
                           help="timed rollouts per batch size (the median is reported)")
    budget_s: float = cli.arg(400.0, bench_cli.positive(),
                              help="skip the measurements that would start after this many seconds")
    out: str = cli.arg("results/bench", cli.folder(),
                       help="results folder (env_<device>_<task>.json and .md)")
    breakdown: int = cli.arg(0, bench_cli.whole(0, 1 << 20),
                             help="also time the env step's parts at this batch size (0: off)")
    variants: str = cli.arg("", cli.Text(lambda name, text: _check_variants(name, text),
                                         about=lambda: "comma-separated of " + ", ".join(VARIANTS)),
                            help="time these env variants instead of the task's own")

    def variant_names(self) -> tuple[str, ...]:
        return tuple(v for v in self.variants.split(",") if v)

    def __post_init__(self):
        cli.check_fields(self)


# The env a terrain policy trains in (`train task=blocks preset=gpu env.estimator=kalman_uneven`):
# the twin with randomisation and the terrain estimator.
TRAINED = {"twin": "realistic", "randomize": {"enabled": True}, "estimator": "kalman_uneven"}

# name -> (envs.make overrides, physics at full float32?). Each "trained_*" undoes one change of
# issue 32 (or the terrain, or MJX's broad phase on the terrain boxes) from TRAINED; "pre32" is
# the env the committed policies trained in (ideal plant, true state, 20 ADMM iterations, MJX
# 2/6, physics in the card's default matmul precision, every box collided) on this task's
# terrain. The ADMM's shifted start is not undone: it is a copy. "*_warp": the same env on
# MJX-Warp (env.physics=warp, its contact pool made for the row's batch).
VARIANTS = {
    "task": ({}, True),
    "trained": (TRAINED, True),
    "trained_admm20": ({**TRAINED, "admm_iters": 20}, True),
    "trained_mjx2_6": ({**TRAINED, "solver_iterations": 2, "ls_iterations": 6}, True),
    "trained_flat": ({**TRAINED, "terrain": "flat"}, True),
    "trained_default_precision": (TRAINED, False),
    "trained_truth": ({**TRAINED, "estimator": "truth"}, True),
    "trained_no_broad_phase": ({**TRAINED, "mjx_broad_phase": False}, True),
    "task_warp": ({"physics": "warp"}, True),
    "trained_warp": ({**TRAINED, "physics": "warp"}, True),
    "pre32": ({"admm_iters": 20, "solver_iterations": 2, "ls_iterations": 6,
               "mjx_broad_phase": False}, False),
}


def _check_variants(name: str, text: str) -> None:
    for v in (v for v in text.split(",") if v):
        if v not in VARIANTS:
            raise ValueError(f"{name}: unknown variant {v!r}; allowed: {', '.join(VARIANTS)}")
        if VARIANTS[v][0].get("physics") == "warp" and (missing := compat.warp_missing()):
            raise ValueError(f"{name}: variant {v} runs env.physics=warp: {missing}")


# This CLI's own wording: every malformed argument is a "bad argument".
MESSAGES = cli.Messages(not_pair="bad argument {item!r}; allowed keys: {sorted_keys}",
                        unknown="bad argument {item!r}; allowed keys: {sorted_keys}",
                        empty="bad argument {item!r}; allowed keys: {sorted_keys}")


def _time(fn, args, repeats):
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    out = compiled(*args)
    jax.block_until_ready(out)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = compiled(*args)
        jax.block_until_ready(out)
        times.append(time.perf_counter() - t)
    return float(np.median(times)), compile_s


def _programs(env, steps: int) -> dict:
    """The jittable functions the benchmark times: the env's rollout of `steps` policy steps
    (zero action), plain MJX with joint PD to the stance for as many physics steps, and the
    pieces of one env step (MPC update, leg control × substeps, physics × substeps, reset)."""
    from rlmpc_jax import controller as ctl
    from rlmpc_jax import estimator
    from rlmpc_jax.controller import Action

    robot, substeps = env.robot, env.controller.substeps
    model = env.mjx_model
    kp, kd = robot.gains.stand_kp, robot.gains.stand_kd
    q_nominal = jnp.asarray(robot.nominal_q, jnp.float32)
    limits = jnp.asarray(robot.torque_limits, jnp.float32)

    def env_rollout(states):
        def body(s, _):
            return jax.vmap(env.step)(s, jnp.zeros((s.obs.shape[0], env.action_size))), None
        states, _ = jax.lax.scan(body, states, None, length=steps)
        return states.reward

    def pd_substeps(d):
        """`substeps` plain MJX steps of one robot under joint PD to the nominal stance."""
        def physics(d, _):
            tau = jnp.clip(kp * (q_nominal - d.qpos[7:19]) - kd * d.qvel[6:18], -limits, limits)
            return env._mjx_step(model, d.replace(ctrl=tau)), None  # as the env: full float32
        return jax.lax.scan(physics, d, None, length=substeps)[0]

    def plain_rollout(datas):
        def one(d):
            d, _ = jax.lax.scan(lambda d, _: (pd_substeps(d), None), d, None, length=steps)
            return d.qpos[2]
        return jax.vmap(one)(datas)

    def mpc_only(states):
        def one(s):
            est = estimator.truth(s.pipeline_state.qpos, s.pipeline_state.qvel)
            act = Action(jnp.zeros(3), jnp.zeros(3), jnp.zeros(12))
            ctrl = ctl.mpc_update(robot, env.controller, s.info["episode"].ctrl, est,
                                  env._command_struct(s.info["episode"].command), act, env._solver)
            return ctrl.forces
        return jax.vmap(one)(states)

    def leg_control_only(states):
        def one(s):
            est = estimator.truth(s.pipeline_state.qpos, s.pipeline_state.qvel)

            def body(c, _):
                tau, c = ctl.low_level(robot, env.controller, c, est)
                return c, tau
            _, taus = jax.lax.scan(body, s.info["episode"].ctrl, None, length=substeps)
            return taus.sum(0)
        return jax.vmap(one)(states)

    def physics_only(states):
        return jax.vmap(lambda d: pd_substeps(d).qpos[2])(states.pipeline_state)

    def reset_only(keys):
        return jax.vmap(env.reset)(keys).obs

    def one_env_step(states):
        return jax.vmap(env.step)(states, jnp.zeros((states.obs.shape[0], env.action_size))).reward

    return {"env_rollout": env_rollout, "plain_rollout": plain_rollout,
            "pieces": (("env_step", one_env_step, "states"), ("mpc_update", mpc_only, "states"),
                       ("leg_control_x_substeps", leg_control_only, "states"),
                       ("mjx_step_x_substeps", physics_only, "states"),
                       ("reset", reset_only, "keys"))}


def _breakdown(env, programs: dict, n: int, repeats: int) -> dict:
    """The pieces of one env step at n envs, each jitted and timed alone (ms, compile s)."""
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    states = jax.jit(jax.vmap(env.reset))(keys)
    inputs = {"states": states, "keys": keys}
    parts = {}
    for name, fn, arg in programs["pieces"]:
        t, c = _time(fn, (inputs[arg],), repeats)
        parts[name] = {"ms": 1e3 * t, "compile_s": c}
        print(f"  breakdown at {n} envs: {name:24s} {1e3 * t:8.2f} ms  "
              f"(compile {c:.0f} s)", flush=True)
    return {"envs": n, "parts": parts}


def _time_rollouts(env, programs: dict, n: int, repeats: int, plain_cache: dict | None = None,
                   plant=None) -> tuple[float, float, float, float]:
    """(env s, env compile s, plain s, plain compile s): the env's rollout and plain MJX + PD at
    n envs from the same reset; plain_cache: timings of plain MJX + PD by (plant, n), reused
    (filled when missing)."""
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    states = jax.jit(jax.vmap(env.reset))(keys)
    t_env, c_env = _time(programs["env_rollout"], (states,), repeats)
    cache = {} if plain_cache is None else plain_cache
    if (plant, n) not in cache:
        cache[plant, n] = _time(programs["plain_rollout"], (states.pipeline_state,), repeats)
    return (t_env, c_env) + cache[plant, n]


def _size_row(env, programs: dict, n: int, steps: int, repeats: int) -> dict:
    """One table row: the env's rollout against plain MJX + PD at n envs."""
    substeps = env.controller.substeps
    t_env, c_env, t_plain, c_plain = _time_rollouts(env, programs, n, repeats)
    row = {"envs": n,
           "env_policy_steps_per_s": n * steps / t_env,
           "env_physics_steps_per_s": n * steps * substeps / t_env,
           "env_compile_s": c_env,
           "plain_policy_steps_per_s": n * steps / t_plain,
           "plain_physics_steps_per_s": n * steps * substeps / t_plain,
           "plain_compile_s": c_plain}
    row["overhead_ratio"] = t_env / t_plain
    print(f"  {n:5d} envs: ours {row['env_policy_steps_per_s']:9.0f} policy steps/s "
          f"({row['env_physics_steps_per_s'] / 1e6:.2f} M physics/s), plain MJX + PD "
          f"{row['plain_policy_steps_per_s']:9.0f} "
          f"({row['plain_physics_steps_per_s'] / 1e6:.2f} M), "
          f"ratio {row['overhead_ratio']:.2f}; compile {c_env:.0f} s / {c_plain:.0f} s",
          flush=True)
    return row


def _markdown(result: dict, env, dev: dict, steps: int, repeats: int) -> list[str]:
    """The benchmark's table (and breakdown) as markdown lines."""
    substeps = env.controller.substeps
    lines = [f"# MJX environment benchmark: {dev['device_kind']}, task {result['task']}, "
             f"robot {result['robot']}",
             "",
             f"{substeps} substeps of {env.controller.sim_dt} s per policy step; MJX solver "
             f"iterations {env.task.solver_iterations}, line search "
             f"{env.task.ls_iterations}; ADMM {env.env_config.admm_iters} iterations "
             f"(warm-started); {steps} steps per call, "
             f"median of {repeats} calls, compile apart.",
             "",
             "| envs | ours: policy steps/s | ours: physics steps/s | "
             "plain MJX + PD: policy steps/s | "
             "plain: physics steps/s | time ratio ours/plain | compile ours / plain (s) |",
             "|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if "skipped" in r:
            lines.append(f"| {r['envs']} | skipped ({r['skipped']}) | | | | | |")
            continue
        lines.append(f"| {r['envs']} | {r['env_policy_steps_per_s']:.0f} | "
                     f"{r['env_physics_steps_per_s'] / 1e6:.2f} M | "
                     f"{r['plain_policy_steps_per_s']:.0f} | "
                     f"{r['plain_physics_steps_per_s'] / 1e6:.2f} M | "
                     f"{r['overhead_ratio']:.2f} | "
                     f"{r['env_compile_s']:.0f} / {r['plain_compile_s']:.0f} |")
    if "breakdown" in result:
        b = result["breakdown"]
        lines += ["", f"Pieces of one env step at {b['envs']} envs, each jitted alone "
                      "(ms per call):", "",
                  "| piece | ms | compile (s) |", "|---|---|---|"]
        lines += [f"| {k} | {v['ms']:.2f} | {v['compile_s']:.0f} |"
                  for k, v in b["parts"].items()]
    return lines


def _variant_env(task: str, robot: str, name: str, n: int):
    """The env of variant `name` (VARIANTS) for a batch of n envs and its plant's key (what plain
    MJX + PD depends on)."""
    overrides, full_precision = VARIANTS[name]
    if overrides.get("physics") == "warp":  # MJX-Warp's contact pool is the batch's
        overrides = {**overrides, "warp_batch": n}
    env = envs.make(task, robot=robot, **overrides)
    if not full_precision:  # physics at the card's default matmul precision (TF32 on H100/H200)
        from mujoco import mjx
        env._mjx_step = mjx.step
    plant = (env.task.terrain, env.task.solver_iterations, env.task.ls_iterations,
             full_precision, env.env_config.mjx_broad_phase, env.env_config.physics)
    return env, plant


def _variant_markdown(result: dict, dev: dict) -> list[str]:
    lines = [f"# MJX environment benchmark by variant: {dev['device_kind']}, task "
             f"{result['task']}, robot {result['robot']}", "",
             f"Each row: the env's rollout of {result['steps_per_call']} policy steps (zero "
             f"action, auto-reset off), median of {result['repeats']} calls, compile apart; "
             "plain MJX + PD on the same plant, measured once per plant. Variants: "
             "`rlmpc_jax.bench.env.VARIANTS`.", "",
             "| variant | envs | physics | terrain | broad phase | MJX iters | ADMM iters | "
             "twin | estimator | physics precision | ours: policy steps/s | "
             "plain MJX + PD: policy steps/s | ratio ours/plain | compile ours / plain (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        if "skipped" in r:
            lines.append(f"| {r['variant']} | {r['envs']} | skipped ({r['skipped']}) "
                         "| | | | | | | | | | | |")
            continue
        plain = r.get("plain_policy_steps_per_s")
        lines.append(
            f"| {r['variant']} | {r['envs']} | {r['physics']} | {r['terrain']} | "
            f"{r['broad_phase']} | {r['mjx_iters']} | "
            f"{r['admm_iters']} | {r['twin']} | {r['estimator']} | {r['precision']} | "
            f"{r['env_policy_steps_per_s']:.0f} | {plain:.0f} | "
            f"{r['env_time_s'] / r['plain_time_s']:.2f} | {r['env_compile_s']:.0f} / "
            f"{r['plain_compile_s']:.0f} |")
    return lines


def _run_variants(args, out: pathlib.Path, dev: dict, tag: str, deadline: float) -> int:
    """variants=: each variant's env rollout at each size, plain MJX + PD once per plant."""
    result = {"device": dev, "task": args.task, "robot": args.robot,
              "steps_per_call": args.steps, "repeats": args.repeats, "rows": []}
    plain_cache: dict = {}
    stem = out / f"env_{tag}_{args.task}_variants"
    lines: list[str] = []
    built_for, built = None, None  # the env and programs of the last (variant, Warp pool size)
    for name in args.variant_names():
        for n in args.envs:
            row = {"variant": name, "envs": n}
            if time.perf_counter() > deadline:
                row["skipped"] = "time budget"
                print(f"  {name} at {n} envs: skipped (time budget)", flush=True)
                result["rows"].append(row)
                continue
            # One env a variant; MJX-Warp's env is made for its batch (its contact pool).
            key = (name, n if VARIANTS[name][0].get("physics") == "warp" else None)
            if key != built_for:
                env, plant = _variant_env(args.task, args.robot, name, n)
                built_for, built = key, (env, plant, _programs(env, args.steps))
            env, plant, programs = built
            t_env, c_env, t_plain, c_plain = _time_rollouts(env, programs, n, args.repeats,
                                                            plain_cache, plant)
            row.update(physics=plant[5], terrain=plant[0], mjx_iters=f"{plant[1]}/{plant[2]}",
                       broad_phase="on" if plant[4] else "off",
                       admm_iters=env.env_config.admm_iters, twin=env.env_config.twin,
                       estimator=env.env_config.estimator,
                       precision="float32" if plant[3] else "default",
                       env_time_s=t_env, env_compile_s=c_env,
                       env_policy_steps_per_s=n * args.steps / t_env,
                       plain_time_s=t_plain, plain_compile_s=c_plain,
                       plain_policy_steps_per_s=n * args.steps / t_plain)
            result["rows"].append(row)
            print(f"  {name:26s} {n:5d} envs: ours {row['env_policy_steps_per_s']:9.0f} policy "
                  f"steps/s, plain MJX + PD {row['plain_policy_steps_per_s']:9.0f}, "
                  f"compile {c_env:.0f} s / {c_plain:.0f} s", flush=True)
            stem.with_suffix(".json").write_text(json.dumps(result, indent=1))
            lines = _variant_markdown(result, dev)
            stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    """`python -m rlmpc_jax.bench.env key=value ...`;
    a bad argument: bench.cli.Refusal (exit 2, one line)."""
    argv = sys.argv[1:] if argv is None else argv
    start = time.perf_counter()
    args = bench_cli.parse(argv, EnvBenchArgs, messages=MESSAGES)
    task, robot_name, sizes = args.task, args.robot, list(args.envs)
    steps, repeats = args.steps, args.repeats
    deadline = start + args.budget_s
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = device_description()
    tag = device_tag(dev)
    if args.variant_names():
        return _run_variants(args, out, dev, tag, deadline)
    env = envs.make(task, robot=robot_name)
    if task != EnvBenchArgs.task:
        tag = f"{tag}_{task}"
    substeps = env.controller.substeps
    result = {"device": dev, "task": task, "robot": env.robot.name, "substeps": substeps,
              "sim_dt": env.controller.sim_dt, "solver_iterations": env.task.solver_iterations,
              "ls_iterations": env.task.ls_iterations, "admm_iters": env.env_config.admm_iters,
              "steps_per_call": steps, "repeats": repeats, "rows": []}
    print(f"device: {dev['device_kind']}; task {task}, {substeps} substeps of "
          f"{env.controller.sim_dt} s", flush=True)
    programs = _programs(env, steps)
    if args.breakdown:
        result["breakdown"] = _breakdown(env, programs, args.breakdown, repeats)
        (out / f"env_{tag}.json").write_text(json.dumps(result, indent=1))

    lines = []
    for n in sizes:
        if time.perf_counter() > deadline:
            result["rows"].append({"envs": n, "skipped": "time budget"})
            print(f"  {n} envs: skipped (time budget)", flush=True)
            continue
        result["rows"].append(_size_row(env, programs, n, steps, repeats))
        (out / f"env_{tag}.json").write_text(json.dumps(result, indent=1))
        lines = _markdown(result, env, dev, steps, repeats)
        (out / f"env_{tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
