"""Leg kinematics against MuJoCo's own positions and Jacobians."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from rlmpc_jax import kinematics, robots


def random_q(robot, rng, n):
    lo = np.maximum(robot.joint_lower, -2.5)
    hi = np.minimum(robot.joint_upper, 2.5)
    return rng.uniform(lo, hi, size=(n, 12))


def trunk_at_origin(model, data, q):
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    data.qpos[7:] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_fk_and_jacobian_match_mujoco(name):
    robot = robots.get(name)
    model = mujoco.MjModel.from_xml_path(robot.mjcf_path)
    data = mujoco.MjData(model)
    foot_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in robots.FOOT_GEOMS]
    calf_ids = [model.geom_bodyid[g] for g in foot_ids]
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        fk = jax.jit(lambda q: kinematics.foot_positions(robot, q))
        jac = jax.jit(lambda q: kinematics.foot_jacobians(robot, q))
        for q in random_q(robot, rng, 20):
            trunk_at_origin(model, data, q)
            qj = jnp.asarray(q, jnp.float64)
            feet = np.asarray(fk(qj))
            jacobians = np.asarray(jac(qj))
            assert feet.dtype == np.float64
            for leg in range(4):
                np.testing.assert_allclose(feet[leg], data.geom_xpos[foot_ids[leg]], atol=1e-5)
                jacp = np.zeros((3, model.nv))
                mujoco.mj_jac(model, data, jacp, None, data.geom_xpos[foot_ids[leg]], calf_ids[leg])
                dofs = slice(6 + 3 * leg, 9 + 3 * leg)
                np.testing.assert_allclose(jacobians[leg], jacp[:, dofs], atol=1e-5)
                # Other legs' joints do not move this foot.
                other = np.delete(jacp[:, 6:], np.s_[3 * leg:3 * leg + 3], axis=1)
                assert np.abs(other).max() == 0.0


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_ik_round_trip(name):
    robot = robots.get(name)
    rng = np.random.default_rng(1)
    # Joint angles around the working range of a walking leg (knee well bent, legs below the hip).
    n = 200
    base = np.tile(robot.nominal_q, (n, 1))
    q = base + rng.uniform(-1, 1, size=(n, 12)) * np.tile([0.5, 0.6, 0.6], 4)
    q = np.clip(q, robot.joint_lower, robot.joint_upper)
    q[:, 2::3] = np.minimum(q[:, 2::3], -0.7)
    fk = jax.jit(jax.vmap(lambda q: kinematics.foot_positions(robot, q)))
    ik = jax.jit(jax.vmap(lambda p: kinematics.leg_ik(robot, p)))
    with jax.enable_x64(True):
        feet = fk(jnp.asarray(q))
        q_ik, ok = ik(feet)
        assert bool(jnp.all(ok))
        np.testing.assert_allclose(np.asarray(q_ik), q, atol=1e-7)
        np.testing.assert_allclose(np.asarray(fk(q_ik)), np.asarray(feet), atol=1e-9)
    # float32 path keeps its dtype and is accurate to float32 rounding.
    q32, ok32 = ik(jnp.asarray(feet, jnp.float32))
    assert q32.dtype == jnp.float32 and bool(jnp.all(ok32))
    np.testing.assert_allclose(np.asarray(q32), q, atol=2e-3)


def test_ik_unreachable_is_flagged_not_nan():
    robot = robots.get("a1")
    feet = np.array(robot.nominal_feet)
    feet[0] += [0.0, 0.0, -1.0]  # far beyond the leg length
    feet[1] = robot.hip_offsets[1]  # at the hip: inside the inner radius
    feet[2] += [0.0, 0.0, 0.02]  # reachable
    q, ok = kinematics.leg_ik(robot, jnp.asarray(feet, jnp.float32))
    assert np.all(np.isfinite(np.asarray(q)))
    assert list(np.asarray(ok)) == [False, False, True, True]
    assert np.all(np.asarray(q) >= robot.joint_lower - 1e-6)
    assert np.all(np.asarray(q) <= robot.joint_upper + 1e-6)
    # The clipped leg points at the target: stretched as far as the knee allows, straight down.
    stretched = np.asarray(kinematics.foot_positions(robot, q)[0]) - robot.hip_offsets[0]
    assert float(q[2]) == pytest.approx(robot.joint_upper[2], abs=1e-4)
    assert abs(stretched[0]) < 1e-4 and stretched[2] < -0.3


def test_batched_equals_unbatched():
    robot = robots.get("go1")
    rng = np.random.default_rng(2)
    q = jnp.asarray(random_q(robot, rng, 8), jnp.float32)
    batched = jax.vmap(lambda x: kinematics.foot_jacobians(robot, x))(q)
    for i in range(8):
        np.testing.assert_allclose(batched[i], kinematics.foot_jacobians(robot, q[i]), atol=1e-6)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_link_coms_and_gravity_torques_match_mujoco(name):
    robot = robots.get(name)
    model = mujoco.MjModel.from_xml_path(robot.mjcf_path)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    body_ids = [[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{leg}_{p}")
                 for p in robots.JOINTS_PER_LEG] for leg in robots.LEGS]
    with jax.enable_x64(True):
        for q in random_q(robot, rng, 5):
            quat = rng.normal(size=4)
            quat /= np.linalg.norm(quat)
            data.qpos[:] = 0.0
            data.qpos[3:7] = quat
            data.qpos[7:] = q
            data.qvel[:] = 0.0
            mujoco.mj_forward(model, data)
            rot = data.xmat[1].reshape(3, 3)
            coms = np.asarray(kinematics.link_com_positions(robot, jnp.asarray(q)))
            for leg in range(4):
                for part in range(3):
                    np.testing.assert_allclose(rot @ coms[leg, part],
                                               data.xipos[body_ids[leg][part]], atol=1e-9)
            tau = np.asarray(kinematics.leg_gravity_torques(robot, jnp.asarray(q), jnp.asarray(rot),
                                                            gravity=-model.opt.gravity[2]))
            # At rest MuJoCo's bias force is the gravity term: qfrc_bias = ∂V/∂q.
            np.testing.assert_allclose(tau, data.qfrc_bias[6:], atol=1e-9)
