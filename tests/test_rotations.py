"""Rotation helpers against independent implementations (MuJoCo's and SciPy's)."""
import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from rlmpc_jax import rotations


def test_quat_to_rot_matches_mujoco_and_rpy_round_trips():
    rng = np.random.default_rng(3)
    for _ in range(20):
        quat = rng.normal(size=4)
        quat /= np.linalg.norm(quat)
        expected = np.zeros(9)
        mujoco.mju_quat2Mat(expected, quat)
        rot = np.asarray(rotations.quat_to_rot(quat))
        np.testing.assert_allclose(rot, expected.reshape(3, 3), atol=1e-6)  # float32
        rpy = np.asarray(rotations.rot_to_rpy(rot))
        # ZYX Euler angles: R = Rz(yaw) Ry(pitch) Rx(roll), SciPy's extrinsic "xyz".
        np.testing.assert_allclose(Rotation.from_euler("xyz", rpy).as_matrix(), rot, atol=1e-5)


def test_rot_z_skew_and_wrap_angle():
    for yaw in (-3.0, -0.4, 0.0, 0.7, 2.9):
        np.testing.assert_allclose(rotations.rot_z(yaw),
                                   Rotation.from_euler("z", yaw).as_matrix(), atol=1e-6)
    v, w = np.array([0.3, -1.2, 2.0]), np.array([-0.5, 0.4, 1.1])
    np.testing.assert_allclose(np.asarray(rotations.skew(v)) @ w, np.cross(v, w), atol=1e-6)
    angles = np.array([-7.0, -np.pi + 0.1, 0.0, 3.5, 10.0])
    wrapped = np.asarray(rotations.wrap_angle(angles))
    assert np.all(wrapped > -np.pi) and np.all(wrapped <= np.pi)
    np.testing.assert_allclose(np.cos(wrapped), np.cos(angles), atol=1e-6)
    np.testing.assert_allclose(np.sin(wrapped), np.sin(angles), atol=1e-6)
