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

A journal (`run_specs(..., journal=path)`, a JSON-lines file beside the outputs) keeps every
finished run's row as it comes, flushed to disk: a run killed at 95 % keeps its 95 %, and the
same command run again takes the journal's rows (same argv, same case, same code revision) and
runs only the rest. Runs that keep their time series, and runs that failed, are always run
again (the journal holds rows only). The caller removes the journal once its results are written.
"""
from __future__ import annotations

import concurrent.futures as futures
import contextlib
import json
import multiprocessing
import os
import pathlib
import sys
import time
import traceback

from rlmpc_jax import files
from rlmpc_jax.experiments import scenarios

# What a signal leaves of a command that runs its runs here (signals.stops_cleanly).
KEPT_ON_SIGNAL = ("every finished run is kept in the runs journal beside out= (no worker left "
                  "running); the same command runs only the rest")


@contextlib.contextmanager
def worker_pool(jobs: int, initializer, initargs=()):
    """A spawn-context process pool (never fork a process that holds JAX) whose workers do not
    outlive the block: a signal (signals.Interrupted) or any error in the parent terminates them
    and cancels what has not started, instead of leaving them running for minutes."""
    context = multiprocessing.get_context("spawn")
    pool = futures.ProcessPoolExecutor(max_workers=jobs, mp_context=context,
                                       initializer=initializer, initargs=initargs)
    try:
        yield pool
    except BaseException:
        for process in list(getattr(pool, "_processes", {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def worker_init(estimator: str = "truth"):
    """A worker process's set-up: JAX on the CPU (unless told otherwise), one BLAS thread, the
    CPU client's calls inline for runs on the true state (`deploy.loop.run_calls_inline`)."""
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    for key in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(key, "1")
    from rlmpc_jax.deploy.loop import run_calls_inline

    run_calls_inline(estimator)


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


def _spec_key(spec) -> str:
    return json.dumps([spec.scenario, spec.case, spec.controller, spec.robot, spec.seed,
                       list(spec.argv)])


class Journal:
    """The finished runs of one command, one JSON line each, after a header line naming the
    code revision; rows of another revision are not reused (the file is started afresh)."""

    def __init__(self, path, revision: str):
        self.path, self.revision = pathlib.Path(path), revision
        self.rows: dict = {}
        lines, text = [], ""
        if self.path.exists():
            text = self.path.read_text(errors="replace")
            lines = text.splitlines()
        header = _json_line(lines[0]) if lines else None
        if header is not None and header.get("revision") == revision:
            for line in lines[1:]:
                item = _json_line(line)  # a line cut off by a kill is skipped
                if item is not None and "key" in item and "row" in item:
                    self.rows[item["key"]] = item["row"]
            if not text.endswith("\n"):  # a cut-off last line: rewritten without it
                items = [header] + [{"key": k, "row": r} for k, r in self.rows.items()]
                files.write_atomic(self.path, "".join(json.dumps(item, default=float) + "\n"
                                                      for item in items))
            return
        if lines:
            print(f"note: {self.path} is of another code revision "
                  f"({(header or {}).get('revision')!r}, here {revision!r}): not reused",
                  file=sys.stderr)
        self._write("w", {"revision": revision})

    def _write(self, mode: str, item: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, mode) as f:
            f.write(json.dumps(item, default=float) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def add(self, spec, row: dict) -> None:
        self._write("a", {"key": _spec_key(spec), "row": row})

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)


def _json_line(line: str):
    try:
        item = json.loads(line)
    except ValueError:
        return None
    return item if isinstance(item, dict) else None


def run_specs(specs: list, jobs: int = 1, label: str = "runs",
              journal: Journal | None = None) -> list:
    """[(row, series or None)] for `specs`, in their order; jobs > 1 runs them in a process pool.
    journal: rows already in it are taken from it, every new one is added as it finishes."""
    if not specs:
        return []
    results = [None] * len(specs)
    todo = list(range(len(specs)))
    if journal is not None:
        for i, spec in enumerate(specs):
            row = journal.rows.get(_spec_key(spec))  # an error row is run again
            if (row is not None and not spec.keep_series
                    and not str(row.get("status", "")).startswith("error")):
                results[i] = (row, None)
        todo = [i for i in todo if results[i] is None]
        if len(todo) < len(specs):
            print(f"{label}: {len(specs) - len(todo)} of {len(specs)} runs taken from "
                  f"{journal.path}", file=sys.stderr, flush=True)
    progress = Progress(len(todo), sum(specs[i].sim_s for i in todo), label)
    order = sorted(todo, key=lambda i: -specs[i].sim_s)

    def finished(i, result):
        results[i] = result
        if journal is not None:
            journal.add(specs[i], result[0])
        progress.update(specs[i])

    if jobs <= 1:
        for i in order:
            finished(i, execute_safely(specs[i]))
        return results
    estimators = {dict(spec.settings).get("estimator", "truth") for spec in specs}
    estimator = estimators.pop() if len(estimators) == 1 else "mixed"  # inline for truth only
    with worker_pool(jobs, worker_init, (estimator,)) as pool:
        pending = {pool.submit(execute_safely, specs[i]): i for i in order}
        for future in futures.as_completed(pending):
            finished(pending[future], future.result())
    return results
