"""A case's batched rollout: env i is deploy's run seed=<seed + i>, reported as deploy's summary
keys per env and the survival rate with its interval (`evaluate_case`)."""
from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from rlmpc_jax.evaluate.cases import Case, build_case, case_argv
from rlmpc_jax.evaluate.task_rollout import EvalError, check_chunk
from rlmpc_jax.intervals import wilson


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
    check_chunk(chunk)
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
