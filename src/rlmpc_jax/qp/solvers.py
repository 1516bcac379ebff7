"""QP solvers as objects the controller is given (the MPC never names a back end).

A solver has its own state, carried by the caller between MPC steps (the ADMM's warm start;
nothing for PIQP), and two functions:

    state = solver.init(num_variables, num_constraints, dtype)
    x, state = solver.solve(problem, solver.shift(state, horizon))   # jittable; x (n,)

`shift` moves the state on by one MPC step before the next solve (`controller.mpc_update`).

`admm_solver()` is the batched GPU back end of training, `piqp_solver()` the CPU loop's reference.
"""
from __future__ import annotations

import time
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax.qp.admm import ADMMSettings, ADMMWarmStart, shift_warm_start, solve_admm
from rlmpc_jax.qp.dense import DenseQP
from rlmpc_jax.qp.piqp_backend import solve_piqp


def _unchanged(state, horizon: int):
    return state


class QPSolver(NamedTuple):
    """A QP back end.

    Fields:
      name: "admm" or "piqp".
      init: (num_variables, num_constraints, dtype) -> the solver's initial state (a pytree).
      solve: (DenseQP, state) -> ((n,) solution, next state); traceable under jit and vmap.
      shift: (state, horizon) -> the state moved on by one MPC step, what the next step's solve
        starts from (ADMM: `shift_warm_start`; default: unchanged).
      settings: the back end's settings (ADMM: its ADMMSettings), or None.
    """

    name: str
    init: Callable[[int, int, Any], Any]
    solve: Callable[[DenseQP, Any], tuple[jax.Array, Any]]
    shift: Callable[[Any, int], Any] = _unchanged
    settings: Any = None


class PIQPState(NamedTuple):
    """PIQP solves every QP from scratch: its state is empty."""


def admm_solver(settings: ADMMSettings | None = None) -> QPSolver:
    """The batched GPU back end: fixed-iteration ADMM warm-started from the last solution
    shifted by one MPC step (its state: ADMMWarmStart, zeros at the start). settings: None =
    ADMMSettings() (the MPC's own is `controller.MPC_ADMM`)."""

    def init(n: int, m: int, dtype) -> ADMMWarmStart:
        return ADMMWarmStart(jnp.zeros(n, dtype), jnp.zeros(m, dtype), jnp.zeros(m, dtype))

    def solve(problem: DenseQP, warm: ADMMWarmStart):
        x, info = solve_admm(problem, warm_start=warm, settings=settings)
        return x, info.warm_start

    return QPSolver("admm", init, solve, shift_warm_start, settings or ADMMSettings())


def piqp_solver(timings: list | None = None) -> QPSolver:
    """The CPU back end: PIQP (float64) called from inside jit through `jax.pure_callback`.

    A solve PIQP cannot finish raises `PIQPError` in the caller. If `timings` is a list, the wall
    time of each PIQP solve (s) is appended to it.
    """

    def host_solve(H, g, C, l, u):
        start = time.perf_counter()
        x = solve_piqp(DenseQP(H, g, C, l, u))
        if timings is not None:
            timings.append(time.perf_counter() - start)
        return x.astype(np.asarray(g).dtype)

    def init(n: int, m: int, dtype) -> PIQPState:
        return PIQPState()

    def solve(problem: DenseQP, state: PIQPState):
        out = jax.ShapeDtypeStruct(problem.g.shape, problem.g.dtype)
        x = jax.pure_callback(host_solve, out, *problem, vmap_method="sequential")
        return x, state

    return QPSolver("piqp", init, solve)
