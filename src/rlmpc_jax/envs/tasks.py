"""Training tasks of the paper (Sec. II-E and the set-ups of Sec. III) as config dataclasses.

One `TaskConfig` per task; `envs.make(task, robot, **overrides)` builds the environment. Bounds
of the action are the paper's (Δα rad/s², Δa m/s², Δq rad), in the heading frame.
"""
from __future__ import annotations

import dataclasses

from rlmpc_jax import checks, cli, gait, scene
from rlmpc_jax.controller import ControllerConfig

COMMAND_MODES = ("uniform", "forward_ramp", "yaw_ramp", "run_steer", "constant", "profile")
# ControllerConfig fields that a task's overrides may name directly (`configure`; envs.make's
# keywords, env.<name> in a training or evaluation config), as they were named before the
# controller was nested in TaskConfig: gait=trot is controller.gait=trot.
CONTROLLER_ALIASES = ("gait", "swing_height", "sim_dt", "ground_from_stance_feet")


def check_controller_fields(values: dict, prefix: str = "") -> None:
    """The task's checks of the controller fields in CONTROLLER_ALIASES that `values` holds
    ({name: value}), each a one-line ValueError naming prefix + name; run before
    ControllerConfig sees them (it divides by sim_dt)."""
    for name, value in values.items():
        if name == "gait":
            checks.choice(prefix + name, value, gait.GAIT_NAMES)
        elif name == "sim_dt":
            checks.number(prefix + name, value, 0.0, 0.01, lo_open=True)
        elif name == "swing_height":
            checks.number(prefix + name, value, 0.0, 0.3)
        elif name == "ground_from_stance_feet":
            checks.flag(prefix + name, value)


@dataclasses.dataclass(frozen=True)
class DisturbanceConfig:
    """The authors' random external force and moment on the trunk (TaskConfig.disturbances).

    Every period_s, with probability redraw_prob, a new wrench is drawn and then held until the
    next draw (world frame, on the trunk's COM):
      fz = 0 with probability zero_fz_prob, else −fz_max·U(0, 1) (N; the load model: up to
        fz_max / g kg pressing down);
      fx, fy ~ U(−fxy_max, fxy_max) (N);
      tx = fz·U(−lever_max, lever_max) + U(−tx_max, tx_max), ty likewise with ty_max (N m; the
        vertical force acting off the COM by up to lever_max m, and a moment of its own);
      tz = 0.
    """

    period_s: float = 0.3
    redraw_prob: float = 0.5
    zero_fz_prob: float = 0.3
    fz_max: float = 80.0
    fxy_max: float = 20.0
    lever_max: float = 0.1
    tx_max: float = 2.0
    ty_max: float = 3.0

    def __post_init__(self):
        checks.number("disturbance.period_s", self.period_s, 0.0, 600.0, lo_open=True)
        checks.number("disturbance.redraw_prob", self.redraw_prob, 0.0, 1.0)
        checks.number("disturbance.zero_fz_prob", self.zero_fz_prob, 0.0, 1.0)
        checks.number("disturbance.fz_max", self.fz_max, 0.0, 1000.0)
        checks.number("disturbance.fxy_max", self.fxy_max, 0.0, 1000.0)
        checks.number("disturbance.lever_max", self.lever_max, 0.0, 1.0)
        checks.number("disturbance.tx_max", self.tx_max, 0.0, 100.0)
        checks.number("disturbance.ty_max", self.ty_max, 0.0, 100.0)


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """R = survival + velocity·(‖v_cmd − v‖ + |ω_cmd − ω|) + energy·Σ|τ q̇| dt
         + height·(0.02 − |z − z_des|) + orientation·(0.1 − |roll| − |pitch|), per policy step,
    and `termination` once at a fall.

    The survival weight must keep a step alive worth more than nothing at the errors the MPC
    makes, or falling early pays: with survival 0.1 (the default until now) the zero-action MPC
    earned about −0.2 a step on the uncertainty task (velocity + yaw-rate errors ≈ 0.59 m/s +
    rad/s), so a 15 s episode summed to about −100 against −20 for falling at once, and PPO
    learned to fall: the 2.13 M-step uncertainty policy scored −46.7 against the baseline's −75.0
    while surviving 6 % of the episodes against 38 % (MJX, 32 envs, no payload). At 0.5 a step
    alive is worth about +0.2 at those errors."""

    survival: float = 0.5
    velocity: float = -0.5
    energy: float = -0.002
    height: float = 0.5
    orientation: float = 0.05
    termination: float = -20.0


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """A training set-up.

    episode_s: episode length (s).
    alpha_bound, accel_bound (3,), dq_bound: action bounds.
    command_mode: how commands are drawn (COMMAND_MODES):
      uniform: vx, vy, yaw rate uniform in their ranges, redrawn every resample_s w.p.
        resample_prob;
      forward_ramp: vx rises by ramp_rate m/s per s up to a per-episode maximum in vx_range, and
        the yaw rate likewise (rad/s per s) to a per-episode target in yaw_range (running: ±1);
      yaw_ramp: yaw rate rises by ramp_rate rad/s per s up to a per-episode maximum (random sign);
      run_steer: accelerate to vx_range[1], then steer at yaw_range[1];
      constant: vx_range[1], vy_range[1], yaw_range[1].
      profile: the CPU loop's constant command and its ramp (`deploy ... vx= vy= yaw_rate=
        ramp_s= yaw_start_s=`): at MPC tick k (t = k·dt_mpc) vx_range[1] and vy_range[1] times
        min(1, t / profile_ramp_s), the yaw rate yaw_range[1] times the same ramp, or with
        profile_yaw_start_s > 0 times clip((t − profile_yaw_start_s) / 0.5, 0, 1); a function of
        the step count alone (no RNG), read when the CPU loop reads it.
    profile_ramp_s, profile_yaw_start_s: the profile's ramp_s and yaw_start_s (s).
    command_height: the trunk height command (m); None = the robot's nominal height.
    disturbances: the authors' random external forces and moments on the trunk, as
      `disturbance` (DisturbanceConfig) draws them.
    payload_max_kg: random payload (as a trunk force and moment) up to this mass.
    payload_offset_low, payload_offset_high: (3,) the corners of the box (m, trunk frame) in
      which the payload's point of action is drawn uniformly.
    terrain: "flat", "stairs", "blocks" or "field"; stairs are built with risers of
      terrain_height_range[1]; "blocks" is the authors' static layout (the CPU loop's and the
      paper table's, its own heights); in training each env's boxes are scaled down so that the
      heights spread over the range (QuadrupedEnv.terrain_randomization). "field": a new random
      block field at every reset (scene.field_layout, its own heights): the task `blocks`.
    step_length, num_steps: the stairs' tread (m) and steps up (deploy's step_length=,
      num_steps=; `scene.scene_terrain` builds every loop's scene from them).
    reward: the reward's weights (`envs.rewards`).
    controller: the controller the env runs (gait, swing apex, sim_dt: the low-level period and
      MJX's time step; ground_from_stance_feet: blind terrain following, the height reward then
      measures the trunk height above that estimate). Overrides may name these four fields
      directly (CONTROLLER_ALIASES, `configure`).
    solver_iterations, ls_iterations: MuJoCo's constraint solver in MJX; by default the CPU
      loop's (scene.SOLVER_ITERATIONS, LS_ITERATIONS: docs/env.md, "Plant solver").
    """

    name: str = cli.meaning("the task's name")
    episode_s: float = cli.meaning("episode length (s)", default=15.0)
    alpha_bound: tuple[float, float, float] = cli.meaning(
        "action bound of the MPC weight changes Δα", default=(4.0, 10.0, 2.0))
    accel_bound: tuple[float, float, float] = cli.meaning(
        "action bound of the added trunk accelerations Δa", default=(4.0, 2.0, 8.0))
    dq_bound: float = cli.meaning("action bound of the joint angle changes Δq (rad)", default=0.3)
    command_mode: str = cli.meaning(
        "how commands are drawn: uniform, forward_ramp, yaw_ramp, run_steer, constant, profile",
        default="uniform")
    vx_range: tuple[float, float] = cli.meaning("forward speed command range (m/s)",
                                                default=(-1.0, 1.0))
    vy_range: tuple[float, float] = cli.meaning("sideways speed command range (m/s)",
                                                default=(-0.5, 0.5))
    yaw_range: tuple[float, float] = cli.meaning("yaw-rate command range (rad/s)",
                                                 default=(-2.0, 2.0))
    resample_s: float = cli.meaning("uniform: period of the command redraws (s)", default=1.5)
    resample_prob: float = cli.meaning("uniform: probability of a redraw each period", default=0.2)
    ramp_rate: float = cli.meaning("ramp modes: command rise per second", default=0.67)
    profile_ramp_s: float = cli.meaning("profile: ramp time of the speed commands (s)", default=1.0)
    profile_yaw_start_s: float = cli.meaning("profile: time the yaw-rate command starts (s)",
                                             default=0.0)
    command_height: float | None = cli.meaning(
        "trunk height command (m; unset: the robot's nominal)", default=None)
    disturbances: bool = cli.meaning("random external forces and moments on the trunk",
                                     default=False)
    disturbance: DisturbanceConfig = cli.meaning("how the disturbances are drawn",
                                                 default=DisturbanceConfig())
    payload_max_kg: float = cli.meaning("random payload up to this mass (kg)", default=0.0)
    payload_offset_low: tuple[float, float, float] = cli.meaning(
        "lower corner of the payload's point of action (m, trunk frame)",
        default=(-0.1, -0.05, 0.0))
    payload_offset_high: tuple[float, float, float] = cli.meaning(
        "upper corner of the payload's point of action (m, trunk frame)",
        default=(0.1, 0.05, 0.05))
    terrain: str = cli.meaning("the ground: flat, stairs, blocks or field", default="flat")
    terrain_height_range: tuple[float, float] = cli.meaning(
        "terrain heights (m; stairs: risers of the upper end)", default=(0.08, 0.12))
    step_length: float = cli.meaning("stairs: tread length (m)", default=0.3)
    num_steps: int = cli.meaning("stairs: steps up (and as many down)", default=4)
    reward: RewardWeights = cli.meaning("the reward's weights", default=RewardWeights())
    controller: ControllerConfig = cli.meaning("the controller the env runs",
                                               default=ControllerConfig())
    solver_iterations: int = cli.meaning("MuJoCo constraint solver iterations in MJX",
                                         default=scene.SOLVER_ITERATIONS)
    ls_iterations: int = cli.meaning("MuJoCo line-search iterations in MJX",
                                     default=scene.LS_ITERATIONS)

    def __post_init__(self):
        checks.choice("command_mode", self.command_mode, COMMAND_MODES)
        checks.choice("terrain", self.terrain, scene.TERRAIN_KINDS)
        checks.number("episode_s", self.episode_s, 0.0, 3600.0, lo_open=True)
        checks.vector("alpha_bound", self.alpha_bound, 3, 0.0, 100.0, lo_open=True)
        checks.vector("accel_bound", self.accel_bound, 3, 0.0, 50.0, lo_open=True)
        checks.number("dq_bound", self.dq_bound, 0.0, 1.0, lo_open=True)
        checks.ordered("vx_range", self.vx_range, -4.0, 4.0)
        checks.ordered("vy_range", self.vy_range, -2.0, 2.0)
        checks.ordered("yaw_range", self.yaw_range, -10.0, 10.0)
        checks.number("resample_s", self.resample_s, 0.0, 600.0, lo_open=True)
        checks.number("resample_prob", self.resample_prob, 0.0, 1.0)
        checks.number("ramp_rate", self.ramp_rate, 0.0, 100.0, lo_open=True)
        checks.number("profile_ramp_s", self.profile_ramp_s, 0.0, 600.0)
        checks.number("profile_yaw_start_s", self.profile_yaw_start_s, 0.0, 600.0)
        if self.command_height is not None:
            checks.number("command_height", self.command_height, 0.1, 0.6)
        checks.flag("disturbances", self.disturbances)
        if not isinstance(self.disturbance, DisturbanceConfig):
            raise ValueError(f"disturbance={self.disturbance!r} must be a DisturbanceConfig")
        checks.number("payload_max_kg", self.payload_max_kg, 0.0, 50.0)
        checks.vector("payload_offset_low", self.payload_offset_low, 3, -0.5, 0.5)
        checks.vector("payload_offset_high", self.payload_offset_high, 3, -0.5, 0.5)
        for axis, lo, hi in zip("xyz", self.payload_offset_low, self.payload_offset_high):
            checks.ordered(f"payload_offset_low/high ({axis})", (lo, hi), -0.5, 0.5)
        checks.ordered("terrain_height_range", self.terrain_height_range, 0.0, 0.3)
        checks.number("step_length", self.step_length, 0.15, 0.6)
        checks.whole("num_steps", self.num_steps, 1, 10)
        if not isinstance(self.reward, RewardWeights):
            raise ValueError(f"reward={self.reward!r} must be a RewardWeights")
        if not isinstance(self.controller, ControllerConfig):
            raise ValueError(f"controller={self.controller!r} must be a ControllerConfig")
        check_controller_fields({n: getattr(self.controller, n) for n in CONTROLLER_ALIASES})
        checks.whole("solver_iterations", self.solver_iterations, 1, 100)
        checks.whole("ls_iterations", self.ls_iterations, 1, 100)


TASKS = {
    # Flying trot, forward-speed curriculum up to 3.5 m/s (authors: +0.1 m/s every 0.15 s), and a
    # mild per-episode yaw-rate target: a policy trained straight only turned the wrong way and
    # fell when steered at 2.5 m/s (the paper's run-then-steer, Fig. 5).
    "running": TaskConfig(
        name="running", episode_s=15.0, alpha_bound=(2.0, 10.0, 2.0),
        accel_bound=(4.0, 2.0, 3.0), command_mode="forward_ramp", vx_range=(1.0, 3.5),
        vy_range=(0.0, 0.0), yaw_range=(-1.0, 1.0), ramp_rate=0.67,
        reward=RewardWeights(survival=0.3, velocity=-0.6, energy=-0.002, height=0.5,
                             orientation=0.1),
        controller=ControllerConfig(gait="flying_trot")),
    # Yaw-rate commands up to ±7 rad/s, in place and while running.
    "turning": TaskConfig(
        name="turning", episode_s=15.0, alpha_bound=(2.0, 10.0, 2.0),
        accel_bound=(4.0, 2.0, 3.0), command_mode="yaw_ramp", vx_range=(0.0, 0.0),
        vy_range=(0.0, 0.0), yaw_range=(2.0, 7.0), ramp_rate=2.0,
        reward=RewardWeights(survival=0.3, velocity=-0.3, energy=-0.002, height=0.5,
                             orientation=0.1),
        controller=ControllerConfig(gait="flying_trot")),
    # Trot, random velocity commands, the authors' random external forces and moments. No payload
    # on top: the paper trains with the random forces and moments alone (its load model is the
    # disturbance's vertical force, 0 or −80·U(0, 1) N, up to 8 kg's weight), and the 10 kg load
    # is a test (`experiments payload`, `offset_load`). With a payload of up to 10 kg as well
    # (the task until now: up to 178 N pressing down on a 122 N robot) the zero-action MPC
    # survived 6 % of the 15 s episodes, 38 % without the payload (MJX, 32 envs).
    "uncertainty": TaskConfig(
        name="uncertainty", episode_s=15.0, alpha_bound=(4.0, 10.0, 2.0),
        accel_bound=(4.0, 2.0, 8.0), command_mode="uniform", disturbances=True,
        payload_max_kg=0.0),
    # Blind stairs, forward walking, swing height fixed at 8 cm. Trained on a 13 cm flight (four
    # steps up and down) rather than the authors' random blocks: with the MJX box budget (24 boxes
    # spread over ±2.5 m) the blocks barely cross the robot's path, and the baseline walked them
    # (32 envs, 20 s: survival 1.00, velocity error 0.05 m/s, 5.6 m made), while on the 13 cm
    # flight it stops at the first riser (0.87 m made, velocity error 0.24 m/s), and at 6 cm and
    # 3 cm risers too (0.94 m, 1.28 m). In training each env gets its own riser height, spread
    # evenly over terrain_height_range (`QuadrupedEnv.terrain_randomization`), so that low flights
    # give the policy climbs to learn from; `rlmpc_jax.evaluate` uses the top, 13 cm (Brax's
    # evaluations during training, with run_evals, see the spread heights).
    # The controller follows the ground from its stance feet (blind, `ground_from_stance_feet`):
    # referred to the world floor, the touchdown targets and the trunk height stay at the floor
    # (experiments/stairs_constant_actions.py, 4 reset draws an action, MJX, 20 s): a constant
    # Δq_thigh = +0.3 rad made 1.03 m on average, the front feet reaching the second tread and
    # the rear feet never leaving the floor, with a foot sunk inside a step in 3 of 4 envs; with
    # the stance-feet ground the same action made 1.43 m, front feet to the third tread and rear
    # to the second in the best of its envs (2/1, 2/0, 2/1 in the others), none sunk, though
    # the Δq actions fell more often with it (2 of 12 envs survived against 4 of 12). The
    # zero-action MPC stops at the riser either way (0.86 m).
    # policies/a1_stairs_ideal.npz (20.3 M steps) was trained on this task's flight (risers
    # spread over 2-13 cm across the envs, the controller following the ground from its stance
    # feet, 0.3 m/s) by an older controller than today's, on the ideal plant (its file carries no
    # controller_fingerprint). policies/a1_stairs.npz is that policy trained on further, 10.3 M
    # steps on the twin (preset gpu: twin=realistic with randomisation) by today's controller
    # (results/train/stairs_twin_*). Both are tested on the 13 cm flight they trained on, so the
    # stairs row is not a held-out test.
    # `env.terrain=blocks` trains on the authors' static blocks (scene kind "blocks", the
    # paper table's layout) instead; the task `blocks` trains on the random block field.
    "stairs": TaskConfig(
        name="stairs", episode_s=20.0, alpha_bound=(4.0, 10.0, 2.0),
        accel_bound=(2.0, 2.0, 2.0), command_mode="constant", vx_range=(0.3, 0.3),
        vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), terrain="stairs",
        terrain_height_range=(0.02, 0.13),
        controller=ControllerConfig(gait="trot", swing_height=0.08, ground_from_stance_feet=True)),
    # The paper's terrain training (Sec. III, foot reaction): random blocks only, no stairs, so
    # that the stairs are a held-out test. Each episode a new block field (scene.field_layout:
    # the authors' box sizes, 0.07 m to 10 / 12 / 15 cm by distance band, env.num_terrain_boxes
    # boxes on the robot's path, 10 % of them sunk for flat patches), a forward command drawn in
    # 0.2-0.5 m/s, the stairs task's bounds, gait and blind ground following.
    "blocks": TaskConfig(
        name="blocks", episode_s=20.0, alpha_bound=(4.0, 10.0, 2.0),
        accel_bound=(2.0, 2.0, 2.0), command_mode="uniform", vx_range=(0.2, 0.5),
        vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), terrain="field",
        controller=ControllerConfig(gait="trot", swing_height=0.08, ground_from_stance_feet=True)),
}
TASK_NAMES = tuple(TASKS)


def get_task(name: str) -> TaskConfig:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_NAMES)}")
    return TASKS[name]


def _replace(config, overrides: dict, prefix: str):
    """`config` (a dataclass) with `overrides` ({field: value}) applied: a dict for a nested
    dataclass field changes the fields it names, lists become tuples. ValueError names an
    unknown field with its dotted path and the allowed ones."""
    fields = [f.name for f in dataclasses.fields(config)]
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"unknown override(s) {[prefix + k for k in unknown]}; allowed: "
                         f"{', '.join(prefix + n for n in fields)}")
    if isinstance(config, ControllerConfig):
        check_controller_fields(overrides, prefix)
    changes = {}
    for name, value in overrides.items():
        current = getattr(config, name)
        if isinstance(value, dict) and dataclasses.is_dataclass(current):
            value = _replace(current, value, f"{prefix}{name}.")
        elif isinstance(value, list):
            value = tuple(value)
        changes[name] = value
    return dataclasses.replace(config, **changes)


def configure(task: TaskConfig, overrides: dict) -> TaskConfig:
    """`task` with `overrides` ({field: value}, as envs.make's keywords or a config's env.*).

    A dict for a nested config (controller, disturbance, reward; controller.mpc in it) changes
    only the fields it names; lists become tuples. The CONTROLLER_ALIASES names set the
    controller's fields (sim_dt=0.002 is controller={"sim_dt": 0.002}); naming a field both
    ways with different values is a ValueError.
    """
    overrides = dict(overrides)
    aliases = {k: overrides.pop(k) for k in CONTROLLER_ALIASES if k in overrides}
    check_controller_fields(aliases)  # named as given
    given = overrides.get("controller", {})
    stated = ({k: getattr(given, k) for k in aliases} if isinstance(given, ControllerConfig)
              else given if isinstance(given, dict) else {})
    for name, value in aliases.items():
        if name in stated and stated[name] != value:
            raise ValueError(f"{name}={value!r} and controller.{name}={stated[name]!r} disagree; "
                             "give one of them")
    if aliases and isinstance(given, dict):  # (a ControllerConfig given agrees with them all)
        overrides["controller"] = {**given, **aliases}
    return _replace(task, overrides, "")
