"""The RL-augmented MPC quadruped as a Brax environment on MJX.

One env step = one policy/MPC step (dt_mpc = 30 ms): the action in [−1, 1]^18 is scaled into the
task's bounds (Δα, Δa, Δq), the MPC is built and solved with the warm-started ADMM, then the 1 kHz
leg control and MJX physics run `substeps` times in a `lax.scan`. The controller is the same code
as the CPU deployment loop (`rlmpc_jax.controller`); only the QP backend differs.

State.info holds everything that is not MJX data: info["episode"] (an `EpisodeState`: the
controller state, the command and its schedule, the disturbance and payload, the observation
history, the step count, the filter and the twin's plant) and info["rng"].

Evaluation of the CPU loop's randomised scenarios (`rlmpc_jax.conditions`,
`evaluate.evaluate_case`): `reset_with(rng, EpisodeConditions)` starts an episode from a deploy
draw (start pose, joint offsets, gait phase); `step` then applies its pushes at the sim-step
resolution and records the trunk's state and the fall test after every sim step
(info["base_trace"], info["fall_trace"]). `episode_conditions(draw)` builds the conditions as
`deploy.run` applies them, and `scene_batch(terrains, payloads)` gives each env the scene deploy
builds for it (friction, payload place, block layout). Training never uses them and runs exactly
as before.

The env's pieces that stand alone: `env_config` (EnvConfig), `commands` (the command schedule,
disturbances and payload of an episode), `per_env` (each env's terrain, body, scene and
conditions), `rewards`.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from rlmpc_jax import compat, estimator, mpc, observation, onboard, qp, robots, scene
from rlmpc_jax import controller as ctl
from rlmpc_jax import gait as gait_lib
from rlmpc_jax import twin as twin_lib
from rlmpc_jax.envs import commands, per_env, rewards
from rlmpc_jax.envs.env_config import EnvConfig
from rlmpc_jax.envs.per_env import EpisodeConditions
from rlmpc_jax.envs.tasks import TaskConfig
from rlmpc_jax.precision import full_float32


class SubstepOut(NamedTuple):
    """What `QuadrupedEnv._physics` reports of each sim step (its scan stacks them: a leading
    substeps axis).

    power: () |τ · q̇| × dt (J).  vel_xy: (2,) trunk-frame forward and lateral speed (m/s).
    yaw_rate: () trunk yaw rate (rad/s).
    base: (13,) the trunk's qpos[0:7] and qvel[0:6] after the step; fell: () the fall test after
      it. Both None unless the episode runs a drawn condition (`reset_with`).
    tau: (12,) the torques applied in the step; readings: (onboard.READINGS_SIZE,) what the
      robot sensed after it (onboard.Readings and the normals z, `onboard.READINGS_LAYOUT`, the
      CPU loop's input). Both None unless the env traces the robot's step (QuadrupedEnv's
      trace_robot_step).
    """

    power: jax.Array
    vel_xy: jax.Array
    yaw_rate: jax.Array
    base: jax.Array | None = None
    fell: jax.Array | None = None
    tau: jax.Array | None = None
    readings: jax.Array | None = None


class EpisodeState(NamedTuple):
    """What one episode carries from env step to env step: State.info["episode"], which
    envs.wrappers.AutoResetWrapper replaces whole when the episode ends. Leaves are arrays, with
    a leading env axis when batched.

    ctrl: the controller's state (`controller.ControllerState`: gait phase, MPC warm start,
      footholds, ground estimate, the last action).
    command (3,): (vx, vy, yaw rate) the MPC tracked at the last step (m/s, rad/s; heading frame).
    command_target (3,): where task.command_mode moves the command to (the ramps' tops).
    disturbance (6,): the held external force (N) and moment (N m) on the trunk (world frame).
    payload_force (3,): the payload's weight (N, world).  payload_offset (3,): where it acts
      (m, trunk frame).
    last_action (18,): the last action, clipped to [-1, 1].
    history (observation.HISTORY, observation.FRAME_SIZE): the observation frames, newest first.
    step (): int32, env steps since the reset.
    estimator: the estimator's state (`estimator.Estimator`: empty for the truth; the Kalman
      filter's, with its last estimate); `QuadrupedEnv.estimate(state)` is what the controller
      sees.
    plant: the twin's plant state (`twin.PlantState`) with twin="realistic"; None on the ideal
      robot.
    """

    ctrl: ctl.ControllerState
    command: jax.Array
    command_target: jax.Array
    disturbance: jax.Array
    payload_force: jax.Array
    payload_offset: jax.Array
    last_action: jax.Array
    history: jax.Array
    step: jax.Array
    estimator: Any
    plant: twin_lib.PlantState | None = None


class QuadrupedEnv(Env):
    """Brax Env: reset(rng) -> State; step(State, action (18,)) -> State.

    controller: a ControllerConfig instead of task.controller (self.task then holds it).
    terrain, payload: the scene (`scene.build_model`) instead of the task's; None = the task's
    terrain (its top height) and no payload body (the task's payload is a trunk force).
    trace_robot_step: keep the readings sensed at reset (info["robot_start"] (143,)) and, after a
    step, each sim step's applied torques and the readings sensed after it (info["robot_trace"]
    (substeps, 12 + 143)), so that a test can replay the robot's step through the CPU loop."""

    def __init__(self, task: TaskConfig, robot: str = "a1", env: EnvConfig = EnvConfig(),
                 controller: ctl.ControllerConfig | None = None,
                 terrain: scene.TerrainConfig | None = None, payload: scene.Payload | None = None,
                 trace_robot_step: bool = False):
        from mujoco import mjx

        self._trace = trace_robot_step

        if controller is not None:  # instead of the task's
            task = dataclasses.replace(task, controller=controller)
        self.task = task
        self.env_config = env
        self.robot = robots.get(robot)  # the plant
        self.twin = twin_lib.get(env.twin)
        self._twin_on = not twin_lib.is_ideal(self.twin)
        self.controller = task.controller
        self.terrain = terrain if terrain is not None else self._terrain(task, env)
        self.payload = payload
        model = self._build_scene(self.terrain, payload)
        self.mj_model = model
        self._warp = env.physics == "warp"
        if self._warp and (missing := compat.warp_missing()):
            raise ValueError(f"env.physics=warp: {missing}")
        self.mjx_model = mjx.put_model(model, impl=env.physics)
        self._mjx = mjx
        if self._warp:  # MuJoCo Warp's default contact buffer of one world, for this model
            self._warp_contacts = mjx.make_data(model, impl="warp")._impl.naconmax
        # MJX's step at full float32 as the controller (rlmpc_jax.precision): JAX's default is
        # TensorFloat32 on H100/H200, while MuJoCo C (the CPU loop) computes in float64.
        self._mjx_step = full_float32(mjx.step)
        foot_ids = [model.geom(g).id for g in robots.FOOT_GEOMS]
        self._foot_ids = np.array(foot_ids)
        self._contact_adr = np.array([model.sensor(n).adr[0] for n in robots.FOOT_CONTACT_SENSORS])
        self._trunk_id = model.body("trunk").id
        self._ground_ids = np.flatnonzero(model.geom_priority == scene.GROUND_PRIORITY)
        self._box_ids = np.array(scene.terrain_geom_ids(model), np.int32)  # the fall test's ground
        self._settings = (ctl.MPC_ADMM if env.admm_iters == ctl.MPC_ADMM.iters
                          else dataclasses.replace(ctl.MPC_ADMM, iters=env.admm_iters))
        self._solver = qp.admm_solver(self._settings)
        self._gait = gait_lib.get_gait(self.controller.gait)
        # The robot's own step (rlmpc_jax.onboard), as the CPU loop's: what the controller and
        # the policy see (its estimator.Estimator), the MPC, the leg control, the twin's drives.
        self._onboard = onboard.make(self.robot, self.controller, env.estimator, self._solver,
                                     self.twin)
        self._estimator = self._onboard.estimator
        # What the controller (MPC, leg control, filter, observation) knows of the robot.
        self.ctl_robot = self._onboard.model
        estimator.require_terrain(env.estimator, task.terrain,
                                  f"env.estimator={env.estimator} with task {task.name!r}")
        bounds = np.concatenate([task.alpha_bound, task.accel_bound, np.full(12, task.dq_bound)])
        self.action_bounds = bounds.astype(np.float32)
        self._episode_steps = int(round(task.episode_s / self.controller.mpc.dt))
        substeps = self.controller.substeps
        if env.randomize.enabled and env.randomize.compute_delay_steps[1] >= substeps:
            raise ValueError(f"randomize.compute_delay_steps={env.randomize.compute_delay_steps}: "
                             f"the largest must be below the MPC period's {substeps} sim steps")

    def _build_scene(self, terrain: scene.TerrainConfig, payload: scene.Payload | None):
        model = scene.build_model(self.robot, terrain, payload,
                                  mjx_broad_phase=self.env_config.mjx_broad_phase)
        twin_lib.apply_to_model(model, self.robot, self.twin)
        model.opt.timestep = self.controller.sim_dt
        model.opt.iterations = self.task.solver_iterations
        model.opt.ls_iterations = self.task.ls_iterations
        return model

    @staticmethod
    def _terrain(task: TaskConfig, env: EnvConfig) -> scene.TerrainConfig:
        """The task's scene (`scene.scene_terrain`, the CPU loop's description): stairs of the
        task's riser (terrain_height_range[1]), tread and steps; env.num_terrain_boxes boxes in a
        field."""
        return scene.scene_terrain(task.terrain, task.terrain_height_range[1], task.step_length,
                                   task.num_steps, env_boxes=env.num_terrain_boxes)

    # --- Terrain randomisation ----------------------------------------------------------------
    @property
    def sys(self):
        """The MJX model the env steps; Brax's domain-randomisation wrapper swaps in each env's."""
        return self.mjx_model

    @sys.setter
    def sys(self, model):
        self.mjx_model = model

    def terrain_randomization(self):
        """Brax `randomization_fn(sys, rng (B, 2)) -> (sys batched over B envs, in_axes)` that
        gives each env its own scale of the task's terrain, spread evenly over
        task.terrain_height_range (`per_env.terrain_randomization`); None for flat ground, a
        field or a single height."""
        return per_env.terrain_randomization(self.task.terrain, self.task.terrain_height_range,
                                            self.mj_model)

    def randomization(self):
        """Brax `randomization_fn` of training: `terrain_randomization`'s per-env terrain (None
        when there is none). The twin's randomised ground friction, trunk mass and COM are not
        in it: they are drawn at every reset from the reset's key (`twin.draw_body`, kept in
        the episode's plant state) and set on the episode's model (`episode_model`), so that they
        vary with the run's seed and the env's index and between episodes (a batched model here
        is a constant of the compiled step, the same on every device)."""
        return self.terrain_randomization()

    def episode_model(self, body: twin_lib.BodyDraw | None):
        """The MJX model an episode steps: the env's (`sys`; one env's slice under a per-env
        terrain) with the episode's BodyDraw (friction, trunk mass and COM) set, None: the env's
        as it is (`per_env.episode_model`)."""
        return per_env.episode_model(self.mjx_model, self._trunk_id, self._ground_ids, body)

    # --- Per-env scenes and conditions (evaluation of the CPU loop's scenarios) --------------
    def scene_batch(self, terrains, payloads, probes=()):
        """(MJX model batched over envs, in_axes) of env k's scene scene.build_model(robot,
        terrains[k], payloads[k]) (payloads[k] None: no payload body), with this env's MJX
        settings: the CPU loop's scene of each run, so friction, the payload's place (and the
        inertias MuJoCo derives from it) and the block layout are each env's own.

        The scenes must have the env's structure (the same terrain kind and box count, a payload
        body where this env has one); the fields that differ are batched
        (`per_env.scene_batch`). probes: more (terrain, payload) scenes, not in the batch, whose
        differing fields are batched too: a caller whose envs may happen to agree (the same draw
        twice) keeps the batched structure, and so the compiled rollout, of the general case."""
        if len(terrains) != len(payloads) or not terrains:
            raise ValueError(f"scene_batch: {len(terrains)} terrains and {len(payloads)} payloads; "
                             "need as many of each, at least one")
        models = [self._build_scene(terrain, payload)
                  for terrain, payload in [*zip(terrains, payloads), *probes]]
        return per_env.scene_batch(self.mj_model, self.mjx_model, models, len(terrains))

    def episode_conditions(self, draw=None, pushes: int | None = None) -> EpisodeConditions:
        """The EpisodeConditions (numpy) of a `conditions.Conditions` draw on this env's robot,
        model and gait, applied as deploy.run applies it (`per_env.episode_conditions`). draw
        None: the nominal start, no push. pushes: push slots (default the draw's count)."""
        return per_env.episode_conditions(draw, self.robot, self.mj_model, self._gait.segments,
                                         pushes)

    # --- Brax Env interface -------------------------------------------------------------------
    @property
    def observation_size(self) -> int:
        return observation.OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return ctl.ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    def reset(self, rng: jax.Array) -> State:
        return self._reset(rng, None)

    def reset_with(self, rng: jax.Array, conditions: EpisodeConditions) -> State:
        """An episode from `conditions` (start pose and gait phase; pushes applied by `step`)
        instead of the reset noise; rng seeds the rest (the sensor noise with estimator=kalman).
        Its states carry info["conditions"], info["base_trace"] (substeps, 13): the trunk's
        qpos[0:7] and qvel[0:6] after each sim step of the last env step, and info["fall_trace"]
        (substeps,): the fall test after each of them (the step's own test is the last one), as
        the CPU loop tests after every sim step; zeros at reset."""
        return self._reset(rng, conditions)

    def _reset(self, rng: jax.Array, conditions: EpisodeConditions | None) -> State:
        robot = self.robot
        rng, k_q, k_cmd, k_payload = jax.random.split(rng, 4)
        if conditions is None:
            qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
            qpos = qpos.at[2].set(robot.nominal_height)
            q = jnp.asarray(robot.nominal_q, jnp.float32)
            q = q + self.env_config.reset_noise * jax.random.uniform(k_q, (12,), minval=-1,
                                                                     maxval=1)
            qpos = qpos.at[7:19].set(q)
        else:
            qpos = jnp.asarray(conditions.qpos, jnp.float32)
        body = None  # the episode's friction, trunk mass and COM (randomisation on the twin)
        if self._twin_on and self.env_config.randomize.enabled:
            body = twin_lib.draw_body(self.env_config.randomize,
                                      jax.random.fold_in(k_payload, 0xB0D7))
        data = self._make_data(qpos)
        if self.terrain.kind == "field" and conditions is None:
            # A fresh block field (scene.field_layout): the boxes ride on mocap bodies. (A
            # CPU-loop replay keeps its scene's own layout, the seed's, from the model.)
            layout = scene.field_layout(jax.random.fold_in(k_q, 0xF1E1D), self.terrain)
            data = data.replace(mocap_pos=layout)
        data = full_float32(self._mjx.forward)(self.episode_model(body), data)
        est = estimator.truth(data.qpos, data.qvel)
        phase = 0.0 if conditions is None else jnp.asarray(conditions.phase, jnp.float32)
        command, schedule = commands.initial_command(self.task, self.controller, k_cmd)
        payload_force, payload_offset = commands.draw_payload(self.task, k_payload)
        plant = None
        if self._twin_on:
            draw = twin_lib.draw_episode(self.twin, self.env_config.randomize,
                                         jax.random.fold_in(k_payload, 0x7A1))
            plant = twin_lib.plant_init(
                self.twin, est, self._true_sensors(data, data), draw,
                twin_lib.longest_torque_delay(self.twin, self.env_config.randomize), body=body)
        robot_state = onboard.initial(self._onboard, est, phase, plant)
        # The robot senses the start readings before its first control step, as the CPU loop's.
        readings, z = self._readings(data, data, jax.random.fold_in(k_cmd, 0x5E45))
        robot_state = onboard.sense(self._onboard, robot_state, readings, z)
        ctrl, est_state, plant = robot_state
        last_action = jnp.zeros(ctl.ACTION_SIZE, jnp.float32)
        frame = self._frame(data, robot_state, command, last_action)
        episode = EpisodeState(
            ctrl=ctrl, command=command, command_target=schedule,
            disturbance=jnp.zeros(6, jnp.float32), payload_force=payload_force,
            payload_offset=payload_offset, last_action=last_action,
            history=observation.initial_history(frame), step=jnp.zeros((), jnp.int32),
            estimator=est_state, plant=plant)
        info = {"episode": episode, "rng": rng}
        if self._trace:  # the start readings; each step's torques and readings (`step`)
            info["robot_start"] = onboard.flat_readings(readings, z)
            info["robot_trace"] = jnp.zeros((self.controller.substeps, 12 + onboard.READINGS_SIZE),
                                            jnp.float32)
        if conditions is not None:
            info["conditions"] = jax.tree_util.tree_map(jnp.asarray, conditions)
            info["base_trace"] = jnp.zeros((self.controller.substeps, 13), jnp.float32)
            info["fall_trace"] = jnp.zeros(self.controller.substeps, bool)
        metrics = {"vel_error": jnp.zeros(()), "yaw_rate_error": jnp.zeros(()),
                   "energy": jnp.zeros(()), "survival": jnp.ones(()), "vx": jnp.zeros(()),
                   "nonfinite": jnp.zeros(()), **{f"reward/{name}": jnp.zeros(())
                                                  for name in rewards.TERMS}}
        return State(data, episode.history.reshape(-1), jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """One policy step: the action scaled, the command and disturbance advanced, the MPC
        (`_mpc_tick`), `substeps` sim steps of leg control and physics (`_physics`), then the
        next observation and the reward (`_reward`)."""
        task, config = self.task, self.controller
        info = dict(state.info)
        episode = info["episode"]
        data = state.pipeline_state
        rng, k_cmd, k_dist = jax.random.split(info["rng"], 3)
        # The sensor noise's key apart from the split, so that truth-mode episodes (commands,
        # disturbances) are the same as before the Kalman mode existed.
        k_sensors = jax.random.fold_in(info["rng"], 0x5E45)
        normalised = jnp.clip(action, -1.0, 1.0)
        scaled = normalised * jnp.asarray(self.action_bounds)
        act = ctl.Action.of_vector(scaled)
        command, target = commands.advance_command(task, config, episode.command,
                                                   episode.command_target, episode.step, k_cmd)
        disturbance = commands.advance_disturbance(task, config, episode.disturbance,
                                                   episode.step, k_dist)
        # The command the observation frame of the next step shows (the next tick's in profile
        # mode: the CPU loop's policy reads the command of the tick it acts at).
        frame_command = commands.observed_command(task, config, command, episode.step)
        robot_state = self._mpc_tick(episode, data, self._command_struct(command), act)
        wrench = self._trunk_wrench(data, disturbance, episode.payload_force,
                                    episode.payload_offset)
        conditions = info.get("conditions")  # reset_with's episodes only
        (data, robot_state), outs = self._physics(data, robot_state, wrench, conditions,
                                                  episode.step, k_sensors)
        ctrl, est_state, plant = robot_state
        if conditions is not None:
            info["base_trace"], info["fall_trace"] = outs.base, outs.fell
        if self._trace:
            info["robot_trace"] = jnp.concatenate([outs.tau, outs.readings], axis=1)
        energy = outs.power.sum()
        vel_xy = outs.vel_xy.mean(0)
        yaw_rate = outs.yaw_rate.mean()

        est = estimator.truth(data.qpos, data.qvel)
        step = episode.step + 1
        # The policy at the next tick sees what the MPC will (`onboard.observe`).
        frame = self._frame(data, robot_state, frame_command, normalised)
        history = observation.push(episode.history, frame)
        info["episode"] = episode._replace(
            ctrl=ctrl, command=command, command_target=target, disturbance=disturbance,
            last_action=normalised, history=history, step=step, estimator=est_state,
            plant=plant)
        info["rng"] = rng
        reward, done, metrics = self._reward(state.metrics, action, data, est, ctrl, command,
                                             vel_xy, yaw_rate, energy, step)
        obs = history.reshape(-1)
        obs = jnp.where(jnp.all(jnp.isfinite(obs)), obs, jnp.zeros_like(obs))
        return state.replace(pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32),
                             done=done.astype(jnp.float32), metrics=metrics, info=info)

    def _mpc_tick(self, episode: EpisodeState, data, cmd: mpc.Command, act: ctl.Action):
        """The MPC at the policy step's tick (`onboard.mpc_tick`: on a twin on the estimate held
        for this tick). Returns the onboard.RobotState."""
        state = onboard.RobotState(episode.ctrl, episode.estimator, episode.plant)
        now = self._seen(state, data)
        state = onboard.hold(self._onboard, state, now, 0)
        return onboard.mpc_tick(self._onboard, state, now, cmd, act)

    def _physics(self, data, robot_state, wrench, conditions, step, k_sensors):
        """`substeps` sim steps (a lax.scan) of the robot's step (`onboard`: leg control on the
        estimate now, the drives on a twin), the trunk's wrench (and a condition's pushes), MJX
        physics, then the robot's sensing of the step's readings (for the next sim step).

        Returns:
          (data, robot_state) after the last sim step.
          outs: SubstepOut, one a sim step (stacked).
        """
        config, robot = self.controller, self._onboard
        substeps = config.substeps
        keys = jax.random.split(k_sensors, substeps)
        plant = robot_state.plant
        model = self.episode_model(None if plant is None else plant.body)

        def substep(carry, xs):
            data, state = carry
            e = estimator.truth(data.qpos, data.qvel)
            now = onboard.estimate(robot, state, e)
            # (the tick's own capture was made before the MPC, `_mpc_tick`: -1 captures nothing)
            state = onboard.hold(robot, state, now, jnp.where(xs["j"] > 0, xs["j"], -1))
            tau, state = onboard.leg_step(robot, state, now, data.qvel[6:18])
            if conditions is None:
                xfrc = data.xfrc_applied.at[self._trunk_id].set(wrench)
            else:
                push = per_env.push_wrench(conditions, xs["sim_step"])
                xfrc = data.xfrc_applied.at[self._trunk_id].set(wrench + push)
            before = data
            data = self._mjx_step(model, data.replace(ctrl=tau, xfrc_applied=xfrc))
            readings, z = self._readings(before, data, xs["key"])
            state = onboard.sense(robot, state, readings, z)
            power = jnp.sum(jnp.abs(tau * data.qvel[6:18])) * config.sim_dt
            vel_body = e.rot.T @ e.vel
            out = SubstepOut(power, vel_body[:2], e.omega[2])
            if self._trace:
                out = out._replace(tau=tau, readings=onboard.flat_readings(readings, z))
            if conditions is not None:  # the trunk and the fall test after this sim step
                fell = self._fallen(data)
                out = out._replace(base=jnp.concatenate([data.qpos[0:7], data.qvel[0:6]]),
                                   fell=fell)
            return (data, state), out

        xs = {"key": keys, "j": jnp.arange(substeps, dtype=jnp.int32)}
        if conditions is not None:
            xs["sim_step"] = step * substeps + xs["j"]
        return jax.lax.scan(substep, (data, robot_state), xs)

    def _reward(self, metrics, action, data, est, ctrl, command, vel_xy, yaw_rate, energy,
                step):
        """(reward, done, metrics) of a policy step from the true state after it (est), the
        tracked command (3,), the step's mean trunk-frame velocity (2,) and yaw rate and its
        energy (J). A fault (a non-finite action, state or reward) ends the episode as a fall
        with the finite fall penalty, so that no NaN reaches PPO; the auto-reset starts it
        afresh, and the "nonfinite" metric counts it (train's progress, evaluate)."""
        robot, w = self.robot, self.task.reward
        vel_error = jnp.linalg.norm(command[0:2] - vel_xy)
        yaw_error = jnp.abs(command[2] - yaw_rate)
        # Height above the controller's ground estimate (the world floor unless the task follows
        # the terrain: ControllerConfig.ground_from_stance_feet).
        height = est.pos[2] - ctrl.ground_height
        height_error = jnp.abs(height - robot.nominal_height)
        tilt = jnp.abs(est.rpy[0]) + jnp.abs(est.rpy[1])
        fallen = self._fallen(data)
        parts = rewards.weighted(w, rewards.terms(vel_error, yaw_error, energy, height_error,
                                                  tilt, fallen))
        reward = rewards.total(parts)
        nonfinite = ~(jnp.all(jnp.isfinite(action)) & jnp.all(jnp.isfinite(data.qpos))
                      & jnp.all(jnp.isfinite(data.qvel)) & jnp.isfinite(reward))
        reward = jnp.where(nonfinite, w.termination, reward)
        # The logged terms add up to the reward, a fault's too (all of it the fall penalty).
        parts = {name: jnp.where(nonfinite, w.termination if name == "termination" else 0.0, v)
                 for name, v in parts.items()}
        vel_error = jnp.where(nonfinite, 0.0, vel_error)
        yaw_error = jnp.where(nonfinite, 0.0, yaw_error)
        energy = jnp.where(nonfinite, 0.0, energy)
        fallen = fallen | nonfinite
        done = fallen | (step >= self._episode_steps)
        # Keep keys wrappers added at reset (Brax's episode wrapper adds "reward").
        metrics = {**metrics, "vel_error": vel_error, "yaw_rate_error": yaw_error,
                   "energy": energy, "survival": 1.0 - fallen.astype(jnp.float32),
                   "vx": jnp.where(nonfinite, 0.0, vel_xy[0]),
                   "nonfinite": nonfinite.astype(jnp.float32),
                   **{f"reward/{name}": v.astype(jnp.float32) for name, v in parts.items()}}
        return reward, done, metrics

    # --- pieces ----------------------------------------------------------------------------------
    def _make_data(self, qpos):
        """A fresh MJX Data of the env's model at `qpos`, in env.physics's implementation.

        MJX-Warp's is made from the MjModel (its make_data wants it). Its contacts are one pool
        for all the envs a vmap steps together (mujoco.mjx.warp.types.DATA_NON_VMAP): it holds
        env.warp_batch × MuJoCo Warp's default contacts of one env (`_warp_contacts`)."""
        if not self._warp:
            return self._mjx.make_data(self.mjx_model, impl="jax").replace(qpos=qpos)
        pool = self.env_config.warp_batch * self._warp_contacts
        return self._mjx.make_data(self.mj_model, impl="warp", naconmax=pool).replace(qpos=qpos)

    def _fallen(self, data):
        """The fall test of `data`'s true state (`scene.fall_test`, the CPU loop's rule): the
        trunk below robot.fall_height above the true ground under its x-y (this env's terrain
        boxes: its own scale and field layout, `scene.scene_boxes`), |roll| or |pitch| above
        1 rad, or a non-finite state."""
        est = estimator.truth(data.qpos, data.qvel)
        boxes = scene.scene_boxes(self.mjx_model, data, self._box_ids)
        too_low, tipped = scene.fall_test(est.pos, est.rpy[0], est.rpy[1], *boxes,
                                          self.robot.fall_height, jnp)
        return too_low | tipped | ~jnp.all(jnp.isfinite(data.qpos))

    def estimate(self, state: State):
        """The Estimate the controller and the policy see in `state` (its estimator's current
        one: the truth, or the filter's last update)."""
        episode = state.info["episode"]
        return self._seen(onboard.RobotState(episode.ctrl, episode.estimator, episode.plant),
                          state.pipeline_state)

    def _seen(self, robot_state: onboard.RobotState, data):
        """The estimate now (`onboard.estimate`) of `robot_state` with the true state of `data`."""
        return onboard.estimate(self._onboard, robot_state,
                                estimator.truth(data.qpos, data.qvel))

    def _readings(self, before, after, key):
        """(onboard.Readings, z) of one sim step from `before` to `after` (at reset both the
        start state), as the CPU loop reads MuJoCo after mj_step: the sensor vector
        (`_true_sensors`; made only for an estimator that reads it, zeros otherwise) with the
        ideal robot's white noise of estimator.SENSOR_NOISE_STD, or on a twin the true one and
        its sensor model's standard normals z (68,) (zeros where unused); the foot contact
        sensors of `after`."""
        z = jnp.zeros(68, jnp.float32)
        if not self._estimator.uses_sensors:
            vector = jnp.zeros(34, jnp.float32)
        elif self._twin_on:
            vector = self._true_sensors(before, after)
            z = jax.random.normal(key, (68,), jnp.float32)
        else:
            noise = (jnp.asarray(estimator.SENSOR_NOISE_STD, jnp.float32)
                     * jax.random.normal(key, (34,), jnp.float32))
            vector = self._true_sensors(before, after) + noise
        return onboard.Readings(after.qpos, after.qvel, vector,
                                self.foot_contact_sensors(after)), z

    @staticmethod
    def _true_sensors(before, after):
        """(34,) the sensors' true readings after a sim step: the IMU as MuJoCo's sensors report
        it (computed at the start of the step, `before`, with the step's acceleration), the
        encoders after it (`estimator.sensor_vector` order)."""
        imu = estimator.sensors_from_state(before.qpos, before.qvel, after.qacc)
        return estimator.sensor_vector(estimator.Sensors(imu.quat, imu.gyro, imu.accel,
                                                         after.qpos[7:19], after.qvel[6:18]))

    def _frame(self, data, robot_state: onboard.RobotState, command, last_action):
        """The policy's frame (`onboard.observe`) in `data` with `robot_state`, at the tick that
        comes: with the tick's capture made (as `_mpc_tick` makes it again before the MPC)."""
        now = self._seen(robot_state, data)
        robot_state = onboard.hold(self._onboard, robot_state, now, 0)
        return onboard.observe(self._onboard, robot_state, now, self._command_struct(command),
                               self._foot_contacts(data), last_action)

    def _command_struct(self, command):
        height = self.task.command_height
        height = self.robot.nominal_height if height is None else height
        return mpc.Command(command[0:2], command[2], jnp.asarray(height, jnp.float32))

    def foot_contact_sensors(self, data):
        """(4,) float32 readings of robots.FOOT_CONTACT_SENSORS (MuJoCo's named contact
        sensors, `scene.add_foot_contact_sensors`) in `data` (the state of its last forward
        pass): each foot's count of active contacts (distance below the margin, 0 here)."""
        return data.sensordata[jnp.asarray(self._contact_adr)]

    def _foot_contacts(self, data):
        """(4,) 1 where a foot touches something (MJX contact distance under 1 mm): the
        observation's contact flags, the policies' training input.

        Not from `foot_contact_sensors`: a MuJoCo contact sensor finds a contact where its
        distance is below the contact's include margin (margin − gap; both 0 in these scenes),
        the test that also makes the contact's constraint act (mjx/_src/sensor.py
        _sensor_contact, constraint.py: `dist - includemargin < 0`). So it reads 0 for a foot
        0-1 mm above the ground, where this test reads 1, and no margin can match the 1 mm
        without the constraint then acting from 1 mm too (other dynamics). The CPU loop
        (deploy) counts MuJoCo's contacts, the sensor's test.
        """
        if self._warp:
            # MJX-Warp pools the contacts of a batch's worlds (data._impl.contact__*, with their
            # world ids): an env under vmap cannot pick out its own. Its contact sensors are
            # computed per world: the flag is theirs (distance below 0, not 1 mm).
            return (self.foot_contact_sensors(data) > 0).astype(jnp.float32)
        con = compat.mjx_contacts(data)
        geom = con.geom
        active = con.dist < 1e-3
        feet = jnp.asarray(self._foot_ids)
        hits = ((geom[:, :1] == feet[None]) | (geom[:, 1:2] == feet[None])) & active[:, None]
        return jnp.any(hits, axis=0).astype(jnp.float32)

    def _trunk_wrench(self, data, disturbance, payload_force, payload_offset):
        """(6,) world force and torque on the trunk (about its COM, as xfrc_applied expects)."""
        rot = data.xmat[self._trunk_id]
        com = data.xipos[self._trunk_id]
        lever = data.xpos[self._trunk_id] + rot @ payload_offset - com
        torque = jnp.cross(lever, payload_force)
        return jnp.concatenate([disturbance[:3] + payload_force, disturbance[3:] + torque])
