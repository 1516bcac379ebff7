"""A policy against the baseline on its task: batched MJX rollouts of both controllers on the
same environments, the per-env metrics and their means (`evaluate`)."""
from __future__ import annotations

import dataclasses
import time

import numpy as np


class EvalError(ValueError):
    """A bad evaluation argument."""


def check_chunk(chunk) -> None:
    """Rollout chunk length (env steps per compiled scan): a whole number >= 1."""
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise EvalError(f"chunk={chunk} must be a whole number >= 1")


def rollout_metrics(env, act_fn, num_envs: int, seed: int, chunk: int = 25, label: str = ""):
    """Roll `num_envs` environments for one episode; returns per-env metric arrays (numpy).

    act_fn: obs (num_envs, OBSERVATION_SIZE) -> action (num_envs, 18), or None for zero action.
    """
    import jax
    import jax.numpy as jnp

    from rlmpc_jax.envs import rewards

    check_chunk(chunk)
    term_keys = [f"reward/{name}" for name in rewards.TERMS]  # the env's metrics
    steps = env._episode_steps
    late = max(1, int(round(2.0 / env.controller.mpc.dt)))
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    state = jax.jit(jax.vmap(env.reset))(keys)
    x0 = state.pipeline_state.qpos[:, 0]
    zeros = {"alive": jnp.ones(num_envs, bool), "reward": jnp.zeros(num_envs),
             "vel_error": jnp.zeros(num_envs), "yaw_error": jnp.zeros(num_envs),
             "alive_steps": jnp.zeros(num_envs), "late_vx": jnp.zeros(num_envs),
             "late_yaw": jnp.zeros(num_envs), "late_steps": jnp.zeros(num_envs),
             "x": x0, "nonfinite": jnp.zeros(num_envs, bool),
             **{k: jnp.zeros(num_envs) for k in term_keys}}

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
               "x": jnp.where(alive & ~fell & (t < steps), state.pipeline_state.qpos[:, 0],
                              acc["x"]),
               "nonfinite": acc["nonfinite"] | ((counted > 0) & (state.metrics["nonfinite"] > 0.5)),
               **{k: acc[k] + counted * state.metrics[k] for k in term_keys}}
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
        print(f"\r  {label:<10s} [{bar:<30s}] {min(done, steps):4d}/{steps} steps  "
              f"{elapsed:5.0f} s", end="", flush=True)
    print(flush=True)
    acc = {k: np.asarray(v) for k, v in acc.items()}
    n = np.maximum(acc["alive_steps"], 1.0)
    m = np.maximum(acc["late_steps"], 1.0)
    return {"episode_reward": acc["reward"], "vel_error": acc["vel_error"] / n,
            "yaw_rate_error": acc["yaw_error"] / n, "survived": acc["alive"].astype(float),
            "late_vx": np.where(acc["late_steps"] > 0, acc["late_vx"] / m, np.nan),
            "late_abs_yaw_rate": np.where(acc["late_steps"] > 0, acc["late_yaw"] / m, np.nan),
            "distance_x": acc["x"] - np.asarray(x0), "nonfinite": acc["nonfinite"],
            **{k: acc[k] for k in term_keys}}


def summarise(per_env: dict) -> dict:
    out = {}
    for key, values in per_env.items():
        if key == "nonfinite":  # envs whose episode ended on a fault (NaN/inf), counted
            out["nonfinite"] = int(np.sum(values))
            continue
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
    from rlmpc_jax import envs
    from rlmpc_jax import policy as policy_lib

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
    if overrides.get("physics") == "warp":  # MJX-Warp's contact pool: the whole batch's
        overrides.setdefault("warp_batch", num_envs)
    env = envs.make(task, robot=robot or "a1", **overrides)
    if policy is not None and policy.gait != env.controller.gait:
        print(f"note: policy trained with gait {policy.gait}, task {task} uses "
              f"{env.controller.gait}")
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
