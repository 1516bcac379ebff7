"""Scenes and the robots standing on them."""
import mujoco
import numpy as np
import pytest

from rlmpc_jax import robots, scene


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_stands_three_seconds_under_joint_pd(name):
    robot = robots.get(name)
    model = scene.build_model(robot)
    data = mujoco.MjData(model)
    data.qpos[:3] = [0.0, 0.0, robot.nominal_height + 0.01]
    data.qpos[3:7] = [1, 0, 0, 0]
    data.qpos[7:] = robot.nominal_q
    kp, kd = robot.gains.stand_kp, robot.gains.stand_kd
    heights = []
    for step in range(3000):
        tau = kp * (robot.nominal_q - data.qpos[7:]) - kd * data.qvel[6:]
        data.ctrl[:] = np.clip(tau, -robot.torque_limits, robot.torque_limits)
        mujoco.mj_step(model, data)
        if step >= 2000:
            heights.append(data.qpos[2])
    up = data.xmat[1].reshape(3, 3)[:, 2]
    assert up[2] > 0.99  # trunk level
    # PD alone sags under gravity by tau/kp; at about the nominal height means within 4 cm.
    assert abs(np.mean(heights) - robot.nominal_height) < 0.04
    assert np.std(heights) < 2e-3  # and still


def test_feet_touch_floor_only_shins_touch_terrain():
    robot = robots.get("a1")
    model = scene.build_model(robot, scene.TerrainConfig(kind="stairs"))
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "FR_foot")
    shin = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "FR_shin")
    box = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain_0")

    def collides(a, b):
        return bool((model.geom_contype[a] & model.geom_conaffinity[b])
                    or (model.geom_contype[b] & model.geom_conaffinity[a]))

    assert collides(floor, foot) and collides(box, foot) and collides(box, shin)
    assert not collides(floor, shin) and not collides(foot, shin)
    robot_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    for a in robot_geoms:
        for b in robot_geoms:
            assert not collides(a, b)


def test_stairs_blocks_and_payload():
    robot = robots.get("a1")
    stairs = scene.build_model(robot, scene.TerrainConfig(kind="stairs", step_height=0.13))
    tops = [stairs.geom_pos[g, 2] + stairs.geom_size[g, 2] for g in range(stairs.ngeom)
            if stairs.geom(g).name.startswith("terrain_")]
    np.testing.assert_allclose(sorted(tops), 0.13 * np.arange(1, 5), atol=1e-9)
    blocks = scene.build_model(robot, scene.TerrainConfig(kind="blocks", seed=3))
    assert sum(blocks.geom(g).name.startswith("terrain_") for g in range(blocks.ngeom)) == 80
    loaded = scene.build_model(robot, payload=scene.Payload(5.0, (0.1, 0.0, 0.05)))
    assert loaded.body_mass.sum() == pytest.approx(robot.mass + 5.0)
    with pytest.raises(ValueError, match="terrain"):
        scene.TerrainConfig(kind="lava")
