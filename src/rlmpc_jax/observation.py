"""The policy's observation (paper Sec. II-D): one frame per policy step, a history of five.

Everything is proprioceptive and robot-agnostic: accelerations and positions, no mass property.
Vectors are in the trunk frame (velocities) or the heading (yaw) frame (footholds, MPC
accelerations), so that the observation does not depend on where the robot faces.

This module is the one place the layout is defined; `FRAME_LAYOUT` is exported with every policy
and checked when one is loaded.
"""
from __future__ import annotations

import jax.numpy as jnp

from rlmpc_jax import controller as ctl
from rlmpc_jax import mpc
from rlmpc_jax.precision import full_float32
from rlmpc_jax.robots import RobotConfig
from rlmpc_jax.rotations import rot_z

# (name, size) of each field of one frame, in order.
FRAME_LAYOUT = (
    ("q", 12),                 # joint angles minus the nominal stance (rad)
    ("qd", 12),                # joint rates (rad/s)
    ("base_lin_vel", 3),       # trunk linear velocity, trunk frame (m/s)
    ("base_ang_vel", 3),       # trunk angular velocity, trunk frame (rad/s)
    ("planned_contacts", 4),   # gait plan now (1 stance)
    ("actual_contacts", 4),    # measured foot contact (1 touching)
    ("command", 3),            # vx, vy (heading frame, m/s), yaw rate (rad/s)
    ("footholds", 8),          # heuristic footholds minus trunk position, heading frame, x-y (m)
    ("mpc_accel", 12),         # MPC forces / mass, heading frame (m/s²)
    ("rpy", 3),                # roll, pitch (rad) and 0 in place of yaw (heading-invariant)
    ("last_action", ctl.ACTION_SIZE),  # previous normalised action in [-1, 1]
)
FRAME_SIZE = sum(size for _, size in FRAME_LAYOUT)
HISTORY = 5
OBSERVATION_SIZE = FRAME_SIZE * HISTORY


def layout_description() -> str:
    """Text form of the layout, stored in exported policies and compared on load."""
    fields = ",".join(f"{name}:{size}" for name, size in FRAME_LAYOUT)
    return f"history={HISTORY};newest_first;frame={fields}"


@full_float32
def frame(robot: RobotConfig, estimate: ctl.Estimate, state: ctl.ControllerState,
          command: mpc.Command, actual_contacts, last_action):
    """One observation frame (FRAME_SIZE,) float.

    Args:
      actual_contacts: (4,) measured contacts (bool or 0/1).  last_action: (18,) normalised.
    """
    dtype = estimate.pos.dtype
    yaw = estimate.rpy[2]
    heading = rot_z(yaw).astype(dtype)
    vel_trunk = estimate.rot.T @ estimate.vel
    omega_trunk = estimate.rot.T @ estimate.omega
    planned = state.contact_plan[0]
    footholds = (state.footholds - estimate.pos) @ heading  # rows: headingᵀ (p − pos)
    accel = (state.forces / robot.mass) @ heading
    rpy = jnp.stack([estimate.rpy[0], estimate.rpy[1], jnp.zeros_like(yaw)])
    parts = [
        estimate.q - jnp.asarray(robot.nominal_q, dtype),
        estimate.qd,
        vel_trunk,
        omega_trunk,
        planned.astype(dtype),
        jnp.asarray(actual_contacts, dtype),
        jnp.stack([command.vel_heading[0], command.vel_heading[1], command.yaw_rate]).astype(dtype),
        footholds[:, :2].reshape(8),
        accel.reshape(12),
        rpy,
        jnp.asarray(last_action, dtype),
    ]
    return jnp.concatenate(parts)


def push(history, new_frame):
    """(HISTORY, FRAME_SIZE) history, newest first, with `new_frame` in front."""
    return jnp.concatenate([new_frame[None], history[:-1]], axis=0)


def initial_history(new_frame):
    """A history filled with one frame (at reset)."""
    return jnp.tile(new_frame[None], (HISTORY, 1))
