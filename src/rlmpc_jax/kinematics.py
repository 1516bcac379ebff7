"""Leg kinematics of the Unitree-style quadrupeds, in JAX.

Every leg is hip abduction about +x, then thigh and calf about +y (axes not mirrored), with
  foot = hip_offset + Rx(q_hip)([0, side*d, 0] + Ry(q_thigh)([0, 0, -l1] + Ry(q_calf)[0, 0, -l2]))
in the trunk frame (d = thigh_offset, side = +1 left / -1 right). All functions are pure,
jit- and vmap-able, and keep the dtype of their inputs (float32 or float64).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from rlmpc_jax.robots import RobotConfig


def _leg_geometry(robot: RobotConfig, dtype):
    hip = jnp.asarray(robot.hip_offsets, dtype)  # (4, 3)
    lateral = jnp.asarray(robot.leg_side * robot.thigh_offset, dtype)  # (4,)
    return hip, lateral, robot.thigh_length, robot.calf_length


def _feet_in_hip_frames(q_legs, lateral, l1, l2):
    """(4, 3) joint angles -> (4, 3) foot centres relative to each hip joint, trunk axes."""
    q0, q1, q2 = q_legs[:, 0], q_legs[:, 1], q_legs[:, 2]
    x = -l1 * jnp.sin(q1) - l2 * jnp.sin(q1 + q2)
    z = -l1 * jnp.cos(q1) - l2 * jnp.cos(q1 + q2)
    y = lateral
    c0, s0 = jnp.cos(q0), jnp.sin(q0)
    return jnp.stack([x, y * c0 - z * s0, y * s0 + z * c0], axis=-1)


def foot_positions(robot: RobotConfig, q: jax.Array) -> jax.Array:
    """Foot-sphere centres in the trunk frame.

    Args:
      q: (12,) joint angles, legs FR, FL, RR, RL, joints (hip, thigh, calf).
    Returns:
      (4, 3) foot centres (m), trunk frame.
    """
    q = jnp.asarray(q)
    hip, lateral, l1, l2 = _leg_geometry(robot, q.dtype)
    return hip + _feet_in_hip_frames(q.reshape(4, 3), lateral, l1, l2)


def foot_jacobians(robot: RobotConfig, q: jax.Array) -> jax.Array:
    """Per-leg Jacobians d foot / d (that leg's 3 joints), trunk frame.

    Args:
      q: (12,) joint angles.
    Returns:
      (4, 3, 3): [leg, xyz, joint].
    """
    q = jnp.asarray(q)
    _, lateral, l1, l2 = _leg_geometry(robot, q.dtype)

    def one_leg(q_leg, lat):
        return _feet_in_hip_frames(q_leg[None], lat[None], l1, l2)[0]

    return jax.vmap(jax.jacfwd(one_leg))(q.reshape(4, 3), lateral)


def foot_velocities(robot: RobotConfig, q: jax.Array, qd: jax.Array) -> jax.Array:
    """Foot velocities relative to the trunk, trunk frame: (4, 3) = J(q) qd_leg."""
    jac = foot_jacobians(robot, q)
    return jnp.einsum("lij,lj->li", jac, jnp.asarray(qd).reshape(4, 3))


def leg_ik(robot: RobotConfig, feet_trunk: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Analytic inverse kinematics, knee-backward branch (calf angle negative).

    Unreachable targets never give NaN: the target is pulled onto the reachable workspace (leg
    length clipped into [|l1 - l2| + margin, l1 + l2 - margin], lateral distance at least the thigh
    offset, distance within what the knee's range allows) so that the foot points at the target,
    the angles are clipped into the joint ranges, and the leg is flagged.

    Args:
      feet_trunk: (4, 3) desired foot centres in the trunk frame (m).
    Returns:
      q: (12,) joint angles (rad).
      reachable: (4,) bool, False where the target was clipped.
    """
    feet_trunk = jnp.asarray(feet_trunk)
    dtype = feet_trunk.dtype
    hip, lateral, l1, l2 = _leg_geometry(robot, dtype)
    p = feet_trunk - hip
    px, py, pz = p[:, 0], p[:, 1], p[:, 2]
    d = lateral  # signed thigh offset
    margin = 1e-4
    # Abduction: [py, pz] = Rx(q0) [d, -h], with h >= 0 the leg length projected in the leg plane.
    r2_yz = py**2 + pz**2
    h2 = r2_yz - d**2
    ok_lateral = h2 > margin**2
    h = jnp.sqrt(jnp.maximum(h2, margin**2))
    q0 = jnp.arctan2(pz, py) - jnp.arctan2(-h, d)
    q0 = jnp.arctan2(jnp.sin(q0), jnp.cos(q0))
    # Sagittal plane: foot at (px, -h) relative to the thigh joint.
    dist2 = px**2 + h**2
    dist = jnp.sqrt(dist2)
    # Reachable distances: the knee's joint range bounds them (calf upper limit = least bent).
    calf_lower = jnp.asarray(robot.joint_lower.reshape(4, 3)[:, 2], dtype)
    calf_upper = jnp.asarray(robot.joint_upper.reshape(4, 3)[:, 2], dtype)
    def knee_dist(q_knee):
        return jnp.sqrt(l1**2 + l2**2 + 2.0 * l1 * l2 * jnp.cos(q_knee))
    d_min = jnp.maximum(knee_dist(calf_lower), abs(l1 - l2) + margin)
    d_max = jnp.minimum(knee_dist(jnp.minimum(calf_upper, -margin)), l1 + l2 - margin)
    ok_length = (dist >= d_min) & (dist <= d_max)
    dist_c = jnp.clip(dist, d_min, d_max)
    scale = dist_c / jnp.maximum(dist, 1e-9)
    x, z = px * scale, -h * scale
    cos_knee = (dist_c**2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    q2 = -jnp.arccos(jnp.clip(cos_knee, -1.0, 1.0))
    a = l1 + l2 * jnp.cos(q2)
    b = l2 * jnp.sin(q2)
    q1 = jnp.arctan2(-x, -z) - jnp.arctan2(b, a)
    # The thigh range spans more than pi (e.g. -1.05 .. 4.19 rad): wrap into [lower, lower + 2 pi).
    thigh_lower = jnp.asarray(robot.joint_lower.reshape(4, 3)[:, 1], dtype)
    q1 = thigh_lower + jnp.mod(q1 - thigh_lower, 2.0 * jnp.pi)
    q = jnp.stack([q0, q1, q2], axis=-1).reshape(12)
    lower = jnp.asarray(robot.joint_lower, dtype)
    upper = jnp.asarray(robot.joint_upper, dtype)
    q_clipped = jnp.clip(q, lower, upper)
    ok_range = jnp.all((q_clipped == q).reshape(4, 3), axis=-1)
    return q_clipped, ok_lateral & ok_length & ok_range


def _rot_x(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([o, z, z], -1), jnp.stack([z, c, -s], -1),
                      jnp.stack([z, s, c], -1)], -2)


def _rot_y(a):
    c, s = jnp.cos(a), jnp.sin(a)
    o, z = jnp.ones_like(a), jnp.zeros_like(a)
    return jnp.stack([jnp.stack([c, z, s], -1), jnp.stack([z, o, z], -1),
                      jnp.stack([-s, z, c], -1)], -2)


def link_com_positions(robot: RobotConfig, q: jax.Array) -> jax.Array:
    """COMs of every leg's hip, thigh and calf bodies in the trunk frame.

    Args:
      q: (12,) joint angles.
    Returns:
      (4, 3, 3): [leg, (hip, thigh, calf), xyz].
    """
    q = jnp.asarray(q)
    dtype = q.dtype
    hip, lateral, l1, _ = _leg_geometry(robot, dtype)
    q_legs = q.reshape(4, 3)
    coms = jnp.asarray(robot.link_coms, dtype)  # (4, 3, 3)
    r_hip = _rot_x(q_legs[:, 0])  # (4, 3, 3)
    r_thigh = r_hip @ _rot_y(q_legs[:, 1])
    r_calf = r_thigh @ _rot_y(q_legs[:, 2])
    thigh_origin = hip + jnp.einsum("lij,lj->li", r_hip, jnp.stack(
        [jnp.zeros_like(lateral), lateral, jnp.zeros_like(lateral)], -1))
    calf_origin = thigh_origin + r_thigh[:, :, 2] * (-l1)
    hip_com = hip + jnp.einsum("lij,lj->li", r_hip, coms[:, 0])
    thigh_com = thigh_origin + jnp.einsum("lij,lj->li", r_thigh, coms[:, 1])
    calf_com = calf_origin + jnp.einsum("lij,lj->li", r_calf, coms[:, 2])
    return jnp.stack([hip_com, thigh_com, calf_com], axis=1)


def leg_gravity_torques(robot: RobotConfig, q: jax.Array, rot: jax.Array,
                        gravity: float = 9.81) -> jax.Array:
    """Joint torques that hold the leg links against gravity with the trunk fixed.

    τ = ∂V/∂q, V(q) = Σ m_k g z_k(q), z_k the world height of link k's COM for trunk orientation
    `rot` (3, 3). Adding τ to a stance leg's Jᵀ(−Rᵀf) makes f the force the foot actually exerts
    (statically), however heavy the leg.

    Returns:
      (12,) torques (N m).
    """
    masses = jnp.asarray(robot.link_masses, jnp.asarray(q).dtype)

    def potential(qq):
        heights = (link_com_positions(robot, qq) @ rot.T)[..., 2]  # (4, 3)
        return gravity * jnp.sum(masses * heights)

    return jax.grad(potential)(jnp.asarray(q))
