"""The controller between MuJoCo C steps: the jitted MPC/policy tick and leg control of one run
(`Loop`, cached per configuration), the policy step, the per-step record (`StepInfo`)."""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from rlmpc_jax import controller as ctl
from rlmpc_jax import estimator as est
from rlmpc_jax import gait as gait_lib
from rlmpc_jax import mpc, observation, qp
from rlmpc_jax import twin as twin_lib
from rlmpc_jax.deploy.args import DEFAULT_SWING_HEIGHT, DeployArgs


def with_policy(args: DeployArgs):
    """(args, policy, notes): the run's arguments with the controller the policy was trained
    with (its ground mode; its gait and swing height where gait= / swing_height= were not given),
    the loaded NumpyPolicy (None for policy=none), and one-line notes where the policy was
    trained on another robot, gait, swing height or twin (transfer is legitimate, but said). A
    bad file or a contradicting ground mode raises ValueError with one line. deploy.run and
    evaluate.build_case both use it."""
    gait = args.gait if args.gait is not None else "trot"
    if args.policy == "none":
        swing = DEFAULT_SWING_HEIGHT if args.swing_height is None else args.swing_height
        return dataclasses.replace(args, gait=gait, swing_height=swing), None, []
    from rlmpc_jax import policy as policy_lib

    policy = policy_lib.load_npz(args.policy)
    if args.ground_from_stance_feet and not policy.ground_from_stance_feet:
        raise ValueError(f"ground_from_stance_feet=true, but {args.policy} was trained with the "
                         "world-floor controller; allowed: false")
    if args.gait is None and policy.gait in gait_lib.GAIT_NAMES:
        gait = policy.gait
    notes = []
    if policy.robot != args.robot:
        notes.append(f"{args.policy} was trained on {policy.robot} (task {policy.task}); it runs "
                     f"on {args.robot} here (zero-shot transfer)")
    swing = args.swing_height
    if swing is None:
        swing = policy.swing_height if policy.swing_height is not None else DEFAULT_SWING_HEIGHT
    elif policy.swing_height is not None and abs(swing - policy.swing_height) > 1e-9:
        notes.append(f"{args.policy} was trained with swing_height={policy.swing_height:g}; it "
                     f"runs with swing_height={swing:g} here")
    if policy.twin != args.twin:
        notes.append(f"{args.policy} was trained on twin={policy.twin}; it runs on "
                     f"twin={args.twin} here")
    if policy.gait != gait:
        notes.append(f"{args.policy} was trained with gait {policy.gait} (task {policy.task}); it "
                     f"runs with gait {gait} here")
    args = dataclasses.replace(args, gait=gait,
                               ground_from_stance_feet=policy.ground_from_stance_feet,
                               swing_height=swing)
    return args, policy, notes


# The log's series (one row a sim step) and the shape of a row.
LOG_SHAPES = {"time": (), "base_pos": (3,), "base_quat": (4,), "base_vel_world": (3,),
              "base_omega_body": (3,), "command": (4,), "planned_contacts": (4,),
              "actual_contacts": (4,), "mpc_forces": (4, 3), "contact_forces": (4, 3),
              "torques": (12,), "estimated_pos": (3,), "estimated_vel": (3,), "foot_pos": (4, 3),
              "ground_height": (), "action": (18,)}


_LOOPS: dict = {}


class StepInfo(NamedTuple):
    """What one control step reports to the CPU loop (numpy, read by name).

    Fields:
      est_pos: (3,) estimated trunk position, world (m).
      est_vel: (3,) estimated trunk velocity, world (m/s).
      forces: (4, 3) MPC ground reaction forces, world (N).
      plan: (4,) planned contacts now (1 stance).
      feet: (4, 3) foot centres from the estimate, world (m).
      ground: () the controller's ground height (m).
    """

    est_pos: np.ndarray
    est_vel: np.ndarray
    forces: np.ndarray
    plan: np.ndarray
    feet: np.ndarray
    ground: np.ndarray


# The jitted steps return StepInfo flattened into one vector (one device-to-host copy a step);
# `_unflatten_info` reads it back in this layout.
_INFO_SHAPES = ((3,), (3,), (4, 3), (4,), (4, 3), ())


def _flatten_info(info: StepInfo):
    return ravel_pytree(tuple(info))[0]


def _unflatten_info(flat) -> StepInfo:
    flat = np.asarray(flat)
    parts, start = [], 0
    for shape in _INFO_SHAPES:
        size = int(np.prod(shape))
        parts.append(flat[start:start + size].reshape(shape))
        start += size
    return StepInfo(*parts)


class Loop:
    """The jitted pieces of one deployment, built once per robot/config.

    Each sim step the CPU loop calls `sensor_inputs` (noise), `sense`, at a tick `observe`
    (the policy's frame), then `act` (the MPC at a tick, the leg control, the drives): the same
    calls on the ideal robot and on a twin, whose pieces differ inside.
    """

    def initial(self, qpos0, phase: float, sensors0=None):
        """The packed controller and estimator state of a robot standing at qpos0, gait at
        phase (and, on a twin, the plant's: its sensor delay line full of sensors0 (34,))."""
        dtype = jnp.float32
        truth0 = est.truth(jnp.asarray(qpos0, dtype), jnp.zeros(18, dtype))
        ctrl0 = ctl.init_state(self.robot, self.config, truth0, self.solver, phase=phase)
        state = (ctrl0, self.estimator.init(truth0))
        if not self.ideal:
            state = state + (twin_lib.plant_init(self.twin, truth0, sensors0),)
        packed, self._unravel = ravel_pytree(state)
        return packed

    @classmethod
    def cached(cls, robot, config, estimator: str, qp_backend: str, qpos0,
               twin: twin_lib.TwinConfig = twin_lib.TwinConfig()):
        """One loop per (robot, controller config, estimator, QP backend, twin) in a process: a
        worker running many deployments compiles each once."""
        key = (robot.name, config, estimator, qp_backend, twin)
        if key not in _LOOPS:
            _LOOPS[key] = cls(robot, config, estimator, qp_backend, qpos0, [], twin)
        return _LOOPS[key]

    def __init__(self, robot, config: ctl.ControllerConfig, estimator: str, qp_backend: str,
                 qpos0, qp_times: list, twin: twin_lib.TwinConfig = twin_lib.TwinConfig()):
        # robot: the plant (its drives); self.robot: what the controller knows (twin's MPC model).
        self.plant_robot = robot
        self.twin, self.ideal = twin, twin_lib.is_ideal(twin)
        robot = twin_lib.controller_robot(robot, twin)
        self.robot, self.config = robot, config
        # The sim step of an MPC period that captures the next tick's estimate (refuses a compute
        # delay as long as the period).
        self.capture_at = twin_lib.capture_step(twin, config.substeps)
        self.estimator = est.make(estimator, robot, config.gait, config.sim_dt)
        self.solver = (qp.piqp_solver(timings=qp_times) if qp_backend == "piqp"
                       else qp.admm_solver(ctl.MPC_ADMM))
        self.qp_times = qp_times
        self.initial(qpos0, 0.0)  # the state's layout: sets the unravel the jitted steps use
        if self.ideal:
            self._build_ideal()
        else:
            self._build_twin()

    def _control(self, ctrl, mpc_estimate, estimate_now, command, action, run_mpc: bool,
                 gain_scale=None):
        """The MPC at a tick (on mpc_estimate) and the leg control (on estimate_now):
        (torque command (12,), ctrl, the StepInfo flattened)."""
        robot, config = self.robot, self.config
        if run_mpc:
            cmd = mpc.Command(command[0:2], command[2], command[3])
            act = ctl.Action(action[0:3], action[3:6], action[6:18])
            ctrl = ctl.mpc_update(robot, config, ctrl, mpc_estimate, cmd, act, self.solver)
        tau, ctrl = ctl.low_level(robot, config, ctrl, estimate_now, gain_scale)
        info = StepInfo(estimate_now.pos, estimate_now.vel, ctrl.forces, ctrl.contact_plan[0],
                        ctl.feet_world(robot, estimate_now), ctrl.ground_height)
        return tau, ctrl, _flatten_info(info)

    def _build_ideal(self):
        """The ideal robot: one jitted call a sim step (estimator, MPC at a tick, leg control)."""
        unravel, estimator, robot = self._unravel, self.estimator, self.robot

        def step(packed, qpos, qvel, sensors, found, command, action, run_mpc: bool):
            ctrl, est_state = unravel(packed)
            est_state = estimator.update(est_state, sensors, ctrl.phase, found)
            estimate_now = estimator.current(est_state, est.truth(qpos, qvel))
            tau, ctrl, info = self._control(ctrl, estimate_now, estimate_now, command, action,
                                            run_mpc)
            packed, _ = ravel_pytree((ctrl, est_state))
            return tau, packed, info

        def observe(packed, qpos, qvel, sensors, found, command, contacts, last_action):
            ctrl, est_state = unravel(packed)
            seen = estimator.peek(est_state, est.truth(qpos, qvel), sensors)
            cmd = mpc.Command(command[0:2], command[2], command[3])
            return observation.frame(robot, seen, ctrl, cmd, contacts, last_action)

        self._step = {True: jax.jit(lambda *a: step(*a, run_mpc=True)),
                      False: jax.jit(lambda *a: step(*a, run_mpc=False))}
        self._observe = jax.jit(observe)

    def _build_twin(self):
        """The twin (rlmpc_jax.twin), each sim step: sense (sensor model, estimator, the estimate
        held for the next tick), then act (the MPC at a tick on the held estimate, the leg
        control on the current one, the drives' delay and envelope); at a tick the policy reads
        the held estimate in between. (Two calls a step: fused into one between ticks, XLA
        rounds differently in float32 and the committed results/twin runs would not replay.)"""
        unravel, estimator, robot, twin = self._unravel, self.estimator, self.robot, self.twin
        noise_std, sim_dt = est.SENSOR_NOISE_STD, self.config.sim_dt
        unravel_estimate = ravel_pytree(est.truth(jnp.zeros(19), jnp.zeros(18)))[1]

        def sense(packed, qpos, qvel, sensors, found, z, capture):
            ctrl, est_state, plant = unravel(packed)
            if estimator.uses_sensors:
                sensors, plant = twin_lib.corrupt_sensors(twin, plant, sensors, noise_std,
                                                          z[:34], z[34:], sim_dt)
            est_state = estimator.update(est_state, sensors, ctrl.phase, found)
            estimate_now = estimator.current(est_state, est.truth(qpos, qvel))
            plant = twin_lib.hold_estimate(plant, estimate_now, capture)
            packed, _ = ravel_pytree((ctrl, est_state, plant))
            return packed, ravel_pytree(estimate_now)[0]

        def act(packed, estimate_flat, qvel, command, action, run_mpc: bool):
            ctrl, est_state, plant = unravel(packed)
            tau_cmd, ctrl, info = self._control(ctrl, plant.held, unravel_estimate(estimate_flat),
                                                command, action, run_mpc,
                                                (plant.draw.kp_scale, plant.draw.kd_scale))
            tau, plant = twin_lib.plant_torque(self.plant_robot, twin, plant, tau_cmd,
                                               qvel[6:18])
            packed, _ = ravel_pytree((ctrl, est_state, plant))
            return tau, packed, info

        def observe_held(packed, command, contacts, last_action):
            ctrl, est_state, plant = unravel(packed)
            cmd = mpc.Command(command[0:2], command[2], command[3])
            return observation.frame(robot, plant.held, ctrl, cmd, contacts, last_action)

        self._sense = jax.jit(sense)
        self._act = {True: jax.jit(lambda *a: act(*a, run_mpc=True)),
                     False: jax.jit(lambda *a: act(*a, run_mpc=False))}
        self._observe_held = jax.jit(observe_held)

    # --- the calls of one sim step (the same on the ideal robot and a twin) ------------------
    def sensor_inputs(self, sensors, rng):
        """(34,) float32 sensor vector and the (68,) float32 noise draws (None on the ideal
        robot, which adds its white noise here) of the true readings `sensors` (34,) float64:
        noise is drawn only for an estimator that reads the sensors."""
        z = None
        if self.ideal:
            if self.estimator.uses_sensors:
                sensors = sensors + rng.normal(0.0, 1.0, sensors.shape) * est.SENSOR_NOISE_STD
        else:  # the twin's sensor model (noise, bias walk, delays) runs inside its jitted steps
            z = (rng.normal(0.0, 1.0, 68) if self.estimator.uses_sensors
                 else np.zeros(68)).astype(np.float32)
        return sensors.astype(np.float32), z

    def sense(self, packed, qpos, qvel, sensors, found, z, capture: bool):
        """(packed, sensed): on a twin the estimator's step now; on the ideal robot the inputs
        are kept for `act`, whose one call runs it. found: (4,) float32 the foot contact
        sensors' readings (`read_contact_sensors`, exact and undelayed on a twin too)."""
        if self.ideal:
            return packed, (qpos, qvel, sensors, found)
        return self._sense(packed, qpos, qvel, sensors, found, z, capture)

    def observe(self, packed, sensed, command, contacts, last_action) -> np.ndarray:
        """(FRAME_SIZE,) the policy's observation frame at a tick."""
        if self.ideal:
            return np.asarray(self._observe(packed, *sensed, command, contacts, last_action))
        return np.asarray(self._observe_held(packed, command, contacts, last_action))

    def act(self, packed, sensed, qvel, command, action, run_mpc: bool):
        """(torques (12,) numpy, packed, StepInfo): the control of one sim step."""
        if self.ideal:
            tau, packed, info = self._step[run_mpc](packed, *sensed, command, action)
        else:
            tau, packed, info = self._act[run_mpc](packed, sensed, qvel, command, action)
        return np.asarray(tau), packed, _unflatten_info(info)

    def warm_up(self, packed, qpos, qvel, command, action, with_policy: bool):
        """Compile every jitted piece before the clock starts (the results are thrown away)."""
        sensors = np.r_[1.0, np.zeros(33)].astype(np.float32)
        zeros4 = np.zeros(4, np.float32)
        packed, sensed = self.sense(packed, qpos, qvel, sensors, zeros4, np.zeros(68, np.float32),
                                    True)
        for run_mpc in (True, False):
            jax.block_until_ready(self.act(packed, sensed, qvel, command, action, run_mpc)[1])
        if with_policy:
            self.observe(packed, sensed, command, zeros4, action)
        self.qp_times.clear()


class PolicyStep:
    """The policy at a tick: observation history, normalised action, physical action."""

    def __init__(self, policy):
        self.policy = policy
        self.history = None
        self.last_normalised = np.zeros(ctl.ACTION_SIZE, np.float32)
        self.action = np.zeros(ctl.ACTION_SIZE, np.float32)  # [Δα, Δa, Δq] in force

    def __call__(self, frame_now) -> bool:
        """Push the frame, run the policy; False when its output is not finite."""
        history = self.history
        self.history = (np.tile(frame_now, (observation.HISTORY, 1)) if history is None
                        else np.concatenate([frame_now[None], history[:-1]]))
        self.last_normalised = self.policy(self.history.reshape(-1)).astype(np.float32)
        if not np.all(np.isfinite(self.last_normalised)):
            return False
        phys = self.policy.to_physical(self.last_normalised)
        self.action = np.concatenate([phys.d_alpha, phys.d_accel, phys.dq]).astype(np.float32)
        return True
