"""The locomotion controller: MPC and policy hook at 33 Hz, leg control at 1 kHz.

The same pure functions run vmapped inside MJX training and jitted in the CPU deployment loop;
only the QP solver differs and is passed in (`qp.admm_solver(MPC_ADMM)` in training and in the
CPU loop's qp=admm, `qp.piqp_solver()` on the CPU). Data flow, once per MPC step (the paper's
Sec. II-A and Fig. 2):

    estimate ─► gait plan (N × 4) ─► Raibert footholds ─► mpc.build_qp(…, Δα, Δa)
             ─► solver ─► forces
    then `low_level` every sim step: stance τ = Jᵀ(−Rᵀ f) − k_d q̇,
                                     swing  τ = PD(IK(Bézier) + Δq) ;   τ clipped to the limits

The MPC ticks must coincide with gait segment boundaries (phase advanced by `low_level`, the MPC
called every `ControllerConfig.substeps` sim steps from phase 0), so that planned contacts
change only at MPC ticks.
"""
from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax.numpy as jnp

from rlmpc_jax import gait as gait_lib
from rlmpc_jax import kinematics, mpc, swing
from rlmpc_jax.precision import full_float32
from rlmpc_jax.qp import ADMMSettings, QPSolver
from rlmpc_jax.qp.friction import FOOT_BLOCK
from rlmpc_jax.robots import RobotConfig
from rlmpc_jax.rotations import wrap_angle
from rlmpc_jax.types import Action, Command, Estimate  # noqa: F401 (part of its interface)

ACTION_SIZE = 18  # Δα (3), Δa (3), Δq (12)

# The MPC's ADMM, in training (the MJX env, EnvConfig.admm_iters) and in the CPU loop's qp=admm:
# 80 iterations a step from the previous solution shifted by one MPC step (`mpc_update`, the
# solver's `shift`). 80 shifted is the least count within the open-loop accuracy bounds against
# PIQP on every task's closed-loop QPs, the running task over its whole 15 s episode included
# (docs/solver_accuracy.md; 40 suffice for turning, uncertainty and stairs). C is the friction
# pyramid, block diagonal (one 5 × 3 block a foot): its products use the blocks alone.
MPC_ADMM = ADMMSettings(iters=80, blocks=FOOT_BLOCK)


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Controller parameters.

    gait: name in gait.GAITS.  mpc: MPCConfig (its dt is the MPC period and the gait segment).
    sim_dt: low-level period (s).  swing_height: apex of the swing above the higher end (m).
    raibert_k: foothold velocity-feedback gain (s).  foothold_max_offset: clip (m).
    swing_kp, swing_kd, stance_kd: joint gains; None = the robot's defaults.
    yaw_reanchor: the yaw reference restarts from the measured yaw beyond this error (rad).
    swing_gravity_compensation: add the leg links' gravity torques to the swing PD.
    ground_from_stance_feet: blind terrain following. The ground height under the robot is
      estimated at each MPC step from the feet that were in stance (their mean height less the
      foot radius, held through flight phases), and the trunk height reference and the
      footholds' z follow it. False: both refer to the world floor, z = 0 (flat ground).
    """

    gait: str = "trot"
    mpc: mpc.MPCConfig = mpc.MPCConfig()
    sim_dt: float = 0.001
    swing_height: float = 0.08
    raibert_k: float = 0.03
    foothold_max_offset: float = 0.3
    swing_kp: float | None = None
    swing_kd: float | None = None
    stance_kd: float | None = None
    yaw_reanchor: float = 0.3
    swing_gravity_compensation: bool = True
    ground_from_stance_feet: bool = False

    def __post_init__(self):
        gait_lib.get_gait(self.gait)  # raises with the valid names
        ratio = self.mpc.dt / self.sim_dt
        if abs(ratio - round(ratio)) > 1e-6 or round(ratio) < 1:
            raise ValueError(f"mpc.dt={self.mpc.dt} must be a whole multiple of "
                             f"sim_dt={self.sim_dt}")
        if not 0.0 <= self.swing_height <= 0.3:
            raise ValueError(f"swing_height={self.swing_height} m outside [0, 0.3]")

    @property
    def substeps(self) -> int:
        return int(round(self.mpc.dt / self.sim_dt))

    def gains(self, robot: RobotConfig) -> tuple[float, float, float]:
        g = robot.gains
        return (g.swing_kp if self.swing_kp is None else self.swing_kp,
                g.swing_kd if self.swing_kd is None else self.swing_kd,
                g.stance_kd if self.stance_kd is None else self.stance_kd)


class ControllerState(NamedTuple):
    """phase () gait phase; stance_prev (4,) planned contact at the previous sim step;
    swing_start (4, 3) lift-off points, world; footholds (4, 3) touchdown targets, world;
    forces (4, 3) MPC ground reaction forces, world; contact_plan (N, 4) last plan;
    warm_start: the QP solver's own state (`QPSolver.init`; the ADMM's warm start); ref_xy (2,),
    ref_yaw () integrated reference at the next MPC tick;
    action: the Action in force; ground_height () estimated ground height under the robot (m,
    world; stays 0 unless ControllerConfig.ground_from_stance_feet)."""

    phase: jnp.ndarray
    stance_prev: jnp.ndarray
    swing_start: jnp.ndarray
    footholds: jnp.ndarray
    forces: jnp.ndarray
    contact_plan: jnp.ndarray
    warm_start: Any
    ref_xy: jnp.ndarray
    ref_yaw: jnp.ndarray
    action: Action
    ground_height: jnp.ndarray


@full_float32
def init_state(robot: RobotConfig, config: ControllerConfig, estimate: Estimate,
               solver: QPSolver, phase=0.0) -> ControllerState:
    """Controller state for a robot standing at `estimate` (feet where they are), with the
    `solver`'s initial state."""
    dtype = estimate.pos.dtype
    feet = feet_world(robot, estimate)
    n, m = config.mpc.num_variables, config.mpc.num_constraints
    weight_each = jnp.full((4,), robot.weight / 4.0, dtype)
    forces = jnp.zeros((4, 3), dtype).at[:, 2].set(weight_each)
    com = estimate.pos + estimate.rot @ jnp.asarray(robot.com_offset, dtype)
    return ControllerState(
        phase=jnp.asarray(phase, dtype),
        stance_prev=jnp.ones(4, bool),
        swing_start=feet,
        footholds=feet,
        forces=forces,
        contact_plan=jnp.ones((config.mpc.horizon, 4), dtype),
        warm_start=solver.init(n, m, dtype),
        ref_xy=com[:2],
        ref_yaw=estimate.rpy[2],
        action=Action.zeros(dtype),
        ground_height=(stance_ground_height(robot, feet, jnp.ones(4, bool), jnp.zeros((), dtype))
                       if config.ground_from_stance_feet else jnp.zeros((), dtype)),
    )


def stance_ground_height(robot: RobotConfig, feet, in_stance, previous):
    """() ground height under the robot from its stance feet: the mean height of the (4, 3) foot
    centres `feet` where `in_stance` (4,) bool, less the foot radius; `previous` when no foot is
    in stance (flight). Blind: only the legs' own kinematics are used."""
    weights = in_stance.astype(feet.dtype)
    count = weights.sum()
    mean_z = (weights * feet[:, 2]).sum() / jnp.maximum(count, 1.0)
    return jnp.where(count > 0, mean_z - robot.foot_radius, previous)


def feet_world(robot: RobotConfig, estimate: Estimate):
    """(4, 3) foot centres in the world frame from the joint angles and the trunk pose."""
    return estimate.pos + kinematics.foot_positions(robot, estimate.q) @ estimate.rot.T


def command_world_velocity(command: Command, yaw):
    """(3,) commanded velocity in the world frame."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    vx, vy = command.vel_heading[0], command.vel_heading[1]
    return jnp.stack([c * vx - s * vy, s * vx + c * vy, jnp.zeros_like(vx)])


@full_float32
def mpc_update(robot: RobotConfig, config: ControllerConfig, state: ControllerState,
               estimate: Estimate, command: Command, action: Action,
               solver: QPSolver) -> ControllerState:
    """One MPC step (call at gait-segment boundaries): footholds, QP, forces.

    Args:
      command: Command (heading-frame velocity, yaw rate, trunk height).
      action: the policy's Action for this step (Action.zeros() for the baseline).
      solver: a QPSolver, `qp.admm_solver(MPC_ADMM)` or `qp.piqp_solver()`; its solve starts
        from its state moved on by one MPC step (`solver.shift`: the ADMM's last solution
        shifted by one step, `qp.shift_warm_start`).
    """
    dtype = estimate.pos.dtype
    gait = gait_lib.get_gait(config.gait)
    cfg = config.mpc
    yaw = estimate.rpy[2]
    plan = gait_lib.contact_plan(gait, state.phase, cfg.horizon, cfg.dt).astype(dtype)
    stance_now = plan[0] > 0.5
    feet = feet_world(robot, estimate)
    v_cmd_world = command_world_velocity(command, yaw)
    com = estimate.pos + estimate.rot @ jnp.asarray(robot.com_offset, dtype)
    # Feet in stance over the segment just ended (planned contact at the last sim step) are the
    # ones known to stand on the ground.
    ground = (stance_ground_height(robot, feet, state.stance_prev, state.ground_height)
              if config.ground_from_stance_feet else state.ground_height)
    footholds = swing.raibert_footholds(
        robot, estimate.pos, yaw, estimate.vel, v_cmd_world, command.yaw_rate,
        gait_lib.stance_time(gait, cfg.dt, dtype),
        gait_lib.swing_time_remaining(gait, state.phase, cfg.dt),
        k=config.raibert_k, max_offset=config.foothold_max_offset, ground_height=ground)
    # Lever arms: stance feet where they are, swinging feet at their touchdown targets.
    lever_feet = jnp.where(stance_now[:, None], feet, footholds)

    # Integrated reference, restarted from the measurement when it runs away. `state.ref_*` is
    # the reference at this tick (the robot's pose at the start, advanced by one MPC period after
    # each tick), so the QP's first reference point is one period, v·dt, ahead of it; the
    # reference for the next tick is stored.
    ref_xy = jnp.where(jnp.linalg.norm(state.ref_xy - com[:2]) > cfg.reanchor_distance, com[:2],
                       state.ref_xy)
    ref_yaw = yaw + wrap_angle(state.ref_yaw - yaw)
    ref_yaw = jnp.where(jnp.abs(ref_yaw - yaw) > config.yaw_reanchor, yaw, ref_yaw)

    body = mpc.BodyState(estimate.rpy, com, estimate.omega, estimate.vel)
    # The command's height is the trunk origin's above the ground; the MPC tracks the COM.
    com_command = command._replace(height=command.height + robot.com_offset[2] + ground)
    problem = mpc.build_qp(robot, cfg, body, com_command, lever_feet, plan, action.d_alpha,
                           action.d_accel, ref_xy0=ref_xy, ref_yaw0=ref_yaw)
    solution, warm = solver.solve(problem, solver.shift(state.warm_start, cfg.horizon))
    forces = mpc.first_forces(solution) * stance_now[:, None]
    return state._replace(footholds=footholds, forces=forces, contact_plan=plan, warm_start=warm,
                          ref_xy=ref_xy + v_cmd_world[:2] * cfg.dt,
                          ref_yaw=ref_yaw + command.yaw_rate * cfg.dt, action=action,
                          ground_height=ground)


@full_float32
def low_level(robot: RobotConfig, config: ControllerConfig, state: ControllerState,
              estimate: Estimate, gain_scale=None):
    """One sim step of leg control; advances the gait phase by sim_dt.

    gain_scale: None, or (kp_scale, kd_scale) scalars (the robot twin's per-episode draw) that
    multiply the swing Kp and the swing and stance Kd.

    Returns:
      torques: (12,) clipped to the robot's torque limits.
      state: the updated ControllerState.
    """
    dtype = estimate.pos.dtype
    gait = gait_lib.get_gait(config.gait)
    kp, kd, stance_kd = config.gains(robot)
    if gain_scale is not None:
        kp, kd, stance_kd = kp * gain_scale[0], kd * gain_scale[1], stance_kd * gain_scale[1]
    stance = gait_lib.in_stance(gait, state.phase)
    feet = feet_world(robot, estimate)
    jac = kinematics.foot_jacobians(robot, estimate.q)  # (4, 3, 3) trunk frame
    # The leg links' own gravity torques (A1's legs are 38 % of its mass).
    gravity_torques = kinematics.leg_gravity_torques(robot, estimate.q, estimate.rot)
    lift_off = state.stance_prev & ~stance
    swing_start = jnp.where(lift_off[:, None], feet, state.swing_start)

    # Swing legs: Bézier from lift-off to foothold, IK, + Δq, joint PD.
    progress = gait_lib.swing_progress(gait, state.phase)
    swing_time = gait_lib.swing_time(gait, config.mpc.dt, dtype)
    p_des, v_des = swing.swing_trajectory(swing_start, state.footholds, config.swing_height,
                                          progress, swing_time)
    p_des_trunk = swing.world_to_trunk(p_des, estimate.pos, estimate.rot)
    v_des_trunk = swing.world_to_trunk_velocity(p_des, v_des, estimate.pos, estimate.vel,
                                                estimate.omega, estimate.rot)
    q_des, qd_des, _ = swing.swing_joint_targets(robot, p_des_trunk, v_des_trunk, estimate.q,
                                                 state.action.dq, jacobians=jac)
    tau_swing = kp * (q_des - estimate.q) + kd * (qd_des - estimate.qd)
    if config.swing_gravity_compensation:
        tau_swing = tau_swing + gravity_torques

    # Stance legs: the MPC force, pushed into the ground by the leg: τ = Jᵀ(−Rᵀ f) − k_d q̇, plus
    # the gravity torques (without them the feet push harder than the MPC asked and the robot
    # stands high).
    leg_force_trunk = -(state.forces @ estimate.rot)  # rows: Rᵀ f
    tau_stance = (jnp.einsum("lij,li->lj", jac, leg_force_trunk).reshape(12) + gravity_torques
                  - stance_kd * estimate.qd)

    stance_joints = jnp.repeat(stance, 3)
    torques = jnp.where(stance_joints, tau_stance, tau_swing)
    limits = jnp.asarray(robot.torque_limits, dtype)
    torques = jnp.clip(torques, -limits, limits)
    phase = gait_lib.advance(gait, gait_lib.GaitState(state.phase), config.sim_dt,
                             config.mpc.dt).phase
    return torques, state._replace(phase=phase, stance_prev=stance, swing_start=swing_start)
