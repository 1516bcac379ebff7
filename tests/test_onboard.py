"""The robot's step (rlmpc_jax.onboard) is one implementation: the MJX env's sim steps, replayed
through the CPU loop's jitted calls (deploy.Loop) on the readings the env's robot sensed, give the
same robot state, bit for bit, and the same torques to the last float32 bits.

On a CPU with fused multiply-adds (AVX2, AVX-512) the torques are not bit for bit: the same
functions compile into two XLA programs (the env's step, with MJX's physics, and the CPU loop's
call), and LLVM contracts a product and a sum into one FMA in one program and not in the other,
so the last operations of the leg control, a sum of terms of up to ~30 N m, round differently
(measured: at most 3.8e-6 N m, a few float32 ulp of the terms, with the states equal bit for bit
on the ideal robot and within 4.8e-7 on the twin, whose torque delay line holds them). With XLA
limited to an instruction set without FMA (`XLA_FLAGS=--xla_cpu_max_isa=SSE4_2`, in a process of
its own, as XLA reads its flags at start) both programs round alike and the torques and states
are equal bit for bit, on the ideal robot and on the twin: that is the test that the two loops
run one function. The loops' former differences were 10⁴-10⁵ times larger: the CPU loop's extra
estimator update at the start alone moved the first torques by 0.24 N m here."""
import os
import platform

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from rlmpc_jax import deploy, onboard, robots
from rlmpc_jax import twin as twin_lib
from rlmpc_jax.deploy.episode import _robot_step
from rlmpc_jax.envs import EnvConfig, QuadrupedEnv
from rlmpc_jax.envs.tasks import get_task

STEPS = 2  # policy steps: two MPC ticks and the leg control between them


class _FixedPilot:
    """A policy stand-in for the CPU loop: the env's action at every tick."""

    def __init__(self):
        self.action = self.last_normalised = np.zeros(18, np.float32)

    def __call__(self, frame_now) -> bool:
        return True


def _replay(env_config: EnvConfig, policy_tick: bool):
    """(env torques, CPU-loop torques) (STEPS · substeps, 12) and the robot states after them.
    policy_tick: the CPU loop runs a policy (its ticks sense, observe, then act); else the
    baseline's (the zero action; fused calls on the ideal robot)."""
    env = QuadrupedEnv(get_task("running"), "a1", env_config, trace_robot_step=True)
    substeps = env.controller.substeps
    state = jax.jit(env.reset)(jax.random.PRNGKey(3))
    start = np.asarray(state.info["robot_start"])
    qpos0 = np.asarray(state.pipeline_state.qpos)
    step = jax.jit(env.step)
    actions = np.asarray(jax.random.uniform(jax.random.PRNGKey(4), (STEPS, 18), jnp.float32,
                                            -0.5, 0.5)) * policy_tick
    traces, commands = [], []
    for k in range(STEPS):
        state = step(state, jnp.asarray(actions[k]))
        traces.append(np.asarray(state.info["robot_trace"]))
        commands.append(np.asarray(state.info["episode"].command))
    twin = twin_lib.get(env_config.twin)
    loop = deploy.Loop(robots.get("a1"), env.controller, env_config.estimator, "admm", qpos0, [],
                       twin)
    sensors0 = onboard.split_readings(start)[0].sensors  # a twin: the true start vector
    packed = loop.initial(qpos0, 0.0, sensors0)
    height = np.float32(robots.get("a1").nominal_height)
    env_tau, cpu_tau = [], []
    readings = loop.readings_parts(start)
    pilot = _FixedPilot() if policy_tick else None
    times = {"mpc": [], "policy": []}
    for k in range(STEPS):
        command = np.array([*commands[k], height], np.float32)
        if pilot is not None:
            pilot.action = (np.clip(actions[k], -1, 1) * env.action_bounds).astype(np.float32)
        for j in range(substeps):  # deploy's own call of a sim step
            tau, packed, _, _ = _robot_step(loop, packed, readings, j, command, pilot,
                                            np.zeros(4), 0.0, times)
            cpu_tau.append(tau)
            env_tau.append(traces[k][j, :12])
            readings = loop.readings_parts(traces[k][j, 12:])
    packed = loop.sense(packed, readings, -1)  # the env senses the last readings (no hold)
    episode = state.info["episode"]
    env_state = ravel_pytree(onboard.RobotState(episode.ctrl, episode.estimator,
                                                episode.plant))[0]
    return (np.array(env_tau), np.array(cpu_tau), np.asarray(env_state),
            np.asarray(loop.packing.flat(packed)))


CASES = [(EnvConfig(estimator="kalman"), True),
         (EnvConfig(estimator="kalman"), False),
         (EnvConfig(estimator="kalman", twin="realistic"), True)]
NO_FMA = "--xla_cpu_max_isa=SSE4_2"


def test_the_mjx_env_and_the_cpu_loop_run_one_robot_step_on_the_default_isa():
    """On this machine's own instruction set (FMA where it has one), the twin with a policy (the
    case of the largest difference): each sim step's torques within 1e-5 N m, the robot's state
    after two policy steps within 1e-6 (its torque line)."""
    env_tau, cpu_tau, env_state, cpu_state = _replay(*CASES[2])
    assert np.abs(env_tau).max() > 1.0  # the legs work: not a comparison of zeros
    np.testing.assert_allclose(cpu_tau, env_tau, rtol=0, atol=1e-5)
    np.testing.assert_allclose(cpu_state, env_state, rtol=0, atol=1e-6)


@pytest.mark.skipif(platform.machine() not in ("x86_64", "AMD64"),
                    reason="--xla_cpu_max_isa=SSE4_2 names an x86-64 instruction set")
def test_without_fma_the_mjx_env_and_the_cpu_loop_give_the_same_torques_bit_for_bit(
        in_own_process):
    """XLA without fused multiply-adds (`--xla_cpu_max_isa=SSE4_2`, this test in a process of
    its own): every sim step's torques and the robot's state after two policy steps equal bit
    for bit, on the ideal robot (the CPU loop's fused sense-and-act between ticks; at a tick
    sense, then act, as with a policy, or fused, as without) and on the twin (two calls a step),
    the Kalman filter reading the sensors."""
    if NO_FMA not in os.environ.get("XLA_FLAGS", ""):
        flags = f"{os.environ.get('XLA_FLAGS', '')} {NO_FMA}".strip()
        name = "test_without_fma_the_mjx_env_and_the_cpu_loop_give_the_same_torques_bit_for_bit"
        assert in_own_process(f"{__file__}::{name}", XLA_FLAGS=flags) == 1
        return
    for env_config, policy_tick in CASES:
        env_tau, cpu_tau, env_state, cpu_state = _replay(env_config, policy_tick)
        assert np.abs(env_tau).max() > 1.0  # the legs work: not a comparison of zeros
        np.testing.assert_array_equal(cpu_tau, env_tau)
        np.testing.assert_array_equal(cpu_state, env_state)
