"""Random but realistic MPC problems, shared by the QP tests and the QP benchmark.

Each sample is a robot state, command, feet and contact plan of the kind the controller meets:
trot, flying trot and standing plans; forward speed up to 3.5 m/s; yaw rate up to ±8 rad/s;
roll/pitch up to 0.2 rad; Δα, Δa anywhere inside the paper's largest action bounds.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from rlmpc_jax import gait, mpc
from rlmpc_jax.robots import RobotConfig

# Union of the paper's action bounds over the tasks (envs/tasks.py), heading frame.
D_ALPHA_BOUND = np.array([4.0, 10.0, 2.0])
D_ACCEL_BOUND = np.array([4.0, 2.0, 8.0])
PLAN_GAITS = ("trot", "flying_trot", "stand")


class MPCSample(NamedTuple):
    """Inputs of mpc.build_qp as numpy float64 arrays with a leading batch axis."""

    rpy: np.ndarray        # (B, 3)
    pos: np.ndarray        # (B, 3)
    omega: np.ndarray      # (B, 3)
    vel: np.ndarray        # (B, 3)
    vel_cmd: np.ndarray    # (B, 2) heading frame
    yaw_rate_cmd: np.ndarray  # (B,)
    height_cmd: np.ndarray    # (B,)
    feet_world: np.ndarray    # (B, 4, 3)
    contact_plan: np.ndarray  # (B, N, 4)
    d_alpha: np.ndarray    # (B, 3)
    d_accel: np.ndarray    # (B, 3)


def sample(robot: RobotConfig, config: mpc.MPCConfig, batch: int, seed: int = 0,
           compensation: bool = True) -> MPCSample:
    rng = np.random.default_rng(seed)
    yaw = rng.uniform(-np.pi, np.pi, batch)
    rpy = np.stack([rng.uniform(-0.2, 0.2, batch), rng.uniform(-0.2, 0.2, batch), yaw], -1)
    height = robot.nominal_height + rng.uniform(-0.04, 0.03, batch)
    pos = np.stack([rng.uniform(-2, 2, batch), rng.uniform(-2, 2, batch), height], -1)
    speed = rng.uniform(-1.0, 3.5, batch)
    lateral = rng.uniform(-0.5, 0.5, batch)
    yaw_rate = rng.uniform(-8.0, 8.0, batch)
    c, s = np.cos(yaw), np.sin(yaw)
    vel_cmd = np.stack([speed, lateral], -1)
    # Measured velocities scatter around the command.
    vx_h = speed + rng.normal(0, 0.2, batch)
    vy_h = lateral + rng.normal(0, 0.1, batch)
    vel = np.stack([c * vx_h - s * vy_h, s * vx_h + c * vy_h, rng.normal(0, 0.1, batch)], -1)
    omega = np.stack([rng.normal(0, 0.5, batch), rng.normal(0, 0.5, batch),
                      yaw_rate + rng.normal(0, 0.5, batch)], -1)
    # Feet: nominal stance plus a stride-dependent spread, on the ground, rotated by yaw.
    feet_body = np.tile(robot.nominal_feet, (batch, 1, 1)).copy()
    feet_body[..., 0] += (rng.uniform(-0.12, 0.12, (batch, 4))
                          * np.clip(np.abs(speed), 0.3, 2.0)[:, None])
    feet_body[..., 1] += rng.uniform(-0.04, 0.04, (batch, 4))
    feet_world = np.einsum("bij,bkj->bki", _rot_z(yaw), feet_body)
    feet_world[..., :2] += pos[:, None, :2]
    feet_world[..., 2] = robot.foot_radius + rng.uniform(-0.005, 0.005, (batch, 4))
    contact_plan = _contact_plans(rng, batch, config)
    scale = 1.0 if compensation else 0.0
    d_alpha = scale * rng.uniform(-1, 1, (batch, 3)) * D_ALPHA_BOUND
    d_accel = scale * rng.uniform(-1, 1, (batch, 3)) * D_ACCEL_BOUND
    return MPCSample(rpy, pos, omega, vel, vel_cmd, yaw_rate, height, feet_world,
                     contact_plan, d_alpha, d_accel)


def _contact_plans(rng, batch: int, config: mpc.MPCConfig) -> np.ndarray:
    """(batch, horizon, 4) float64 contact plans: robot i draws its gait from PLAN_GAITS, then
    its phase, in that order robot after robot (the draws of one `contact_plan` call a robot);
    the plans of one gait are computed in one call, not one JAX dispatch a robot (at 16384
    robots that loop took minutes)."""
    names = np.empty(batch, dtype=np.int64)
    phases = np.empty(batch)
    for i in range(batch):
        names[i] = rng.integers(len(PLAN_GAITS))
        phases[i] = rng.uniform(0, 1)
    plans = np.empty((batch, config.horizon, 4))
    for k, name in enumerate(PLAN_GAITS):
        rows = np.flatnonzero(names == k)
        if rows.size:
            plans[rows] = np.asarray(gait.contact_plan(gait.get_gait(name), phases[rows],
                                                       config.horizon, config.dt))
    return plans


def _rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(yaw), np.ones_like(yaw)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def build_one(robot, config, s: MPCSample, i, dtype):
    """mpc.build_qp for sample i of s (arrays converted to dtype)."""
    import jax.numpy as jnp

    def a(x):
        return jnp.asarray(x[i], dtype)

    state = mpc.BodyState(a(s.rpy), a(s.pos), a(s.omega), a(s.vel))
    command = mpc.Command(a(s.vel_cmd), a(s.yaw_rate_cmd), a(s.height_cmd))
    return mpc.build_qp(robot, config, state, command, a(s.feet_world), a(s.contact_plan),
                        a(s.d_alpha), a(s.d_accel))


def build_batch_fn(robot, config):
    """A jitted function MPCSample (batched arrays) -> batched DenseQP (vmap of build_qp)."""
    import jax

    def one(rpy, pos, omega, vel, vel_cmd, yaw_rate, height, feet, plan, d_alpha, d_accel):
        state = mpc.BodyState(rpy, pos, omega, vel)
        command = mpc.Command(vel_cmd, yaw_rate, height)
        return mpc.build_qp(robot, config, state, command, feet, plan, d_alpha, d_accel)

    return jax.jit(jax.vmap(one))


def build_float64_and_float32(build, samples: MPCSample):
    """The same problems built twice: float64 (numpy arrays, for PIQP) and float32 (JAX arrays, as
    the GPU builds them). `build` is a `build_batch_fn`. Returns (qp64, qp32)."""
    import jax
    import jax.numpy as jnp

    from rlmpc_jax.qp import DenseQP

    with jax.enable_x64(True):
        qp64 = build(*[jnp.asarray(a, jnp.float64) for a in samples])
        qp64 = DenseQP(*[np.asarray(a) for a in qp64])
    qp32 = build(*[jnp.asarray(a, jnp.float32) for a in samples])
    return qp64, qp32
