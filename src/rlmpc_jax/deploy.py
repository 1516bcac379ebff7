"""The CPU deployment loop: MuJoCo (C) at 1 kHz, the controller as a robot's computer runs it.

    python -m rlmpc_jax.deploy robot=a1 gait=trot vx=1.0 duration=20 qp=piqp estimator=truth \
        out=summary.json log=timeseries.npz
    python -m rlmpc_jax.deploy robot=a1 commands=profile.csv duration=15   # a command profile:
        # CSV t,vx,vy,yaw_rate (held until the next row), instead of vx/vy/yaw_rate and their ramp

    python -m rlmpc_jax.deploy gait=flying_trot yaw_rate=7 ramp_s=3.5 draw=turning seed=3
        # seed 3 of the turning scenario's randomised conditions (rlmpc_jax.conditions): friction,
        # start pose and joint noise, gait start phase, pushes; the summary records the draw

Every sim step: sensors -> estimator -> leg control (jitted JAX, the same code MJX training
vmaps). Every 30th step, first: observation -> policy (numpy) -> Δα, Δa, Δq, and the MPC with the
chosen QP backend (PIQP, or the ADMM of training, `controller.MPC_ADMM`). The payload is
welded to the trunk in the simulation only; the controller knows nothing of it.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import sys
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree

from rlmpc_jax import cli, mpc, observation, qp, robots, scene, signals
from rlmpc_jax import conditions as cond_lib
from rlmpc_jax import controller as ctl
from rlmpc_jax import estimator as est
from rlmpc_jax import gait as gait_lib
from rlmpc_jax import twin as twin_lib

QP_BACKENDS = ("piqp", "admm")
DEFAULT_SWING_HEIGHT = 0.08  # m, every task's (envs/tasks.py) and the CPU loop's without a policy


DEFAULT_FRICTION = 0.8  # the scene's ground friction without a draw


def _policy(name: str, text: str) -> None:
    if text != "none" and not text.endswith(".npz"):
        raise ValueError(f"policy={text!r}; allowed: none or a .npz file exported by "
                         "rlmpc_jax.train")


@dataclasses.dataclass(frozen=True)
class DeployArgs:
    """One deployment (`run`): every command-line key of `python -m rlmpc_jax.deploy` is a field,
    with the same default and the same check (`rlmpc_jax.cli` rules): a bad value raises the
    same one-line ValueError whether it comes from the command line or from Python. SI units
    (m, s, m/s, rad/s, kg)."""

    robot: str = cli.arg("a1", cli.Choice(robots.ROBOT_NAMES),
                         help="the robot model")
    policy: str = cli.arg("none", cli.Text(_policy, about="none or a .npz file"),
                          help="the residual policy exported by rlmpc_jax.train (none: the plain"
                               " MPC)")
    gait: str | None = cli.arg(None, cli.Choice(gait_lib.GAIT_NAMES),
                               help="the gait (unset: the policy's own; trot with policy=none)")
    vx: float = cli.arg(0.0, cli.Number(-4.0, 4.0),
                        help="forward speed command (m/s, heading frame)")
    vy: float = cli.arg(0.0, cli.Number(-2.0, 2.0),
                        help="sideways speed command (m/s)")
    yaw_rate: float = cli.arg(0.0, cli.Number(-10.0, 10.0),
                              help="yaw-rate command (rad/s)")
    ramp_s: float = cli.arg(1.0, cli.Number(0.0, 120.0),
                            help="time over which the commands ramp up from zero (s)")
    yaw_start_s: float = cli.arg(0.0, cli.Number(0.0, 3600.0),
                                 help="time the yaw-rate command starts (s; 0: with the speed"
                                      " ramp)")
    commands: str | None = cli.arg(None, cli.Path(".csv"),
                                   help="a command profile CSV t,vx,vy,yaw_rate instead of"
                                        " vx/vy/yaw_rate and their ramp")
    duration: float = cli.arg(10.0, cli.Number(0.03, 3600.0),
                              help="simulated time (s)")
    height: float | None = cli.arg(None, cli.Number(0.15, 0.6),
                                   help="trunk height command (m; unset: the robot's nominal)")
    swing_height: float | None = cli.arg(None, cli.Number(0.0, 0.3),
                                         help="swing foot apex height (m; unset: the policy's own,"
                                              " 0.08 without one)")
    ground_from_stance_feet: bool = cli.arg(False, cli.Flag(),
                                            help="blind terrain following: the ground height from"
                                                 " the stance feet")
    payload_kg: float = cli.arg(0.0, cli.Number(0.0, 30.0),
                                help="payload mass welded to the trunk in the simulation only (kg)")
    payload_offset: tuple[float, float, float] = cli.arg((0.0, 0.0, 0.0), cli.Vector(3, 0.5),
                                                         help="the payload's offset from the trunk"
                                                              " origin (m, trunk frame)")
    terrain: str = cli.arg("flat", cli.Choice(scene.TERRAIN_KINDS),
                           help="the ground (stairs: step_height, step_length, num_steps)")
    step_height: float = cli.arg(0.13, cli.Number(0.0, 0.3),
                                 help="stairs: riser height (m)")
    step_length: float = cli.arg(0.3, cli.Number(0.15, 0.6),
                                 help="stairs: tread length (m)")
    num_steps: int = cli.arg(4, cli.Number(1, 10, whole=True),
                             help="stairs: steps up (and as many down)")
    friction: float = cli.arg(DEFAULT_FRICTION, cli.Number(0.05, 3.0),
                              help="ground friction coefficient (a draw sets its own)")
    seed: int = cli.arg(0, cli.Number(0, 2**31 - 1, whole=True),
                        help="seed of the run's noise and, with draw=, of its randomised"
                             " conditions")
    draw: str = cli.arg("none", cli.Choice(("none",) + cond_lib.SCENARIO_NAMES),
                        help="the scenario whose randomised conditions (friction, start pose,"
                             " pushes) seed draws")
    estimator: str = cli.arg("truth", cli.Choice(est.ESTIMATORS),
                             help="the state the controller runs on: the true state or a filter's"
                                  " estimate")
    qp: str = cli.arg("piqp", cli.Choice(QP_BACKENDS),
                      help="the MPC's QP solver: PIQP, or the ADMM of training")
    twin: str = cli.arg("ideal", cli.Choice(twin_lib.TWINS),
                        help="the plant: the ideal robot, or the realistic twin (motor limits,"
                             " delays, biases)")
    # (field, value) pairs (twin.<field>=<value> on the command line): the twin's values changed
    # (e.g. one MJX randomisation draw).
    twin_set: tuple = ()
    out: str | None = cli.arg(None, cli.Path(".json", output=True),
                              help="write the run's summary here")
    log: str | None = cli.arg(None, cli.Path(".npz", output=True),
                              help="write the time series here")
    video: str | None = cli.arg(None, cli.Path(".mp4", output=True),
                                help="render a video of the run here")
    plot: str | None = cli.arg(None, cli.Path(".png", output=True),
                               help="draw the run's figure here (velocities, height, attitude, "
                                    "foot forces, action, MPC time; needs matplotlib)")
    progress: bool = cli.arg(True, cli.Flag(),
                             help="show the progress bar on stderr")

    def __post_init__(self):
        cli.check_fields(self)
        pairs = self.twin_set
        if not (isinstance(pairs, (tuple, list))
                and all(isinstance(p, (tuple, list)) and len(p) == 2 for p in pairs)):
            raise ValueError(f"twin_set={pairs!r}; allowed: (field, value) pairs, e.g. "
                             "(('motor_strength', 0.9),)")
        object.__setattr__(self, "twin_set", tuple(tuple(p) for p in pairs))
        for field, _ in self.twin_set:
            _twin_field(field)
        run_twin(self)  # a twin.<field>= value out of its range: its one-line message now
        if self.draw != "none" and self.friction != DEFAULT_FRICTION:
            _friction_with_draw(self.friction, self.draw)
        est.require_terrain(self.estimator, self.terrain, f"estimator={self.estimator}")


def _friction_with_draw(friction, draw):
    raise ValueError(f"friction={friction} with draw={draw}: the draw sets the friction; allowed: "
                     "one of the two")


ARG_RULES = cli.rules(DeployArgs)  # the command-line keys and their checks
MESSAGES = cli.Messages(
    not_pair="argument {item!r} is not key=value; keys: {keys}",
    unknown="unknown argument {key!r}; allowed: {keys}, twin.<field>")


COMMAND_COLUMNS = ("t", "vx", "vy", "yaw_rate")


def load_command_profile(path) -> tuple[np.ndarray, np.ndarray]:
    """A command profile CSV (header t,vx,vy,yaw_rate; t in s, increasing, from 0) ->
    (times (n,), commands (n, 3)). Each row's command holds until the next row's t (as the MJX
    environment holds its command for a policy step). Bad files raise ValueError naming the
    fault."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise ValueError(f"commands={str(path)!r} does not exist")
    with path.open() as f:
        header = [h.strip() for h in f.readline().split(",")]
    if tuple(header) != COMMAND_COLUMNS:
        raise ValueError(f"commands={str(path)!r}: header {','.join(header)!r}; expected "
                         f"{','.join(COMMAND_COLUMNS)!r}")
    try:
        rows = np.atleast_2d(np.loadtxt(path, delimiter=",", skiprows=1, dtype=np.float64))
    except ValueError as err:
        raise ValueError(f"commands={str(path)!r}: {err}") from None
    if rows.shape[0] == 0 or rows.shape[1] != 4 or not np.all(np.isfinite(rows)):
        raise ValueError(f"commands={str(path)!r}: need at least one row of 4 finite numbers")
    times, commands = rows[:, 0], rows[:, 1:]
    if times[0] != 0.0 or np.any(np.diff(times) <= 0):
        raise ValueError(f"commands={str(path)!r}: t must start at 0 and increase")
    for j, key in enumerate(("vx", "vy", "yaw_rate")):
        for value in commands[:, j]:  # the same ranges as the constant commands
            ARG_RULES[key].check(key, float(value))
    return times, commands


def command_at(profile, t: float) -> np.ndarray:
    """(vx, vy, yaw_rate) of a command profile at time t (zero-order hold)."""
    times, commands = profile
    return commands[max(0, int(np.searchsorted(times, t, side="right")) - 1)]


def parse_args(argv) -> DeployArgs:
    """key=value arguments (`python -m rlmpc_jax.deploy`) -> DeployArgs; raises ValueError with
    a one-line message (the same as DeployArgs(...) gives for the same value)."""
    values = cli.parse_values(argv, DeployArgs, MESSAGES, GROUPS)
    args = DeployArgs(**values)
    if args.draw != "none" and "friction" in values:  # given, even at its default
        _friction_with_draw(values["friction"], args.draw)
    return args


def command_line(args: DeployArgs) -> list[str]:
    """The key=value arguments of `args`: its fields off their defaults, in field order, then its
    twin.<field>= values; parse_args(command_line(args)) == args."""
    items = [f"{name}={cli.format_value(getattr(args, name))}" for name in ARG_RULES
             if getattr(args, name) != getattr(DeployArgs, name)]
    return items + [f"twin.{field}={cli.format_value(value)}" for field, value in args.twin_set]


def twin_keys() -> list:
    """The twin.<field>= keys (--help): TwinConfig's fields but its name."""
    return [k for k in cli.keys(twin_lib.TwinConfig) if k.name != "name"]


def _twin_field(field: str):
    """The TwinConfig field `field` (not its name); else a one-line ValueError."""
    fields = {f.name: f for f in dataclasses.fields(twin_lib.TwinConfig) if f.name != "name"}
    if field not in fields:
        raise ValueError(f"twin.{field} unknown; allowed: {', '.join('twin.' + n for n in fields)}")
    return fields[field]


def _twin_value(field: str, text: str):
    """(field, value) of a twin.<field>=<text> argument, typed as the TwinConfig field."""
    _twin_field(field)
    default = getattr(twin_lib.TwinConfig(), field)
    try:
        if isinstance(default, bool):
            if text not in ("true", "false"):
                raise ValueError
            return field, text == "true"
        if isinstance(default, int):
            return field, int(text)
        if isinstance(default, float):
            return field, float(text)
        if isinstance(default, tuple):
            return field, tuple(float(v) for v in text.split(","))
        return field, text
    except ValueError:
        kinds = {bool: "true or false", int: "a whole number", float: "a number",
                 tuple: "comma-separated numbers", str: "text"}
        raise ValueError(f"twin.{field}={text!r} must be {kinds[type(default)]}") from None


GROUPS = {"twin.": cli.Group("twin_set", _twin_value, twin_keys,
                             "a value of the twin= plant changed (e.g. one MJX draw)")}


def run_twin(args: DeployArgs) -> twin_lib.TwinConfig:
    """The TwinConfig of a run: twin=<name>'s, with the twin.<field>= values of the command line
    (ValueError with one line when one is out of its range)."""
    twin = twin_lib.get(args.twin)
    if args.twin_set:
        twin = dataclasses.replace(twin, name=f"{args.twin}+", **dict(args.twin_set))
    return twin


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


class _Loop:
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


class Recorder:
    """The run's time series, one row a sim step (LOG_SHAPES)."""

    def __init__(self):
        self.log = {k: [] for k in LOG_SHAPES}

    def __len__(self) -> int:
        return len(self.log["time"])

    def append(self, t: float, data, command, info: StepInfo, touching, contact_forces, tau,
               action):
        """One sim step: the plant's state after it (data), the command and the controller's
        StepInfo of it, the measured foot contacts, the applied torques and the policy's
        physical action held in the step ([Δα, Δa, Δq], zeros for the baseline)."""
        log = self.log
        log["time"].append(t)
        log["base_pos"].append(data.qpos[:3].copy())
        log["base_quat"].append(data.qpos[3:7].copy())
        log["base_vel_world"].append(data.qvel[:3].copy())
        log["base_omega_body"].append(data.qvel[3:6].copy())
        log["command"].append(command.copy())
        log["planned_contacts"].append(info.plan)
        log["actual_contacts"].append(touching)
        log["mpc_forces"].append(info.forces)
        log["contact_forces"].append(contact_forces)
        log["torques"].append(tau.copy())
        log["estimated_pos"].append(info.est_pos)
        log["estimated_vel"].append(info.est_vel)
        log["foot_pos"].append(info.feet)
        log["ground_height"].append(info.ground)
        log["action"].append(action)

    def series(self) -> dict:
        """{name: (T, ...) float32 array} of every series."""
        return {k: np.asarray(v, np.float32).reshape(len(v), *LOG_SHAPES[k])
                for k, v in self.log.items()}


class _Progress:
    """A progress line on stderr once a simulated second: sim time and the real-time factor."""

    def __init__(self, enabled: bool, duration: float, dt: float):
        self.enabled, self.duration, self.dt = enabled, duration, dt
        self.every = max(1, int(round(1.0 / dt)))
        self.start = time.perf_counter()

    def update(self, i: int, steps: int):
        if not self.enabled or (i + 1) % self.every:
            return
        t = (i + 1) * self.dt
        bar = "#" * int(30 * (i + 1) / steps)
        elapsed = time.perf_counter() - self.start
        sys.stderr.write(f"\r[{bar:<30s}] {t:6.1f}/{self.duration:.1f} s sim, "
                         f"{t / elapsed:5.2f}x real time")
        sys.stderr.flush()

    def close(self):
        if self.enabled:
            sys.stderr.write("\n")


def command_table(args: DeployArgs, times, profile=None) -> np.ndarray:
    """(n, 3) float64 (vx, vy, yaw_rate) at each of `times` (n,) (s), computed once for a run (the
    loop then reads a row a sim step): the command profile's (zero-order hold), or the constant
    command ramped in over ramp_s (the yaw rate over conditions.YAW_RAMP_S from yaw_start_s when
    that is set: steer later; `conditions.command_ramp`). profile: args.commands already loaded
    (`load_command_profile`), else it is loaded here."""
    times = np.asarray(times, np.float64)
    if args.commands:
        profile = load_command_profile(args.commands) if profile is None else profile
        return np.array([command_at(profile, t) for t in times], np.float64).reshape(-1, 3)
    ramp, yaw_ramp = cond_lib.command_ramp(times, args.ramp_s, args.yaw_start_s)
    return np.stack([args.vx * ramp, args.vy * ramp, args.yaw_rate * yaw_ramp], axis=1)


class _PolicyStep:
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


def _first_line(err: Exception) -> str:
    return next((line for line in str(err).splitlines() if line.strip()), type(err).__name__)


def _run_conditions(args: DeployArgs, conditions):
    """(draw or None, friction, terrain, payload) of a run: a scenario's randomised draw for
    this seed (or the given conditions), or the ideal ones."""
    draw = conditions
    if draw is None and args.draw != "none":
        draw = cond_lib.draw(cond_lib.scenario_ranges(args.draw), args.seed, args.duration)
    friction = draw.friction if draw is not None else args.friction
    offset = (np.asarray(args.payload_offset)
              + (np.asarray(draw.payload_shift) if draw is not None else 0.0))
    terrain = scene.scene_terrain(args.terrain, args.step_height, args.step_length,
                                  args.num_steps, friction, args.seed)
    payload = scene.Payload(args.payload_kg, tuple(float(v) for v in offset))
    return draw, friction, terrain, payload


class _Outcome(NamedTuple):
    """How a run ended: its Recorder, whether (and when, s) it fell and why (a fault counts as
    a fall, named), the fault or None, the MPC and policy step times (s), the wall-clock (s)
    of the loop, and the signal that stopped it early or None."""

    recorder: Recorder
    fell: bool
    fall_time: float | None
    reason: str
    fault: str | None
    mpc_times: list
    policy_times: list
    wall: float
    interrupted: object = None  # signals.Interrupted when SIGINT/SIGTERM cut the run short


def _simulate(args: DeployArgs, robot, sim: Sim, loop: _Loop, packed, rng, draw, profile,
              pilot: _PolicyStep | None, renderer, frames: list) -> _Outcome:
    """The 1 kHz loop: sensors, estimator, at each tick the policy and the MPC, leg control,
    MuJoCo's step, the log, the fall test; until the duration, a fall or a fault."""
    import mujoco

    model, data = sim.model, sim.data
    height = robot.nominal_height if args.height is None else args.height
    dt = model.opt.timestep
    steps = int(round(args.duration / dt))
    substeps = loop.config.substeps
    capture_at = loop.capture_at
    no_action = np.zeros(ctl.ACTION_SIZE, np.float32)
    recorder = Recorder()
    mpc_times, policy_times = [], []
    fell, fall_time, why = False, None, ""
    fault = None  # a non-finite value or a solver failure ends the run as a fault (exit code 4)
    wall_start = time.perf_counter()
    progress = _Progress(args.progress, args.duration, dt)

    commands = command_table(args, np.arange(steps) * dt, profile)
    boxes = scene.scene_boxes(model, data, scene.terrain_geom_ids(model))  # fixed in a run
    interrupted = None  # SIGINT/SIGTERM (inside signals.interruptible): the part simulated
    try:
        for i in range(steps):
            t = i * dt
            command = np.array([*commands[i], height], np.float32)
            qpos, qvel = data.qpos.astype(np.float32), data.qvel.astype(np.float32)
            sensors, z = loop.sensor_inputs(read_sensors(sim), rng)
            packed, sensed = loop.sense(packed, qpos, qvel, sensors, read_contact_sensors(sim), z,
                                        i % substeps == capture_at)
            touching, contact_forces = foot_contacts(sim)
            tick = i % substeps == 0
            if tick and pilot is not None:
                t0 = time.perf_counter()
                frame_now = loop.observe(packed, sensed, command, touching.astype(np.float32),
                                         pilot.last_normalised)
                if not pilot(frame_now):
                    fault = f"non-finite action at t = {t:.3f} s (the policy's output)"
                    break
                policy_times.append(time.perf_counter() - t0)
            action = pilot.action if pilot is not None else no_action
            t0 = time.perf_counter()
            try:
                tau, packed, info = loop.act(packed, sensed, qvel, command, action, tick)
            except (qp.PIQPError, RuntimeError) as err:  # PIQP raises inside a jax callback
                fault = f"solver failure at t = {t:.3f} s ({_first_line(err)[:160]})"
                break
            if tick:
                mpc_times.append(time.perf_counter() - t0)
            if not np.all(np.isfinite(tau)):
                fault = f"non-finite solver output (joint torques) at t = {t:.3f} s"
                break
            data.ctrl[:] = tau
            if draw is not None and draw.pushes:
                data.xfrc_applied[sim.trunk_body, :2] = draw.push_force_at(t)
            mujoco.mj_step(model, data)

            recorder.append(t, data, command, info, touching, contact_forces, tau, action)
            if renderer is not None and i % int(round(1.0 / (30 * dt))) == 0:
                renderer.update_scene(data, camera=-1)
                frames.append(renderer.render())
            reason = fall_reason(data, boxes, robot.fall_height)
            if reason is not None:
                fell, fall_time, why = True, t + dt, reason
                break
            if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))):
                fault = f"non-finite state at t = {t + dt:.3f} s (the simulation diverged)"
                break
            progress.update(i, steps)
    except signals.Interrupted as sig:
        interrupted = sig
    wall = time.perf_counter() - wall_start
    progress.close()
    if fault is not None:  # a fault ends the run as a failure: it counts as a fall, named
        fell, fall_time, why = True, len(recorder) * dt, fault
    return _Outcome(recorder, fell, fall_time, why, fault, mpc_times, policy_times, wall,
                    interrupted)


def run(args: DeployArgs, conditions: cond_lib.Conditions | None = None):
    """Run one deployment. Returns (summary dict, time series dict of numpy arrays).

    conditions: the run's conditions (rlmpc_jax.conditions); default: drawn from the scenario
    `args.draw` for `args.seed`, or none (the nominal start, the scene's friction, no push)."""
    robot = robots.get(args.robot)
    twin = run_twin(args)
    profile = load_command_profile(args.commands) if args.commands else None  # fails first
    args, policy, notes = with_policy(args)
    config = ctl.ControllerConfig(gait=args.gait, swing_height=args.swing_height,
                                  ground_from_stance_feet=args.ground_from_stance_feet)
    draw, friction, terrain, payload = _run_conditions(args, conditions)
    sim = build_sim(robot, twin, terrain, payload, draw)
    data = sim.data
    height = robot.nominal_height if args.height is None else args.height
    start_phase = 0.0 if draw is None else draw.gait_phase(gait_lib.get_gait(args.gait).segments)

    loop = _Loop.cached(robot, config, args.estimator, args.qp, data.qpos.astype(np.float32), twin)
    packed = loop.initial(data.qpos.astype(np.float32), start_phase,
                          read_sensors(sim).astype(np.float32))
    rng = np.random.default_rng(draw.sensor_seed if draw is not None else args.seed)
    pilot = _PolicyStep(policy) if policy is not None else None
    renderer, frames = _video_setup(sim.model, args.video)
    loop.warm_up(packed, data.qpos.astype(np.float32), data.qvel.astype(np.float32),
                 np.array([0, 0, 0, height], np.float32), np.zeros(ctl.ACTION_SIZE, np.float32),
                 policy is not None)
    start_pos = data.qpos[:3].copy()
    start_yaw = draw.base_yaw if draw is not None else 0.0
    end = _simulate(args, robot, sim, loop, packed, rng, draw, profile, pilot, renderer, frames)
    if end.interrupted is not None and not len(end.recorder):
        raise end.interrupted  # nothing simulated: nothing to write

    series = end.recorder.series()
    summary = summarize(args, robot, series, end.fell, end.fall_time, end.reason, start_pos,
                        start_yaw, end.wall, end.mpc_times, end.policy_times, loop.qp_times)
    summary["friction"] = friction
    summary["twin"] = dataclasses.asdict(twin)
    summary["fault"] = end.fault
    summary["notes"] = notes
    summary["conditions"] = None if draw is None else {"scenario": args.draw,
                                                       "start_phase": start_phase,
                                                       **draw.to_json()}
    if end.interrupted is not None:
        summary["interrupted"] = end.interrupted.name  # the run is the part before the signal
    if renderer is not None:  # closed here, not at interpreter exit (where its GL context is gone)
        renderer.close()
    _video_write(args.video, frames, summary)
    _plot_write(args, summary, series, end.mpc_times, config.substeps)
    _write_outputs(args, summary, series)
    if end.interrupted is not None:  # never returned as if the run had finished
        end.interrupted.summary = summary
        raise end.interrupted
    return summary, series


def _plot_write(args: DeployArgs, summary: dict, series: dict, mpc_times: list, substeps: int):
    """plot=: the run's figure (`rlmpc_jax.plots`); without matplotlib, one line and no figure.
    mpc_times: the MPC's time per tick, one tick every `substeps` sim steps."""
    if not args.plot:
        return
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print(f"plot={args.plot}: matplotlib is not installed (pip install -e '.[dev]'); no "
              f"figure", file=sys.stderr)
        return
    from rlmpc_jax import plots

    what = (f"policy {pathlib.Path(args.policy).name}" if args.policy else "baseline MPC")
    title = (f"{args.robot}, {what}, gait {args.gait}, twin {summary['twin'].get('name', '')}, "
             f"estimator {args.estimator}, seed {args.seed}")
    attitude = trunk_attitude(series)
    plots.rollout_figure(series, summary, args.plot, attitude, heading_velocity(series, attitude),
                         mpc_times, substeps, title=title)
    summary["plot"] = args.plot


def _write_outputs(args: DeployArgs, summary: dict, series: dict):
    """The summary JSON (out=) and the time series .npz (log=), where asked for."""
    if args.out:
        pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.out).write_text(json.dumps(summary, indent=1))
    if args.log:
        pathlib.Path(args.log).parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(args.log, **series)


def summary_window_start(args: DeployArgs) -> float:
    """Start (s) of the one summary window of every run: the ramp's end + 1 s, or half the
    requested duration if that is earlier; the window runs to the end of the run."""
    return min(args.ramp_s + 1.0, 0.5 * args.duration)


def summarize(args, robot, s, fell, fall_time, fall_reason, start_pos, start_yaw, wall,
              mpc_times, policy_times, qp_times):
    t = s["time"]
    sim_time = float(t[-1] + (t[1] - t[0] if len(t) > 1 else 0.001)) if len(t) else 0.0
    attitude = trunk_attitude(s)
    roll, pitch, _ = attitude
    vx_body, vy_body, yaw_rate = heading_velocity(s, attitude)
    # One summary window for every run: from the ramp's end + 1 s (half the requested duration
    # if that is earlier) to the end of the run. A run that fell before the window opens has no
    # windowed metrics (None); the experiments' statistics take them over the runs that stayed up.
    window_start = summary_window_start(args)
    window = t >= window_start
    lived_window = bool(np.any(window))
    cmd = s["command"].astype(np.float64)
    n_avg = 300  # 0.3 s moving average for peaks
    vel_err = np.sqrt((vx_body - cmd[:, 0]) ** 2 + (vy_body - cmd[:, 1]) ** 2)
    heading0 = np.array([math.cos(start_yaw), math.sin(start_yaw)])
    distance = float((s["base_pos"][-1, :2] - start_pos[:2]) @ heading0) if len(t) else 0.0

    def med_ms(v):
        return 1e3 * float(np.median(v)) if len(v) else None

    def windowed(v):
        return float(np.mean(v[window])) if lived_window else None

    def windowed_rms(v):
        return float(np.sqrt(np.mean(v[window] ** 2))) if lived_window else None

    return {
        "robot": robot.name,
        "policy": args.policy,
        "gait": args.gait,
        "command": ({"profile": args.commands} if args.commands else
                    {"vx": args.vx, "vy": args.vy, "yaw_rate": args.yaw_rate,
                     "ramp_s": args.ramp_s, "yaw_start_s": args.yaw_start_s}),
        "terrain": args.terrain,
        "ground_from_stance_feet": args.ground_from_stance_feet,
        "payload_kg": args.payload_kg,
        "payload_offset": list(args.payload_offset),
        "estimator": args.estimator,
        "qp": args.qp,
        "duration_s": sim_time,
        "fell": bool(fell),
        "time_to_fall_s": fall_time,
        "fall_reason": fall_reason,
        "window_start_s": window_start,
        "mean_vx_body": windowed(vx_body),
        "mean_vy_body": windowed(vy_body),
        "mean_yaw_rate": windowed(yaw_rate),
        "peak_vx_body": float(moving_average(vx_body, n_avg).max()) if len(t) else None,
        "peak_yaw_rate": float(np.abs(moving_average(yaw_rate, n_avg)).max()) if len(t) else None,
        "distance_m": distance,
        "vel_rmse": windowed_rms(vel_err),
        "yaw_rate_rmse": windowed_rms(yaw_rate - cmd[:, 2]),
        "height_mean": windowed(s["base_pos"][:, 2].astype(np.float64)),
        "nominal_height": robot.nominal_height,
        "roll_pitch_rms": windowed_rms(np.sqrt(roll ** 2 + pitch ** 2)),
        "mpc_solve_ms_median": med_ms(qp_times) if qp_times else med_ms(mpc_times),
        "mpc_step_ms_median": med_ms(mpc_times),
        "policy_ms_median": med_ms(policy_times) if policy_times else 0.0,
        "realtime_factor": sim_time / wall if wall > 0 else None,
    }


def _video_setup(model, path):
    if not path:
        return None, []
    import gc

    # A GL context that fails half-made raises from its destructor (OSMesa: no '_context'); it
    # is collected here, quietly, not printed as an "Exception ignored" traceback.
    hook, sys.unraisablehook = sys.unraisablehook, lambda *_: None
    try:
        import mujoco

        renderer = mujoco.Renderer(model, 480, 640)
    except Exception as err:  # no GL backend: say so, run without video
        print(f"video={path}: no offscreen OpenGL backend ({type(err).__name__}: {err}); set "
              f"MUJOCO_GL=egl or MUJOCO_GL=osmesa on a machine that has one. Running without "
              f"video.",
              file=sys.stderr)
        renderer = None
    finally:
        gc.collect()
        sys.unraisablehook = hook
    return renderer, []


def _video_write(path, frames, summary):
    if not path or not frames:
        return
    try:
        import imageio.v2 as imageio
    except ImportError:
        fallback = str(pathlib.Path(path).with_suffix(".frames.npz"))
        np.savez_compressed(fallback, frames=np.asarray(frames))
        print(f"video={path}: imageio is not installed (pip install -e '.[video]'); wrote the "
              f"{len(frames)} frames to {fallback} instead", file=sys.stderr)
        return
    imageio.mimsave(path, frames, fps=30)
    summary["video"] = path


EXIT_FAULT = 4  # the run ended on a fault (non-finite action, state or solver output); 2: bad
# arguments or files, 3: the QP solver failed outside a run


def main(argv=None) -> int:
    """`python -m rlmpc_jax.deploy key=value ...` (`rlmpc-deploy`): parse_args, run, the summary's
    main keys on stdout; the exit status (0, 2 bad arguments or files, 3 QP failure, 4 fault)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        with signals.interruptible():
            args = parse_args(argv)
            if args.policy != "none":
                from rlmpc_jax import policy as policy_lib

                stale = policy_lib.controller_mismatch(policy_lib.load_npz(args.policy),
                                                       args.policy)
                if stale:
                    print(f"[deploy] {stale}", file=sys.stderr)
            summary, _ = run(args)
    except signals.Interrupted as sig:
        part = getattr(sig, "summary", None)
        kept = (f"the summary of the {part['duration_s']:.2f} s simulated (marked interrupted) "
                f"is written where out=/log= asked" if part is not None else "nothing written")
        print(f"deploy: {sig.name}: stopped; {kept}", file=sys.stderr)
        return sig.exit_code
    except ValueError as err:  # bad arguments or a bad policy file: one line, no trace
        print(f"deploy: {err}", file=sys.stderr)
        return 2
    except qp.PIQPError as err:
        print(f"deploy: the MPC's QP failed: {err}", file=sys.stderr)
        return 3
    keys = ("robot", "fell", "time_to_fall_s", "mean_vx_body", "mean_vy_body", "mean_yaw_rate",
            "height_mean", "vel_rmse", "mpc_solve_ms_median", "realtime_factor", "fault")
    print(json.dumps({k: summary[k] for k in keys}, indent=1))
    for note in summary["notes"]:
        print(f"deploy: note: {note}", file=sys.stderr)
    if summary["fault"]:
        print(f"deploy: fault: {summary['fault']}; summary and log written as asked",
              file=sys.stderr)
        return EXIT_FAULT
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
