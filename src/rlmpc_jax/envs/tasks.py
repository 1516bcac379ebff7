"""Training tasks of the paper (Sec. II-E and the set-ups of Sec. III) as config dataclasses.

One `TaskConfig` per task; `envs.make(task, robot, **overrides)` builds the environment. Bounds
of the action are the paper's (Δα rad/s², Δa m/s², Δq rad), in the heading frame.
"""
from __future__ import annotations

import dataclasses

from rlmpc_jax import checks, gait, scene

COMMAND_MODES = ("uniform", "forward_ramp", "yaw_ramp", "run_steer", "constant", "profile")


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

    gait: controller gait.  episode_s: episode length (s).
    alpha_bound, accel_bound (3,), dq_bound: action bounds.
    command_mode: how commands are drawn (COMMAND_MODES):
      uniform: vx, vy, yaw rate uniform in their ranges, redrawn every resample_s w.p. resample_prob;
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
    disturbances: the authors' random external forces and moments on the trunk.
    payload_max_kg: random payload (as a trunk force and moment) up to this mass.
    terrain: "flat", "stairs" or "blocks"; the scene is built with step (stairs) or block
      (blocks) height terrain_height_range[1]; in training each env's boxes are scaled down so
      that the heights spread over the range (QuadrupedEnv.terrain_randomization).
    swing_height: controller swing apex (m).
    ground_from_stance_feet: the controller's blind terrain following
      (ControllerConfig.ground_from_stance_feet); the height reward then measures the trunk
      height above that estimate.
    sim_dt, solver_iterations, ls_iterations: MJX settings.
    """

    name: str
    gait: str = "trot"
    episode_s: float = 15.0
    alpha_bound: tuple[float, float, float] = (4.0, 10.0, 2.0)
    accel_bound: tuple[float, float, float] = (4.0, 2.0, 8.0)
    dq_bound: float = 0.3
    command_mode: str = "uniform"
    vx_range: tuple[float, float] = (-1.0, 1.0)
    vy_range: tuple[float, float] = (-0.5, 0.5)
    yaw_range: tuple[float, float] = (-2.0, 2.0)
    resample_s: float = 1.5
    resample_prob: float = 0.2
    ramp_rate: float = 0.67
    profile_ramp_s: float = 1.0
    profile_yaw_start_s: float = 0.0
    command_height: float | None = None
    disturbances: bool = False
    payload_max_kg: float = 0.0
    terrain: str = "flat"
    terrain_height_range: tuple[float, float] = (0.08, 0.12)
    swing_height: float = 0.08
    ground_from_stance_feet: bool = False
    reward: RewardWeights = RewardWeights()
    sim_dt: float = 0.001
    solver_iterations: int = 2
    ls_iterations: int = 6

    def __post_init__(self):
        checks.choice("gait", self.gait, gait.GAIT_NAMES)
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
        checks.number("payload_max_kg", self.payload_max_kg, 0.0, 50.0)
        checks.ordered("terrain_height_range", self.terrain_height_range, 0.0, 0.3)
        checks.number("swing_height", self.swing_height, 0.0, 0.3)
        checks.flag("ground_from_stance_feet", self.ground_from_stance_feet)
        if not isinstance(self.reward, RewardWeights):
            raise ValueError(f"reward={self.reward!r} must be a RewardWeights")
        checks.number("sim_dt", self.sim_dt, 0.0, 0.01, lo_open=True)
        checks.whole("solver_iterations", self.solver_iterations, 1, 100)
        checks.whole("ls_iterations", self.ls_iterations, 1, 100)


TASKS = {
    # Flying trot, forward-speed curriculum up to 3.5 m/s (authors: +0.1 m/s every 0.15 s), and a
    # mild per-episode yaw-rate target: a policy trained straight only turned the wrong way and
    # fell when steered at 2.5 m/s (the paper's run-then-steer, Fig. 5).
    "running": TaskConfig(
        name="running", gait="flying_trot", episode_s=15.0, alpha_bound=(2.0, 10.0, 2.0),
        accel_bound=(4.0, 2.0, 3.0), command_mode="forward_ramp", vx_range=(1.0, 3.5),
        vy_range=(0.0, 0.0), yaw_range=(-1.0, 1.0), ramp_rate=0.67,
        reward=RewardWeights(survival=0.3, velocity=-0.6, energy=-0.002, height=0.5,
                             orientation=0.1)),
    # Yaw-rate commands up to ±7 rad/s, in place and while running.
    "turning": TaskConfig(
        name="turning", gait="flying_trot", episode_s=15.0, alpha_bound=(2.0, 10.0, 2.0),
        accel_bound=(4.0, 2.0, 3.0), command_mode="yaw_ramp", vx_range=(0.0, 0.0),
        vy_range=(0.0, 0.0), yaw_range=(2.0, 7.0), ramp_rate=2.0,
        reward=RewardWeights(survival=0.3, velocity=-0.3, energy=-0.002, height=0.5,
                             orientation=0.1)),
    # Trot, random velocity commands, the authors' random external forces and moments. No payload
    # on top: the paper trains with the random forces and moments alone (its load model is the
    # disturbance's vertical force, 0 or −80·U(0, 1) N, up to 8 kg's weight), and the 10 kg load
    # is a test (`experiments payload`, `offset_load`). With a payload of up to 10 kg as well
    # (the task until now: up to 178 N pressing down on a 122 N robot) the zero-action MPC
    # survived 6 % of the 15 s episodes, 38 % without the payload (MJX, 32 envs).
    "uncertainty": TaskConfig(
        name="uncertainty", gait="trot", episode_s=15.0, alpha_bound=(4.0, 10.0, 2.0),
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
    # The committed policies/a1_stairs.npz (20.3 M steps) was trained on this task as it stands:
    # the flight with risers spread over 2-13 cm across the envs, the controller following the
    # ground from its stance feet (its file says so, and evaluate/deploy run it so), 0.3 m/s.
    # It is tested on the 13 cm flight it trained on, so the stairs row is not a held-out test.
    # `env.terrain=blocks` trains on the blocks instead.
    "stairs": TaskConfig(
        name="stairs", gait="trot", episode_s=20.0, alpha_bound=(4.0, 10.0, 2.0),
        accel_bound=(2.0, 2.0, 2.0), command_mode="constant", vx_range=(0.3, 0.3),
        vy_range=(0.0, 0.0), yaw_range=(0.0, 0.0), terrain="stairs",
        terrain_height_range=(0.02, 0.13), swing_height=0.08, ground_from_stance_feet=True),
}
TASK_NAMES = tuple(TASKS)


def get_task(name: str) -> TaskConfig:
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid tasks: {', '.join(TASK_NAMES)}")
    return TASKS[name]
