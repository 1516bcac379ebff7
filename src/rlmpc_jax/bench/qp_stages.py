"""The MPC QP's build and solve timed by stage, today's code against the formulas of before issue
34's cuts (`bench.qp_reference`) in the same run: `python -m rlmpc_jax.bench.qp stages=true`.

Stages, each its own jitted, vmapped function over the batch (C, the same constant for every
robot, compiled in), fed the same inputs (today's outputs of the stage before):
  build       dynamics -> H, g, l, u (`mpc.build_qp`; before: `condensed_cost_reference`)
  scaling     Ruiz equilibration and ρ (`qp.admm.scaled_problem`; before: C dense,
              `equilibrate_reference`)
  inverse     K = H̄ + σI + C̄ᵀdiag(ρ)C̄, its Cholesky factor and K⁻¹, K⁻¹ḡ (`qp.admm.linear_system`;
              before: C dense)
  iterations  the ADMM iterations from a cold start, x unscaled (`qp.admm.iterate`; before: C dense)
  total       all of them in one jit, the solution x out.
Each stage's two versions are compiled apart (compile time reported), then called alternately,
`repeats` times each on rotating input sets (device synchronised); the medians are reported, the
ratio before / after as the median of the ratios of the calls made one after the other (robust to
a load that changes during the run), and the largest deviation of today's outputs from before's
(relative to the output's largest entry, per robot). Two clocks: wall time, and the process's
CPU time (`time.process_time`, all its threads), which on a CPU shared with other jobs counts the
work alone, not the waits for a core (on a GPU it counts the host's share only: read the wall
times there).
"""
from __future__ import annotations

import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import mpc, qp
from rlmpc_jax.bench import problems
from rlmpc_jax.bench import qp_reference as reference
from rlmpc_jax.qp import admm
from rlmpc_jax.qp.friction import FOOT_BLOCK

STAGES = ("build", "scaling", "inverse", "iterations", "total")


def _stage_functions(robot, config, settings: qp.ADMMSettings, before: bool):
    """The five stage functions of one robot (before: the pre-cut formulas) as {name: fn}."""
    s = dataclasses.replace(settings, blocks=None if before else FOOT_BLOCK)
    condensing = reference.condensed_cost_reference if before else mpc.condensed_cost
    equilibrate = {"equilibrate": reference.equilibrate_reference} if before else {}
    C_full, _, _ = mpc.friction_constraints(config, robot, np.ones((config.horizon, 4)))

    def precise(fn):
        def wrapped(*a):
            with jax.default_matmul_precision(s.matmul_precision):
                return fn(*a)
        return wrapped

    def build(rpy, pos, omega, vel, vel_cmd, yaw_rate, height, feet, plan, d_alpha, d_accel):
        problem = mpc.build_qp(robot, config, mpc.BodyState(rpy, pos, omega, vel),
                               mpc.Command(vel_cmd, yaw_rate, height), feet, plan, d_alpha,
                               d_accel, condensing=condensing)
        return problem.H, problem.g, problem.l, problem.u

    def scaling(H, g, l, u):
        _, D, E, c, Hs, gs, ls, us, rho = admm.scaled_problem(qp.DenseQP(H, g, C_full, l, u), s,
                                                              **equilibrate)
        return D, E, c, Hs, gs, ls, us, rho

    def inverse(D, E, Hs, gs, rho):
        return admm.linear_system(admm.Constraints(C_full, s.blocks), D, E, Hs, gs, rho, s)

    def iterations(D, E, ls, us, rho, K_inv, K_inv_g):
        start = admm.scaled_start(None, D, E, None, ls, us)
        xs, _, _ = admm.iterate(admm.Constraints(C_full, s.blocks), D, E, ls, us, rho,
                                (K_inv, K_inv_g), start, s)
        return D * xs

    def total(*sample):
        H, g, l, u = build(*sample)
        D, E, c, Hs, gs, ls, us, rho = scaling(H, g, l, u)
        return iterations(D, E, ls, us, rho, *inverse(D, E, Hs, gs, rho))

    return {name: jax.vmap(precise(fn)) for name, fn in
            (("build", build), ("scaling", scaling), ("inverse", inverse),
             ("iterations", iterations), ("total", total))}


def _stage_inputs(fns, sample):
    """{stage: its argument tuple} for one input set, from today's stage functions (jitted
    through wrappers: their compilations are not the timed functions')."""
    def run(stage, *args):
        return jax.jit(lambda *a: fns[stage](*a))(*args)

    build = run("build", *sample)
    D, E, c, Hs, gs, ls, us, rho = run("scaling", *build)
    system = run("inverse", D, E, Hs, gs, rho)
    return {"build": tuple(sample), "scaling": build, "inverse": (D, E, Hs, gs, rho),
            "iterations": (D, E, ls, us, rho, *system), "total": tuple(sample)}


def _max_rel_dev(after, before) -> float:
    """Largest |after − before| over every output, relative to each output's largest |before|
    entry of the same robot."""
    worst = 0.0
    for a, b in zip(jax.tree_util.tree_leaves(after), jax.tree_util.tree_leaves(before)):
        a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
        a, b = a.reshape(a.shape[0], -1), b.reshape(b.shape[0], -1)
        finite = np.isfinite(b)  # l, u hold ±inf
        diff = np.abs(np.where(finite, a, 0.0) - np.where(finite, b, 0.0))
        scale = np.maximum(np.max(np.where(finite, np.abs(b), 0.0), axis=1, keepdims=True), 1e-30)
        worst = max(worst, float(np.max(diff / scale)))
    return worst


def _paired_ratio(times) -> float:
    """Median over the repeats of before's time / after's, each pair called one after the other."""
    before, after = np.asarray(times["before"]), np.asarray(times["after"])
    return float(np.median(before / np.maximum(after, 1e-9)))


def stage_rows(robot, config, settings, batch, repeats, input_sets=3):
    """One row per stage at this batch size: before and after medians (ms), their ratio,
    compile times and the largest relative deviation of after's outputs from before's."""
    versions = {"before": _stage_functions(robot, config, settings, True),
                "after": _stage_functions(robot, config, settings, False)}
    sets = [[jnp.asarray(a, jnp.float32) for a in problems.sample(robot, config, batch, seed=s)]
            for s in range(input_sets)]
    inputs = [_stage_inputs(versions["after"], sample) for sample in sets]
    rows = []
    for stage in STAGES:
        row = {"stage": stage, "batch": batch}
        compiled, outputs = {}, {}
        for version, fns in versions.items():
            t = time.perf_counter()
            compiled[version] = jax.jit(fns[stage]).lower(*inputs[0][stage]).compile()
            row[f"{version}_compile_s"] = time.perf_counter() - t
            outputs[version] = jax.block_until_ready(compiled[version](*inputs[0][stage]))
        wall = {version: [] for version in versions}
        cpu = {version: [] for version in versions}
        for r in range(repeats):
            args = inputs[r % input_sets][stage]
            for version in versions:  # alternately: both see the same load
                t, c = time.perf_counter(), time.process_time()
                jax.block_until_ready(compiled[version](*args))
                wall[version].append(time.perf_counter() - t)
                cpu[version].append(time.process_time() - c)
        for version in versions:
            row[f"{version}_ms"] = 1e3 * float(np.median(wall[version]))
            row[f"{version}_cpu_ms"] = 1e3 * float(np.median(cpu[version]))
            row[f"{version}_cpu_min_ms"] = 1e3 * float(np.min(cpu[version]))
        row["ratio"] = _paired_ratio(wall)
        row["cpu_ratio"] = _paired_ratio(cpu)
        row["max_rel_dev"] = _max_rel_dev(outputs["after"], outputs["before"])
        rows.append(row)
        print(f"  batch {batch:6d} {stage:10s}: wall before {row['before_ms']:9.3f} ms, after "
              f"{row['after_ms']:9.3f} ms, x{row['ratio']:6.2f}; CPU before "
              f"{row['before_cpu_ms']:9.3f} ms, after {row['after_cpu_ms']:9.3f} ms, "
              f"x{row['cpu_ratio']:6.2f}; max rel. dev. {row['max_rel_dev']:.1e}", flush=True)
    return rows


def write_stage_report(out, dev, tag, robot, config, settings, repeats, command, result):
    """<out>/qp_stages_<tag>.json and .md; returns the markdown's lines."""
    (out / f"qp_stages_{tag}.json").write_text(json.dumps(result, indent=1))
    lines = [f"# MPC QP build and solve by stage: {dev['device_kind']} ({dev['platform']}), "
             f"robot {robot.name}",
             "",
             f"    {command}",
             "",
             f"n = {config.num_variables} variables, m = {config.num_constraints} rows, ADMM "
             f"{settings.iters} iterations (cold), float32. Before: the formulas of before issue "
             "34's cuts (`bench.qp_reference`, C dense); after: today's. Median of "
             f"{repeats} calls each, the two called alternately, compile time apart; before / "
             "after: the median of the ratios of the calls made one after the other. CPU: the "
             "process's CPU time (all threads), wall: elapsed time; on a CPU shared with other "
             "jobs the CPU times are the ones to compare. Max rel. dev.: the largest deviation of "
             "after's outputs from before's, relative to the output's largest entry of the same "
             f"robot. OPENBLAS_NUM_THREADS={dev.get('openblas_num_threads')}.",
             "",
             "| stage | batch | CPU before (ms) | CPU after (ms) | CPU before / after | "
             "wall before (ms) | wall after (ms) | wall before / after | max rel. dev. | "
             "compile before / after (s) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['stage']} | {r['batch']} | {r['before_cpu_ms']:.3f} | "
                     f"{r['after_cpu_ms']:.3f} | {r['cpu_ratio']:.2f} | {r['before_ms']:.3f} | "
                     f"{r['after_ms']:.3f} | {r['ratio']:.2f} | {r['max_rel_dev']:.1e} | "
                     f"{r['before_compile_s']:.1f} / {r['after_compile_s']:.1f} |")
    (out / f"qp_stages_{tag}.md").write_text("\n".join(lines) + "\n")
    return lines
