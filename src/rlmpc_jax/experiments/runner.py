"""Execute scenario runs (`scenarios.RunSpec`) in this process or in a pool of N processes.

`jobs=N` starts N worker processes (spawned, JAX on the CPU, one BLAS thread each); each compiles
the controller once per configuration and runs its share of the deployments. The longest runs go
first, so that the pool drains evenly. The rows come back in the order of the specs whatever the
number of jobs, and a seed's run does not depend on which process ran it: the workers keep the
parent's XLA flags (XLA's CPU matrix products with one intra-op thread round differently from the
default thread pool, which moved a 10-s run's mean speed by ~1e-3 between jobs=1 and jobs=2), so
`python -m rlmpc_jax.deploy <a row's argv>` replays a row exactly on the machine that made it.
A run that raises becomes a row with status "error: ..." and the others go on. Progress (stderr):
runs done, simulated seconds done, elapsed time and the ETA from the simulated seconds still to
run.
"""
from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import os
import sys
import time
import traceback

from rlmpc_jax.experiments import scenarios


def worker_init():
    """A worker process's set-up: JAX on the CPU (unless told otherwise), one BLAS thread."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    for key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(key, "1")


def execute_safely(spec: scenarios.RunSpec):
    """scenarios.execute, with a failure turned into an error row (one line, the run's argv
    kept)."""
    try:
        return scenarios.execute(spec)
    except Exception as err:  # noqa: BLE001  one bad run must not lose the others
        last = traceback.format_exception_only(type(err), err)[-1].strip()
        row = {"robot": spec.robot, "controller": spec.controller, "seed": spec.seed,
               "case": spec.case, "argv": list(spec.argv), "status": f"error: {last}",
               "success": False}
        return row, None


class Progress:
    """One line per finished run on a terminal (overwritten), else every ~5 % and at the end."""

    def __init__(self, total_runs: int, total_sim_s: float, label: str, stream=sys.stderr):
        self.total_runs, self.total_sim = total_runs, max(total_sim_s, 1e-9)
        self.label, self.stream = label, stream
        self.done_runs, self.done_sim = 0, 0.0
        self.start = time.perf_counter()
        self.tty = stream.isatty()
        self.next_report = 0.0

    def update(self, spec):
        self.done_runs += 1
        self.done_sim += spec.sim_s
        frac = self.done_sim / self.total_sim
        if not self.tty and frac < self.next_report and self.done_runs < self.total_runs:
            return
        self.next_report = frac + 0.05
        elapsed = time.perf_counter() - self.start
        eta = (elapsed * (self.total_sim - self.done_sim) / self.done_sim if self.done_sim
               else float("nan"))
        bar = "#" * int(30 * frac)
        line = (f"{self.label} [{bar:<30s}] {self.done_runs}/{self.total_runs} runs, "
                f"{self.done_sim:.0f}/{self.total_sim:.0f} s simulated, {elapsed:.0f} s elapsed, "
                f"ETA {eta:.0f} s")
        self.stream.write(("\r" + line) if self.tty else line + "\n")
        if self.tty and self.done_runs == self.total_runs:
            self.stream.write("\n")
        self.stream.flush()


def run_specs(specs: list, jobs: int = 1, label: str = "runs") -> list:
    """[(row, series or None)] for `specs`, in their order; jobs > 1 runs them in a process pool."""
    if not specs:
        return []
    progress = Progress(len(specs), sum(s.sim_s for s in specs), label)
    order = sorted(range(len(specs)), key=lambda i: -specs[i].sim_s)
    results = [None] * len(specs)
    if jobs <= 1:
        for i in order:
            results[i] = execute_safely(specs[i])
            progress.update(specs[i])
        return results
    context = multiprocessing.get_context("spawn")  # never fork a process that holds JAX
    with futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                     initializer=worker_init) as pool:
        pending = {pool.submit(execute_safely, specs[i]): i for i in order}
        for future in futures.as_completed(pending):
            i = pending[future]
            results[i] = future.result()
            progress.update(specs[i])
    return results
