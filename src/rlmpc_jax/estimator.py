"""State estimation for deployment: ground truth, or a Kalman filter (IMU + leg kinematics).

The Kalman filter follows MIT Cheetah's linear position/velocity estimator: orientation and
angular velocity come from the IMU; the filter state is

    x = [p (3), v (3), p_foot_FR, p_foot_FL, p_foot_RR, p_foot_RL (12)]   (world frame)

predicted with the IMU's acceleration (R a_imu + g), the stance feet's sphere centres moved by
their rolling velocity ω_calf × (r ẑ), and corrected, every sim step, by the leg
kinematics: each foot's position relative to the trunk (R fk(q)), the trunk velocity implied by
a foot that does not slip, −R(ω × r + J q̇), and the foot's height above the ground. The last two
are trusted only for feet in planned stance (contact-aware): a swinging foot's state follows its
kinematics and its velocity and height measurements are ignored. Measurements are applied one
row at a time (the noise is diagonal), which needs no matrix factorisation: XLA's CPU solver
calls cost more than the whole filter at 1 kHz.

Two configurations (`estimator.make`):

- "kalman" (`KalmanConfig()`): the above without the velocity rows, on flat ground only (the
  height rows measure the stance feet against the floor z = KalmanConfig.ground_height). The
  velocity rows hold a stance foot's centre still, and a MuJoCo foot is not: it sinks about 5 mm
  at touchdown and comes back up over the stance (+0.11, +0.05, +0.02, +0.01 m/s in the second
  to fifth fifths), which the contact trust weights into a -6 cm/s error of the vertical rows
  and a -5 cm/s bias of v_z (docs/estimation.md). Without them the velocity comes from the IMU
  and the positions (the floor, the kinematics): mean v_z error -0.001 m/s, velocity RMSE 0.009
  against 0.066 m/s (CPU loop, 0.3 m/s trot, 10 s, seed 0).
- "kalman_uneven" (`UNEVEN`): for any terrain. No floor: the trunk's height is carried from foot
  to foot by the kinematics (leg odometry), so it is known relative to the ground the robot
  stands on and drifts in the world frame. The stances are the feet's contact switches
  (robots.FOOT_CONTACT_SENSORS, what a robot's foot sensors report) rather than the gait's plan,
  with no contact-trust ramp and no velocity rows: measured in the CPU loop (docs/estimation.md),
  a MuJoCo foot sinks about 5 mm into the ground in the first fifth of a stance and comes back
  up over the rest, which the velocity rows and the trust ramp turn into a bias of the vertical
  velocity (−5 cm/s at a 0.3 m/s trot) and, without the floor, a drift of the height of the same
  rate; the stance feet's process noise (0.2, against 0.002) lets their states follow that
  motion instead of the trunk.

All functions are pure and jittable; the state is a pytree.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import gait as gait_lib
from rlmpc_jax import kinematics
from rlmpc_jax.precision import full_float32
from rlmpc_jax.robots import RobotConfig
from rlmpc_jax.rotations import quat_to_rot, rot_to_rpy
from rlmpc_jax.types import Estimate

ESTIMATORS = ("truth", "kalman", "kalman_uneven")


@dataclasses.dataclass(frozen=True)
class KalmanConfig:
    """Noise parameters (MIT Cheetah's defaults): process noise of the trunk position, velocity
    and feet; measurement noise of foot positions relative to the trunk (m), of the velocity
    implied by a stance foot (m/s), of foot heights (m); `swing_scale` multiplies the noise of
    quantities of swinging feet; `suspect_scale` multiplies (1 − trust) into the process noise,
    velocity and height noise of a stance foot near touchdown and lift-off (MIT Cheetah's contact
    trust: they grow by up to 1 + suspect_scale where the planned contact is least sure).
    floor: measure the stance feet's heights against the flat floor at ground_height (flat ground
    only).  foot_velocity: measure the trunk velocity a stance foot implies (off in both filters: a
    MuJoCo stance foot sinks and rises, see the module docstring).  sensed_contact: the
    stances are the feet's contact sensors, not the gait's plan (and no trust ramp)."""

    process_pos: float = 0.02
    process_vel: float = 0.02
    process_foot: float = 0.002
    meas_foot_pos: float = 0.001
    meas_foot_vel: float = 0.1
    meas_foot_height: float = 0.001
    swing_scale: float = 1e4
    ground_height: float = 0.0
    suspect_scale: float = 10.0
    floor: bool = True
    foot_velocity: bool = False
    sensed_contact: bool = False


# The filter for uneven ground ("kalman_uneven", see the module docstring). process_foot was
# chosen on flat ground (a 0.3 m/s trot, 10 s, height drift: 0.0002 -> -2.7 cm/s, 0.002 -> -1.8,
# 0.02 -> -0.8, 0.2 -> -0.6, 2 -> -0.8) and not on the stairs it is tested on.
UNEVEN = KalmanConfig(process_foot=0.2, suspect_scale=0.0, floor=False, foot_velocity=False,
                      sensed_contact=True)
# The Kalman filters by name (`make`, `flat_ground_only`).
FILTERS = {"kalman": KalmanConfig(), "kalman_uneven": UNEVEN}


class KalmanState(NamedTuple):
    x: jnp.ndarray  # (18,)
    P: jnp.ndarray  # (18, 18)


class Sensors(NamedTuple):
    """What a robot measures: quat (4,) IMU orientation (w, x, y, z); gyro (3,) body-frame angular
    velocity; accel (3,) body-frame specific force; q, qd (12,) joint encoders."""

    quat: jnp.ndarray
    gyro: jnp.ndarray
    accel: jnp.ndarray
    q: jnp.ndarray
    qd: jnp.ndarray


# Standard deviation of the white noise added to each sensor reading, in the (34,) order of
# `sensor_vector`: quat (4) none, gyro (3) rad/s, accelerometer (3) m/s², joint angles (12) rad,
# joint velocities (12) rad/s. The CPU loop and the MJX env (EnvConfig.estimator="kalman") both
# use it (float64: the CPU loop draws its noise in float64).
SENSOR_NOISE_STD = np.concatenate([np.full(4, 0.0), np.full(3, 0.01), np.full(3, 0.05),
                                   np.full(12, 1e-3), np.full(12, 0.02)])


def sensor_vector(sensors: Sensors):
    """Sensors -> (34,) [quat, gyro, accel, q, qd]."""
    return jnp.concatenate([sensors.quat, sensors.gyro, sensors.accel, sensors.q, sensors.qd])


def sensors_from_vector(v) -> Sensors:
    """(34,) [quat, gyro, accel, q, qd] -> Sensors."""
    return Sensors(v[0:4], v[4:7], v[7:10], v[10:22], v[22:34])


@full_float32
def sensors_from_state(qpos, qvel, qacc) -> Sensors:
    """The trunk IMU (at the trunk origin, aligned with it) and the joint encoders, from the
    free-joint state: what MuJoCo's framequat, gyro and accelerometer sensors of the robot models
    report, computed where the sensors are not (MJX). qacc (18,) is the acceleration of the last
    step (`data.qacc`), so the accelerometer reads R^T(a + g ẑ) as MuJoCo's does."""
    quat = qpos[3:7] / jnp.linalg.norm(qpos[3:7])
    rot = quat_to_rot(quat)
    specific_force_world = qacc[0:3] + jnp.array([0.0, 0.0, 9.81], qacc.dtype)
    return Sensors(quat, qvel[3:6], rot.T @ specific_force_world, qpos[7:19], qvel[6:18])


@full_float32
def truth(qpos, qvel) -> Estimate:
    """Ground truth from MuJoCo's free-joint state.

    Args:
      qpos: (19,) [trunk pos (3), quat wxyz (4), q (12)].  qvel: (18,) [world linear velocity (3),
        body-frame angular velocity (3), qd (12)].
    """
    rot = quat_to_rot(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))
    return Estimate(pos=qpos[:3], rot=rot, rpy=rot_to_rpy(rot), vel=qvel[:3],
                    omega=rot @ qvel[3:6], q=qpos[7:19], qd=qvel[6:18])


@full_float32
def kalman_init(robot: RobotConfig, pos, rot, q) -> KalmanState:
    """Filter state for a robot at rest at trunk position `pos` with orientation `rot`."""
    dtype = jnp.asarray(pos).dtype
    feet = pos + kinematics.foot_positions(robot, q) @ rot.T
    x = jnp.concatenate([pos, jnp.zeros(3, dtype), feet.reshape(12)])
    P = jnp.eye(18, dtype=dtype) * 1e-4
    return KalmanState(x, P)


def flat_ground_only(name: str) -> bool:
    """Whether the estimator called `name` measures the stance feet against the flat floor
    (its KalmanConfig.floor), and so runs on flat ground only."""
    return name in FILTERS and FILTERS[name].floor


def require_terrain(name: str, terrain: str, context: str) -> None:
    """Raise ValueError (one line) if the estimator called `name` cannot run on `terrain`."""
    if flat_ground_only(name):
        require_flat_ground(terrain, context)


def require_flat_ground(terrain: str, context: str) -> None:
    """Raise ValueError unless `terrain` is "flat": the "kalman" filter measures the stance feet's
    heights against a flat floor (KalmanConfig.ground_height)."""
    if terrain != "flat":
        raise ValueError(f"{context} on terrain {terrain!r}: the Kalman filter measures the stance "
                         f"feet's heights against a flat floor; allowed: flat ground, or "
                         f"estimator=kalman_uneven, or the true state")


def contact_trust(stance_progress, window: float = 0.2):
    """(4,) trust in [0, 1] of a planned stance: ramps up over the first `window` of the stance
    and down over the last (MIT Cheetah's estimator), 1 in between."""
    p = stance_progress
    return jnp.clip(jnp.minimum(p, 1.0 - p) / window, 0.0, 1.0)


def _rolling(robot: RobotConfig, sensors: Sensors, rot):
    """(4, 3) world velocity of each foot sphere's centre when it rolls without slipping:
    ω_calf × (r ẑ), with ω_calf from the gyro (body frame) and the leg's joint rates."""
    dtype = rot.dtype
    q_legs, qd_legs = sensors.q.reshape(4, 3), sensors.qd.reshape(4, 3)
    omega_body = sensors.gyro
    c0, s0 = jnp.cos(q_legs[:, 0]), jnp.sin(q_legs[:, 0])
    pitch_axis = jnp.stack([jnp.zeros_like(c0), c0, s0], axis=-1)  # Rx(q_hip) ŷ, trunk frame
    omega_calf_trunk = (omega_body[None, :] + qd_legs[:, 0:1] * jnp.array([1.0, 0.0, 0.0], dtype)
                        + (qd_legs[:, 1:2] + qd_legs[:, 2:3]) * pitch_axis)
    omega_calf_world = omega_calf_trunk @ rot.T
    return jnp.cross(omega_calf_world, jnp.array([0.0, 0.0, robot.foot_radius], dtype))


def _layout(config: KalmanConfig) -> list[tuple[str, int, int]]:
    """The legs' scalar measurements in order, (kind, leg, axis) each: p_foot − p per leg and
    axis ("foot_pos", 12), the trunk velocity per stance leg and axis ("foot_vel", + 12 with
    config.foot_velocity), each foot's height ("floor", axis 2, + 4 with config.floor). The one
    order of `measurement_rows` and `_leg_measurements`."""
    return ([("foot_pos", leg, k) for leg in range(4) for k in range(3)]
            + [("foot_vel", leg, k) for leg in range(4 if config.foot_velocity else 0)
               for k in range(3)]
            + [("floor", leg, 2) for leg in range(4 if config.floor else 0)])


def measurement_rows(config: KalmanConfig) -> np.ndarray:
    """(M, 18) the rows H of the legs' scalar measurements (`_layout`'s order), which do not
    depend on the readings."""
    layout = _layout(config)
    rows = np.zeros((len(layout), 18))
    for i, (kind, leg, k) in enumerate(layout):
        if kind == "foot_pos":
            rows[i, k], rows[i, 6 + 3 * leg + k] = -1.0, 1.0
        elif kind == "foot_vel":
            rows[i, 3 + k] = 1.0
        else:
            rows[i, 6 + 3 * leg + 2] = 1.0
    return rows


def _row_terms(rows: np.ndarray):
    """((a, ca), (b, cb)) of rows (M, 18) with one or two nonzero entries each, ±1: each row is
    cb e_b + ca e_a ((M,) indices and coefficients; ca = 0 where the row has one entry). Its
    products with a vector are then sums of one or two exact products, the dense products'
    value bit for bit."""
    nonzero = [np.flatnonzero(h) for h in rows]
    assert all(len(n) in (1, 2) and set(np.abs(h[n])) == {1.0} for h, n in zip(rows, nonzero))
    b = np.array([n[-1] for n in nonzero], np.int32)
    a = np.array([n[0] for n in nonzero], np.int32)
    cb = np.array([h[i] for h, i in zip(rows, b)], np.float32)
    ca = np.array([h[n[0]] if len(n) == 2 else 0.0 for h, n in zip(rows, nonzero)], np.float32)
    return (jnp.asarray(a), jnp.asarray(ca)), (jnp.asarray(b), jnp.asarray(cb))


def measurement_update(x, P, rows: np.ndarray, y, r):
    """The Kalman filter's correction: one scalar update per measurement, in order (R is
    diagonal), of the state x (18,) and covariance P (18, 18) by the values y (M,) of the rows
    (M, 18) (numpy, `measurement_rows`: one or two entries of ±1 each) with noise variances r
    (M,). A row's products are a difference of two columns (`_row_terms`), the dense products'
    numbers bit for bit at a fraction of their cost. Returns (x, P)."""
    (a, ca), (b, cb) = _row_terms(rows)

    def h_dot(i, v):
        """Row i of H times v (18,), or times each row of v (18, 18)."""
        return cb[i] * v[..., b[i]] + ca[i] * v[..., a[i]]

    def update(i, carry):
        x, P = carry
        Ph = h_dot(i, P)  # P h
        s = h_dot(i, Ph) + r[i]
        gain = Ph / s
        x = x + gain * (y[i] - h_dot(i, x))
        P = P - jnp.outer(gain, Ph)
        return x, P

    return jax.lax.fori_loop(0, rows.shape[0], update, (x, P))


def _leg_measurements(robot: RobotConfig, config: KalmanConfig, sensors: Sensors, rot, rolling,
                      swing, stance_scale):
    """The legs' scalar measurements of the filter state (their rows: `measurement_rows`).

    Args:
      sensors: the readings.
      rot: (3, 3) trunk-to-world rotation from the IMU.
      rolling: (4, 3) rolling velocity of the foot centres (`_rolling`).
      swing: (4,) bool swinging feet.
      stance_scale: (4,) noise multiplier of a stance foot (contact trust).
    Returns (M = 12, + 12 with config.foot_velocity, + 4 with config.floor):
      y: (M,) measured values.
      r: (M,) measurement noise variances.
    """
    dtype = rot.dtype
    omega_body = sensors.gyro
    feet_trunk = kinematics.foot_positions(robot, sensors.q)  # (4, 3)
    feet_rel_world = feet_trunk @ rot.T
    foot_vel_trunk = kinematics.foot_velocities(robot, sensors.q, sensors.qd)
    # With the kinematic centre velocity v + R(ω_b × r_b + J q̇) of a rolling stance foot:
    #   v = ω_calf × (r ẑ) − R(ω_b × r_b + J q̇).
    # (Leaving out the rolling term biases v by about ω_leg · r: 5-10 % at a trot.)
    vel_from_feet = rolling - (jnp.cross(omega_body, feet_trunk) + foot_vel_trunk) @ rot.T

    values, noise = [], []
    for kind, leg, k in _layout(config):
        if kind == "foot_pos":  # p_foot − p = R fk(q)
            values.append(feet_rel_world[leg, k])
            noise.append(jnp.asarray(config.meas_foot_pos, dtype))
            continue
        scale = jnp.where(swing[leg], config.swing_scale, stance_scale[leg])
        if kind == "foot_vel":
            values.append(vel_from_feet[leg, k])
            noise.append(scale * config.meas_foot_vel)
        else:
            values.append(jnp.asarray(config.ground_height + robot.foot_radius, dtype))
            noise.append(scale * config.meas_foot_height)
    return jnp.stack(values), jnp.stack(noise).astype(dtype) ** 2


@full_float32
def kalman_step(robot: RobotConfig, config: KalmanConfig, state: KalmanState, sensors: Sensors,
                stance, dt: float, stance_progress=None) -> tuple[KalmanState, Estimate]:
    """Predict with the IMU and correct with the legs; returns the new state and the Estimate.

    Args:
      robot: what the filter knows of the robot (kinematics, foot radius).
      config: the noise parameters.
      state: the filter's state before the step.
      sensors: this step's readings.
      stance: (4,) bool contacts: the controller's planned ones, or the sensed ones
        (KalmanConfig.sensed_contact).
      dt: sim period (s).
      stance_progress: (4,) fraction of each stance elapsed, in [0, 1) (`gait.stance_progress`),
        or None to trust every planned stance fully. The trust ramps 0 → 1 over the first 20 % of
        a stance and back to 0 over the last 20 % (`contact_trust`).
    """
    dtype = state.x.dtype
    rot = quat_to_rot(sensors.quat / jnp.linalg.norm(sensors.quat))
    omega_world = rot @ sensors.gyro
    accel_world = rot @ sensors.accel + jnp.array([0.0, 0.0, -9.81], dtype)
    # A stance foot rolls without slipping: its contact point is still, so the sphere's centre
    # (what the kinematics and the filter's foot states describe) moves at ω_calf × (r ẑ).
    rolling = _rolling(robot, sensors, rot)  # (4, 3)

    # Predict: trunk with the IMU; stance feet centres roll (swing feet follow the kinematics
    # through their large process noise).
    eye3 = jnp.eye(3, dtype=dtype)
    F = jnp.eye(18, dtype=dtype).at[0:3, 3:6].set(dt * eye3)
    x = F @ state.x
    x = x.at[3:6].add(dt * accel_world)
    x = x.at[0:3].add(0.5 * dt * dt * accel_world)
    swing = ~jnp.asarray(stance, bool)
    # Contact trust: a stance foot near touchdown or lift-off may not be standing yet (or any
    # more): its state may move, and its velocity and height say less.
    trust = (jnp.ones(4, dtype) if stance_progress is None
             else contact_trust(jnp.asarray(stance_progress, dtype)))
    stance_scale = 1.0 + (1.0 - trust) * config.suspect_scale
    # (Without this the position estimate lags the velocity estimate by the rolling, 3-6 %.)
    x = x.at[6:18].add(dt * jnp.where(swing[:, None], 0.0, rolling).reshape(12))
    foot_process = (jnp.repeat(jnp.where(swing, config.swing_scale, stance_scale), 3)
                    * config.process_foot)
    q_diag = jnp.concatenate([jnp.full(3, dt / 20.0 * config.process_pos, dtype),
                              jnp.full(3, dt * 9.81 / 20.0 * config.process_vel, dtype),
                              (dt * foot_process).astype(dtype)])
    P = F @ state.P @ F.T + jnp.diag(q_diag)

    y, r = _leg_measurements(robot, config, sensors, rot, rolling, swing, stance_scale)
    x, P = measurement_update(x, P, measurement_rows(config), y, r)
    P = 0.5 * (P + P.T)
    estimate = Estimate(pos=x[0:3], rot=rot, rpy=rot_to_rpy(rot), vel=x[3:6], omega=omega_world,
                        q=sensors.q, qd=sensors.qd)
    return KalmanState(x, P), estimate


# --------------------------------------------------------------------------------------------
# Estimators as objects, passed to the MJX env and the CPU loop like the QP solver
# --------------------------------------------------------------------------------------------


class Estimator(NamedTuple):
    """A state estimator: what the controller and the policy see (a pure-function version of
    MIT Cheetah's GenericEstimator). The robot's step (`rlmpc_jax.onboard`, both loops) calls it
    and never branches on which one it is: `update` once a sim step with the sensor readings of
    the physics step before (and once at the start, on the start readings), `current` wherever
    the controller or the policy needs the estimate.

    Fields:
      name: one of ESTIMATORS.
      uses_sensors: whether `update` reads the sensor vector; the loops only make noisy sensor
        readings for one that does.
      init: (truth0: Estimate) -> the estimator's state (a pytree) for a robot at rest at truth0.
      update: (state, sensors (34,) in `sensor_vector` order, phase () gait phase, contacts (4,)
        the foot contact sensors' readings, robots.FOOT_CONTACT_SENSORS: > 0 where a foot
        touches) -> state.
      current: (state, truth_now: Estimate) -> Estimate: the estimate now (the truth: truth_now;
        the filter: its last update's).
    """

    name: str
    uses_sensors: bool
    init: Callable[[Estimate], Any]
    update: Callable[[Any, jax.Array, jax.Array], Any]
    current: Callable[[Any, Estimate], Estimate]


class TruthState(NamedTuple):
    """The true state needs no memory."""


class KalmanEstimatorState(NamedTuple):
    """The filter's state and the estimate of its last update."""

    filter: KalmanState
    estimate: Estimate


def truth_estimator() -> Estimator:
    """The simulator's own state (the paper's training and its table runs)."""
    return Estimator("truth", False, lambda truth0: TruthState(),
                     lambda state, sensors, phase, contacts: state,
                     lambda state, truth_now: truth_now)


def kalman_estimator(robot: RobotConfig, gait: gait_lib.Gait, sim_dt: float,
                     config: KalmanConfig = KalmanConfig(), name: str = "kalman") -> Estimator:
    """The Kalman filter on IMU and leg kinematics (`kalman_step`), trusting the planned stances
    of `gait` (contact trust from the stance progress at the phase), or with
    config.sensed_contact the feet's contact sensors. Before its first update its estimate is
    the start's (truth0)."""

    def init(truth0: Estimate) -> KalmanEstimatorState:
        return KalmanEstimatorState(kalman_init(robot, truth0.pos, truth0.rot, truth0.q), truth0)

    def update(state: KalmanEstimatorState, sensors, phase, contacts) -> KalmanEstimatorState:
        if config.sensed_contact:
            stance, progress = jnp.asarray(contacts) > 0.5, None
        else:
            stance = gait_lib.in_stance(gait, phase)
            progress = gait_lib.stance_progress(gait, phase)
        return KalmanEstimatorState(*kalman_step(robot, config, state.filter,
                                                 sensors_from_vector(sensors), stance, sim_dt,
                                                 progress))

    return Estimator(name, True, init, update, lambda state, truth_now: state.estimate)


def make(name: str, robot: RobotConfig, gait: str, sim_dt: float) -> Estimator:
    """The estimator called `name` (one of ESTIMATORS) for `robot` walking `gait`."""
    if name == "truth":
        return truth_estimator()
    if name in FILTERS:
        return kalman_estimator(robot, gait_lib.get_gait(gait), sim_dt, FILTERS[name], name)
    raise ValueError(f"estimator={name!r} unknown; allowed: {', '.join(ESTIMATORS)}")
