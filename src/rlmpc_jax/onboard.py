"""The robot's own step, written once for both loops: sense → estimate → control → actuate.

What runs on the robot's computer between two physics steps, as pure JAX functions of the
robot's state (`RobotState`: the controller's, the estimator's and, on a twin, the plant's: its
sensor and torque delay lines, bias walk, held estimate and draws) and the plant's readings
(`Readings`). Per sim step i of an MPC period (j = i mod substeps; j = 0 is the 33 Hz tick):

    state = sense(robot, state, readings, z)          # sensor model, estimator update
    now = estimate(robot, state, truth)               # truth = estimator.truth(qpos, qvel)
    state = hold(robot, state, now, j)                # a twin keeps the next tick's estimate
    at a tick:  frame = observe(robot, state, now, command, contacts, last_action)
                (the policy runs on the frame's history)
                state = mpc_tick(robot, state, now, command, action)
    tau, state = leg_step(robot, state, now, readings.qvel[6:18])   # leg control, the drives
    physics step with tau; its readings are the next step's

The MJX env (`envs.quadruped_env`) runs the tick's hold and MPC once before a `lax.scan` of a
policy step's sim steps (leg step, `mjx.step`, sense of its readings): the tick a static choice,
not a select that would run the MPC every sim step; it senses the start readings at reset, as
the CPU loop's first step does. The CPU loop (`deploy.loop`) calls the same functions,
jitted, between MuJoCo C steps. The two loops differ in the physics call, in how each draws its
sensors' noise (numpy in the CPU loop, jax.random in MJX: the ideal robot's white noise is added
by the loop, a twin's sensor model runs in `sense` on the loop's standard normals) and in what
they record.

On a twin (`rlmpc_jax.twin`) the MPC and the policy read the estimate held at the capture step
(`twin.captures`: compute_delay sim steps before the tick, or the tick itself), the leg control
the estimate now, and the drives delay and limit the commanded torques.
"""
from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from rlmpc_jax import controller as ctl
from rlmpc_jax import estimator as est
from rlmpc_jax import mpc, observation
from rlmpc_jax import twin as twin_lib


class Robot(NamedTuple):
    """What the robot's computer is (static; hashable parts only).

    Fields:
      plant: the RobotConfig of the plant (its drives).
      model: the RobotConfig the controller, the filter and the observation use
        (`twin.controller_robot`: the twin's nominal model, or the plant's own).
      config: the ControllerConfig.
      estimator: the `estimator.Estimator`.
      solver: the MPC's QPSolver.
      twin: the TwinConfig; twin_on: whether it is not the ideal robot.
    """

    plant: Any
    model: Any
    config: ctl.ControllerConfig
    estimator: est.Estimator
    solver: Any
    twin: twin_lib.TwinConfig
    twin_on: bool


def make(plant_robot, config: ctl.ControllerConfig, estimator: str, solver,
         twin: twin_lib.TwinConfig) -> Robot:
    """The Robot of a plant, its controller config, an estimator name (estimator.ESTIMATORS),
    the MPC's solver and the twin; refuses a compute delay as long as the MPC period."""
    model = twin_lib.controller_robot(plant_robot, twin)
    twin_lib.capture_step(twin, config.substeps)
    return Robot(plant_robot, model, config, est.make(estimator, model, config.gait, config.sim_dt),
                 solver, twin, not twin_lib.is_ideal(twin))


class RobotState(NamedTuple):
    """The robot's own state between sim steps (leaves are arrays; a leading env axis in MJX).

    ctrl: controller.ControllerState.  estimator: the estimator's state.
    plant: twin.PlantState on a twin; None on the ideal robot.
    """

    ctrl: ctl.ControllerState
    estimator: Any
    plant: twin_lib.PlantState | None = None


class Readings(NamedTuple):
    """The plant's readings at a sim step (what MuJoCo computed in the step before).

    qpos (19,), qvel (18,): the simulator's state (the truth estimator's input; qvel[6:18] the
      joint speeds the drives act at).
    sensors (34,): the sensor vector (`estimator.sensor_vector` order): on the ideal robot with
      its white noise already added (for an estimator that reads it); on a twin the true
      readings, which `sense` passes through the twin's sensor model.
    found (4,): the foot contact sensors' readings (robots.FOOT_CONTACT_SENSORS).
    """

    qpos: jax.Array
    qvel: jax.Array
    sensors: jax.Array
    found: jax.Array


# The readings of a sim step and the twin's normals as one float32 vector (the CPU loop's one
# input a call; the MJX env's trace of its robot's step): Readings' fields in their order, then
# z, with their sizes.
READINGS_LAYOUT = tuple(zip(Readings._fields + ("z",), (19, 18, 34, 4, 68)))
READINGS_SIZE = sum(size for _, size in READINGS_LAYOUT)  # 143


def flat_readings(readings: Readings, z, xp=jnp):
    """(READINGS_SIZE,) the readings and the normals z (68,) in READINGS_LAYOUT (xp: jax.numpy,
    or numpy for the CPU loop's host-side vector)."""
    return xp.concatenate([*readings, z])


def split_readings(flat):
    """(Readings, z (68,)) of a READINGS_LAYOUT vector (READINGS_SIZE,)."""
    parts, start = [], 0
    for _, size in READINGS_LAYOUT:
        parts.append(flat[start:start + size])
        start += size
    return Readings(*parts[:-1]), parts[-1]


def initial(robot: Robot, truth0: est.Estimate, phase=0.0, plant=None) -> RobotState:
    """The state of a robot standing at truth0, gait at `phase`; plant: the twin's PlantState
    (`twin.plant_init`; required on a twin, ignored on the ideal robot)."""
    ctrl = ctl.init_state(robot.model, robot.config, truth0, robot.solver, phase=phase)
    if robot.twin_on and plant is None:
        raise ValueError("onboard.initial: a twin needs its plant state (twin.plant_init)")
    return RobotState(ctrl, robot.estimator.init(truth0), plant if robot.twin_on else None)


def sense(robot: Robot, state: RobotState, readings: Readings, z) -> RobotState:
    """The sensing of a sim step: on a twin the sensor model (`twin.corrupt_sensors` on the
    standard normals z (68,): noise, bias walk, delays; unused by an estimator that does not
    read the sensors), then the estimator's update."""
    ctrl, est_state, plant = state
    sensors = readings.sensors
    if robot.twin_on and robot.estimator.uses_sensors:
        sensors, plant = twin_lib.corrupt_sensors(robot.twin, plant, sensors,
                                                  est.SENSOR_NOISE_STD, z[:34], z[34:],
                                                  robot.config.sim_dt)
    est_state = robot.estimator.update(est_state, sensors, ctrl.phase, readings.found)
    return RobotState(ctrl, est_state, plant)


def hold(robot: Robot, state: RobotState, now: est.Estimate, j) -> RobotState:
    """On a twin, the estimate `now` held for the next tick where sim step j of the MPC period
    (traced or not; one outside 0..substeps-1 never captures) is the capture step
    (`twin.captures`); the ideal robot holds nothing."""
    if not robot.twin_on:
        return state
    plant = twin_lib.hold_estimate(state.plant, now,
                                   twin_lib.captures(state.plant, j, robot.config.substeps))
    return state._replace(plant=plant)


def estimate(robot: Robot, state: RobotState, truth: est.Estimate) -> est.Estimate:
    """The estimate now (the leg control's): the estimator's current one; truth: the
    simulator's state (`estimator.truth(qpos, qvel)`, which the truth estimator returns)."""
    return robot.estimator.current(state.estimator, truth)


def seen_at_tick(robot: Robot, state: RobotState, now: est.Estimate) -> est.Estimate:
    """The estimate the MPC and the policy read at a tick: the held one on a twin, else now."""
    return state.plant.held if robot.twin_on else now


def observe(robot: Robot, state: RobotState, now: est.Estimate, command: mpc.Command,
            contacts, last_action):
    """(observation.FRAME_SIZE,) the policy's frame at a tick. contacts (4,): the measured foot
    contacts; last_action (18,): the policy's last normalised action."""
    return observation.frame(robot.model, seen_at_tick(robot, state, now), state.ctrl, command,
                             contacts, last_action)


def mpc_tick(robot: Robot, state: RobotState, now: est.Estimate, command: mpc.Command,
             action: ctl.Action) -> RobotState:
    """The MPC of a tick (`controller.mpc_update`) on the estimate seen at the tick."""
    ctrl = ctl.mpc_update(robot.model, robot.config, state.ctrl, seen_at_tick(robot, state, now),
                          command, action, robot.solver)
    return state._replace(ctrl=ctrl)


def leg_step(robot: Robot, state: RobotState, now: est.Estimate, joint_speeds):
    """One sim step of leg control on the estimate now (`controller.low_level`; a twin's gain
    draws scale it) and, on a twin, the drives (`twin.plant_torque` at the true joint speeds
    (12,)). Returns (torques applied (12,), state)."""
    if not robot.twin_on:
        tau, ctrl = ctl.low_level(robot.model, robot.config, state.ctrl, now)
        return tau, state._replace(ctrl=ctrl)
    plant = state.plant
    tau_cmd, ctrl = ctl.low_level(robot.model, robot.config, state.ctrl, now,
                                  (plant.draw.kp_scale, plant.draw.kd_scale))
    tau, plant = twin_lib.plant_torque(robot.plant, robot.twin, plant, tau_cmd, joint_speeds)
    return tau, RobotState(ctrl, state.estimator, plant)
