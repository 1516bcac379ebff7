"""Robot configs against the MJCF and the robot facts."""
import mujoco
import numpy as np
import pytest

from rlmpc_jax import robots

# Primary total masses of the robot facts (kg): Menagerie A1, Menagerie Go1, unitree_ros AlienGo.
FACTS_TOTAL_MASS = {"a1": 12.453, "go1": 12.7434, "aliengo": 24.937}


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_total_mass_matches_facts(name):
    robot = robots.get(name)
    assert abs(robot.mass - FACTS_TOTAL_MASS[name]) <= 0.02 * FACTS_TOTAL_MASS[name]


def test_unknown_robot_lists_valid_names():
    with pytest.raises(ValueError, match="a1, go1, aliengo"):
        robots.get("spot")


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_naming_contract(name):
    model = mujoco.MjModel.from_xml_path(robots.get(name).mjcf_path)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk") >= 0
    for i, joint in enumerate(robots.JOINT_NAMES):
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)
        aid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, joint)
        assert jid == i + 1  # after the free joint, in FR, FL, RR, RL order
        assert model.actuator_trnid[aid, 0] == jid
        assert model.actuator_ctrlrange[aid, 1] == pytest.approx(robots.get(name).torque_limits[i])
    for geom in robots.FOOT_GEOMS:
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom)
        assert model.geom_type[gid] == mujoco.mjtGeom.mjGEOM_SPHERE
    # Joint ranges in radians (a degree-interpreted range would be 57x wider).
    assert np.all(np.abs(model.jnt_range[1:]) < 5.0)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_body_inertia_matches_mass_matrix(name):
    """SRB inertia against MuJoCo's joint-space mass matrix at the nominal stance.

    The rotational block of the free joint's mass matrix is the composite inertia about the trunk
    origin in the trunk frame; shifting it to the COM must give `body_inertia`.
    """
    robot = robots.get(name)
    model = mujoco.MjModel.from_xml_path(robot.mjcf_path)
    model.dof_armature[:] = 0.0
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[3] = 1.0
    data.qpos[7:] = robot.nominal_q
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    c = robot.com_offset
    about_com = full[3:6, 3:6] - robot.mass * (c @ c * np.eye(3) - np.outer(c, c))
    np.testing.assert_allclose(robot.body_inertia, about_com, atol=1e-9)
    np.testing.assert_allclose(full[0, 0], robot.mass)
    assert np.all(np.linalg.eigvalsh(robot.body_inertia) > 0)


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_config_fields(name):
    robot = robots.get(name)
    assert robot.hip_offsets.shape == (4, 3)
    assert robot.nominal_q.shape == (12,) and robot.torque_limits.shape == (12,)
    assert robot.body_inertia.shape == (3, 3)
    assert 0.25 < robot.nominal_height < 0.45
    with pytest.raises(ValueError):
        robot.nominal_q[0] = 1.0  # read-only
