"""The robot twin (rlmpc_jax.twin): drives, latency, the nominal model, sensors; both loops."""
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rlmpc_jax import deploy, envs, robots, twin

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENVELOPE = twin.TwinConfig(name="envelope only", motor_envelope=True)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_envelope_full_peak_at_stall_and_nothing_at_no_load_speed(name):
    robot = robots.get(name)
    motor = robot.motor
    peak, no_load = np.asarray(motor.peak_torque), np.asarray(motor.no_load_speed)
    big = jnp.asarray(10 * peak, jnp.float32)
    at_stall = twin.motor_torque(robot, ENVELOPE, big, jnp.zeros(12))
    np.testing.assert_allclose(at_stall, peak, rtol=1e-6)
    np.testing.assert_allclose(twin.motor_torque(robot, ENVELOPE, -big, jnp.zeros(12)), -peak, rtol=1e-6)
    # Driving at the no-load speed: about nothing; braking there: the full peak.
    at_no_load = twin.motor_torque(robot, ENVELOPE, big, jnp.asarray(no_load, jnp.float32))
    np.testing.assert_allclose(at_no_load, 0.0, atol=1e-4 * peak.max())
    braking = twin.motor_torque(robot, ENVELOPE, -big, jnp.asarray(no_load, jnp.float32))
    np.testing.assert_allclose(braking, -peak, rtol=1e-6)
    # Half the no-load speed: half the peak (the line from stall, Isaac Lab's DC-motor shape).
    half = twin.motor_torque(robot, ENVELOPE, big, jnp.asarray(0.5 * no_load, jnp.float32))
    np.testing.assert_allclose(half, 0.5 * peak, rtol=1e-5)
    # Beyond the no-load speed the motor cannot drive, nor is it forced to brake.
    beyond = twin.motor_torque(robot, ENVELOPE, big, jnp.asarray(1.5 * no_load, jnp.float32))
    np.testing.assert_allclose(beyond, 0.0, atol=1e-6)
    small = twin.motor_torque(robot, ENVELOPE, jnp.full(12, 0.1), jnp.asarray(0.2 * no_load, jnp.float32))
    np.testing.assert_allclose(small, 0.1, rtol=1e-6)  # inside the envelope: untouched


def test_go1_knee_differs_from_its_hip_and_thigh():
    motor = robots.get("go1").motor
    assert motor.peak_torque[2] == pytest.approx(1.5 * motor.peak_torque[0])
    assert motor.no_load_speed[2] == pytest.approx(motor.no_load_speed[0] / 1.5, rel=1e-3)
    assert motor.armature[2] > motor.armature[0]


def test_motor_strength_scales_the_peak():
    robot = robots.get("a1")
    weak = twin.TwinConfig(name="weak", motor_strength=0.8)
    out = twin.motor_torque(robot, weak, jnp.full(12, 100.0), jnp.zeros(12))
    np.testing.assert_allclose(out, 0.8 * 33.5, rtol=1e-6)


@pytest.mark.parametrize("k", [0, 1, 3])
def test_torque_delay_shifts_the_applied_torque_by_exactly_k_steps(k):
    robot = robots.get("a1")
    config = twin.TwinConfig(name="delay", torque_delay_steps=k)
    est = None
    plant = twin.plant_init(config, est)
    commands = np.random.default_rng(0).uniform(-20, 20, (12, 12)).astype(np.float32)
    applied = []
    for tau in commands:
        out, plant = twin.plant_torque(robot, config, plant, jnp.asarray(tau), jnp.zeros(12))
        applied.append(np.asarray(out))
    applied = np.array(applied)
    np.testing.assert_array_equal(applied[k:], commands[:len(commands) - k])
    np.testing.assert_array_equal(applied[:k], 0.0)


def test_sensor_delays_and_quantisation():
    config = twin.TwinConfig(name="sensors", imu_delay_steps=2, encoder_delay_steps=1,
                             encoder_resolution=0.01)
    plant = twin.plant_init(config, None, jnp.zeros(34))
    zeros = jnp.zeros(34)
    seen = []
    for i in range(1, 6):
        vec = jnp.full(34, float(i)).at[10:22].set(i + 0.0123)
        out, plant = twin.corrupt_sensors(config, plant, vec, zeros, zeros, zeros, 0.001)
        seen.append(np.asarray(out))
    seen = np.array(seen)
    np.testing.assert_array_equal(seen[:, 0], [0, 0, 1, 2, 3])        # IMU: 2 steps old
    np.testing.assert_array_equal(seen[:, 30], [0, 1, 2, 3, 4])       # joint rates: 1 step old
    np.testing.assert_allclose(seen[1:, 10], [1.01, 2.01, 3.01, 4.01], atol=1e-6)  # quantised


def test_bias_walk_moves_only_the_gyro_and_accelerometer():
    config = twin.REALISTIC
    std = twin.bias_walk_std(config, 0.001)
    assert np.all(std[4:10] > 0) and np.all(std[:4] == 0) and np.all(std[10:] == 0)


def test_capture_step():
    assert twin.capture_step(twin.TwinConfig(), 30) == 0
    assert twin.capture_step(twin.REALISTIC, 30) == 30 - twin.REALISTIC.compute_delay_steps
    with pytest.raises(ValueError, match="compute_delay_steps=29 must be below"):
        twin.capture_step(twin.TwinConfig(compute_delay_steps=29), 20)


def test_nominal_model_is_what_a_roboticist_types_in():
    exact, nominal = robots.get("a1"), robots.nominal_model("a1")
    assert nominal.mass == 12.0 and exact.mass == pytest.approx(12.453)
    np.testing.assert_array_equal(nominal.com_offset, 0.0)
    np.testing.assert_allclose(np.diag(nominal.body_inertia), (0.0792, 0.2085, 0.2265))
    # Everything else is the robot's own.
    np.testing.assert_array_equal(nominal.hip_offsets, exact.hip_offsets)
    np.testing.assert_array_equal(nominal.link_masses, exact.link_masses)
    assert twin.controller_robot(exact, twin.REALISTIC) is nominal
    assert twin.controller_robot(exact, twin.TwinConfig()) is exact


@pytest.mark.parametrize("kwargs, message", [
    (dict(motor_strength=0.0), r"twin.motor_strength=0.0 outside the allowed range \[0.1, 2\]"),
    (dict(torque_delay_steps=-1), r"twin.torque_delay_steps=-1"),
    (dict(compute_delay_steps=2.5), r"twin.compute_delay_steps=2.5"),
    (dict(mpc_model="guess"), r"twin.mpc_model='guess'.*exact, nominal"),
    (dict(gyro_bias_walk=-1e-3), r"twin.gyro_bias_walk=-0.001"),
])
def test_bad_twin_values_are_refused_in_one_line(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        twin.TwinConfig(**kwargs)
    assert "\n" not in str(err.value)


def test_unknown_twin_names_are_refused():
    with pytest.raises(ValueError, match="twin='real'.*ideal, realistic"):
        twin.get("real")
    with pytest.raises(ValueError, match="twin=.real. unknown; allowed: ideal, realistic"):
        deploy.parse_args(["twin=real"])
    with pytest.raises(ValueError, match="twin='real'"):
        envs.EnvConfig(twin="real")


def test_drive_train_sets_the_scene():
    from rlmpc_jax import scene

    robot = robots.get("aliengo")
    model = twin.apply_drive_train(scene.build_model(robot), robot, twin.REALISTIC)
    np.testing.assert_allclose(model.dof_frictionloss[6:18], robot.motor.frictionloss)
    np.testing.assert_allclose(model.dof_armature[6:18], robot.motor.armature)
    ideal = twin.apply_drive_train(scene.build_model(robot), robot, twin.TwinConfig())
    assert np.all(ideal.dof_frictionloss == 0.0)


def test_ideal_twin_reproduces_a_committed_row():
    """twin=ideal is the plant of the committed tables: one committed CPU-loop run, replayed."""
    rows = json.loads((ROOT / "results/paper/running.json").read_text())["rows"]
    run = next(r for r in rows if r["controller"] == "baseline" and r["seed"] == 0)
    argv = [a for a in run["argv"] if not a.startswith(("out=", "log=", "progress="))]
    summary, _ = deploy.run(deploy.parse_args(argv + ["progress=false", "twin=ideal"]))
    assert summary["fell"] == run["fell"]
    for key in ("mean_vx_body", "peak_vx_body", "distance_m", "roll_pitch_rms"):
        assert summary[key] == pytest.approx(run[key], abs=1e-9), key


def test_twin_mjx_follows_the_cpu_loop():
    """On twin=realistic, trotting at 1 m/s for 5 s: MJX + ADMM against MuJoCo C + PIQP."""
    env = envs.make("uncertainty", command_mode="constant", vx_range=(1.0, 1.0),
                    vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), disturbances=False,
                    payload_max_kg=0.0, reset_noise=0.0, twin="realistic")
    assert env.ctl_robot.model == "nominal"
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))

    def rollout(state, _):
        state = step(state, jnp.zeros(env.action_size))
        return state, (state.metrics["vx"], state.done)

    _, (vx, done) = jax.lax.scan(rollout, state, None, length=int(round(5.0 / 0.03)))
    assert not np.asarray(done).any()
    mjx_mean = float(np.asarray(vx)[int(1.0 / 0.03):].mean())
    summary, _ = deploy.run(deploy.parse_args(
        ["robot=a1", "gait=trot", "vx=1.0", "ramp_s=0", "duration=5", "qp=piqp", "progress=false",
         "twin=realistic"]))
    assert not summary["fell"] and summary["twin"]["mpc_model"] == "nominal"
    assert abs(mjx_mean - summary["mean_vx_body"]) < 0.05, (mjx_mean, summary["mean_vx_body"])


def test_twin_traces_with_the_kalman_filter():
    """estimator=kalman on the twin: the sensor model's delay line and biases ride in the state."""
    env = envs.make("uncertainty", estimator="kalman", twin="realistic")
    state = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    assert state.info["plant"].sensor_line.shape == (twin.REALISTIC.sensor_delay_steps, 34)
    out = jax.eval_shape(env.step, state, jnp.zeros(env.action_size))
    assert out.info["plant"].bias.shape == (34,)
