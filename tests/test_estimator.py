"""The estimators (rlmpc_jax.estimator): the filter for uneven ground against the truth."""
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import deploy, envs, estimator, robots

ROOT = pathlib.Path(__file__).resolve().parents[1]
ARGS = dict(robot="a1", gait="trot", vx=0.3, swing_height=0.08, ground_from_stance_feet=True,
            progress=False)


def _errors(series):
    """(world height RMSE (m), world velocity RMSE (m/s), height error at the end (m))."""
    dz = series["estimated_pos"][:, 2] - series["base_pos"][:, 2]
    dv = np.linalg.norm(series["estimated_vel"] - series["base_vel_world"], axis=1)
    return float(np.sqrt(np.mean(dz ** 2))), float(np.sqrt(np.mean(dv ** 2))), float(dz[-1])


def test_the_uneven_filter_reads_the_contact_sensors_and_the_flat_one_the_plan():
    """kalman_uneven takes its stances from the foot contact sensors (the same readings with the
    feet found or not give different states); kalman takes them from the gait and ignores the
    sensors' contacts."""
    robot = robots.get("a1")
    start = estimator.truth(jnp.r_[0.0, 0.0, robot.nominal_height, 1.0, 0.0, 0.0, 0.0,
                                   robot.nominal_q], jnp.zeros(18))
    sensors = jnp.r_[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 9.81,
                     robot.nominal_q, jnp.zeros(12)].astype(jnp.float32)
    phase = jnp.asarray(0.1, jnp.float32)
    for name, differs in (("kalman_uneven", True), ("kalman", False)):
        est = estimator.make(name, robot, "trot", 0.001)
        state = est.init(start)
        # Let the velocity drift so that a stance foot's row has something to correct.
        state = state._replace(filter=state.filter._replace(x=state.filter.x.at[3].set(0.2)))
        on = est.update(state, sensors, phase, jnp.ones(4, jnp.float32))
        off = est.update(state, sensors, phase, jnp.zeros(4, jnp.float32))
        gap = float(jnp.abs(on.filter.x - off.filter.x).max())
        assert (gap > 1e-4) == differs, (name, gap)


def test_the_flat_filter_is_refused_off_flat_ground_and_the_uneven_one_is_not():
    with pytest.raises(ValueError, match="allowed: flat ground, or estimator=kalman_uneven"):
        deploy.DeployArgs(terrain="stairs", estimator="kalman")
    with pytest.raises(ValueError, match="estimator=kalman_uneven"):
        envs.make("stairs", estimator="kalman")
    deploy.DeployArgs(terrain="stairs", estimator="kalman_uneven")
    env = envs.make("stairs", estimator="kalman_uneven")
    # The stairs task's env steps on it (what `train task=stairs env.estimator=kalman_uneven`
    # compiles): the filter's state rides in the episode state.
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    out = jax.eval_shape(env.step, state, jnp.zeros(env.action_size))
    assert out.info["episode"].estimator.filter.x.shape == (18,)


def test_the_flat_filters_on_flat_ground():
    """Trotting 6 s on flat ground in the CPU loop. The flat filter: no vertical-velocity bias
    (its old velocity rows, a stance foot held still while MuJoCo's foot sinks and comes back up,
    gave -5 cm/s: mean v_z error -0.050 m/s, velocity RMSE 0.066 m/s over 10 s; without them
    -0.001 and 0.009) and the height pinned by the floor. The uneven filter, with no floor to
    measure, keeps the velocity within 3 cm/s and lets the height drift slowly (measured: 0.013-
    0.017 m/s over 20 s; height drift about -6 mm/s)."""
    results, vz_bias = {}, {}
    for name in ("kalman", "kalman_uneven"):
        summary, series = deploy.run(deploy.DeployArgs(duration=6.0, estimator=name, **ARGS))
        assert not summary["fell"]
        results[name] = _errors(series)
        late = series["time"] > 1.0
        vz_bias[name] = float(np.mean(series["estimated_vel"][late, 2]
                                      - series["base_vel_world"][late, 2]))
    (flat_z, flat_v, _), (_, v_rmse, z_end) = results["kalman"], results["kalman_uneven"]
    assert flat_z < 0.01  # the floor pins the height
    assert abs(vz_bias["kalman"]) < 0.01 and flat_v < 0.03, (vz_bias, results)
    assert v_rmse < 0.03, results
    assert abs(z_end) < 0.06, results  # 6 s at the measured drift: about 4 cm


def test_the_uneven_filter_on_the_13cm_stairs_with_the_policy():
    """The stairs policy climbs the 13 cm stairs on the uneven filter's estimate (it falls on
    the planned-contact filter without the floor): it reaches the top step, with the velocity
    estimate within the 0.1 m/s the terrain issue asks and the height within 10 cm of the truth
    (leg odometry: the world height is not observable; measured 4.2 cm RMSE over 20 s)."""
    from rlmpc_jax.experiments import scenarios

    _, top_x = scenarios.stairs_terrain()
    summary, series = deploy.run(deploy.DeployArgs(
        duration=12.0, terrain="stairs", step_height=0.13, estimator="kalman_uneven",
        policy=str(ROOT / "policies/a1_stairs.npz"), **ARGS))
    assert not summary["fell"]
    assert series["base_pos"][:, 0].max() >= top_x
    z_rmse, v_rmse, _ = _errors(series)
    assert v_rmse < 0.1 and z_rmse < 0.1, (z_rmse, v_rmse)


def test_uneven_filter_in_mjx_follows_the_cpu_loop(mjx_trot):
    """env.estimator=kalman_uneven (the contact sensors read in MJX as in the CPU loop): trotting
    at 1 m/s for 3 s on flat ground, the velocity estimate at the policy's ticks is within
    3 cm/s of the truth in MJX and in the CPU loop, and the robot keeps the same speed.

    Measured: MJX 0.005 m/s, CPU loop 0.014 m/s (mostly vertical: MuJoCo C's feet sink and come
    back up more than MJX's); with every foot read as touching, MJX's error is 0.37 m/s. With no
    foot read as touching it is still 0.005 m/s: over 3 s the exact IMU alone keeps the
    velocity (the legs carry the height and bound the drift over longer runs, the CPU-loop
    tests above)."""
    vx, done, vel_err, _ = (np.asarray(a) for a in mjx_trot("kalman_uneven", 3.0))
    assert not done.any()
    late = slice(int(1.0 / 0.03), None)
    mjx_rmse = float(np.sqrt(np.mean(np.sum(vel_err[late] ** 2, axis=1))))
    summary, series = deploy.run(deploy.DeployArgs(robot="a1", gait="trot", vx=1.0, ramp_s=0.0,
                                                   duration=3.0, estimator="kalman_uneven",
                                                   progress=False))
    t = series["time"]
    ticks = np.arange(29, len(t), 30)  # the state after each policy step, as MJX's
    ticks = ticks[t[ticks] > 1.0]
    cpu_err = series["estimated_vel"][ticks] - series["base_vel_world"][ticks]
    cpu_rmse = float(np.sqrt(np.mean(np.sum(cpu_err ** 2, axis=1))))
    assert not summary["fell"]
    print(f"velocity estimate RMSE: MJX {mjx_rmse:.4f} m/s, CPU loop {cpu_rmse:.4f} m/s")
    assert mjx_rmse < 0.03 and cpu_rmse < 0.03, (mjx_rmse, cpu_rmse)
    assert abs(vx[late].mean() - summary["mean_vx_body"]) < 0.06


def _random_covariance(rng, n=18):
    a = rng.standard_normal((n, n)) * 0.01
    return a @ a.T + 1e-4 * np.eye(n)


@pytest.mark.parametrize("name", ["kalman", "kalman_uneven"])
def test_the_filter_correction_is_the_dense_sequential_and_the_batch_update(name):
    """`measurement_update` (the rows as differences of columns) against two independent ones:
    the dense sequential scalar updates (P h, h·P h, h·x as matrix products) bit for bit in
    float32, and the batch update K = P Hᵀ (H P Hᵀ + R)⁻¹ of all rows at once, the same
    estimate for a diagonal R, in float64 to 1e-9. A swapped index or sign fails both."""
    rows = estimator.measurement_rows(estimator.FILTERS[name])
    assert rows.shape == ((16, 18) if name == "kalman" else (12, 18))
    rng = np.random.default_rng(0)

    def dense(x, P, y, r):
        H = jnp.asarray(rows, x.dtype)

        def update(i, carry):
            x, P = carry
            Ph = P @ H[i]
            gain = Ph / (H[i] @ Ph + r[i])
            return x + gain * (y[i] - H[i] @ x), P - jnp.outer(gain, Ph)
        return jax.lax.fori_loop(0, H.shape[0], update, (x, P))

    sparse = jax.jit(lambda x, P, y, r: estimator.measurement_update(x, P, rows, y, r))
    for _ in range(5):
        x, P = rng.standard_normal(18), _random_covariance(rng)
        y, r = rng.standard_normal(len(rows)), rng.uniform(1e-6, 1e-2, len(rows))
        f32 = [jnp.asarray(v, jnp.float32) for v in (x, P, y, r)]
        for got, want in zip(sparse(*f32), jax.jit(dense)(*f32)):
            np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
        with jax.enable_x64(True):
            f64 = [jnp.asarray(v, jnp.float64) for v in (x, P, y, r)]
            x1, P1 = sparse(*f64)
            S = rows @ P @ rows.T + np.diag(r)
            K = P @ rows.T @ np.linalg.inv(S)
            np.testing.assert_allclose(np.asarray(x1), x + K @ (y - rows @ x), atol=1e-9)
            np.testing.assert_allclose(np.asarray(P1), P - K @ rows @ P, atol=1e-9)
