"""Benchmark of the MPC's QP: build + solve throughput on the current device, ADMM accuracy
against PIQP on the same QPs, and PIQP's own time per QP on one CPU core, all in one run.

    python -m rlmpc_jax.bench.qp [robot=a1] [batches=1,64,1024,4096,16384] [repeats=20]
        [iters=60] [accuracy_qps=200] [solvers=inverse,cholesky(,pallas,pallas_multi on GPU)]
        [cholesky_batches=1,4096] [precisions=highest(,default)]
        [budget_s=420] [out=results/bench] [stages=false]

Writes <out>/qp_<device>.json and .md, rewritten after every stage so that a run stopped early
keeps what it measured; the run sets OPENBLAS_NUM_THREADS=1 unless given (`bench.one_blas_thread`).
Times are medians over `repeats` calls of a jitted, vmapped build+solve on rotating input sets
(device synchronised); compile time is reported apart. Each solver (at each precision) has an
equal share of 80 % of `budget_s` (`share_deadline`; what one leaves goes to the next): its
batches that would start after its share are skipped and listed as such. Solver "pallas" is the
ADMM with its iterations in one Pallas/Triton kernel, one robot a program (`qp.admm_pallas`, GPU
only), and "pallas_multi" the same kernel with several robots a program (`qp.admm_pallas_multi`,
GPU only; the report gives its block sizes); their rows also report the largest deviation of
their forces from the XLA ADMM's on the same QPs. `precisions` lists the ADMM's
matrix-product precisions to run side by side (ADMMSettings.matmul_precision): "highest", the
controller's (true float32), and "default", JAX's (TensorFloat32 on recent NVIDIA GPUs, the same as
"highest" on the CPU); each gets its throughput rows and its accuracy against PIQP.

stages=true times the build and solve by stage instead (`bench.qp_stages`: build, scaling, K⁻¹,
iterations, total; today's against the formulas of before issue 34's cuts, at each of `batches`)
and writes <out>/qp_stages_<device>.json and .md; nothing else runs.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import cli, files, mpc, qp, robots
from rlmpc_jax.bench import cli as bench_cli
from rlmpc_jax.bench import one_blas_thread, problems, qp_stages
from rlmpc_jax.precision import check_precision
from rlmpc_jax.qp import admm_pallas_multi
from rlmpc_jax.qp.admm_pallas import solve_admm_pallas
from rlmpc_jax.qp.friction import FOOT_BLOCK

# The Pallas kernels (GPU only), by solver name: (QP batch, mu, settings) -> (x, info).
KERNELS = {"pallas": solve_admm_pallas, "pallas_multi": admm_pallas_multi.solve_admm_pallas_multi}
SOLVERS = ("inverse", "cholesky", *KERNELS)


@dataclasses.dataclass(frozen=True)
class QPBenchArgs:
    """`python -m rlmpc_jax.bench.qp` arguments; defaults: a CPU's (`device_defaults`: a GPU's)."""

    robot: str = cli.arg("a1", bench_cli.choice(robots.ROBOT_NAMES),
                         help="the robot whose MPC QPs are solved")
    batches: tuple[int, ...] = cli.arg((1, 16, 256, 1024), bench_cli.wholes(),
                                       help="QP batch sizes to time")
    repeats: int = cli.arg(20, bench_cli.whole(1, 10000),
                           help="timed calls per batch size (the median is reported)")
    iters: int = cli.arg(qp.ADMMSettings().iters, bench_cli.whole(1, 10000), help="ADMM iterations")
    accuracy_qps: int = cli.arg(200, bench_cli.whole(1, 1 << 20),
                                help="QPs compared with PIQP for the ADMM's accuracy")
    solvers: str = cli.arg("inverse,cholesky",
                           cli.Text(about="comma-separated of " + ", ".join(SOLVERS)),
                           help="the ADMM's linear solvers to run")
    out: str = cli.arg("results/bench", cli.folder(),
                       help="results folder (qp_<device>.json and .md)")
    input_sets: int = cli.arg(3, bench_cli.whole(1, 1000),
                              help="input sets rotated between timed calls")
    cholesky_batches: tuple[int, ...] = cli.arg((1, 256), bench_cli.wholes(),
                                                help="batch sizes of the Cholesky solver's rows")
    budget_s: float = cli.arg(420.0, bench_cli.positive(),
                              help="the run's time: each solver's rows get an equal share of 80 %")
    precisions: str = cli.arg("highest", cli.Text(about="comma-separated of highest, default"),
                              help="the ADMM's matrix-product precisions to run side by side")
    stages: bool = cli.arg(False, cli.Flag(),
                           help="instead, time the build and solve by stage, today's against "
                                "the formulas of before issue 34 (qp_stages_<device>.json, .md)")

    def __post_init__(self):
        cli.check_fields(self)


def device_defaults(on_gpu: bool) -> dict:
    """The defaults that differ on a GPU (larger batches, the Pallas kernel)."""
    if not on_gpu:
        return {}
    return {"batches": (1, 64, 1024, 4096, 16384), "cholesky_batches": (1, 4096),
            "solvers": ",".join(SOLVERS)}


def parse(argv, on_gpu: bool = False) -> QPBenchArgs:
    return bench_cli.parse(argv, QPBenchArgs, device_defaults(on_gpu))


def device_description():
    dev = jax.devices()[0]
    return {"platform": dev.platform, "device_kind": dev.device_kind,
            "num_devices": jax.device_count(), "cpu": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "jax": jax.__version__}


def device_tag(dev) -> str:
    """The device kind of `device_description()` as a file-name part (NVIDIA_H100_80GB_HBM3)."""
    return dev["device_kind"].replace(" ", "_").replace("/", "_")


def accuracy(robot, config, settings, count, seed=0):
    """ADMM (float32, on the device) against PIQP (float64, CPU) on the same QPs."""
    samples = problems.sample(robot, config, count, seed=seed)
    build = problems.build_batch_fn(robot, config)
    qp64, qp32 = problems.build_float64_and_float32(build, samples)
    reference = qp.solve_piqp_batch(qp64)
    x, info = jax.jit(lambda q: qp.solve_admm(q, settings=settings))(qp32)
    x = np.asarray(x, np.float64)
    err = (np.linalg.norm(x - reference, axis=1)
           / np.maximum(np.linalg.norm(reference, axis=1), 1e-9))
    viol = np.asarray(qp.constraint_violation(qp64, x))
    # Warm start: the same robots 2 ms later (slowly changing problems).
    drift = samples._replace(pos=samples.pos + samples.vel * 0.002, vel=samples.vel + 0.02,
                             omega=samples.omega + 0.02)
    qp64b, qp32b = problems.build_float64_and_float32(build, drift)
    ref_b = qp.solve_piqp_batch(qp64b)
    warm = {}
    for iters in sorted({10, 20, settings.iters}):
        s = dataclasses.replace(settings, iters=iters)
        solve = jax.jit(lambda q, w, s=s: qp.solve_admm(q, warm_start=w, settings=s))
        cold_x, _ = jax.jit(lambda q, s=s: qp.solve_admm(q, settings=s))(qp32b)
        warm_x, _ = solve(qp32b, info.warm_start)

        def med(v):
            v = np.asarray(v, np.float64)
            return float(np.median(np.linalg.norm(v - ref_b, axis=1)
                                   / np.maximum(np.linalg.norm(ref_b, axis=1), 1e-9)))

        warm[iters] = {"cold_median_rel_err": med(cold_x), "warm_median_rel_err": med(warm_x)}
    return {
        "qps": count,
        "iters": settings.iters,
        "median_rel_err": float(np.median(err)),
        "p95_rel_err": float(np.percentile(err, 95)),
        "max_rel_err": float(err.max()),
        "max_violation_N": float(viol.max()),
        "warm_start": warm,
        "piqp_qps": qp64,
    }


def piqp_time_one_core(qp64, repeats=1):
    """Median wall time of solve_piqp per QP with the calling thread pinned to one core."""
    have_affinity = hasattr(os, "sched_setaffinity")
    if have_affinity:
        old = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(old)})
    try:
        times = []
        for _ in range(repeats):
            for i in range(qp64.g.shape[0]):
                one = qp.DenseQP(*(a[i] for a in qp64))
                t = time.perf_counter()
                qp.solve_piqp(one)
                times.append(time.perf_counter() - t)
    finally:
        if have_affinity:
            os.sched_setaffinity(0, old)
    return {"median_ms": 1e3 * float(np.median(times)),
            "p95_ms": 1e3 * float(np.percentile(times, 95)),
            "pinned_to_one_core": have_affinity, "qps_timed": len(times)}


def throughput(robot, config, settings, batches, repeats, input_sets=3, deadline=None,
               on_row=None, kernel=None):
    """Build+solve timings per batch size; kernel: None (the XLA ADMM) or a `KERNELS` name (GPU
    only), whose rows then also carry the kernel's largest deviation from `solve_admm` on their
    batch."""
    def build_only(*a):
        return jax.vmap(lambda *x: _build(robot, config, *x).H[0, 0])(*a)

    def build_and_solve_xla(*a):
        def one(*x):
            problem = _build(robot, config, *x)
            sol, info = qp.solve_admm(problem, settings=settings)
            return mpc.first_forces(sol)
        return jax.vmap(one)(*a)

    def build_and_solve_kernel(*a):  # the batch built under vmap, its iterations in one kernel
        problems_batch = jax.vmap(lambda *x: _build(robot, config, *x))(*a)
        sol, _ = KERNELS[kernel](problems_batch, config.mu, settings=settings)
        return jax.vmap(mpc.first_forces)(sol)

    build_and_solve = build_and_solve_xla if kernel is None else build_and_solve_kernel

    rows = []
    for batch in batches:
        if deadline is not None and time.perf_counter() > deadline:
            rows.append({"batch": batch, "skipped": "time budget"})
            print(f"  batch {batch:6d}: skipped (time budget)", flush=True)
            continue
        sets = [[jnp.asarray(a, jnp.float32) for a in problems.sample(robot, config, batch, seed=s)]
                for s in range(input_sets)]
        row = {"batch": batch}
        for name, fn in (("build", build_only), ("build_solve", build_and_solve)):
            t = time.perf_counter()
            compiled = jax.jit(fn).lower(*sets[0]).compile()
            row[f"{name}_compile_s"] = time.perf_counter() - t
            jax.block_until_ready(compiled(*sets[0]))
            times = []
            for r in range(repeats):
                args = sets[r % input_sets]
                t = time.perf_counter()
                jax.block_until_ready(compiled(*args))
                times.append(time.perf_counter() - t)
            row[f"{name}_ms"] = 1e3 * float(np.median(times))
        row["qps_per_s"] = batch / (row["build_solve_ms"] / 1e3)
        if kernel is not None:
            reference = jax.jit(build_and_solve_xla)(*sets[0])
            forces = compiled(*sets[0])
            scale = jnp.maximum(jnp.max(jnp.abs(reference), axis=-1), 1.0)
            row["max_rel_dev_from_xla"] = float(jnp.max(jnp.max(jnp.abs(forces - reference), -1)
                                                        / scale))
        rows.append(row)
        print(f"  batch {batch:6d}: build {row['build_ms']:8.3f} ms, build+solve "
              f"{row['build_solve_ms']:8.3f} ms, {row['qps_per_s']:12.0f} QP/s "
              f"(compile {row['build_solve_compile_s']:.1f} s)", flush=True)
        if on_row is not None:
            on_row(rows)
    return rows


def _build(robot, config, rpy, pos, omega, vel, vel_cmd, yaw_rate, height, feet, plan, d_alpha,
           d_accel):
    state = mpc.BodyState(rpy, pos, omega, vel)
    command = mpc.Command(vel_cmd, yaw_rate, height)
    return mpc.build_qp(robot, config, state, command, feet, plan, d_alpha, d_accel)


def write_report(out, dev, robot, config, iters, repeats, result):
    tag = device_tag(dev)
    files.write_atomic(out / f"qp_{tag}.json", json.dumps(result, indent=1))
    lines = [f"# MPC QP benchmark: {dev['device_kind']} ({dev['platform']}), robot {robot.name}",
             "",
             f"n = {config.num_variables} variables, m = {config.num_constraints} rows, ADMM "
             f"{iters} iterations, float32; median of {repeats} calls, compile time apart.",
             ""]
    for precision, acc in result.get("accuracy_by_precision", {}).items():
        lines += [
            f"ADMM (cold, {precision} matmul precision) vs PIQP on {acc['qps']} QPs: median rel. "
            f"error {acc['median_rel_err']:.2e}, p95 {acc['p95_rel_err']:.2e}, max constraint "
            f"violation {acc['max_violation_N']:.3f} N.",
            "Warm start (same robots 2 ms later), median rel. error cold -> warm: "
            + ", ".join(f"{k} it {v['cold_median_rel_err']:.1e} -> {v['warm_median_rel_err']:.1e}"
                        for k, v in acc["warm_start"].items()) + "."]
    sizes = result.get("pallas_multi_block_sizes")
    if sizes:
        lines.append(f"pallas_multi block sizes (horizon {config.horizon}, float32): "
                     + ", ".join(f"{k} {v}" for k, v in sizes.items()) + ".")
    piqp_t = result.get("piqp_one_core")
    if piqp_t:
        lines.append(f"PIQP (dense, float64, one CPU core): median {piqp_t['median_ms']:.3f} "
                     "ms per QP.")
    lines += ["", "| linear solver | batch | build (ms) | build+solve (ms) | QP/s | compile (s) |",
              "|---|---|---|---|---|---|"]
    for solver, rows in result["throughput"].items():
        for r in rows:
            if "skipped" in r:
                lines.append(f"| {solver} | {r['batch']} | skipped ({r['skipped']}) | | | |")
                continue
            dev_note = (f" (max rel. deviation from XLA ADMM {r['max_rel_dev_from_xla']:.1e})"
                        if "max_rel_dev_from_xla" in r else "")
            lines.append(f"| {solver}{dev_note} | {r['batch']} | {r['build_ms']:.3f} | "
                         f"{r['build_solve_ms']:.3f} | {r['qps_per_s']:.0f} | "
                         f"{r['build_solve_compile_s']:.1f} |")
    files.write_atomic(out / f"qp_{tag}.md", "\n".join(lines) + "\n")
    return lines


def _run_stages(argv, out, dev, robot, config, settings, args) -> int:
    command = " ".join(["python -m rlmpc_jax.bench.qp", *argv])
    result = {"command": command, "device": dev, "robot": robot.name, "n": config.num_variables,
              "m": config.num_constraints, "iters": settings.iters, "repeats": args.repeats,
              "rows": []}
    for batch in args.batches:
        print(f"stages at batch {batch}:", flush=True)
        result["rows"] += qp_stages.stage_rows(robot, config, settings, batch, args.repeats,
                                               args.input_sets)
        lines = qp_stages.write_stage_report(out, dev, device_tag(dev), robot, config, settings,
                                             args.repeats, command, result)
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    """`python -m rlmpc_jax.bench.qp key=value ...`;
    a bad argument: bench.cli.Refusal (exit 2, one line)."""
    argv = sys.argv[1:] if argv is None else argv
    start = time.perf_counter()
    dev = device_description()
    on_gpu = dev["platform"] == "gpu"
    args = parse(argv, on_gpu)
    dev["openblas_num_threads"] = one_blas_thread()  # before the first computation loads LAPACK
    robot = robots.get(args.robot)
    config = mpc.MPCConfig()
    solvers, precisions = _checked_solvers(args, on_gpu)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"device: {dev['device_kind']} ({dev['platform']}), robot {robot.name}, "
          f"ADMM iters {args.iters}", flush=True)
    # The MPC's QPs: C is the friction pyramid, one block a foot (as controller.MPC_ADMM's).
    settings = qp.ADMMSettings(iters=args.iters, blocks=FOOT_BLOCK)
    if args.stages:
        return _run_stages(argv, out, dev, robot, config, settings, args)
    result = {"device": dev, "robot": robot.name, "n": config.num_variables,
              "m": config.num_constraints, "repeats": args.repeats, "throughput": {}}

    def report():
        return write_report(out, dev, robot, config, args.iters, args.repeats, result)

    if "pallas_multi" in solvers:  # what the kernel will choose on this card
        budget = admm_pallas_multi.device_budget()
        try:
            sizes = admm_pallas_multi.block_sizes(config.horizon, 4, **budget.limits())._asdict()
        except ValueError as err:
            sizes = {"refused": str(err)}
        result["pallas_multi_block_sizes"] = {**sizes, "budget": budget.source}
    runs = [(solver, precision) for precision in precisions for solver in solvers]
    for k, (solver, precision) in enumerate(runs):
        _throughput_of(solver, precision, robot, config, settings, args,
                       start + share_deadline(args.budget_s, k, len(runs)), result, report)
    qp64 = _accuracy_by_precision(precisions, robot, config, settings, args.accuracy_qps,
                                  result, report)
    print("PIQP on one CPU core ...", flush=True)
    result["piqp_one_core"] = piqp_time_one_core(qp64)
    print(f"  median {result['piqp_one_core']['median_ms']:.3f} ms per QP", flush=True)
    result["total_s"] = time.perf_counter() - start
    print("\n".join(report()))
    return 0


THROUGHPUT_SHARE = 0.8  # of budget_s; the rest for the accuracy runs and PIQP's timing


def share_deadline(budget_s: float, k: int, runs: int) -> float:
    """Seconds from the start by which run k of `runs` (a solver at a precision) must have
    started its last batch: each run's equal share of THROUGHPUT_SHARE · budget_s, what one
    leaves passed on to the next, so that one slow solver cannot take the others' rows."""
    return THROUGHPUT_SHARE * budget_s * (k + 1) / runs


def _checked_solvers(args: QPBenchArgs, on_gpu: bool) -> tuple[list[str], list[str]]:
    """The solvers and matmul precisions asked for, each checked (bench.cli.Refusal, one line:
    an unknown solver, a kernel without a GPU, an unknown precision)."""
    solvers = args.solvers.split(",")
    for solver in solvers:
        if solver not in SOLVERS:
            raise bench_cli.Refusal(f"unknown solver {solver!r}; allowed: {', '.join(SOLVERS)}")
        if solver in KERNELS and not on_gpu:
            raise bench_cli.Refusal(f"solver {solver!r} needs a GPU "
                                    "(the kernel lowers through Triton)")
    try:
        precisions = [check_precision(p) for p in args.precisions.split(",")]
    except ValueError as err:
        raise bench_cli.Refusal(f"precisions: {err}") from None
    return solvers, precisions


def _throughput_of(solver: str, precision: str, robot, config, settings, args: QPBenchArgs,
                   deadline: float, result: dict, report) -> None:
    """One solver's throughput rows at one precision into result["throughput"] (report()
    after each row). A kernel that fails to lower marks its remaining batches skipped, with
    the reason, and costs the others nothing."""
    key = solver if precision == "highest" else f"{solver}, {precision} precision"
    print(f"throughput, ADMM linear solver '{key}':", flush=True)
    s = dataclasses.replace(settings, matmul_precision=precision,
                            linear_solver="cholesky" if solver == "cholesky" else "inverse")
    sizes = (list(args.batches) if solver != "cholesky" else
             [b for b in args.batches if b in args.cholesky_batches])

    def on_row(rows):
        result["throughput"][key] = rows
        report()

    try:
        throughput(robot, config, s, sizes, args.repeats, args.input_sets, deadline,
                   on_row, kernel=solver if solver in KERNELS else None)
    except Exception as err:  # noqa: BLE001 -- a kernel that fails to lower must not cost the rest
        if solver not in KERNELS:
            raise
        reason = f"failed: {type(err).__name__}: {str(err).splitlines()[0][:300]}"
        print(f"  {solver} {reason}", flush=True)
        done = result["throughput"].get(key, [])
        result["throughput"][key] = done + [
            {"batch": b, "skipped": reason} for b in sizes[len(done):]]
        report()


def _accuracy_by_precision(precisions: list[str], robot, config, settings, count: int,
                           result: dict, report):
    """The cold float32 ADMM against float64 PIQP on `count` QPs, at each precision, into
    result["accuracy_by_precision"]; returns the last run's float64 QPs (for PIQP's timing)."""
    result["accuracy_by_precision"] = {}
    qp64 = None
    for precision in precisions:
        print(f"accuracy: float32 ADMM (cold, {precision} matmul precision) against float64 "
              f"PIQP ...", flush=True)
        acc = accuracy(robot, config, dataclasses.replace(settings, matmul_precision=precision),
                       count)
        qp64 = acc.pop("piqp_qps")
        result["accuracy_by_precision"][precision] = acc
        report()
        print(f"  median rel err {acc['median_rel_err']:.2e}, p95 {acc['p95_rel_err']:.2e}, "
              f"max violation {acc['max_violation_N']:.3f} N; warm start {acc['warm_start']}",
              flush=True)
    return qp64


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
