"""The RL-augmented MPC quadruped as a Brax environment on MJX.

One env step = one policy/MPC step (dt_mpc = 30 ms): the action in [−1, 1]^18 is scaled into the
task's bounds (Δα, Δa, Δq), the MPC is built and solved with the warm-started ADMM, then the 1 kHz
leg control and MJX physics run `substeps` times in a `lax.scan`. The controller is the same code
as the CPU deployment loop (`rlmpc_jax.controller`); only the QP backend differs.

State.info holds everything that is not MJX data: the controller state, the command and its
schedule, the disturbance and payload, the observation history, the step count and the RNG.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from rlmpc_jax import controller as ctl
from rlmpc_jax import estimator, mpc, observation, qp, robots, scene
from rlmpc_jax import gait as gait_lib
from rlmpc_jax.envs.tasks import TaskConfig


# The keys of State.info that belong to one episode (reset by envs.wrappers.AutoResetWrapper).
EPISODE_INFO_KEYS = ("ctrl", "command", "command_target", "disturbance", "payload_force",
                     "payload_offset", "last_action", "history", "step", "kalman", "estimate")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Environment parameters beyond the task: admm_iters (warm-started, per MPC step),
    reset_noise (joint angle noise at reset, rad), num_terrain_boxes (MJX box count),
    estimator: what the controller and the policy see, "truth" (the simulator's state) or
    "kalman" (the CPU loop's `estimator=kalman`: IMU and encoders with
    estimator.SENSOR_NOISE_STD noise, the same Kalman filter at every sim step; flat ground only).
    Rewards, metrics and the fall test always use the true state."""

    admm_iters: int = 20
    reset_noise: float = 0.05
    num_terrain_boxes: int = 24
    estimator: str = "truth"

    def __post_init__(self):
        if self.estimator not in estimator.ESTIMATORS:
            raise ValueError(f"estimator={self.estimator!r}; allowed: {', '.join(estimator.ESTIMATORS)}")


class QuadrupedEnv(Env):
    """Brax Env: reset(rng) -> State; step(State, action (18,)) -> State."""

    def __init__(self, task: TaskConfig, robot: str = "a1", env: EnvConfig = EnvConfig(),
                 controller: ctl.ControllerConfig | None = None):
        from mujoco import mjx

        self.task = task
        self.env_config = env
        self.robot = robots.get(robot)
        self.controller = controller or ctl.ControllerConfig(
            gait=task.gait, swing_height=task.swing_height, sim_dt=task.sim_dt,
            ground_from_stance_feet=task.ground_from_stance_feet)
        terrain = self._terrain(task, env)
        model = scene.build_model(self.robot, terrain)
        model.opt.timestep = task.sim_dt
        model.opt.iterations = task.solver_iterations
        model.opt.ls_iterations = task.ls_iterations
        self.mj_model = model
        self.mjx_model = mjx.put_model(model)
        self._mjx = mjx
        foot_ids = [model.geom(g).id for g in robots.FOOT_GEOMS]
        self._foot_ids = np.array(foot_ids)
        self._trunk_id = model.body("trunk").id
        self._settings = qp.ADMMSettings(iters=env.admm_iters)
        self._solver = ctl.admm_solver(self._settings)
        self._kalman_config = estimator.KalmanConfig()
        self._gait = gait_lib.get_gait(self.controller.gait)
        if env.estimator == "kalman":
            estimator.require_flat_ground(task.terrain, f"env.estimator=kalman with task {task.name!r}")
        bounds = np.concatenate([task.alpha_bound, task.accel_bound, np.full(12, task.dq_bound)])
        self.action_bounds = bounds.astype(np.float32)
        self._episode_steps = int(round(task.episode_s / self.controller.mpc.dt))

    @staticmethod
    def _terrain(task: TaskConfig, env: EnvConfig) -> scene.TerrainConfig:
        if task.terrain == "flat":
            return scene.TerrainConfig()
        if task.terrain == "stairs":
            return scene.TerrainConfig(kind="stairs", step_height=task.terrain_height_range[1])
        hi = task.terrain_height_range[1]
        return scene.TerrainConfig(kind="blocks", num_blocks=env.num_terrain_boxes,
                                   block_heights=(hi, hi, hi))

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
        gives each env its own terrain scale: env k's boxes (heights and centres) are the built
        scene's, made at the range's top, scaled by lo/hi + (1 − lo/hi)·(k + ½)/B, so that the
        step height (stairs) covers task.terrain_height_range evenly; blocks, drawn in
        [0.07, hi] each, are scaled alike. None for flat ground or a single height.

        The scales depend on B only, not on `rng`: the batched model is a constant of the
        compiled training step, and one that changed with the seed (which a resume advances)
        would miss the compilation cache on every resume. Scaling only lowers boxes, so MJX's
        bounding volumes from the built model stay valid.
        """
        lo, hi = self.task.terrain_height_range
        if self.task.terrain == "flat" or not lo < hi:
            return None
        box_ids = np.array(scene.terrain_geom_ids(self.mj_model))

        def randomize(sys, rng):
            batch = rng.shape[0]
            scale = lo / hi + (1.0 - lo / hi) * (jnp.arange(batch, dtype=jnp.float32) + 0.5) / batch
            size = jnp.broadcast_to(sys.geom_size, (batch,) + sys.geom_size.shape)
            pos = jnp.broadcast_to(sys.geom_pos, (batch,) + sys.geom_pos.shape)
            size = size.at[:, box_ids, 2].multiply(scale[:, None])
            pos = pos.at[:, box_ids, 2].multiply(scale[:, None])
            batched = sys.tree_replace({"geom_size": size, "geom_pos": pos})
            in_axes = jax.tree_util.tree_map(lambda _: None, sys)
            return batched, in_axes.tree_replace({"geom_size": 0, "geom_pos": 0})

        return randomize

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
        robot = self.robot
        rng, k_q, k_cmd, k_payload = jax.random.split(rng, 4)
        qpos = jnp.asarray(self.mj_model.qpos0, jnp.float32)
        qpos = qpos.at[2].set(robot.nominal_height)
        q = jnp.asarray(robot.nominal_q, jnp.float32)
        q = q + self.env_config.reset_noise * jax.random.uniform(k_q, (12,), minval=-1, maxval=1)
        qpos = qpos.at[7:19].set(q)
        data = self._mjx.make_data(self.mjx_model).replace(qpos=qpos)
        data = self._mjx.forward(self.mjx_model, data)
        est = estimator.truth(data.qpos, data.qvel)
        ctrl = ctl.init_state(robot, self.controller, est)
        kalman = estimator.kalman_init(robot, est.pos, est.rot, est.q)
        command, schedule = self._initial_command(k_cmd)
        payload_force, payload_offset = self._payload(k_payload)
        info = {
            "ctrl": ctrl,
            "command": command,
            "command_target": schedule,
            "disturbance": jnp.zeros(6, jnp.float32),
            "payload_force": payload_force,
            "payload_offset": payload_offset,
            "last_action": jnp.zeros(ctl.ACTION_SIZE, jnp.float32),
            "history": jnp.zeros((observation.HISTORY, observation.FRAME_SIZE), jnp.float32),
            "step": jnp.zeros((), jnp.int32),
            "kalman": kalman,
            "estimate": est,  # what the controller sees at the next step (estimator="kalman")
            "rng": rng,
        }
        frame = self._frame(data, ctrl, command, info["last_action"], est)
        info["history"] = observation.initial_history(frame)
        metrics = {"vel_error": jnp.zeros(()), "yaw_rate_error": jnp.zeros(()),
                   "energy": jnp.zeros(()), "survival": jnp.ones(()), "vx": jnp.zeros(())}
        return State(data, info["history"].reshape(-1), jnp.zeros(()), jnp.zeros(()), metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        robot, config, task = self.robot, self.controller, self.task
        info = dict(state.info)
        data = state.pipeline_state
        rng, k_cmd, k_dist = jax.random.split(info["rng"], 3)
        # The sensor noise's key apart from the split, so that truth-mode episodes (commands,
        # disturbances) are the same as before the Kalman mode existed.
        k_sensors = jax.random.fold_in(info["rng"], 0x5E45)
        normalised = jnp.clip(action, -1.0, 1.0)
        scaled = normalised * jnp.asarray(self.action_bounds)
        act = ctl.Action(scaled[0:3], scaled[3:6], scaled[6:18])
        command, target = self._advance_command(info, k_cmd)
        disturbance = self._advance_disturbance(info, k_dist)
        cmd = self._command_struct(command)

        kalman_mode = self.env_config.estimator == "kalman"
        seen = info["estimate"] if kalman_mode else estimator.truth(data.qpos, data.qvel)
        ctrl = ctl.mpc_update(robot, config, info["ctrl"], seen, cmd, act, self._solver)
        wrench = self._trunk_wrench(data, disturbance, info["payload_force"], info["payload_offset"])

        def substep(carry, key):
            data, ctrl, kalman, seen = carry
            e = estimator.truth(data.qpos, data.qvel)
            seen = seen if kalman_mode else e
            tau, ctrl = ctl.low_level(robot, config, ctrl, seen)
            xfrc = data.xfrc_applied.at[self._trunk_id].set(wrench)
            before = data
            data = self._mjx.step(self.mjx_model, data.replace(ctrl=tau, xfrc_applied=xfrc))
            if kalman_mode:
                kalman, seen = self._kalman_step(kalman, ctrl, before, data, key)
            power = jnp.sum(jnp.abs(tau * data.qvel[6:18])) * config.sim_dt
            vel_body = e.rot.T @ e.vel
            return (data, ctrl, kalman, seen), (power, vel_body[:2], e.omega[2])

        (data, ctrl, kalman, seen), (energy, vel_xy, yaw_rate) = jax.lax.scan(
            substep, (data, ctrl, info["kalman"], info["estimate"]),
            jax.random.split(k_sensors, config.substeps))
        energy = energy.sum()
        vel_xy = vel_xy.mean(0)
        yaw_rate = yaw_rate.mean()

        est = estimator.truth(data.qpos, data.qvel)
        seen = seen if kalman_mode else est
        info.update(ctrl=ctrl, command=command, command_target=target, disturbance=disturbance,
                    last_action=normalised, rng=rng, step=info["step"] + 1, kalman=kalman,
                    estimate=seen)
        frame = self._frame(data, ctrl, command, normalised, seen)
        info["history"] = observation.push(info["history"], frame)

        w = task.reward
        vel_error = jnp.linalg.norm(command[0:2] - vel_xy)
        yaw_error = jnp.abs(command[2] - yaw_rate)
        # Height above the controller's ground estimate (the world floor unless the task follows
        # the terrain: ControllerConfig.ground_from_stance_feet).
        height = est.pos[2] - ctrl.ground_height
        height_error = jnp.abs(height - robot.nominal_height)
        tilt = jnp.abs(est.rpy[0]) + jnp.abs(est.rpy[1])
        fallen = (height < robot.fall_height) | (jnp.abs(est.rpy[0]) > 1.0) | (jnp.abs(est.rpy[1]) > 1.0)
        fallen = fallen | ~jnp.all(jnp.isfinite(data.qpos))
        reward = (w.survival + w.velocity * (vel_error + yaw_error) + w.energy * energy
                  + w.height * (0.02 - height_error) + w.orientation * (0.1 - tilt)
                  + w.termination * fallen)
        done = fallen | (info["step"] >= self._episode_steps)
        # Keep keys wrappers added at reset (Brax's episode wrapper adds "reward").
        metrics = {**state.metrics, "vel_error": vel_error, "yaw_rate_error": yaw_error,
                   "energy": energy, "survival": 1.0 - fallen.astype(jnp.float32), "vx": vel_xy[0]}
        obs = info["history"].reshape(-1)
        obs = jnp.where(jnp.all(jnp.isfinite(obs)), obs, jnp.zeros_like(obs))
        return state.replace(pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32),
                             done=done.astype(jnp.float32), metrics=metrics, info=info)

    # --- pieces ----------------------------------------------------------------------------------
    def _kalman_step(self, kalman, ctrl, before, after, key):
        """The CPU loop's sensing after one sim step: the IMU as MuJoCo's sensors report it
        (computed at the start of the step, `before`, with the step's acceleration), the encoders
        after it, white noise of estimator.SENSOR_NOISE_STD, then one Kalman step."""
        imu = estimator.sensors_from_state(before.qpos, before.qvel, after.qacc)
        readings = estimator.Sensors(imu.quat, imu.gyro, imu.accel, after.qpos[7:19], after.qvel[6:18])
        noise = (jnp.asarray(estimator.SENSOR_NOISE_STD, jnp.float32)
                 * jax.random.normal(key, (34,), jnp.float32))
        sensors = estimator.sensors_from_vector(estimator.sensor_vector(readings) + noise)
        return estimator.kalman_step(self.robot, self._kalman_config, kalman, sensors,
                                     gait_lib.in_stance(self._gait, ctrl.phase),
                                     self.controller.sim_dt,
                                     gait_lib.stance_progress(self._gait, ctrl.phase))

    def _frame(self, data, ctrl, command, last_action, est):
        return observation.frame(self.robot, est, ctrl, self._command_struct(command),
                                 self._foot_contacts(data), last_action)

    def _command_struct(self, command):
        return mpc.Command(command[0:2], command[2], jnp.asarray(self.robot.nominal_height, jnp.float32))

    def _foot_contacts(self, data):
        """(4,) 1 where a foot touches something (MJX contact distance under 1 mm)."""
        con = data._impl.contact if hasattr(data, "_impl") else data.contact
        geom = con.geom
        active = con.dist < 1e-3
        feet = jnp.asarray(self._foot_ids)
        hits = ((geom[:, :1] == feet[None]) | (geom[:, 1:2] == feet[None])) & active[:, None]
        return jnp.any(hits, axis=0).astype(jnp.float32)

    def _initial_command(self, rng):
        task = self.task
        k1, k2, k3, k4 = jax.random.split(rng, 4)
        lo = jnp.array([task.vx_range[0], task.vy_range[0], task.yaw_range[0]], jnp.float32)
        hi = jnp.array([task.vx_range[1], task.vy_range[1], task.yaw_range[1]], jnp.float32)
        if task.command_mode == "uniform":
            command = jax.random.uniform(k1, (3,), minval=lo, maxval=hi)
            return command, command
        if task.command_mode == "constant":
            return hi, hi
        if task.command_mode == "forward_ramp":
            top = jax.random.uniform(k2, (), minval=lo[0], maxval=hi[0])
            # Steering while running: a per-episode yaw-rate target in yaw_range (0 by default).
            yaw = jax.random.uniform(k3, (), minval=lo[2], maxval=hi[2])
            return jnp.zeros(3, jnp.float32), jnp.stack([top, jnp.float32(0.0), yaw])
        if task.command_mode == "yaw_ramp":
            top = jax.random.uniform(k3, (), minval=lo[2], maxval=hi[2])
            sign = jnp.where(jax.random.bernoulli(k4), 1.0, -1.0)
            return jnp.zeros(3, jnp.float32), jnp.array([0.0, 0.0, sign * top], jnp.float32)
        # run_steer
        return jnp.zeros(3, jnp.float32), hi

    def _advance_command(self, info, rng):
        task, dt = self.task, self.controller.mpc.dt
        command, target = info["command"], info["command_target"]
        if task.command_mode == "uniform":
            period = max(1, int(round(task.resample_s / dt)))
            k1, k2 = jax.random.split(rng)
            lo = jnp.array([task.vx_range[0], task.vy_range[0], task.yaw_range[0]], jnp.float32)
            hi = jnp.array([task.vx_range[1], task.vy_range[1], task.yaw_range[1]], jnp.float32)
            fresh = jax.random.uniform(k1, (3,), minval=lo, maxval=hi)
            redraw = ((info["step"] + 1) % period == 0) & jax.random.bernoulli(k2, task.resample_prob)
            command = jnp.where(redraw, fresh, command)
            return command, command
        if task.command_mode == "constant":
            return command, target
        step = task.ramp_rate * dt
        if task.command_mode == "run_steer":
            vx = jnp.minimum(command[0] + step, target[0])
            steer = vx >= target[0]
            yaw = jnp.where(steer, target[2], 0.0)
            return jnp.stack([vx, 0.0 * vx, yaw]), target
        moved = command + jnp.sign(target - command) * jnp.minimum(jnp.abs(target - command), step)
        return moved, target

    def _advance_disturbance(self, info, rng):
        """The authors' model: every 0.3 s, w.p. 0.5, a new force/moment; held in between."""
        current = info["disturbance"]
        if not self.task.disturbances:
            return current
        period = max(1, int(round(0.3 / self.controller.mpc.dt)))
        ks = jax.random.split(rng, 8)
        fz = jnp.where(jax.random.bernoulli(ks[0], 0.3), 0.0, -80.0 * jax.random.uniform(ks[1]))
        fxy = jax.random.uniform(ks[2], (2,), minval=-20.0, maxval=20.0)
        tx = (fz * jax.random.uniform(ks[3], minval=-0.1, maxval=0.1)
              + jax.random.uniform(ks[4], minval=-2.0, maxval=2.0))
        ty = (fz * jax.random.uniform(ks[5], minval=-0.1, maxval=0.1)
              + jax.random.uniform(ks[6], minval=-3.0, maxval=3.0))
        fresh = jnp.array([fxy[0], fxy[1], fz, tx, ty, 0.0], jnp.float32)
        redraw = ((info["step"] + 1) % period == 0) & jax.random.bernoulli(ks[7], 0.5)
        return jnp.where(redraw, fresh, current)

    def _payload(self, rng):
        """Payload as a trunk load: weight m·g at a random offset (trunk frame)."""
        k1, k2 = jax.random.split(rng)
        mass = jax.random.uniform(k1, minval=0.0, maxval=self.task.payload_max_kg)
        offset = jax.random.uniform(k2, (3,), minval=jnp.array([-0.1, -0.05, 0.0]),
                                    maxval=jnp.array([0.1, 0.05, 0.05]))
        return jnp.array([0.0, 0.0, -9.81], jnp.float32) * mass, offset.astype(jnp.float32)

    def _trunk_wrench(self, data, disturbance, payload_force, payload_offset):
        """(6,) world force and torque on the trunk (about its COM, as xfrc_applied expects)."""
        rot = data.xmat[self._trunk_id]
        com = data.xipos[self._trunk_id]
        lever = data.xpos[self._trunk_id] + rot @ payload_offset - com
        torque = jnp.cross(lever, payload_force)
        return jnp.concatenate([disturbance[:3] + payload_force, disturbance[3:] + torque])
