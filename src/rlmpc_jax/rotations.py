"""Rotation helpers shared by the MPC, the swing legs, the estimator and the observation.

Conventions: quaternions are (w, x, y, z); rotation matrices map the trunk frame to the world
frame; roll, pitch, yaw are ZYX Euler angles (rad). All functions are pure JAX and jittable.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp


def rot_z(yaw) -> jax.Array:
    """(3, 3) rotation about z by `yaw` () rad."""
    yaw = jnp.asarray(yaw)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero, one = jnp.zeros_like(yaw), jnp.ones_like(yaw)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]),
                      jnp.stack([zero, zero, one])])


def skew(v) -> jax.Array:
    """(3, 3) cross-product matrix of v (3,): skew(v) @ w = v × w."""
    x, y, z = v[0], v[1], v[2]
    zero = jnp.zeros_like(x)
    return jnp.stack([jnp.stack([zero, -z, y]), jnp.stack([z, zero, -x]),
                      jnp.stack([-y, x, zero])])


def quat_to_rot(quat) -> jax.Array:
    """(4,) unit quaternion (w, x, y, z) -> (3, 3) rotation matrix."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def rot_to_rpy(rot) -> jax.Array:
    """(3, 3) rotation -> (3,) roll, pitch, yaw (ZYX)."""
    roll = jnp.arctan2(rot[2, 1], rot[2, 2])
    pitch = -jnp.arcsin(jnp.clip(rot[2, 0], -1.0, 1.0))
    yaw = jnp.arctan2(rot[1, 0], rot[0, 0])
    return jnp.stack([roll, pitch, yaw])


def wrap_angle(a) -> jax.Array:
    """Angle(s) a wrapped into (−π, π]."""
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))
