"""ADMM accuracy on the QPs the closed loop really produces, against PIQP, per task.

    python -m rlmpc_jax.bench.closed_loop [tasks=running,turning,uncertainty,stairs] [envs=8]
        [steps=150] [iters=5,10,20,40,60] [seed=0] [policies=policies] [chunk=25]
        [out=results/bench]

Method, per task:
  1. Record. The MJX env (`envs.make(task)`, the controller mode the policy was trained with) runs
     `steps` MPC steps on `envs` robots, the committed policy <policies>/a1_<task>.npz acting
     through its `forward(obs, jnp)` (as `rlmpc_jax.evaluate` runs it: no auto-reset). At every
     step the inputs of the env's `controller.mpc_update` call are recorded: the controller state
     before the step (its `warm_start` is the env's warm start), the estimate the controller sees,
     the command and the scaled Action (the last two read from the state after the step, which
     stores both); also the env's own solution (the next state's warm_start.x). Nothing in the env
     is changed: the env solves with its own ADMM (EnvConfig.admm_iters, from the recorded warm
     start shifted by one MPC step) as in training.
  2. Rebuild. The QP of each step is rebuilt outside the env by the controller's own
     `mpc_update` on the recorded inputs, with a solver that only captures the problem it is
     handed (`build_step_qp`). As a check that this is what the env solved, the env's ADMM
     (same settings, same recorded warm start, shifted as the env's solver does) is re-run on
     the rebuilt QP and its solution compared with the env's: `env_replay_max_abs_N`
     (tests/test_closed_loop.py also compares the rebuilt QP with the one captured inside
     env.step).
  3. Solve. On exactly those QPs: PIQP (float64, `qp.solve_piqp`) is the reference; ADMM (float32,
     `qp.solve_admm`, the env's settings but the iteration count) for each count in `iters`:
       cold     from zeros;
       warm     from the previous step's solution of the same setting, unshifted (what the env
                did before issue 32; zeros at the episode's first step);
       shifted  from the previous step's solution shifted by one MPC step: the horizon's first
                step dropped, its last repeated (x by 12, z and y by 20 rows); what the env
                does (`controller.mpc_update`, `qp.shift_warm_start`).
     The warm chains follow each setting's own solutions along the recorded trajectory (which the
     env produced with its own count): what an env with that count would carry, on these QPs.
  4. Errors (bench/qp.py's): relative error ‖x − x*‖ / max(‖x*‖, 1e-9) over the whole horizon,
     and the constraint violation max(l − Cx, Cx − u, 0) in N (float64); also the first step's
     largest force error max|x[:12] − x*[:12]| in N, what the leg control applies. A QP counts
     while its robot has not fallen (the QP of the step after a fall and later ones are left out)
     and its state is finite. Open-loop bounds (bench/qp.py, tests/test_qp.py): median relative
     error <= 1e-3, p95 <= 1e-2, violation <= 0.5 N.

Writes <out>/closed_loop_cpu.json and .md (the device's platform in the name: "cpu" or "gpu"),
rewritten after every task so that a run stopped early keeps what it measured. The run sets
OPENBLAS_NUM_THREADS=1 unless given (`bench.one_blas_thread`), and runs one ADMM solve per jitted
computation (see `_AXES`). The default run takes about 4-5 minutes on the loaded 2-core
development CPU.
"""
from __future__ import annotations

import dataclasses
import functools
import json
import os
import pathlib
import sys
import time
from typing import ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import cli, files, mpc, qp
from rlmpc_jax import controller as ctl
from rlmpc_jax.bench import cli as bench_cli
from rlmpc_jax.bench import one_blas_thread

MODES = ("cold", "warm", "shifted")
# bench/qp.py's open-loop accuracy bounds.
BOUNDS = {"median_rel_err": 1e-3, "p95_rel_err": 1e-2, "max_violation_N": 0.5}
LEGS_XYZ = 3 * mpc.NUM_LEGS


class StepInputs(NamedTuple):
    """The arguments of the env's `controller.mpc_update` call at one MPC step (leading axes:
    steps, envs when recorded). ctrl: ControllerState before the step (warm_start: the env's
    warm start); estimate: what the controller saw; command: mpc.Command; action: ctl.Action."""

    ctrl: ctl.ControllerState
    estimate: ctl.Estimate
    command: mpc.Command
    action: ctl.Action


class Recording(NamedTuple):
    """inputs: StepInputs (steps, envs, ...); env_solution (steps, envs, n): the env's ADMM
    solution of each step's QP; counted (steps, envs) bool: the robot had not fallen before the
    step and its state was finite."""

    inputs: StepInputs
    env_solution: np.ndarray
    counted: np.ndarray


@dataclasses.dataclass(frozen=True)
class ClosedLoopArgs:
    """`python -m rlmpc_jax.bench.closed_loop` arguments."""

    tasks: str = cli.arg("running,turning,uncertainty,stairs",
                         cli.Text(about="comma-separated task names"),
                         help="the tasks whose closed loop is run")
    envs: int = cli.arg(8, bench_cli.whole(1, 4096), help="parallel environments per task")
    steps: int = cli.arg(150, bench_cli.whole(1, 100000), help="policy steps per episode")
    iters: tuple[int, ...] = cli.arg((5, 10, 20, 40, 60), bench_cli.wholes(1, 1000),
                                     help="ADMM iteration counts compared with PIQP")
    seed: int = cli.arg(0, bench_cli.whole(0, 2**31 - 1), help="seed of the environments' resets")
    policies: str = cli.arg("policies", cli.Text(),
                            help="the folder of the exported policies (a1_<task>.npz)")
    chunk: int = cli.arg(25, bench_cli.whole(1, 100000),
                         help="policy steps per compiled rollout chunk")
    out: str = cli.arg("results/bench", cli.folder(), help="results folder")

    def __post_init__(self):
        cli.check_fields(self)


def parse(argv) -> ClosedLoopArgs:
    return bench_cli.parse(argv, ClosedLoopArgs)


# --- 1. record ----------------------------------------------------------------------------------
def make_env(task: str, policies: str = "policies"):
    """(env, policy) of `task`: the committed policy <policies>/a1_<task>.npz and the env with the
    controller it was trained with (evaluate.evaluate's choice)."""
    from rlmpc_jax import envs
    from rlmpc_jax import policy as policy_lib

    path = pathlib.Path(policies) / f"a1_{task}.npz"
    policy = policy_lib.load_npz(path)
    env = envs.make(task, robot=policy.robot,
                    ground_from_stance_feet=policy.ground_from_stance_feet)
    return env, policy


def step_recording(env):
    """One env's step(state, action) -> (next state, StepInputs of its mpc_update, env solution)."""

    def one(state, action):
        seen = env.estimate(state)  # what the env's MPC sees
        nxt = env.step(state, action)
        # The step stores the command its MPC used (episode.command) and the Action (ctrl.action).
        before, after = state.info["episode"], nxt.info["episode"]
        inputs = StepInputs(before.ctrl, seen, env._command_struct(after.command),
                            after.ctrl.action)
        return nxt, inputs, after.ctrl.warm_start.x

    return one


def record(env, act_fn, num_envs: int, steps: int, seed: int = 0, chunk: int = 25,
           on_progress=None) -> Recording:
    """Roll `num_envs` envs for `steps` MPC steps from reset keys split from PRNGKey(seed), the
    action act_fn(obs (B, obs_size)) -> (B, 18) (None: zero action); record every step's inputs.
    on_progress(done_steps) after each chunk."""
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    state = jax.jit(jax.vmap(env.reset))(keys)
    one = jax.vmap(step_recording(env))

    def body(carry, _):
        state, alive = carry
        action = (jnp.zeros((num_envs, env.action_size)) if act_fn is None else act_fn(state.obs))
        finite = (jnp.all(jnp.isfinite(state.pipeline_state.qpos), axis=-1)
                  & jnp.all(jnp.isfinite(state.pipeline_state.qvel), axis=-1))
        nxt, inputs, x = one(state, action)
        counted = alive & finite
        alive = alive & (nxt.metrics["survival"] > 0.5)
        return (nxt, alive), (inputs, x, counted)

    chunk = max(1, min(chunk, steps))

    @jax.jit
    def run_chunk(state, alive):
        return jax.lax.scan(body, (state, alive), None, length=chunk)

    alive = jnp.ones(num_envs, bool)
    parts = []
    done = 0
    while done < steps:
        (state, alive), out = run_chunk(state, alive)
        parts.append(jax.tree_util.tree_map(np.asarray, out))
        done += chunk
        if on_progress is not None:
            on_progress(min(done, steps))
    inputs, x, counted = jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:steps], *parts)
    return Recording(inputs, x, counted)


# --- 2. rebuild ---------------------------------------------------------------------------------
def build_step_qp(robot, config: ctl.ControllerConfig, inputs: StepInputs) -> qp.DenseQP:
    """The QP `controller.mpc_update` builds from `inputs` (one robot): the controller's own code
    run with a solver that captures the problem it is handed (and returns zeros)."""
    captured = []

    def capture(problem, warm):
        captured.append(problem)
        return jnp.zeros_like(problem.g), warm

    ctl.mpc_update(robot, config, inputs.ctrl, inputs.estimate, inputs.command, inputs.action,
                   qp.QPSolver("capture", qp.admm_solver().init, capture))
    return captured[0]


def build_qps(env, inputs: StepInputs) -> qp.DenseQP:
    """The QPs of recorded inputs with leading axes (steps, envs): H, g, l, u batched like the
    inputs; C (m, n) once (the friction matrix, the same for every step and robot)."""
    def one(i):
        return build_step_qp(env.robot, env.controller, i)

    problems = jax.jit(jax.vmap(jax.vmap(one)))(inputs)
    C = np.asarray(problems.C)
    flat = C.reshape(-1, *C.shape[-2:])
    if not np.array_equal(flat.min(0), flat.max(0)):
        raise AssertionError("the constraint matrix C differs between steps (expected constant)")
    return qp.DenseQP(problems.H, problems.g, jnp.asarray(flat[0]), problems.l, problems.u)


# --- 3. solve -----------------------------------------------------------------------------------
def setting_names(iters) -> list[str]:
    return [f"{mode}_{k}" for mode in MODES for k in iters]


# One ADMM solve per jitted computation. XLA on the CPU runs independent operations of one
# computation on parallel threads, and two independent batched solves running at once (their
# Cholesky factorisations, jaxlib's LAPACK kernels, each waiting on XLA's intra-op pool for its
# batch) deadlock that pool when it has 2 threads: the package runs it on one
# (rlmpc_jax/__init__.py, NPROC; docs/solver_accuracy.md, "A CPU hang").
_AXES = qp.DenseQP(0, 0, None, 0, 0)  # C shared by the batch, as in the env's vmapped step


@functools.cache
def _solve_batch(settings: qp.ADMMSettings, warm: bool):
    """jit of solve_admm over a (B, ...) batch of QPs with C unbatched; warm: with warm starts."""
    if warm:
        return jax.jit(jax.vmap(lambda q, w: qp.solve_admm(q, warm_start=w, settings=settings)[0],
                                in_axes=(_AXES, 0)))
    return jax.jit(jax.vmap(lambda q: qp.solve_admm(q, settings=settings)[0], in_axes=(_AXES,)))


@functools.cache
def _solve_modes_step(settings: qp.ADMMSettings, horizon: int):
    """jit: one MPC step of every robot, (problem (envs, ...) with C unbatched, warm, shifted)
    -> ((cold, warm, shifted) x (envs, n), next warm, next shifted). One batched solve: the three
    starts of every robot side by side in the batch (vmap keeps them independent): zeros (cold;
    the same iterates as solve_admm's cold start, the bounds contain 0); the same setting's
    solution of the step before (warm); that solution shifted by one MPC step (shifted).
    Called step by step from Python: a `lax.scan` over the steps around the ADMM's own loop
    compiles 5-10x slower on the CPU."""
    solve = jax.vmap(lambda q, w: qp.solve_admm(q, warm_start=w, settings=settings),
                     in_axes=(_AXES, 0))

    def step(problem: qp.DenseQP, warm: qp.ADMMWarmStart, shifted: qp.ADMMWarmStart):
        envs_ = problem.g.shape[0]
        zero = jax.tree_util.tree_map(jnp.zeros_like, warm)
        starts = jax.tree_util.tree_map(lambda *a: jnp.concatenate(a), zero, warm,
                                        qp.shift_warm_start(shifted, horizon))
        def three(a):
            return jnp.concatenate([a, a, a])

        x, info = solve(qp.DenseQP(three(problem.H), three(problem.g), problem.C,
                                   three(problem.l), three(problem.u)), starts)

        def part(a, i):
            return a[i * envs_:(i + 1) * envs_]

        nxt = [jax.tree_util.tree_map(lambda a, i=i: part(a, i), info.warm_start) for i in (1, 2)]
        return (part(x, 0), part(x, 1), part(x, 2)), nxt[0], nxt[1]

    return jax.jit(step)


def replay(problems: qp.DenseQP, env_warm: qp.ADMMWarmStart, settings: qp.ADMMSettings, iters,
           horizon: int, on_progress=None) -> dict:
    """ADMM on the recorded QPs (leading (steps, envs), C unbatched), one computation at a time:
    {"cold_k", "warm_k", "shifted_k": x (steps, envs, n)} for k in iters, and "env_replay": the
    env's own solve (its settings, from env_warm: the warm start its solve started from) of each
    QP. The warm chains start from zeros, the controller's initial warm start."""
    steps, envs_ = problems.g.shape[:2]
    H, g, l, u = (np.asarray(a) for a in (problems.H, problems.g, problems.l, problems.u))
    C = jnp.asarray(problems.C)
    def flat(a):
        return np.reshape(a, (steps * envs_,) + a.shape[2:])

    x = _solve_batch(settings, True)(qp.DenseQP(flat(H), flat(g), C, flat(l), flat(u)),
                                     jax.tree_util.tree_map(lambda a: flat(np.asarray(a)),
                                                            env_warm))
    outs = {"env_replay": np.asarray(x).reshape((steps, envs_, -1))}
    n, m = g.shape[-1], l.shape[-1]
    for i, k in enumerate(iters):
        step = _solve_modes_step(dataclasses.replace(settings, iters=int(k)), horizon)
        zero = qp.ADMMWarmStart(jnp.zeros((envs_, n), g.dtype), jnp.zeros((envs_, m), g.dtype),
                                jnp.zeros((envs_, m), g.dtype))
        warm = shifted = zero
        xs = {mode: np.empty_like(g) for mode in MODES}
        for t in range(steps):
            out, warm, shifted = step(qp.DenseQP(H[t], g[t], C, l[t], u[t]), warm, shifted)
            for mode, x in zip(MODES, out):
                xs[mode][t] = np.asarray(x)  # waited for: the next solve starts after it
        for mode in MODES:
            outs[f"{mode}_{k}"] = xs[mode]
        if on_progress is not None:
            on_progress((i + 1) / len(iters))
    return outs


def piqp_reference(problems: qp.DenseQP, counted: np.ndarray, on_progress=None):
    """PIQP's float64 solution of every counted QP: (x (steps, envs, n) NaN where not solved,
    failures (count), per-QP times (s))."""
    H, g, l, u = (np.asarray(a, np.float64)
                  for a in (problems.H, problems.g, problems.l, problems.u))
    C = np.asarray(problems.C, np.float64)
    x = np.full(g.shape, np.nan)
    failures, times = 0, []
    todo = np.argwhere(counted)
    for i, (t, e) in enumerate(todo):
        start = time.perf_counter()
        try:
            x[t, e] = qp.solve_piqp(qp.DenseQP(H[t, e], g[t, e], C, l[t, e], u[t, e]))
        except qp.PIQPError:
            failures += 1
        times.append(time.perf_counter() - start)
        if on_progress is not None and (i % 50 == 49 or i == len(todo) - 1):
            on_progress((i + 1) / len(todo))
    return x, failures, times


# --- 4. errors ----------------------------------------------------------------------------------
def relative_error(x, ref):
    """bench/qp.py's: ‖x − x*‖ / max(‖x*‖, 1e-9) over the last axis."""
    return np.linalg.norm(x - ref, axis=-1) / np.maximum(np.linalg.norm(ref, axis=-1), 1e-9)


def violation(C, l, u, x):
    """bench/qp.py's (qp.constraint_violation), in float64: max over rows of the distance of Cx
    from [l, u] (N). x (..., n); l, u (..., m)."""
    cx = np.einsum("ij,...j->...i", C, x)
    return np.max(np.maximum(l - cx, 0.0) + np.maximum(cx - u, 0.0), axis=-1)


def errors(problems: qp.DenseQP, x: np.ndarray, ref: np.ndarray, mask: np.ndarray):
    """(relative error, violation (N), first-step force error (N)) of ADMM solutions x against
    PIQP's ref, each (k,) over the QPs where `mask`."""
    x, ref = np.asarray(x, np.float64)[mask], ref[mask]
    C = np.asarray(problems.C, np.float64)
    l, u = np.asarray(problems.l, np.float64)[mask], np.asarray(problems.u, np.float64)[mask]
    first = np.max(np.abs(x[:, :LEGS_XYZ] - ref[:, :LEGS_XYZ]), axis=-1)
    return relative_error(x, ref), violation(C, l, u, x), first


def summarise(rel, viol, first) -> dict:
    median, p95 = float(np.median(rel)), float(np.percentile(rel, 95))
    return {"qps": int(rel.size), "median_rel_err": median, "p95_rel_err": p95,
            "max_rel_err": float(rel.max()), "max_violation_N": float(viol.max()),
            "p95_violation_N": float(np.percentile(viol, 95)),
            "first_step_p95_abs_err_N": float(np.percentile(first, 95)),
            "first_step_max_abs_err_N": float(first.max()),
            "within_open_loop_bounds": bool(median <= BOUNDS["median_rel_err"]
                                            and p95 <= BOUNDS["p95_rel_err"]
                                            and viol.max() <= BOUNDS["max_violation_N"])}


# --- the run ------------------------------------------------------------------------------------
class Progress:
    """One progress line with the elapsed time and an ETA over all tasks (stage weights below)."""

    WEIGHTS: ClassVar[dict] = {"rollout": 0.75, "replay": 0.2, "piqp": 0.05}

    def __init__(self, tasks):
        self.tasks = list(tasks)
        self.start = time.perf_counter()

    def __call__(self, task_index: int, stage: str, fraction: float, text: str = ""):
        order = list(self.WEIGHTS)
        within = (sum(self.WEIGHTS[s] for s in order[:order.index(stage)])
                  + self.WEIGHTS[stage] * fraction)
        done = (task_index + within) / len(self.tasks)
        elapsed = time.perf_counter() - self.start
        eta = f"{elapsed / done - elapsed:5.0f} s" if done > 0.02 else "    ?"
        print(f"\r  [{task_index + 1}/{len(self.tasks)} {self.tasks[task_index]:<11s}] "
              f"{stage:<7s} {text:<22s} elapsed {elapsed:5.0f} s, ETA {eta}   ",
              end="", flush=True)


def run_task(task: str, num_envs: int, steps: int, iters, seed: int, policies: str, chunk: int,
             progress=None, task_index: int = 0) -> tuple[dict, tuple]:
    """One task: record, rebuild, solve; (result dict, (problems, ADMM outputs, PIQP x, mask))."""
    t0 = time.perf_counter()
    env, policy = make_env(task, policies)
    def note(stage, f, text=""):
        return progress and progress(task_index, stage, f, text)

    rec = record(env, lambda obs: policy.forward(obs, jnp), num_envs, steps, seed, chunk,
                 lambda d: note("rollout", d / steps, f"{d}/{steps} steps"))
    t_rollout = time.perf_counter() - t0
    note("replay", 0.0, "building QPs")
    problems = build_qps(env, rec.inputs)
    settings = env._settings  # the env's ADMMSettings (admm_iters)
    horizon = env.controller.mpc.horizon
    # What the env's solve started from: the recorded warm start moved on by its solver's shift.
    env_warm = env._solver.shift(rec.inputs.ctrl.warm_start, horizon)
    outs = replay(problems, env_warm, settings, iters, horizon,
                  lambda f: note("replay", f, f"{int(f * 100)} % of ADMM runs"))
    t_replay = time.perf_counter() - t0 - t_rollout
    ref, failures, piqp_times = piqp_reference(
        problems, rec.counted, lambda f: note("piqp", f, f"{int(f * 100)} % of QPs"))
    mask = rec.counted & np.all(np.isfinite(ref), axis=-1)
    for x in outs.values():
        mask &= np.all(np.isfinite(x), axis=-1)
    replay_dev = np.abs(outs["env_replay"][rec.counted] - rec.env_solution[rec.counted])
    result = {
        "task": task, "policy": str(pathlib.Path(policies) / f"a1_{task}.npz"),
        "gait": env.controller.gait,
        "ground_from_stance_feet": env.controller.ground_from_stance_feet,
        "env_admm_iters": settings.iters, "envs": num_envs, "steps": steps,
        "qps_recorded": int(rec.counted.size), "qps_counted": int(mask.sum()),
        "robots_fallen": int(np.sum(~rec.counted[-1])), "piqp_failures": failures,
        "env_replay_max_abs_N": float(replay_dev.max()) if replay_dev.size else float("nan"),
        "piqp_median_ms": 1e3 * float(np.median(piqp_times)) if piqp_times else float("nan"),
        "settings": {name: summarise(*errors(problems, outs[name], ref, mask))
                     for name in setting_names(iters)},
        "time_s": {"rollout": t_rollout, "replay": t_replay,
                   "piqp": float(np.sum(piqp_times)), "total": time.perf_counter() - t0},
    }
    return result, (problems, outs, ref, mask)


def pooled_stats(parts, iters) -> dict:
    """Statistics over the QPs of all tasks together; parts: (problems, outs, ref, mask) a task."""
    out = {}
    for name in setting_names(iters):
        each = [errors(problems, outs[name], ref, mask) for problems, outs, ref, mask in parts]
        out[name] = summarise(*(np.concatenate(a) for a in zip(*each)))
    return out


def table_lines(stats: dict, iters) -> list[str]:
    lines = [("| setting | iters | median rel. err | p95 | max | max viol. (N) | p95 viol. (N) | "
             "1st-step force err p95 / max (N) | open-loop bounds |"),
             "|---|---|---|---|---|---|---|---|---|"]
    for mode in MODES:
        for k in iters:
            s = stats[f"{mode}_{k}"]
            lines.append(f"| {mode} | {k} | {s['median_rel_err']:.1e} | {s['p95_rel_err']:.1e} | "
                         f"{s['max_rel_err']:.1e} | {s['max_violation_N']:.3f} | "
                         f"{s['p95_violation_N']:.3f} | {s['first_step_p95_abs_err_N']:.2f} / "
                         f"{s['first_step_max_abs_err_N']:.2f} | "
                         f"{'pass' if s['within_open_loop_bounds'] else 'FAIL'} |")
    return lines


def write_report(out: pathlib.Path, tag: str, result: dict) -> None:
    files.write_atomic(out / f"closed_loop_{tag}.json", json.dumps(result, indent=1))
    iters = result["iters"]
    lines = [f"# ADMM on the closed loop's QPs against PIQP "
             f"({result['device']['device_kind']})", "",
             (f"`{' '.join(['python -m rlmpc_jax.bench.closed_loop'] + result['argv'])}`"
             f"{'' if result['argv'] else ' (the defaults)'}: {result['envs']} "
             f"robots x {result['steps']} MPC steps per task, the committed policies acting; QPs "
             f"rebuilt by the controller's own code from the recorded mpc_update inputs. Errors "
             f"against PIQP (float64): relative ‖x − x*‖/‖x*‖ over the horizon, constraint "
             f"violation (N), first-step force error max|f − f*| (N). Open-loop bounds: median "
             f"<= 1e-3, p95 <= 1e-2, violation <= 0.5 N. Method: docs/solver_accuracy.md."), ""]
    for task in result["tasks"]:
        r = result["per_task"].get(task)
        if r is None:
            lines += [f"## {task}: not run", ""]
            continue
        lines += [f"## {task} ({r['gait']}, env ADMM {r['env_admm_iters']} iterations)", "",
                  (f"{r['qps_counted']} of {r['qps_recorded']} QPs counted ({r['robots_fallen']} "
                  f"robots fell; PIQP failures {r['piqp_failures']}); replay of the env's own "
                  f"solve on the rebuilt QPs: max deviation {r['env_replay_max_abs_N']:.1e} N. "
                  f"Time: rollout {r['time_s']['rollout']:.0f} s, ADMM replay "
                  f"{r['time_s']['replay']:.0f} s, PIQP {r['time_s']['piqp']:.0f} s "
                  f"({r['piqp_median_ms']:.2f} ms per QP)."), ""]
        lines += table_lines(r["settings"], iters) + [""]
    if "pooled" in result:
        lines += ["## All tasks pooled", ""] + table_lines(result["pooled"], iters) + [""]
    if "total_s" in result:
        lines.append(f"Total wall time {result['total_s']:.0f} s.")
    files.write_atomic(out / f"closed_loop_{tag}.md", "\n".join(lines) + "\n")


def main(argv=None) -> int:
    """`python -m rlmpc_jax.bench.closed_loop key=value ...`;
    a bad argument: bench.cli.Refusal (exit 2)."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse(argv)  # a bad argument (or --help) before any import or work
    from rlmpc_jax import envs
    from rlmpc_jax.bench.qp import device_description

    one_blas_thread()  # before the first computation loads LAPACK
    start = time.perf_counter()
    tasks = args.tasks.split(",")
    for task in tasks:
        if task not in envs.TASK_NAMES:
            raise bench_cli.Refusal(f"tasks: unknown task {task!r}; "
                                    f"allowed: {', '.join(envs.TASK_NAMES)}")
    num_envs, steps, iters = args.envs, args.steps, list(args.iters)
    seed, chunk = args.seed, args.chunk
    policies = args.policies
    for task in tasks:
        if not (pathlib.Path(policies) / f"a1_{task}.npz").is_file():
            raise bench_cli.Refusal(f"policies={policies}: no a1_{task}.npz there")
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    dev = device_description()
    tag = "cpu" if dev["platform"] == "cpu" else dev["platform"]
    result = {"argv": list(argv), "device": dev, "tasks": tasks, "envs": num_envs, "steps": steps,
              "iters": iters, "seed": seed, "bounds": BOUNDS,
              "openblas_num_threads": os.environ.get("OPENBLAS_NUM_THREADS"), "per_task": {}}
    print(f"closed-loop QP accuracy: tasks {','.join(tasks)}, {num_envs} envs x {steps} steps, "
          f"ADMM iters {iters}, device {dev['device_kind']}", flush=True)
    progress = Progress(tasks)
    parts = []
    for i, task in enumerate(tasks):
        r, part = run_task(task, num_envs, steps, iters, seed, policies, chunk, progress, i)
        parts.append(part)
        result["per_task"][task] = r
        env_key = f"shifted_{r['env_admm_iters']}"
        shown = r["settings"].get(env_key)
        print(f"\n  {task}: {r['qps_counted']} QPs, {r['time_s']['total']:.0f} s"
              + (f"; env setting ({env_key}) median {shown['median_rel_err']:.1e}, p95 "
                 f"{shown['p95_rel_err']:.1e}, max viol. {shown['max_violation_N']:.3f} N"
                 if shown else ""), flush=True)
        write_report(out, tag, result)
    result["pooled"] = pooled_stats(parts, iters)
    result["total_s"] = time.perf_counter() - start
    write_report(out, tag, result)
    print((out / f"closed_loop_{tag}.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
