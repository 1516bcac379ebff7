"""The MuJoCo C side of the CPU loop: the scene built for a run (`build_sim`), the sensors read
as the robot reads them, foot contacts, the fall test, the trunk's attitude and heading speed."""
from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from rlmpc_jax import conditions as cond_lib
from rlmpc_jax import robots, scene
from rlmpc_jax import twin as twin_lib


def moving_average(x, n: int = 300):
    """(T - n + 1,) running mean over n samples (0.3 s at 1 kHz); x itself if shorter than n."""
    if len(x) < n or n <= 1:
        return np.asarray(x)
    kernel = np.ones(n) / n
    return np.convolve(x, kernel, mode="valid")


def trunk_attitude(series):
    """(T,) roll, pitch, yaw (ZYX) of the trunk from a log's `base_quat` (w, x, y, z)."""
    w, x, y, z = series["base_quat"].astype(np.float64).T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def heading_velocity(series, attitude=None):
    """(T,) forward and lateral trunk velocity in the heading (yaw) frame and (T,) yaw rate.

    attitude: `trunk_attitude(series)` when the caller has it already.
    """
    roll, pitch, yaw = trunk_attitude(series) if attitude is None else attitude
    vel = series["base_vel_world"].astype(np.float64)
    c, sn = np.cos(yaw), np.sin(yaw)
    vx = c * vel[:, 0] + sn * vel[:, 1]
    vy = -sn * vel[:, 0] + c * vel[:, 1]
    # Body-frame yaw rate ≈ world z angular velocity for a near-level trunk.
    yaw_rate = series["base_omega_body"][:, 2].astype(np.float64) * np.cos(roll) * np.cos(pitch)
    return vx, vy, yaw_rate


class Sim(NamedTuple):
    """A MuJoCo simulation of one deployment and the indices the loop reads it by.

    Fields:
      model, data: mujoco.MjModel and mujoco.MjData.
      trunk_body: the trunk's body id (pushes act on it).
      foot_geoms: (4,) the feet's geom ids, FR FL RR RL.
      sensor_adr: sensordata address of each IMU sensor by name.
      contact_adr: (4,) sensordata addresses of robots.FOOT_CONTACT_SENSORS, FR FL RR RL.
    """

    model: object
    data: object
    trunk_body: int
    foot_geoms: list
    sensor_adr: dict
    contact_adr: np.ndarray


IMU_SENSORS = (("trunk_quat", 4), ("trunk_gyro", 3), ("trunk_acc", 3))


def build_sim(robot: robots.RobotConfig, twin: twin_lib.TwinConfig, terrain: scene.TerrainConfig,
              payload: scene.Payload, draw: cond_lib.Conditions | None) -> Sim:
    """The scene (with the twin's drives) and the robot at the draw's start (or the nominal
    stance), forwarded once so that the sensors read the start."""
    import mujoco

    model = twin_lib.apply_to_model(scene.build_model(robot, terrain, payload), robot, twin)
    data = mujoco.MjData(model)
    data.qpos[:] = cond_lib.start_qpos(draw, robot.nominal_height, robot.nominal_q, data.qpos)
    mujoco.mj_forward(model, data)
    trunk_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    foot_geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in robots.FOOT_GEOMS]
    sensor_adr = {name: model.sensor_adr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, name)]
                  for name, _ in IMU_SENSORS}
    contact_adr = np.array([model.sensor(name).adr[0] for name in robots.FOOT_CONTACT_SENSORS])
    return Sim(model, data, trunk_body, foot_geoms, sensor_adr, contact_adr)


def read_sensors(sim: Sim) -> np.ndarray:
    """(34,) float64 the sensors' readings now, in `estimator.sensor_vector` order: the IMU's
    quaternion, gyro and accelerometer (as MuJoCo computed them in the last step), then the
    joint encoders."""
    data = sim.data
    imu = [data.sensordata[sim.sensor_adr[name]:sim.sensor_adr[name] + size]
           for name, size in IMU_SENSORS]
    return np.concatenate([*imu, data.qpos[7:], data.qvel[6:]])


def read_contact_sensors(sim: Sim) -> np.ndarray:
    """(4,) float32 the foot contact sensors' readings now (robots.FOOT_CONTACT_SENSORS: each
    foot's count of contacts, as MuJoCo computed them in the last step, like `read_sensors`)."""
    return sim.data.sensordata[sim.contact_adr].astype(np.float32)


def foot_contacts(sim: Sim):
    """(4,) contact flags and (4, 3) world contact forces on the feet."""
    import mujoco

    model, data = sim.model, sim.data
    touching = np.zeros(4)
    forces = np.zeros((4, 3))
    buf = np.zeros(6)
    for i in range(data.ncon):
        con = data.contact[i]
        for leg, g in enumerate(sim.foot_geoms):
            if con.geom1 == g or con.geom2 == g:
                mujoco.mj_contactForce(model, data, i, buf)
                frame = con.frame.reshape(3, 3)
                f_world = frame.T @ buf[:3]  # acting on geom2
                forces[leg] += f_world if con.geom2 == g else -f_world
                touching[leg] = 1.0
    return touching, forces


def fall_reason(data, boxes, fall_height: float) -> str | None:
    """Why the robot has fallen, or None (`scene.fall_test`, the MJX env's rule): the true trunk
    below `fall_height` above the true ground under its x-y (boxes: the scene's terrain boxes,
    `scene.scene_boxes`), or |roll| or |pitch| above 1 rad."""
    rot = data.xmat[1].reshape(3, 3)
    roll, pitch = math.atan2(rot[2, 1], rot[2, 2]), -math.asin(max(-1.0, min(1.0, rot[2, 0])))
    too_low, tipped = scene.fall_test(data.qpos[:3], roll, pitch, *boxes, fall_height)
    if too_low:
        return "trunk too low"
    if tipped:
        return "tipped over"
    return None
