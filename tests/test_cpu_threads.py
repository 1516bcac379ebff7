"""The CPU hang of independent ADMM solves in one jit (rlmpc_jax/__init__.py: XLA's CPU client on
one intra-op thread; docs/solver_accuracy.md, "A CPU hang")."""
import concurrent.futures as futures
import multiprocessing
import os
import subprocess
import sys

import pytest

from rlmpc_jax.experiments import runner

# Four independent batched solves of 8 QPs of 120 variables (the MPC's size) in one jit, called
# 30 times: with XLA's CPU pool at its default 2 threads on the 2-core development machine (the
# package before NPROC=1) this never returned (5 runs of 5: stuck at the first or second call,
# both pool threads waiting in jaxlib's batched Cholesky; a call takes ~0.1 s). Smaller cases
# hang rarely (3 solves of 4 QPs of 60 variables returned once, hung once; 12-24 variables never:
# the kernel runs inline).
HANG_CASE = """
import numpy as np, jax, jax.numpy as jnp
from rlmpc_jax import qp
rng = np.random.default_rng(0)
def make(batch=8, n=120, m=140):
    a = rng.normal(size=(batch, n, n))
    return qp.DenseQP(jnp.asarray(a @ a.transpose(0, 2, 1) / n + np.eye(n), jnp.float32),
                      jnp.asarray(rng.normal(size=(batch, n)), jnp.float32),
                      jnp.asarray(rng.normal(size=(m, n)), jnp.float32),
                      -jnp.ones((batch, m), jnp.float32), jnp.ones((batch, m), jnp.float32))
qps = [make() for _ in range(4)]
solve = jax.jit(lambda qps: [qp.solve_admm(q, iters=5)[0] for q in qps])
for _ in range(30):
    out = jax.block_until_ready(solve(qps))
print("returned", all(bool(np.isfinite(np.asarray(x)).all()) for x in out))
"""

# The XLA CPU pool's threads in a fresh process, after a batched Cholesky.
POOL_THREADS = """
import os, jax, jax.numpy as jnp
jax.jit(jnp.linalg.cholesky)(jnp.eye(3)[None].repeat(4, 0)).block_until_ready()
names = [open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task")]
print(os.environ.get("NPROC"), names.count("tf_XLAEigen"))
"""


def _clean_env():
    """This process's environment without the thread settings a fresh shell would not have."""
    return {k: v for k, v in os.environ.items()
            if k not in ("NPROC", "OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}


def _python(code: str, timeout: float) -> str:
    try:
        done = subprocess.run([sys.executable, "-c", code], env=_clean_env(), timeout=timeout,
                              capture_output=True, text=True)
    except subprocess.TimeoutExpired:
        raise AssertionError(f"no answer in {timeout:.0f} s: the CPU hang is back") from None
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout.strip().splitlines()[-1]


def test_a_jit_of_independent_admm_solves_returns():
    """The case that hung returns, in a process without NPROC or OPENBLAS_NUM_THREADS set."""
    assert _python("import rlmpc_jax\n" + HANG_CASE, timeout=400) == "returned True"


def test_one_xla_cpu_thread_in_entry_points_and_workers(monkeypatch):
    """A fresh process that imports an entry point (as `python -m rlmpc_jax.deploy` does) and an
    experiment worker (runner.worker_init, spawned) run XLA's CPU client on one thread; a
    process that never imports the package has the machine's count (2 here)."""
    assert _python("import rlmpc_jax.deploy\n" + POOL_THREADS, timeout=200) == "1 1"
    monkeypatch.delenv("NPROC", raising=False)  # the worker gets it from the package, not us
    context = multiprocessing.get_context("spawn")
    with futures.ProcessPoolExecutor(1, mp_context=context,
                                     initializer=runner.worker_init) as pool:
        assert pool.submit(os.getenv, "NPROC").result(timeout=200) == "1"
    bare = _python(POOL_THREADS, timeout=200).split()
    assert bare[0] == "None" and int(bare[1]) == min(os.cpu_count(), len(os.sched_getaffinity(0)))


# The ideal robot's step between ticks (`Loop.sense_act`), 300 calls in a fresh process after
# `run_calls_inline(estimator)`: whether it turned the CPU client's calls inline, the context
# switches of every thread a call, and a hash of the torques.
INLINE_CASE = """
import hashlib, os, sys
import numpy as np
from rlmpc_jax.deploy.loop import Loop, run_calls_inline
print(run_calls_inline(sys.argv[1]))
from rlmpc_jax import controller as ctl, onboard, robots
robot = robots.get("a1")
qpos0 = np.r_[0, 0, robot.nominal_height, 1, 0, 0, 0, robot.nominal_q].astype(np.float32)
loop = Loop(robot, ctl.ControllerConfig(gait="trot"), "truth", "piqp", qpos0, [])
packed = loop.initial(qpos0, 0.0)
parts = loop.readings_parts(np.r_[qpos0, np.zeros(onboard.READINGS_SIZE - 19)])
command, action = np.array([1, 0, 0, 0.3], np.float32), np.zeros(ctl.ACTION_SIZE, np.float32)
def switches():
    total = 0
    for task in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{task}/status") as f:
            total += sum(int(l.split(":")[1]) for l in f if "ctxt_switches" in l)
    return total
tau = loop.sense_act(packed, parts, 3, command, action, False)[0]
start = switches()
for _ in range(300):
    loop.sense_act(packed, parts, 3, command, action, False)
print((switches() - start) / 300, hashlib.sha256(tau.tobytes()).hexdigest())
"""


@pytest.mark.skipif(not os.path.exists("/proc/self/task"), reason="counts switches in /proc")
def test_the_cpu_loop_on_the_true_state_runs_its_calls_inline_with_the_same_numbers():
    """deploy.loop.run_calls_inline: with the true state the CPU client runs the loop's calls in
    the calling thread (no context switch a call, where asynchronous dispatch hands each to its
    worker thread and back); with a filter it leaves the default; the torques are the same."""
    runs = {}
    for estimator in ("truth", "kalman"):
        done = subprocess.run([sys.executable, "-c", INLINE_CASE, estimator], env=_clean_env(),
                              timeout=400, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        turned, line = done.stdout.strip().splitlines()[-2:]
        runs[estimator] = (turned, float(line.split()[0]), line.split()[1])
    assert runs["truth"][0] == "True" and runs["kalman"][0] == "False", runs
    assert runs["truth"][1] < 0.5 < 1.5 < runs["kalman"][1], runs
    assert runs["truth"][2] == runs["kalman"][2], runs
