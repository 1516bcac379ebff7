"""Evaluate exported policies in batched MJX rollouts of their task, against the baseline (zero action).

    python -m rlmpc_jax.evaluate policy=policies/a1_running.npz [task=<from file>] [robot=<from file>]
        [envs=256] [episode_s=<task's>] [seed=0] [out=results/eval/a1_running.json]
    python -m rlmpc_jax.evaluate policy=none task=stairs          # the baseline alone
    python -m rlmpc_jax.evaluate policy=none task=uncertainty env.disturbances=false env.payload_max_kg=0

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
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

ALLOWED = ("policy", "task", "robot", "envs", "episode_s", "seed", "out", "chunk")


class EvalError(ValueError):
    """A bad evaluation argument."""


def rollout_metrics(env, act_fn, num_envs: int, seed: int, chunk: int = 25, label: str = ""):
    """Roll `num_envs` environments for one episode; returns per-env metric arrays (numpy).

    act_fn: obs (num_envs, OBSERVATION_SIZE) -> action (num_envs, 18), or None for zero action.
    """
    import jax
    import jax.numpy as jnp

    steps = env._episode_steps
    late = max(1, int(round(2.0 / env.controller.mpc.dt)))
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    state = jax.jit(jax.vmap(env.reset))(keys)
    x0 = state.pipeline_state.qpos[:, 0]
    zeros = {"alive": jnp.ones(num_envs, bool), "reward": jnp.zeros(num_envs),
             "vel_error": jnp.zeros(num_envs), "yaw_error": jnp.zeros(num_envs),
             "alive_steps": jnp.zeros(num_envs), "late_vx": jnp.zeros(num_envs),
             "late_yaw": jnp.zeros(num_envs), "late_steps": jnp.zeros(num_envs),
             "x": x0}

    def body(carry, t):
        state, acc = carry
        action = (jnp.zeros((num_envs, env.action_size)) if act_fn is None else act_fn(state.obs))
        state = jax.vmap(env.step)(state, action)
        alive = acc["alive"]
        fell = state.metrics["survival"] < 0.5
        in_late = t >= steps - late
        counted = alive.astype(jnp.float32) * (t < steps)
        late_w = counted * in_late * (1.0 - fell)
        acc = {"alive": alive & (~fell | (t >= steps)),
               "reward": acc["reward"] + counted * state.reward,
               "vel_error": acc["vel_error"] + counted * state.metrics["vel_error"],
               "yaw_error": acc["yaw_error"] + counted * state.metrics["yaw_rate_error"],
               "alive_steps": acc["alive_steps"] + counted,
               "late_vx": acc["late_vx"] + late_w * state.metrics["vx"],
               "late_yaw": acc["late_yaw"] + late_w * jnp.abs(state.pipeline_state.qvel[:, 5]),
               "late_steps": acc["late_steps"] + late_w,
               "x": jnp.where(alive & ~fell & (t < steps), state.pipeline_state.qpos[:, 0], acc["x"])}
        return (state, acc), None

    @jax.jit
    def run_chunk(state, acc, start):
        (state, acc), _ = jax.lax.scan(body, (state, acc), start + jnp.arange(chunk))
        return state, acc

    acc = zeros
    done = 0
    t0 = time.perf_counter()
    while done < steps:
        state, acc = run_chunk(state, acc, jnp.asarray(done))
        jax.block_until_ready(acc["reward"])
        done += chunk
        frac = min(done, steps) / steps
        bar = "#" * int(30 * frac)
        elapsed = time.perf_counter() - t0
        print(f"\r  {label:<10s} [{bar:<30s}] {min(done, steps):4d}/{steps} steps  {elapsed:5.0f} s",
              end="", flush=True)
    print(flush=True)
    acc = {k: np.asarray(v) for k, v in acc.items()}
    n = np.maximum(acc["alive_steps"], 1.0)
    m = np.maximum(acc["late_steps"], 1.0)
    return {"episode_reward": acc["reward"], "vel_error": acc["vel_error"] / n,
            "yaw_rate_error": acc["yaw_error"] / n, "survived": acc["alive"].astype(float),
            "late_vx": np.where(acc["late_steps"] > 0, acc["late_vx"] / m, np.nan),
            "late_abs_yaw_rate": np.where(acc["late_steps"] > 0, acc["late_yaw"] / m, np.nan),
            "distance_x": acc["x"] - np.asarray(x0)}


def summarise(per_env: dict) -> dict:
    out = {}
    for key, values in per_env.items():
        values = np.asarray(values, np.float64)
        finite = values[np.isfinite(values)]
        name = "survival" if key == "survived" else key
        out[name] = float(finite.mean()) if finite.size else float("nan")
        if key in ("episode_reward", "late_vx", "late_abs_yaw_rate", "distance_x") and finite.size:
            out[name + "_p90"] = float(np.percentile(finite, 90))
    return out


def parse_env_value(text: str):
    """'false' -> False, '0.5' -> 0.5, '(0.1, 0.2)' -> (0.1, 0.2), 'stairs' -> 'stairs'."""
    import ast

    lowered = text.strip().lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        value = ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text
    return tuple(value) if isinstance(value, list) else value


def evaluate(policy_path: str, task: str = "", robot: str = "", num_envs: int = 256,
             episode_s: float = 0.0, seed: int = 0, chunk: int = 25,
             env_overrides: dict | None = None) -> dict:
    """Policy (if any) and zero-action baseline on the same environments; a dict of summaries.

    env_overrides: TaskConfig / EnvConfig fields to change (an unknown one raises ValueError)."""
    from rlmpc_jax import envs, policy as policy_lib

    policy = None
    if policy_path and policy_path != "none":
        policy = policy_lib.load_npz(policy_path)
        task = task or policy.task
        robot = robot or policy.robot
    if not task:
        raise EvalError(f"task is required with policy=none; allowed: {', '.join(envs.TASK_NAMES)}")
    if num_envs < 1:
        raise EvalError(f"envs={num_envs} must be >= 1")
    overrides = dict(env_overrides or {})
    if policy is not None:
        # The controller the policy was trained with (baseline and policy share it).
        trained = policy.ground_from_stance_feet
        if overrides.setdefault("ground_from_stance_feet", trained) != trained:
            raise EvalError(f"env.ground_from_stance_feet={overrides['ground_from_stance_feet']}, "
                            f"but {policy_path} was trained with {trained}; allowed: {trained}")
    if episode_s:
        overrides["episode_s"] = float(episode_s)
    env = envs.make(task, robot=robot or "a1", **overrides)
    if policy is not None and policy.gait != env.task.gait:
        print(f"note: policy trained with gait {policy.gait}, task {task} uses {env.task.gait}")
    result = {"task": task, "robot": env.robot.name, "envs": num_envs, "seed": seed,
              "episode_s": env.task.episode_s, "policy": policy_path or "none",
              "env_overrides": dict(env_overrides or {}),
              "ground_from_stance_feet": env.controller.ground_from_stance_feet,
              "reward_weights": dataclasses.asdict(env.task.reward)}
    import jax

    result["device"] = jax.devices()[0].device_kind
    t = time.perf_counter()
    result["baseline"] = summarise(rollout_metrics(env, None, num_envs, seed, chunk, "baseline"))
    if policy is not None:
        import jax.numpy as jnp

        result["policy_metrics"] = summarise(rollout_metrics(
            env, lambda obs: policy.forward(obs, jnp), num_envs, seed, chunk, "policy"))
    result["wall_s"] = time.perf_counter() - t
    return result


def format_table(result: dict) -> str:
    rows = ["episode_reward", "vel_error", "yaw_rate_error", "survival", "late_vx",
            "late_abs_yaw_rate", "distance_x"]
    lines = [f"{result['task']} on {result['robot']}: {result['envs']} envs, {result['episode_s']} s "
             f"episodes, seed {result['seed']}",
             "| metric | baseline (zero action) | policy |", "|---|---|---|"]
    pol = result.get("policy_metrics", {})
    for r in rows:
        b = result["baseline"].get(r, float("nan"))
        p = pol.get(r, float("nan"))
        lines.append(f"| {r} | {b:.3f} | {p:.3f} |")
    return "\n".join(lines)


def main(argv) -> int:
    args, env_overrides = {}, {}
    try:
        for a in argv:
            k, _, v = a.partition("=")
            if k.startswith("env.") and len(k) > 4 and v:
                env_overrides[k[4:]] = parse_env_value(v)
                continue
            if k not in ALLOWED or not v:
                raise EvalError(f"bad argument {a!r}; allowed keys: {', '.join(ALLOWED)}, env.<field>")
            args[k] = v
        if "policy" not in args:
            raise EvalError("policy=<file.npz|none> is required")
        result = evaluate(args["policy"], args.get("task", ""), args.get("robot", ""),
                          int(args.get("envs", 256)), float(args.get("episode_s", 0.0)),
                          int(args.get("seed", 0)), int(args.get("chunk", 25)), env_overrides)
    except ValueError as err:  # EvalError, PolicyFileError, unknown task/robot
        print(f"evaluate: {err}", file=sys.stderr)
        return 2
    print(format_table(result))
    out = args.get("out")
    if out:
        path = pathlib.Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
