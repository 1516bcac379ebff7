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
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time
from typing import NamedTuple

import numpy as np

from rlmpc_jax import cli
from rlmpc_jax.intervals import wilson

CASE_KEYS = ("case", "envs", "seed", "out", "chunk")
# deploy arguments a case refuses: the seed is each env's own; out/log/video are the CPU loop's
# files; command CSV profiles are not mirrored (only the ramped constant command). progress= and
# qp= are accepted and have no effect (MJX solves the MPC with the env's ADMM).
CASE_REJECTED = ("seed", "out", "log", "video", "commands")


class EvalError(ValueError):
    """A bad evaluation argument."""


def _check_chunk(chunk) -> None:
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

    _check_chunk(chunk)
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


def _case_env(args, policy, scenes):
    """The QuadrupedEnv of a deploy case: the command profile, gait, swing height, controller
    ground mode, estimator and env 0's scene (terrain, payload body); the action bounds are the
    policy's (the env's own scaling, normalised · bound, is the CPU loop's to_physical for the
    symmetric bounds every export has)."""
    from rlmpc_jax.controller import ControllerConfig
    from rlmpc_jax.envs import EnvConfig, QuadrupedEnv, TaskConfig

    bounds = {}
    if policy is not None:
        low, high = np.asarray(policy.action_low), np.asarray(policy.action_high)
        if not (np.allclose(low, -high) and np.allclose(high[6:], high[6])):
            raise EvalError(f"policy={args.policy}: action bounds {low.tolist()} .. "
                            f"{high.tolist()} "
                            "are not symmetric with one Δq bound; the MJX env scales actions as "
                            "normalised · bound")
        bounds = dict(alpha_bound=tuple(float(v) for v in high[0:3]),
                      accel_bound=tuple(float(v) for v in high[3:6]), dq_bound=float(high[6]))
    task = TaskConfig(
        name="case", episode_s=args.duration, command_mode="profile",
        vx_range=(args.vx, args.vx), vy_range=(args.vy, args.vy),
        yaw_range=(args.yaw_rate, args.yaw_rate), profile_ramp_s=args.ramp_s,
        profile_yaw_start_s=args.yaw_start_s, command_height=args.height, disturbances=False,
        payload_max_kg=0.0, terrain=args.terrain,
        terrain_height_range=(args.step_height, args.step_height),
        step_length=args.step_length, num_steps=args.num_steps,
        controller=ControllerConfig(gait=args.gait, swing_height=args.swing_height,
                                    ground_from_stance_feet=args.ground_from_stance_feet),
        **bounds)
    terrain0, payload0 = scenes[0]
    return QuadrupedEnv(task, args.robot, EnvConfig(reset_noise=0.0, estimator=args.estimator,
                                                    twin=args.twin),
                        terrain=terrain0, payload=payload0)


@dataclasses.dataclass
class Case:
    """A deploy case set up in MJX (`build_case`): env i is the CPU loop's run seed = seeds[i].

    args: the parsed DeployArgs (ground mode set from the policy, as deploy.run does).
    policy: the NumpyPolicy or None.  env: the QuadrupedEnv (env 0's scene; the command profile).
    draws: each env's conditions.Conditions (None with draw=none).
    sys_v, in_axes: the MJX model batched over the envs (`QuadrupedEnv.scene_batch`).
    conditions: the batched EpisodeConditions.  keys: (B, 2) reset keys from the sensor seeds.
    policy_on: (B,) bool, env i runs the policy's action (else the zero action: the baseline);
    all True with a policy, all False with policy=none, half and half with with_baseline.
    """

    args: object
    policy: object
    env: object
    seeds: list
    draws: list
    sys_v: object
    in_axes: object
    conditions: object
    keys: object
    policy_on: np.ndarray

    @property
    def num_envs(self) -> int:
        return len(self.seeds)

    def with_sys(self, sys, fn, *a):
        """fn(*a) traced with `sys` as the env's model (one env's slice under vmap)."""
        from rlmpc_jax.envs.wrappers import with_sys

        return with_sys(self.env, sys, fn, *a)

    def reset_fn(self):
        """jit(vmap(reset_with)) over (sys_v, keys, conditions)."""
        import jax

        return jax.jit(jax.vmap(lambda sys, k, c: self.with_sys(sys, self.env.reset_with, k, c),
                                in_axes=(self.in_axes, 0, 0)))

    def reset(self):
        """The batched first state of every env."""
        return self.reset_fn()(self.sys_v, self.keys, self.conditions)


def case_argv(case) -> list[str]:
    """A case's deploy arguments as text: a `deploy.DeployArgs`'s command line, or those given."""
    from rlmpc_jax import deploy

    if isinstance(case, deploy.DeployArgs):
        return deploy.command_line(case)
    return [str(a) for a in case]


def build_case(deploy_argv, num_envs: int, first_seed: int = 0, draws=None,
               ranges=None, with_baseline: bool = False) -> Case:
    """Parse a deploy case (no seed=) and set up its num_envs MJX envs (see `evaluate_case`).

    with_baseline: a policy= case gets 2·num_envs envs, the first num_envs the baseline (zero
    action) and the last num_envs the policy, env i and num_envs + i on seed first_seed + i: the
    pair of a table row in one batch, one compilation (the zero action scaled by the policy's
    bounds is the baseline's zero action; ground mode and everything else are the policy's case,
    which the baseline's row shares).

    ranges: a `conditions.ConditionRanges` to draw the seeds' conditions from instead of the
    case's draw=<scenario> ranges (the experiments' draw.<field>= overrides; deploy.run takes
    such a draw as its `conditions` argument). draws: a list of num_envs `conditions.Conditions`
    to run as they are (e.g. a draw without its pushes). Either applies with draw=none too."""
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import deploy

    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise EvalError(f"envs={num_envs} must be a whole number >= 1")
    if (isinstance(first_seed, bool) or not isinstance(first_seed, (int, np.integer))
            or first_seed < 0 or first_seed + num_envs > 2**31):
        raise EvalError(f"seed={first_seed} must be a whole number >= 0 (and seed + envs <= 2^31)")
    argv = case_argv(deploy_argv)
    _refuse_case_items(argv)
    args = deploy.parse_args(argv)  # ValueError with deploy's one-line message
    # The policy runs with the controller it was trained with, as deploy.run runs it.
    args, policy, _ = deploy.with_policy(args)
    if policy is None and with_baseline:
        raise EvalError("with_baseline needs a policy= case (policy=none is the baseline alone)")

    # Each env's draw and scene, as deploy.run makes them for its seed.
    seeds = [int(first_seed) + i for i in range(num_envs)]
    draws = _case_draws(args, seeds, draws, ranges)
    scenes = _case_scenes(args, seeds, draws)
    policy_on = np.full(num_envs, policy is not None)
    if with_baseline:
        seeds, draws, scenes = seeds * 2, draws * 2, scenes * 2
        policy_on = np.arange(2 * num_envs) >= num_envs
    env = _case_env(args, policy, scenes)
    # Probe scenes (not run) that vary what a draw varies, so that the batched fields are the
    # case's whatever the draws: friction, the payload's place, the block layout.
    terrain0, payload0 = scenes[0]
    probes = [(dataclasses.replace(terrain0, friction=0.5 * terrain0.friction,
                                   seed=terrain0.seed + 1 if terrain0.seed < 2**31 - 1 else 0),
               None if payload0 is None else dataclasses.replace(
                   payload0, offset=tuple(v + 0.01 for v in payload0.offset)))]
    sys_v, in_axes = env.scene_batch([t for t, _ in scenes], [p for _, p in scenes], probes)
    slots = max([len(d.pushes) for d in draws if d is not None] + [0])
    conds = [env.episode_conditions(d, pushes=slots) for d in draws]
    conds = jax.tree_util.tree_map(lambda *x: jnp.asarray(np.stack(x)), *conds)
    sensor_seeds = [d.sensor_seed if d is not None else s for s, d in zip(seeds, draws)]
    keys = jnp.stack([jax.random.PRNGKey(k) for k in sensor_seeds])
    return Case(args, policy, env, seeds, draws, sys_v, in_axes, conds, keys, policy_on)


def _refuse_case_items(argv) -> None:
    """EvalError naming the first case argument an MJX case cannot mirror: a twin.<field>= value
    or a CASE_REJECTED key."""
    for item in argv:
        key = item.partition("=")[0]
        if key.startswith("twin."):
            raise EvalError(f"case argument {item!r}: twin.<field>= values are the CPU loop's "
                            "(one draw replayed); an MJX case runs a named twin (twin=); drop it")
        if key in CASE_REJECTED:
            raise EvalError(f"case argument {item!r}: {key}= is not allowed in a case (env i runs "
                            "seed + i; the CPU loop's output files and command CSVs are not "
                            "mirrored); drop it")


def _case_draws(args, seeds: list, draws, ranges) -> list:
    """Each seed's conditions (`build_case`'s draws / ranges, else the case's draw= scenario;
    None per env with draw=none)."""
    from rlmpc_jax import conditions as cond_lib

    if draws is not None and ranges is not None:
        raise EvalError("draws and ranges: give one of the two")
    if draws is None:
        if ranges is None and args.draw != "none":
            ranges = cond_lib.scenario_ranges(args.draw)
        return [cond_lib.draw(ranges, s, args.duration) if ranges is not None else None
                for s in seeds]
    if len(draws) != len(seeds):
        raise EvalError(f"draws: {len(draws)} given for {len(seeds)} envs")
    return list(draws)


def _case_scenes(args, seeds: list, draws: list) -> list:
    """[(scene.TerrainConfig, scene.Payload or None)] per env, as deploy.run builds its scene for
    that seed and draw (friction and payload shift from the draw, block layout from the seed;
    the terrain from `scene.scene_terrain`, deploy's)."""
    from rlmpc_jax import scene

    scenes = []
    for s, d in zip(seeds, draws):
        friction = d.friction if d is not None else args.friction
        shift = np.asarray(d.payload_shift) if d is not None else 0.0
        offset = np.asarray(args.payload_offset) + shift
        scenes.append((scene.scene_terrain(args.terrain, args.step_height, args.step_length,
                                           args.num_steps, friction, s),
                       scene.Payload(args.payload_kg, tuple(float(v) for v in offset))
                       if args.payload_kg > 0 else None))
    return scenes


class _Clock(NamedTuple):
    """A case's CPU-loop clock and summary windows on its sim steps i (time i·dt, float32 log,
    as deploy.summarize): dt (s), substeps a policy step, sim_steps and env_steps of the run,
    window_start (s), i_window (first step in the summary window), i_after_1s, avg_steps (env
    steps of deploy's 0.3 s moving average)."""

    dt: float
    substeps: int
    sim_steps: int
    env_steps: int
    window_start: float
    i_window: int
    i_after_1s: int
    avg_steps: int


N_AVG = 300  # deploy's moving average (sim steps)


def _clock(args, env) -> _Clock:
    from rlmpc_jax.deploy import summary_window_start

    dt = float(env.mj_model.opt.timestep)
    substeps = env.controller.substeps
    sim_steps = int(round(args.duration / dt))
    env_steps = -(-sim_steps // substeps)  # the last env step may run past the duration
    times = (np.arange(sim_steps) * dt).astype(np.float32)
    window_start = summary_window_start(args)

    def first_index(mask):
        return int(np.argmax(mask)) if mask.any() else sim_steps

    if N_AVG % substeps:
        raise EvalError(f"the 0.3 s moving average ({N_AVG} sim steps) is no whole number of env "
                        f"steps ({substeps} sim steps)")
    return _Clock(dt, substeps, sim_steps, env_steps, window_start,
                  first_index(times >= window_start), first_index(times >= 1.0), N_AVG // substeps)


def _trace_values(trace):
    """(B, substeps) heading-frame vx, yaw rate, roll, pitch, x, y of the sim-step trace, as
    deploy.trunk_attitude and deploy.heading_velocity compute them."""
    import jax.numpy as jnp

    w, x, y, z = (trace[..., 3 + j] for j in range(4))
    roll = jnp.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = jnp.arcsin(jnp.clip(2 * (w * y - z * x), -1, 1))
    yaw = jnp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    vx = jnp.cos(yaw) * trace[..., 7] + jnp.sin(yaw) * trace[..., 8]
    yaw_rate = trace[..., 12] * jnp.cos(roll) * jnp.cos(pitch)
    return vx, yaw_rate, roll, pitch, trace[..., 0], trace[..., 1]


def _initial_accumulators(batch: int, avg_steps: int, start_pos) -> dict:
    """The rollout's per-env running sums and extremes (see `_accumulate`), before the first
    step; start_pos (B, 3) trunk start positions."""
    import jax.numpy as jnp

    zeros = jnp.zeros(batch, jnp.float32)
    counts = jnp.zeros(batch, jnp.int32)
    return {"alive": jnp.ones(batch, bool), "fall_step": jnp.full(batch, -1, jnp.int32),
            "n_samples": counts, "n_win": counts, "sum_vx": zeros, "sum_yaw": zeros,
            "n_att": counts, "sum_roll": zeros, "sum_pitch": zeros,
            "sum_roll_all": zeros, "sum_pitch_all": zeros,
            "max_x": jnp.full(batch, -jnp.inf),
            "last_xy": jnp.asarray(start_pos[:, :2], jnp.float32),
            "raw_max_vx": jnp.full(batch, -jnp.inf), "raw_max_yaw": jnp.full(batch, -jnp.inf),
            "ring": jnp.zeros((batch, avg_steps, 2), jnp.float32), "full_steps": counts,
            "peak_vx": jnp.full(batch, -jnp.inf), "peak_yaw": jnp.full(batch, -jnp.inf)}


def _accumulate(acc: dict, k, base_trace, fall_trace, clock: _Clock) -> dict:
    """The accumulators after env step k, from its sim-step trace (B, substeps, 13) and fall
    test (B, substeps): the CPU loop's samples are its sim steps i < sim_steps, up to and
    including a fall."""
    import jax.numpy as jnp

    substeps = clock.substeps
    alive = acc["alive"] & (k < clock.env_steps)
    vx, yaw_rate, roll, pitch, px, py = _trace_values(base_trace)
    j = jnp.arange(substeps, dtype=jnp.int32)
    i = k * substeps + j  # the CPU loop's sim step of each sample
    # The env's fall test after each sim step, as deploy tests; samples up to the fall's count.
    falls = fall_trace & (i < clock.sim_steps)[None, :]
    fell = alive & falls.any(1)
    first_fall = jnp.argmax(falls, axis=1)
    upto = j[None, :] <= jnp.where(fell, first_fall, substeps)[:, None]
    valid = alive[:, None] & (i < clock.sim_steps)[None, :] & upto
    win = valid & (i >= clock.i_window)[None, :]
    att = valid & (i >= clock.i_after_1s)[None, :]

    def total(mask, v):
        return jnp.sum(jnp.where(mask, v, 0.0), axis=1)

    def largest(mask, v):
        return jnp.max(jnp.where(mask, v, -jnp.inf), axis=1)

    n_valid = valid.sum(1)
    last = jnp.maximum(n_valid - 1, 0)[:, None]
    last_xy = jnp.concatenate([jnp.take_along_axis(px, last, 1),
                               jnp.take_along_axis(py, last, 1)], 1)
    # 0.3 s moving averages ending on this tick: the mean of the last avg_steps full steps.
    full = valid.all(1)
    step_mean = jnp.stack([vx.mean(1), yaw_rate.mean(1)], axis=1)
    ring = jnp.where(full[:, None, None],
                     jnp.concatenate([acc["ring"][:, 1:], step_mean[:, None]], axis=1),
                     acc["ring"])
    full_steps = acc["full_steps"] + full
    ready = full & (full_steps >= clock.avg_steps)
    avg = ring.mean(1)
    return {"alive": alive & ~fell,
            "fall_step": jnp.where(fell, k * substeps + first_fall, acc["fall_step"]),
            "n_samples": acc["n_samples"] + n_valid,
            "n_win": acc["n_win"] + win.sum(1),
            "sum_vx": acc["sum_vx"] + total(win, vx),
            "sum_yaw": acc["sum_yaw"] + total(win, yaw_rate),
            "n_att": acc["n_att"] + att.sum(1),
            "sum_roll": acc["sum_roll"] + total(att, roll),
            "sum_pitch": acc["sum_pitch"] + total(att, pitch),
            "sum_roll_all": acc["sum_roll_all"] + total(valid, roll),
            "sum_pitch_all": acc["sum_pitch_all"] + total(valid, pitch),
            "max_x": jnp.maximum(acc["max_x"], largest(valid, px)),
            "last_xy": jnp.where((n_valid > 0)[:, None], last_xy, acc["last_xy"]),
            "raw_max_vx": jnp.maximum(acc["raw_max_vx"], largest(valid, vx)),
            "raw_max_yaw": jnp.maximum(acc["raw_max_yaw"], largest(valid, jnp.abs(yaw_rate))),
            "ring": ring, "full_steps": full_steps,
            "peak_vx": jnp.where(ready, jnp.maximum(acc["peak_vx"], avg[:, 0]), acc["peak_vx"]),
            "peak_yaw": jnp.where(ready, jnp.maximum(acc["peak_yaw"], jnp.abs(avg[:, 1])),
                                  acc["peak_yaw"])}


def _rollout(case: Case, clock: _Clock, chunk: int):
    """Run the case's envs for clock.env_steps policy steps, `chunk` at a time in one jitted
    scan. Returns (the accumulators as numpy, (B, env_steps, 6) float64 trunk position and
    world velocity at each step's end)."""
    import jax
    import jax.numpy as jnp

    env, policy, B = case.env, case.policy, case.num_envs
    step_v = jax.vmap(lambda sys, s, a: case.with_sys(sys, env.step, s, a),
                      in_axes=(case.in_axes, 0, 0))
    state = case.reset()
    start_pos = np.asarray(case.conditions.qpos[:, :3], np.float64)

    def body(sys_v, carry, k):
        state, acc = carry
        obs = state.obs
        if policy is None:
            action = jnp.zeros((B, env.action_size))
        elif case.policy_on.all():
            action = policy.forward(obs, jnp)
        else:  # the baseline's envs: exactly the zero action
            action = jnp.where(jnp.asarray(case.policy_on)[:, None], policy.forward(obs, jnp), 0.0)
        state = step_v(sys_v, state, action)
        acc = _accumulate(acc, k, state.info["base_trace"], state.info["fall_trace"], clock)
        base = jnp.concatenate([state.pipeline_state.qpos[:, 0:3],
                                state.pipeline_state.qvel[:, 0:3]], 1)
        return (state, acc), base

    # The batched model is an argument, not a constant of the compiled chunk: cases that differ
    # only in their draws share one compilation (jax's persistent cache).
    @jax.jit
    def run_chunk(sys_v, state, acc, start):
        (state, acc), base = jax.lax.scan(lambda c, k: body(sys_v, c, k), (state, acc),
                                          start + jnp.arange(chunk, dtype=jnp.int32))
        return state, acc, base

    acc = _initial_accumulators(B, clock.avg_steps, start_pos)
    done = 0
    bases = []
    while done < clock.env_steps:
        state, acc, base = run_chunk(case.sys_v, state, acc, jnp.asarray(done, jnp.int32))
        bases.append(np.asarray(base))
        done += chunk
    acc = {k: np.asarray(v) for k, v in acc.items()}
    base = np.concatenate(bases, axis=0)[:clock.env_steps].transpose(1, 0, 2).astype(np.float64)
    return acc, base


def _per_env_results(acc: dict, case: Case, clock: _Clock) -> dict:
    """deploy's summary metrics of each env (see `evaluate_case`) from the accumulators."""
    start_pos = np.asarray(case.conditions.qpos[:, :3], np.float64)
    start_yaw = np.array([d.base_yaw if d is not None else 0.0 for d in case.draws])
    heading0 = np.stack([np.cos(start_yaw), np.sin(start_yaw)], axis=1)
    fell = acc["fall_step"] >= 0
    n_win = acc["n_win"].astype(np.float64)
    short = acc["n_samples"] < N_AVG  # deploy's moving average is the series itself then
    use_att = acc["n_att"] > 0  # deploy: the whole run where none is after 1 s
    with np.errstate(invalid="ignore", divide="ignore"):
        n_att = np.where(use_att, acc["n_att"], acc["n_samples"]).astype(np.float64)
        roll_mean = np.where(use_att, acc["sum_roll"], acc["sum_roll_all"]) / n_att
        pitch_mean = np.where(use_att, acc["sum_pitch"], acc["sum_pitch_all"]) / n_att
        return {
            "survived": ~fell,
            "time_to_fall_s": np.where(fell, (acc["fall_step"] + 1) * clock.dt, np.nan),
            "mean_vx_body": np.where(n_win > 0, acc["sum_vx"] / n_win, np.nan),
            "mean_yaw_rate": np.where(n_win > 0, acc["sum_yaw"] / n_win, np.nan),
            "peak_vx_body": np.where(short, acc["raw_max_vx"], acc["peak_vx"]).astype(np.float64),
            "peak_yaw_rate": np.where(short, acc["raw_max_yaw"],
                                      acc["peak_yaw"]).astype(np.float64),
            "max_x": acc["max_x"].astype(np.float64),
            "distance_m": np.sum((acc["last_xy"] - start_pos[:, :2]) * heading0, axis=1),
            "pitch_mean_deg": np.degrees(pitch_mean), "roll_mean_deg": np.degrees(roll_mean),
        }


def evaluate_case(deploy_argv, num_envs: int, first_seed: int = 0, chunk: int = 25,
                  draws=None, ranges=None, with_baseline: bool = False) -> dict:
    """A CPU-loop case in MJX, num_envs at once: a `deploy.DeployArgs` (seed 0) or `deploy`'s
    key=value arguments (without seed=; `case_argv`: the result's "argv"). Env i is
    `deploy.run` with seed = first_seed + i (its draw with draw=<scenario>, command profile,
    gait, scene, estimator and policy), run by the env's controller on MJX with ADMM.

    Returns per-env numpy arrays under deploy's summary keys where they mean the same:
    survived (bool), time_to_fall_s (nan if survived; the env's fall test after every sim step),
    mean_vx_body, mean_yaw_rate (heading-frame forward speed and trunk yaw rate averaged over
    deploy's window [min(ramp_s + 1, duration / 2), end or fall], per sim step; nan where the run
    fell before it), peak_vx_body, peak_yaw_rate (0.3 s moving-average peaks, |.| for the yaw
    rate, over the windows that end on an MPC tick), max_x (max trunk x), distance_m (along the
    start heading), pitch_mean_deg, roll_mean_deg (t >= 1 s); "series": per MPC tick, "time"
    (steps,) and "base" (B, steps, 6) trunk position and world velocity at the tick's end; and
    device, envs, seeds, wall_s (set-up, compilation and rollout).
    draws, ranges: see `build_case`. with_baseline (a policy= case): the baseline and the policy
    in one batch of 2·num_envs envs on the same seeds (`build_case`); returns {"baseline": result,
    "rl": result}, each as above over its num_envs envs (device, wall_s: the batch's). Bad
    arguments raise ValueError (EvalError) with a one-line message."""
    import jax

    t_start = time.perf_counter()
    _check_chunk(chunk)
    case = build_case(deploy_argv, num_envs, first_seed, draws, ranges, with_baseline)
    clock = _clock(case.args, case.env)
    acc, base = _rollout(case, clock, chunk)
    result = _per_env_results(acc, case, clock)
    facts = {"device": jax.devices()[0].device_kind, "argv": case_argv(deploy_argv),
             "qp": "admm", "window_start_s": clock.window_start, "env_steps": clock.env_steps,
             "wall_s": time.perf_counter() - t_start}
    series_time = (np.arange(clock.env_steps) + 1) * clock.substeps * clock.dt

    def part(rows: np.ndarray, argv: list[str]) -> dict:
        """The result of the envs `rows` (survival over them)."""
        r = {key: value[rows] for key, value in result.items()}
        r["series"] = {"time": series_time, "base": base[rows]}
        k, n = int(r["survived"].sum()), int(rows.size)
        r.update(facts, argv=argv, envs=n, seeds=[case.seeds[i] for i in rows],
                 survival=k / n, survival_ci95=wilson(k, n))
        return r

    if not with_baseline:
        return part(np.arange(case.num_envs), facts["argv"])
    baseline_argv = [a if not a.startswith("policy=") else "policy=none" for a in facts["argv"]]
    return {"baseline": part(np.flatnonzero(~case.policy_on), baseline_argv),
            "rl": part(np.flatnonzero(case.policy_on), facts["argv"])}


CASE_ARRAYS = ("survived", "time_to_fall_s", "mean_vx_body", "mean_yaw_rate", "peak_vx_body",
               "peak_yaw_rate", "max_x", "distance_m", "pitch_mean_deg", "roll_mean_deg")


def format_case(result: dict) -> str:
    """Survival with its 95 % Wilson interval and the medians of the per-env metrics."""
    n = result["envs"]
    k = int(np.sum(result["survived"]))
    lo, hi = wilson(k, n)
    seeds = result["seeds"]
    lines = [f"{' '.join(result['argv'])}: {n} envs (seeds {seeds[0]}..{seeds[-1]}), "
             f"{result['device']}, {result['wall_s']:.0f} s",
             f"survival {k}/{n} = {k / n:.3f} (95 % Wilson interval {lo:.3f} .. {hi:.3f})"]
    for key in CASE_ARRAYS[1:]:
        values = np.asarray(result[key], np.float64)
        finite = values[np.isfinite(values)]
        if finite.size:
            p10, p90 = np.percentile(finite, [10, 90])
            lines.append(f"  {key:<15s} median {np.median(finite):+.3f}  (p10 {p10:+.3f}, "
                         f"p90 {p90:+.3f}, {finite.size} envs)")
        else:
            lines.append(f"  {key:<15s} -")
    return "\n".join(lines)


def _jsonable(value):
    """numpy arrays and scalars as JSON values, nan as null."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return None if not np.isfinite(value) else float(value)
    return value


def format_table(result: dict) -> str:
    rows = ["episode_reward", "vel_error", "yaw_rate_error", "survival", "late_vx",
            "late_abs_yaw_rate", "distance_x", "nonfinite"]
    rows += [k for k in result["baseline"] if k.startswith("reward/")]
    lines = [f"{result['task']} on {result['robot']}: {result['envs']} envs, "
             f"{result['episode_s']} s episodes, seed {result['seed']}",
             "| metric | baseline (zero action) | policy |", "|---|---|---|"]
    pol = result.get("policy_metrics", {})
    for r in rows:
        b = result["baseline"].get(r, float("nan"))
        p = pol.get(r, float("nan"))
        if r == "nonfinite":  # a count of envs, not a mean
            lines.append(f"| nonfinite envs (NaN/inf, reset as falls) | {b} | "
                         f"{p if 'nonfinite' in pol else '-'} |")
            continue
        lines.append(f"| {r} | {b:.3f} | {p:.3f} |")
    return "\n".join(lines)


def _whole(lo: int = 0, hi: int = 2**31 - 1) -> cli.Number:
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
    envs: int = cli.arg(256, _whole(1, 65536), help="environments rolled out in parallel")
    episode_s: float = cli.arg(0.0, cli.Number(
        0.0, 600.0, bad="{name}={text!r} is not a number",
        outside="{name}={value:g} outside the allowed range [0, 600] (0: the task's)"),
        help="episode length (s; 0: the task's)")
    seed: int = cli.arg(0, _whole(), help="seed of the reset keys (with case=: env i is seed + i)")
    out: str | None = cli.arg(None, cli.Path("", output=True),
                              help="write the results here (JSON; checked before the rollouts)")
    chunk: int = cli.arg(25, _whole(1, 10000), help="policy steps per compiled rollout chunk")
    case: str | None = cli.arg(None, cli.Text(about="deploy's key=value arguments, no seed="),
                               help="a CPU-loop case (python -m rlmpc_jax.deploy) run in MJX")
    env_overrides: tuple = ()  # (field, value) pairs of env.<field>=<value>

    def __post_init__(self):
        cli.check_fields(self)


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
        path = pathlib.Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        # Per-env metrics and the run's facts; the per-tick series stay out (B × steps × 6).
        path.write_text(json.dumps(_jsonable({k: v for k, v in result.items() if k != "series"}),
                                   indent=1))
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
        path = pathlib.Path(out)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(result, indent=1))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
