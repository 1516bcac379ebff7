"""The robot's step between MuJoCo C steps: `rlmpc_jax.onboard` jitted for one run (`Loop`,
cached per configuration), the policy step, the per-step record (`StepInfo`)."""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from rlmpc_jax import controller as ctl
from rlmpc_jax import estimator as est
from rlmpc_jax import gait as gait_lib
from rlmpc_jax import mpc, observation, onboard, qp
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


def _info_slices():
    slices, start = [], 0
    for shape in _INFO_SHAPES:
        size = int(np.prod(shape))
        slices.append((start, start + size, shape))
        start += size
    return tuple(slices)


_INFO_SLICES = _info_slices()


def _unflatten_info(flat) -> StepInfo:
    flat = np.asarray(flat)
    return StepInfo(*(flat[a:b].reshape(shape) for a, b, shape in _INFO_SLICES))


def run_calls_inline(estimator: str) -> bool:
    """With the true state, let XLA's CPU client run each call in the calling thread
    (`jax_cpu_enable_async_dispatch` off); returns whether it did. The CPU loop waits for every
    call's torques anyway; with asynchronous dispatch each call went to the client's worker
    thread and back, two context switches a call (the ideal robot's step between ticks 85 ->
    18 µs, the twin's 82 -> 22 µs, the same numbers: tools/parts_compare.py). With a filter
    (`kalman`, `kalman_uneven`) its 18 x 18 covariance sends the programs to the executor's pool
    either way, and asynchronous dispatch lets the twin's second call be dispatched while the
    first runs (166 against 203 µs inline): those runs keep it. JAX reads the setting when it
    creates the CPU client, at a process's first computation: the CPU loop's entry points
    (deploy, experiments, capability, curves) and the experiment workers call this first; later
    in a process (library use after other computations) it changes nothing."""
    if estimator != "truth":
        return False
    jax.config.update("jax_cpu_enable_async_dispatch", False)
    return True


# XLA:CPU runs a program's operations one after the other in the calling thread only when every
# buffer they touch is at most 512 bytes (128 float32); otherwise its executor hands ready
# operations to its thread pool, and each call waits for that pool's thread (the ideal robot's
# step between ticks with one 143-float readings vector and one state vector 159 µs, in parts
# 85 µs, with asynchronous dispatch on the 2-core machine: tools/parts_compare.py,
# docs/benchmarks.md). So the jitted calls take and give the robot's state and its readings in
# parts of at most this size.
PART_FLOATS = 128


class StatePacking:
    """The robot's state (a pytree) as a tuple of float32 vectors, the form the jitted calls take
    and give back. Where every leaf fits, parts of at most PART_FLOATS: the leaves in tree order,
    each whole in one part, converted to float32 and back with `lax.convert_element_type` as
    `ravel_pytree` does (the bool and int32 leaves are small integers, exact in float32). Where a
    leaf is larger (the filter's 18 x 18 covariance) the executor hands operations to its pool
    whatever the parts, and the state is one part, `ravel_pytree`'s vector: in parts the Kalman
    runs were slower and rounded differently. `flat` is `ravel_pytree`'s vector either way and
    `from_flat` its inverse (both traceable)."""

    def __init__(self, state):
        leaves, self.treedef = jax.tree_util.tree_flatten(state)
        self.leaves = [(np.shape(leaf), jnp.result_type(leaf)) for leaf in leaves]
        sizes = [int(np.prod(shape)) for shape, _ in self.leaves]
        self._unravel = ravel_pytree(state)[1]
        self.parts = None  # leaf indices of each part; None: one part, ravel_pytree's
        if max(sizes, default=0) <= PART_FLOATS:
            self.parts, part, size = [], [], 0
            for i, n in enumerate(sizes):
                if part and size + n > PART_FLOATS:
                    self.parts.append(part)
                    part, size = [], 0
                part.append(i)
                size += n
            self.parts.append(part)

    def pack(self, state) -> tuple:
        if self.parts is None:
            return (ravel_pytree(state)[0],)
        leaves = jax.tree_util.tree_leaves(state)
        return tuple(jnp.concatenate([jax.lax.convert_element_type(jnp.ravel(leaves[i]),
                                                                   jnp.float32) for i in part])
                     for part in self.parts)

    def unpack(self, packed):
        if self.parts is None:
            return self._unravel(packed[0])
        leaves = [None] * len(self.leaves)
        for part, vector in zip(self.parts, packed):
            start = 0
            for i in part:
                shape, dtype = self.leaves[i]
                n = int(np.prod(shape))
                leaves[i] = jax.lax.convert_element_type(vector[start:start + n].reshape(shape),
                                                         dtype)
                start += n
        return jax.tree_util.tree_unflatten(self.treedef, leaves)

    def flat(self, packed):
        """(n,) float32 `ravel_pytree`'s vector of the packed state."""
        return ravel_pytree(self.unpack(packed))[0]

    def from_flat(self, vector) -> tuple:
        """The packed state of `ravel_pytree`'s vector (n,) of a state of this layout."""
        return self.pack(self._unravel(vector))


class Loop:
    """The robot's step (`rlmpc_jax.onboard`) between MuJoCo C steps, jitted, built once per
    robot/config. The robot's state stays packed on the device between calls, in the parts of
    `StatePacking`.

    Each sim step j of an MPC period the CPU loop makes one readings vector (`sensor_inputs`,
    `readings`); between ticks one call senses and acts (`sense_act`); at a tick it senses
    (`sense`), the policy reads its frame (`observe`), then `act` runs the MPC and the leg
    control. The same calls on the ideal robot and on a twin, whose steps differ inside; on a
    twin `sense` and `act` are two calls every sim step, `sense` left out where it cannot change
    the state (`senses_at`: the true state, away from the capture step).
    """

    def _start(self, qpos0, phase: float, sensors0=None) -> onboard.RobotState:
        dtype = jnp.float32
        truth0 = est.truth(jnp.asarray(qpos0, dtype), jnp.zeros(18, dtype))
        plant = None if self.ideal else twin_lib.plant_init(self.twin, truth0, sensors0)
        return onboard.initial(self.onboard, truth0, phase, plant)

    def initial(self, qpos0, phase: float, sensors0=None):
        """The packed robot state (onboard.RobotState) of a robot standing at qpos0, gait at
        phase (and, on a twin, the plant's: its sensor delay line full of sensors0 (34,))."""
        return self.packing.pack(self._start(qpos0, phase, sensors0))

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
        solver = (qp.piqp_solver(timings=qp_times) if qp_backend == "piqp"
                  else qp.admm_solver(ctl.MPC_ADMM))
        self.onboard = onboard.make(robot, config, estimator, solver, twin)
        # robot: the plant (its drives); self.robot: what the controller knows (twin's MPC model).
        self.plant_robot, self.robot, self.config = robot, self.onboard.model, config
        self.twin, self.ideal = twin, not self.onboard.twin_on
        self.estimator, self.solver, self.qp_times = self.onboard.estimator, solver, qp_times
        # On a twin sense and act stay two calls a step: fused, XLA rounds differently in
        # float32 and the committed results/twin runs would not replay.
        self.split = not self.ideal
        state = self._start(qpos0, 0.0)
        self.packing = StatePacking(state)  # the state's layout, the jitted steps' and initial's
        # An estimator without memory (the truth: no leaves in its state) has an update that
        # changes nothing (`senses_at`).
        self._memoryless = not jax.tree_util.tree_leaves(state.estimator)
        # With a memoryless estimator `sense` can change the state only where a twin holds the
        # next tick's estimate: the capture step (`twin.captures`; the CPU loop's draw is the
        # twin's own, `twin.fixed_draw`).
        self._capture_step = (None if self.ideal
                              else twin_lib.capture_step(twin, config.substeps))
        self._build()

    def senses_at(self, j: int) -> bool:
        """Whether `sense` at sim step j of an MPC period can change the packed state; where it
        cannot (a memoryless estimator, no capture at j) it returns its input bit for bit, and
        the loop leaves the call out (one jitted call a sim step fewer on a twin)."""
        return not self._memoryless or j == self._capture_step

    def _build(self):
        """The jitted calls: sense; act at a tick and between; sense and act fused (between
        ticks); the policy's frame."""
        unravel, pack, robot = self.packing.unpack, self.packing.pack, self.onboard

        def now_of(state, readings):
            return onboard.estimate(robot, state, est.truth(readings.qpos, readings.qvel))

        def sense(packed, parts, j):
            readings, z = onboard.split_readings(jnp.concatenate(parts))
            state = onboard.sense(robot, unravel(packed), readings, z)
            now = now_of(state, readings)
            return pack(onboard.hold(robot, state, now, j))

        def act(packed, parts, command, action, run_mpc: bool):
            """(packed, torques applied (12,), StepInfo flattened (35,)): three outputs (one
            concatenated vector rounds the torques differently, and committed runs would not
            replay)."""
            readings, _ = onboard.split_readings(jnp.concatenate(parts))
            state = unravel(packed)
            now = now_of(state, readings)
            if run_mpc:
                state = onboard.mpc_tick(robot, state, now, _command(command),
                                         ctl.Action.of_vector(action))
            tau, state = onboard.leg_step(robot, state, now, readings.qvel[6:18])
            ctrl = state.ctrl
            info = StepInfo(now.pos, now.vel, ctrl.forces, ctrl.contact_plan[0],
                            ctl.feet_world(robot.model, now), ctrl.ground_height)
            return pack(state), tau, _flatten_info(info)

        def sense_act(packed, parts, j, command, action, run_mpc: bool):
            return act(sense(packed, parts, j), parts, command, action, run_mpc)

        def observe(packed, parts, command, contacts, last_action):
            readings, _ = onboard.split_readings(jnp.concatenate(parts))
            state = unravel(packed)
            return onboard.observe(robot, state, now_of(state, readings), _command(command),
                                   contacts, last_action)

        # The un-jitted functions, for tools/parts_compare.py's one-vector variant.
        self.functions = {"sense": sense, "act": act, "sense_act": sense_act}
        self._sense = jax.jit(sense)
        self._act = {tick: jax.jit(functools.partial(act, run_mpc=tick)) for tick in (True, False)}
        self._sense_act = {tick: jax.jit(functools.partial(sense_act, run_mpc=tick))
                           for tick in (True, False)}
        self._observe = jax.jit(observe)

    # --- the calls of one sim step (the same on the ideal robot and a twin) ------------------
    def sensor_inputs(self, sensors, rng):
        """(34,) float32 sensor vector and the (68,) float32 normals of the twin's sensor model
        (zeros on the ideal robot, which adds its white noise here) of the true readings
        `sensors` (34,) float64: noise is drawn only for an estimator that reads the sensors."""
        z = np.zeros(68, np.float32)
        if self.ideal:
            if self.estimator.uses_sensors:
                sensors = sensors + rng.normal(0.0, 1.0, sensors.shape) * est.SENSOR_NOISE_STD
        elif self.estimator.uses_sensors:  # the twin's sensor model runs in `onboard.sense`
            z = rng.normal(0.0, 1.0, 68).astype(np.float32)
        return sensors.astype(np.float32), z

    @staticmethod
    def readings(qpos, qvel, sensors, found, z) -> tuple[np.ndarray, np.ndarray]:
        """One sim step's readings as the jitted calls take them (`readings_parts` of
        `onboard.flat_readings`): qpos (19,), qvel (18,), sensors (34,), found (4,), z (68,)."""
        flat = onboard.flat_readings(onboard.Readings(qpos, qvel, sensors, found), z, np)
        return Loop.readings_parts(flat)

    @staticmethod
    def readings_parts(flat, xp=np) -> tuple:
        """A READINGS_LAYOUT vector (onboard.READINGS_SIZE,) in the two float32 parts the jitted
        calls take (each at most PART_FLOATS): the readings (75,) and the normals z (68,) (xp:
        numpy for the loop's host-side vector, or jax.numpy)."""
        flat = xp.asarray(flat, xp.float32)
        return flat[:_READINGS_HEAD], flat[_READINGS_HEAD:]

    def sense(self, packed, readings, j: int):
        """The packed state after sim step j's sensing (`onboard.sense`, then `onboard.hold` of
        the estimate now)."""
        return self._sense(packed, readings, np.int32(j))

    def observe(self, packed, readings, command, contacts, last_action) -> np.ndarray:
        """(FRAME_SIZE,) the policy's observation frame at a tick (after `sense`)."""
        return np.asarray(self._observe(packed, readings, command, contacts, last_action))

    def act(self, packed, readings, command, action, run_mpc: bool):
        """(torques (12,) numpy, packed, StepInfo): the control of a sim step already sensed."""
        packed, tau, info = self._act[run_mpc](packed, readings, command, action)
        return np.asarray(tau), packed, _unflatten_info(info)

    def sense_act(self, packed, readings, j: int, command, action, run_mpc: bool):
        """`sense` then `act` in one call."""
        packed, tau, info = self._sense_act[run_mpc](packed, readings, np.int32(j), command,
                                                     action)
        return np.asarray(tau), packed, _unflatten_info(info)

    def warm_up(self, packed, qpos, qvel, command, action, with_policy: bool):
        """Compile every jitted piece before the clock starts (the results are thrown away)."""
        sensors = np.r_[1.0, np.zeros(33)].astype(np.float32)
        zeros4 = np.zeros(4, np.float32)
        readings = self.readings(qpos, qvel, sensors, zeros4, np.zeros(68, np.float32))
        sensed = self.sense(packed, readings, 0)
        for run_mpc in (True, False):
            jax.block_until_ready(self.act(sensed, readings, command, action, run_mpc)[1])
            jax.block_until_ready(self.sense_act(packed, readings, 0, command, action,
                                                 run_mpc)[1])
        if with_policy:
            self.observe(sensed, readings, command, zeros4, action)
        self.qp_times.clear()


# The readings' first part: Readings' fields (qpos, qvel, sensors, found); the second is z.
_READINGS_HEAD = onboard.READINGS_SIZE - dict(onboard.READINGS_LAYOUT)["z"]


def _command(command) -> mpc.Command:
    """The MPC's Command of a (4,) [vx, vy, yaw rate, height] vector."""
    return mpc.Command(command[0:2], command[2], command[3])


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
