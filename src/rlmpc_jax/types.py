"""The types the controller's parts exchange: what the robot knows (Estimate), what it is asked
(Command) and what the policy adds (Action). Their own module, so that the estimator, the MPC and
the controller share them without importing one another.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp


class Estimate(NamedTuple):
    """What the controller knows of the robot (from ground truth or the Kalman filter).

    Fields:
      pos: (3,) trunk origin, world frame (m).
      rot: (3, 3) trunk-to-world rotation.
      rpy: (3,) roll, pitch, yaw (rad).
      vel: (3,) trunk linear velocity, world frame (m/s).
      omega: (3,) trunk angular velocity, world frame (rad/s).
      q: (12,) joint angles (rad).
      qd: (12,) joint rates (rad/s).
    """

    pos: jnp.ndarray
    rot: jnp.ndarray
    rpy: jnp.ndarray
    vel: jnp.ndarray
    omega: jnp.ndarray
    q: jnp.ndarray
    qd: jnp.ndarray


class Command(NamedTuple):
    """The velocity command.

    Fields:
      vel_heading: (2,) forward and lateral speed in the heading frame (m/s).
      yaw_rate: () yaw rate (rad/s).
      height: () desired height (m): the trunk origin's above the ground in the controller's
        input, the COM's inside the MPC.
    """

    vel_heading: jnp.ndarray
    yaw_rate: jnp.ndarray
    height: jnp.ndarray


class Action(NamedTuple):
    """The policy's residuals in physical units (paper Sec. II-B and II-C).

    Fields:
      d_alpha: (3,) angular acceleration compensation Δα, heading frame (rad/s²).
      d_accel: (3,) linear acceleration compensation Δa, heading frame (m/s²).
      dq: (12,) joint offsets of the swing legs Δq (rad).
    """

    d_alpha: jnp.ndarray
    d_accel: jnp.ndarray
    dq: jnp.ndarray

    @staticmethod
    def of_vector(action) -> "Action":
        """The Action of an (18,) [Δα, Δa, Δq] vector."""
        return Action(action[0:3], action[3:6], action[6:18])

    @staticmethod
    def zeros(dtype=jnp.float32) -> "Action":
        return Action(jnp.zeros(3, dtype), jnp.zeros(3, dtype), jnp.zeros(12, dtype))
