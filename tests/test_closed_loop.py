"""The closed-loop solver study (rlmpc_jax.bench.closed_loop): the QPs it rebuilds are the ones
the env solved, and on them a long ADMM matches PIQP within the open-loop bounds."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import qp
from rlmpc_jax.bench import closed_loop as cl

ENVS, STEPS = 2, 4


@pytest.fixture(scope="module")
def recorded():
    """A short rollout of the running task with its committed policy, the QP of every env solve
    captured from inside env.step (a spy around the env's own solver, which it still calls), and
    the QPs rebuilt from the recorded inputs."""
    env, policy = cl.make_env("running")
    captured = []
    env_solver = env._solver

    def spy(problem, warm):
        jax.debug.callback(lambda *a: captured.append([np.asarray(v) for v in a]), *problem)
        return env_solver.solve(problem, warm)

    robot = env._onboard  # the robot's step holds the solver the env's MPC tick calls
    env._onboard = robot._replace(solver=env_solver._replace(solve=spy))  # traced by record()
    rec = cl.record(env, lambda obs: policy.forward(obs, jnp), ENVS, STEPS, seed=3, chunk=STEPS)
    jax.effects_barrier()
    env._onboard = robot
    problems = cl.build_qps(env, rec.inputs)
    return env, rec, problems, captured


def _flat(problems):
    T, E = problems.g.shape[:2]
    return [np.asarray(a).reshape((T * E,) + a.shape[2:])
            for a in (problems.H, problems.g, problems.l, problems.u)]


def test_rebuilt_qps_are_the_ones_the_env_solved(recorded):
    env, rec, problems, captured = recorded
    assert len(captured) == ENVS * STEPS
    assert rec.counted.all(), "the short rollout should not fall"
    H, g, l, u = _flat(problems)
    C = np.asarray(problems.C)
    g_scale = np.abs(g).max()
    for H_env, g_env, C_env, l_env, u_env in captured:
        # The callbacks may arrive in any order: match each env QP to its rebuilt twin by g.
        i = int(np.argmin(np.abs(g - g_env).max(axis=1)))
        np.testing.assert_allclose(g[i], g_env, rtol=0, atol=1e-5 * g_scale)
        np.testing.assert_allclose(H[i], H_env, rtol=0, atol=1e-5 * np.abs(H_env).max())
        np.testing.assert_array_equal(C, C_env)
        np.testing.assert_array_equal(l[i], l_env)
        np.testing.assert_array_equal(u[i], u_env)
    # Distinct QPs: a rebuild that returned one QP for all would match by chance otherwise.
    assert np.abs(g[0] - g[-1]).max() > 1e-2 * g_scale
    # The env's own solve (its ADMM settings, its recorded warm start shifted by one MPC step as
    # its solver does) on the rebuilt QPs gives the env's solutions.
    horizon = env.controller.mpc.horizon
    out = cl.replay(problems, qp.shift_warm_start(rec.inputs.ctrl.warm_start, horizon),
                    env._settings, [], horizon)
    np.testing.assert_allclose(out["env_replay"], rec.env_solution, rtol=0, atol=1e-3)


def test_rebuild_is_sensitive_to_its_inputs(recorded):
    """Negative controls: the rebuilt QP changes with the action and with the command, so the
    equality above is not a property of any QP of this shape."""
    env, rec, problems, _ = recorded
    one = jax.tree_util.tree_map(lambda a: a[1, 0], rec.inputs)
    base = cl.build_step_qp(env.robot, env.controller, one)
    np.testing.assert_allclose(base.g, problems.g[1, 0], rtol=0, atol=1e-5 * np.abs(base.g).max())
    no_action = one._replace(action=jax.tree_util.tree_map(jnp.zeros_like, one.action))
    other_cmd = one._replace(
        command=one.command._replace(vel_heading=one.command.vel_heading + 0.5))
    for changed in (no_action, other_cmd):
        g = cl.build_step_qp(env.robot, env.controller, changed).g
        assert np.abs(np.asarray(g) - np.asarray(base.g)).max() > 1e-3 * np.abs(base.g).max()


def test_long_admm_matches_piqp_within_open_loop_bounds(recorded):
    _, rec, problems, _ = recorded
    ref, failures, _ = cl.piqp_reference(problems, rec.counted)
    assert failures == 0
    settings = qp.ADMMSettings()
    long_run = cl.replay(problems, rec.inputs.ctrl.warm_start, settings, [300], 10)
    short_run = cl.replay(problems, rec.inputs.ctrl.warm_start, settings, [3], 10)
    mask = rec.counted
    for mode in ("cold", "warm", "shifted"):
        stats = cl.summarise(*cl.errors(problems, long_run[f"{mode}_300"], ref, mask))
        assert stats["median_rel_err"] <= cl.BOUNDS["median_rel_err"], (mode, stats)
        assert stats["p95_rel_err"] <= cl.BOUNDS["p95_rel_err"], (mode, stats)
        assert stats["max_violation_N"] <= cl.BOUNDS["max_violation_N"], (mode, stats)
        assert stats["within_open_loop_bounds"]
    # The bounds discriminate: 3 iterations from zeros are far from PIQP on the same QPs.
    short = cl.summarise(*cl.errors(problems, short_run["cold_3"], ref, mask))
    assert short["median_rel_err"] > cl.BOUNDS["median_rel_err"]
    assert not short["within_open_loop_bounds"]


def test_shift_drops_the_first_step_and_repeats_the_last():
    horizon = 3
    x = jnp.arange(12 * horizon, dtype=jnp.float32)
    z = jnp.arange(20 * horizon, dtype=jnp.float32)
    shifted = qp.shift_warm_start(qp.ADMMWarmStart(x, z, -z), horizon)
    np.testing.assert_array_equal(shifted.x, np.concatenate([x[12:], x[24:]]))
    np.testing.assert_array_equal(shifted.z, np.concatenate([z[20:], z[40:]]))
    np.testing.assert_array_equal(shifted.y, -np.concatenate([z[20:], z[40:]]))
    batched = qp.shift_warm_start(qp.ADMMWarmStart(x[None].repeat(2, 0), z[None].repeat(2, 0),
                                                   z[None].repeat(2, 0)), horizon)
    np.testing.assert_array_equal(batched.x[1], shifted.x)
