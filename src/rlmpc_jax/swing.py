"""Swing-leg control: Raibert footholds, Bézier swing trajectories, swing targets in joint space.

Conventions: legs FR, FL, RR, RL; world frame z up; a rotation matrix `rot` (3, 3) maps trunk
coordinates to world coordinates (world = base_pos + rot @ trunk). Foot positions are foot-sphere
centres (as in `kinematics`), so a foothold on flat ground of height h has z = h + foot_radius.
All functions are pure, jit- and vmap-able and keep the float dtype of their inputs.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from rlmpc_jax import kinematics
from rlmpc_jax.robots import RobotConfig

SWING_HEIGHT = 0.08  # m, apex of the swing above the higher of lift-off and touchdown


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------


def world_to_trunk(points, base_pos, rot) -> jax.Array:
    """Points from the world frame to the trunk frame: rotᵀ (p − base_pos).

    Args:
      points: (..., 3) world positions.  base_pos: (3,) trunk origin, world.  rot: (3, 3)
        trunk-to-world rotation.
    Returns:
      (..., 3) trunk-frame positions.
    """
    return (jnp.asarray(points) - base_pos) @ jnp.asarray(rot)


def trunk_to_world(points, base_pos, rot) -> jax.Array:
    """Points from the trunk frame to the world frame: base_pos + rot p. (..., 3) -> (..., 3)."""
    return jnp.asarray(base_pos) + jnp.asarray(points) @ jnp.asarray(rot).T


def world_to_trunk_velocity(points, velocities, base_pos, base_vel, omega, rot) -> jax.Array:
    """Velocities of world points relative to the moving trunk, in trunk axes:
    rotᵀ (v − base_vel − ω × (p − base_pos)), what `foot_jacobians` @ q̇ must produce.

    Args:
      points, velocities: (..., 3) world positions and velocities.  base_pos, base_vel, omega:
        (3,) trunk origin, its velocity and the trunk angular velocity, world frame.
        rot: (3, 3) trunk-to-world rotation.
    Returns:
      (..., 3) relative velocities, trunk frame.
    """
    r = jnp.asarray(points) - base_pos
    rel = jnp.asarray(velocities) - base_vel - jnp.cross(jnp.broadcast_to(omega, r.shape), r)
    return rel @ jnp.asarray(rot)


# --------------------------------------------------------------------------------------------
# Footholds
# --------------------------------------------------------------------------------------------


def neutral_feet_xy(robot: RobotConfig, dtype=jnp.float32) -> jax.Array:
    """(4, 2) trunk-frame x-y of each foot's neutral point: under its thigh joint (hip joint plus
    the lateral thigh offset), where the nominal stance puts the foot."""
    hip = jnp.asarray(robot.hip_offsets[:, :2], dtype)
    lateral = jnp.asarray(robot.leg_side * robot.thigh_offset, dtype)
    return hip + jnp.stack([jnp.zeros_like(lateral), lateral], axis=-1)


def raibert_footholds(robot: RobotConfig, base_pos_world, yaw, v_world, v_cmd_world, yaw_rate_cmd,
                      stance_time, swing_time_remaining, k: float = 0.03,
                      max_offset: float = 0.3, centrifugal_gain=None,
                      ground_height=0.0) -> jax.Array:
    """Heuristic footholds on flat ground (paper eq., after Kim et al. 2019):

      p_i = p_hip,i + (T_stance,i / 2) v + k (v − v_cmd) + c (v × ω_cmd),   c = ½ √(z0 / |g|),

    with z0 = robot.nominal_height and ω_cmd = (0, 0, yaw_rate_cmd). p_hip,i is the leg's neutral
    point (under the thigh joint, `neutral_feet_xy`; trunk height ignored) at the predicted
    touchdown: the trunk moved on by v · t_r and turned by yaw_rate_cmd · t_r, t_r the leg's
    `swing_time_remaining`. The offset from p_hip is clipped to ±max_offset in world x and y.
    Only x-y come from the heuristic: z = ground_height + robot.foot_radius (foot-centre height).

    Note: MIT's Cheetah code uses c = ½ z0 / |g| (a length per m/s²) instead of the paper's
    square root; pass `centrifugal_gain=0.5 * z0 / 9.81` to get it.

    Args:
      base_pos_world: (3,) trunk position.  yaw: () heading (rad).  v_world, v_cmd_world: (3,)
        measured and commanded COM velocity, world frame (z ignored).  yaw_rate_cmd: () (rad/s).
      stance_time: (4,) scheduled stance durations (s).  swing_time_remaining: (4,) time to each
        leg's touchdown (s).  k: velocity-feedback gain (s).  max_offset: clip (m).
      centrifugal_gain: () gain c (s) of v × ω_cmd; None = ½ √(z0 / |g|).
      ground_height: () or (4,) ground height under the footholds (m).
    Returns:
      (4, 3) footholds (foot-centre positions), world frame.
    """
    base_pos_world = jnp.asarray(base_pos_world)
    dtype = base_pos_world.dtype
    v = jnp.asarray(v_world, dtype)[:2]
    v_cmd = jnp.asarray(v_cmd_world, dtype)[:2]
    yaw = jnp.asarray(yaw, dtype)
    yaw_rate_cmd = jnp.asarray(yaw_rate_cmd, dtype)
    stance_time = jnp.asarray(stance_time, dtype)
    t_r = jnp.asarray(swing_time_remaining, dtype)
    if centrifugal_gain is None:
        centrifugal_gain = 0.5 * (robot.nominal_height / robot.gravity) ** 0.5
    gain = jnp.asarray(centrifugal_gain, dtype)

    # Neutral points at touchdown: trunk translated by v t_r and turned by yaw_rate_cmd t_r.
    yaw_td = yaw + yaw_rate_cmd * t_r  # (4,)
    c, s = jnp.cos(yaw_td), jnp.sin(yaw_td)
    neutral = neutral_feet_xy(robot, dtype)  # (4, 2)
    hip_xy = jnp.stack([c * neutral[:, 0] - s * neutral[:, 1],
                        s * neutral[:, 0] + c * neutral[:, 1]], axis=-1)
    hip_xy = base_pos_world[:2] + v * t_r[:, None] + hip_xy

    v_cross_w = jnp.stack([v[1] * yaw_rate_cmd, -v[0] * yaw_rate_cmd])  # v × (0, 0, ω)
    offset = 0.5 * stance_time[:, None] * v + k * (v - v_cmd) + gain * v_cross_w
    offset = jnp.clip(offset, -max_offset, max_offset)
    z = jnp.broadcast_to(jnp.asarray(ground_height, dtype) + robot.foot_radius, (4,))
    return jnp.concatenate([hip_xy + offset, z[:, None]], axis=-1)


# --------------------------------------------------------------------------------------------
# Swing trajectory
# --------------------------------------------------------------------------------------------


def _bezier(t):
    """Cubic Bézier with control points (0, 0, 1, 1): 3t² − 2t³, and its derivative."""
    return t * t * (3.0 - 2.0 * t), 6.0 * t * (1.0 - t)


def swing_trajectory(p_start, p_end, swing_height, progress, swing_time):
    """Swing-foot reference: cubic Bézier from lift-off to touchdown, zero velocity at both ends.

    x-y follow one cubic Bézier from p_start to p_end. z follows two cubic halves (MIT): from
    p_start z up to the apex max(z_start, z_end) + swing_height at progress 0.5, then down to
    p_end z; the vertical velocity is zero at lift-off, apex and touchdown.

    Args:
      p_start, p_end: (..., 3) lift-off and touchdown positions (any one frame).
      swing_height: () or (...,) apex height above the higher end (m).
      progress: () or (...,) swing progress, clipped to [0, 1].
      swing_time: () or (...,) swing duration (s); where it is 0 the velocity is 0.
    Returns:
      pos: (..., 3) position.  vel: (..., 3) d pos / dt (m/s).
    """
    p_start = jnp.asarray(p_start)
    dtype = p_start.dtype
    p_end = jnp.asarray(p_end, dtype)
    t = jnp.clip(jnp.asarray(progress, dtype), 0.0, 1.0)
    height = jnp.asarray(swing_height, dtype)
    swing_time = jnp.asarray(swing_time, dtype)

    b, db = _bezier(t)
    xy = p_start[..., :2] + (p_end[..., :2] - p_start[..., :2]) * b[..., None]
    dxy = (p_end[..., :2] - p_start[..., :2]) * db[..., None]  # d/d progress

    z0, z1 = p_start[..., 2], p_end[..., 2]
    apex = jnp.maximum(z0, z1) + height
    rising = t < 0.5
    t_half = jnp.where(rising, 2.0 * t, 2.0 * t - 1.0)
    bz, dbz = _bezier(t_half)
    z_from = jnp.where(rising, z0, apex)
    z_to = jnp.where(rising, apex, z1)
    z = z_from + (z_to - z_from) * bz
    dz = (z_to - z_from) * dbz * 2.0  # d/d progress

    moving = swing_time > 0.0
    inv_time = jnp.where(moving, 1.0 / jnp.where(moving, swing_time, 1.0), 0.0)
    pos = jnp.concatenate([xy, z[..., None]], axis=-1)
    vel = jnp.concatenate([dxy, dz[..., None]], axis=-1) * inv_time[..., None]
    return pos, vel


# --------------------------------------------------------------------------------------------
# Joint-space targets
# --------------------------------------------------------------------------------------------


def _solve_3x3(a, b):
    """Batched 3×3 solve by the adjugate: (..., 3, 3), (..., 3) -> (..., 3).

    Elementwise arithmetic only; XLA's CPU LAPACK call for tiny batched solves costs about 90 µs a
    call, which the 1 kHz deployment loop cannot afford. `a` is symmetric positive definite here.
    """
    c0 = jnp.cross(a[..., 1, :], a[..., 2, :])
    c1 = jnp.cross(a[..., 2, :], a[..., 0, :])
    c2 = jnp.cross(a[..., 0, :], a[..., 1, :])
    det = jnp.sum(a[..., 0, :] * c0, axis=-1)
    adj_t = jnp.stack([c0, c1, c2], axis=-2)  # rows: cofactor vectors = adj(a)ᵀ
    det = jnp.where(jnp.abs(det) > 1e-30, det, 1e-30)
    return jnp.einsum("...ji,...j->...i", adj_t, b) / det[..., None]


def swing_joint_targets(robot: RobotConfig, feet_des_trunk, feet_vel_trunk, q, dq_offset,
                        damping: float = 5e-3, jacobians=None):
    """Joint PD targets of the swing legs: q_des = IK(p_des) + Δq, q̇_des from J(q) q̇ = v_des.

    The velocity uses each leg's Jacobian at the measured q, inverted by damped least squares,
    q̇ = (JᵀJ + λ² I)⁻¹ Jᵀ v (λ = damping, m): a singular leg (stretched knee) gives finite rates,
    at most |v| / (2λ); elsewhere the rates shrink by about λ² / σ_min² (σ_min the leg's
    smallest singular value, 0.04-0.15 m over the working range: under 2 % at λ = 5e-3). Pass
    damping=0 for the exact inverse. Δq (the policy's joint offsets) is added after IK,
    unclipped; the IK result itself lies in the joint ranges (see `kinematics.leg_ik`).

    Args:
      feet_des_trunk: (4, 3) desired foot centres, trunk frame.  feet_vel_trunk: (4, 3) desired
        foot velocities relative to the trunk, trunk frame.  q: (12,) measured joint angles.
      dq_offset: (12,) joint offsets Δq (rad).
      jacobians: (4, 3, 3) `kinematics.foot_jacobians(robot, q)` when the caller has them already.
    Returns:
      q_des: (12,) joint angle targets.  qd_des: (12,) joint rate targets.  reachable: (4,) bool,
      False where IK clipped the target.
    """
    feet_des_trunk = jnp.asarray(feet_des_trunk)
    dtype = feet_des_trunk.dtype
    q = jnp.asarray(q, dtype)
    q_ik, reachable = kinematics.leg_ik(robot, feet_des_trunk)
    q_des = q_ik + jnp.asarray(dq_offset, dtype)
    jac = kinematics.foot_jacobians(robot, q) if jacobians is None else jacobians  # (4, 3, 3)
    v = jnp.asarray(feet_vel_trunk, dtype)
    jtj = jnp.einsum("lki,lkj->lij", jac, jac) + (damping**2) * jnp.eye(3, dtype=dtype)
    jtv = jnp.einsum("lki,lk->li", jac, v)
    qd_des = _solve_3x3(jtj, jtv)
    return q_des, qd_des.reshape(12), reachable
