"""What an episode asks of the robot and puts on it: the command schedule (TaskConfig.command_mode),
the authors' random disturbances on the trunk and the payload.

Pure functions of the task (`tasks.TaskConfig`), the controller (`controller.ControllerConfig`:
its MPC period mpc.dt, the env step, and its sim clock), arrays and a key; they trace under
jit/vmap (one env's arrays, no env axis). A command is (3,) float32 (vx, vy, yaw rate) in m/s and
rad/s (heading frame); its target (3,) is where the mode moves it to (the ramps' tops). `step` is
the env step (int32 ()), counted from 0 at the reset.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import conditions as cond_lib
from rlmpc_jax.controller import ControllerConfig
from rlmpc_jax.envs.tasks import TaskConfig


def _command_box(task: TaskConfig):
    """(lo (3,), hi (3,)) float32: the task's command ranges (vx, vy, yaw rate)."""
    lo = jnp.array([task.vx_range[0], task.vy_range[0], task.yaw_range[0]], jnp.float32)
    hi = jnp.array([task.vx_range[1], task.vy_range[1], task.yaw_range[1]], jnp.float32)
    return lo, hi


def initial_command(task: TaskConfig, controller: ControllerConfig, rng):
    """(command (3,), target (3,)) at the reset, as task.command_mode draws them: uniform in the
    ranges (the target the same); constant at the ranges' tops; profile deploy's ramped command
    at t = 0; forward_ramp from rest to a drawn top speed and yaw rate; yaw_ramp from rest to a
    drawn yaw rate of either sign; run_steer from rest to the ranges' tops."""
    k1, k2, k3, k4 = jax.random.split(rng, 4)
    lo, hi = _command_box(task)
    if task.command_mode == "uniform":
        command = jax.random.uniform(k1, (3,), minval=lo, maxval=hi)
        return command, command
    if task.command_mode == "constant":
        return hi, hi
    if task.command_mode == "profile":
        return profile_command(task, controller, 0), hi
    if task.command_mode == "forward_ramp":
        top = jax.random.uniform(k2, (), minval=lo[0], maxval=hi[0])
        # Steering while running: a per-episode yaw-rate target in yaw_range (0 by default).
        yaw = jax.random.uniform(k3, (), minval=lo[2], maxval=hi[2])
        return jnp.zeros(3, jnp.float32), jnp.stack([top, jnp.float32(0.0), yaw])
    if task.command_mode == "yaw_ramp":
        top = jax.random.uniform(k3, (), minval=lo[2], maxval=hi[2])
        sign = jnp.where(jax.random.bernoulli(k4), 1.0, -1.0)
        return jnp.zeros(3, jnp.float32), jnp.array([0.0, 0.0, sign * top], jnp.float32)
    # run_steer
    return jnp.zeros(3, jnp.float32), hi


def advance_command(task: TaskConfig, controller: ControllerConfig, command, target, step, rng):
    """(command, target) (3,) each at env step `step` + 1 from those at `step` (int32 ()), as
    task.command_mode moves them: uniform redraws every resample_s with probability
    resample_prob; profile follows deploy's ramped command; the ramps move at ramp_rate (run_steer
    steers once at its top speed)."""
    dt = controller.mpc.dt
    if task.command_mode == "uniform":
        period = max(1, int(round(task.resample_s / dt)))
        k1, k2 = jax.random.split(rng)
        lo, hi = _command_box(task)
        fresh = jax.random.uniform(k1, (3,), minval=lo, maxval=hi)
        redraw = ((step + 1) % period == 0) & jax.random.bernoulli(k2, task.resample_prob)
        command = jnp.where(redraw, fresh, command)
        return command, command
    if task.command_mode == "constant":
        return command, target
    if task.command_mode == "profile":
        return profile_command(task, controller, step), target
    ramp_step = task.ramp_rate * dt
    if task.command_mode == "run_steer":
        vx = jnp.minimum(command[0] + ramp_step, target[0])
        steer = vx >= target[0]
        yaw = jnp.where(steer, target[2], 0.0)
        return jnp.stack([vx, 0.0 * vx, yaw]), target
    moved = command + jnp.sign(target - command) * jnp.minimum(jnp.abs(target - command),
                                                               ramp_step)
    return moved, target


def observed_command(task: TaskConfig, controller: ControllerConfig, command, step):
    """(3,) the command the observation frame after env step `step` shows: in profile mode the
    next tick's (`step` + 1; the CPU loop's policy reads the command of the tick it acts at),
    else `command` (3,), the one tracked at `step`."""
    if task.command_mode == "profile":
        return profile_command(task, controller, step + 1)
    return command


def profile_table(task: TaskConfig, controller: ControllerConfig) -> np.ndarray:
    """(n, 3) float32 profile command of every MPC tick until the ramps have ended (held
    after): deploy's `ramped_command(t)` in float64 at t = (k · substeps) · sim_dt, its clock
    at tick k, cast to float32 as the CPU loop casts it, so that the commands are its own."""
    ramps_end = max(task.profile_ramp_s, task.profile_yaw_start_s + cond_lib.YAW_RAMP_S)
    n = int(np.ceil(ramps_end / controller.mpc.dt)) + 2
    t = (np.arange(n) * controller.substeps) * controller.sim_dt
    ramp, yaw_ramp = cond_lib.command_ramp(t, task.profile_ramp_s, task.profile_yaw_start_s)
    return np.stack([task.vx_range[1] * ramp, task.vy_range[1] * ramp,
                     task.yaw_range[1] * yaw_ramp], axis=1).astype(np.float32)


def profile_command(task: TaskConfig, controller: ControllerConfig, step):
    """(3,) the profile command mode's (vx, vy, yaw rate) at MPC tick `step` (int or int32 ();
    deploy's `ramped_command` at the tick's time, `profile_table`)."""
    table = profile_table(task, controller)
    return jnp.asarray(table)[jnp.clip(jnp.asarray(step, jnp.int32), 0, table.shape[0] - 1)]


def advance_disturbance(task: TaskConfig, controller: ControllerConfig, current, step, rng):
    """(6,) the trunk wrench (world force (N) and moment (N m)) at env step `step` + 1 from
    `current` (6,), at `step` (int32 ()): the authors' model (task.disturbance,
    `tasks.DisturbanceConfig`), every period_s, with probability redraw_prob, a new force/moment;
    held in between. `current` unchanged without task.disturbances."""
    if not task.disturbances:
        return current
    d = task.disturbance
    period = max(1, int(round(d.period_s / controller.mpc.dt)))
    ks = jax.random.split(rng, 8)
    fz = jnp.where(jax.random.bernoulli(ks[0], d.zero_fz_prob), 0.0,
                   -d.fz_max * jax.random.uniform(ks[1]))
    fxy = jax.random.uniform(ks[2], (2,), minval=-d.fxy_max, maxval=d.fxy_max)
    tx = (fz * jax.random.uniform(ks[3], minval=-d.lever_max, maxval=d.lever_max)
          + jax.random.uniform(ks[4], minval=-d.tx_max, maxval=d.tx_max))
    ty = (fz * jax.random.uniform(ks[5], minval=-d.lever_max, maxval=d.lever_max)
          + jax.random.uniform(ks[6], minval=-d.ty_max, maxval=d.ty_max))
    fresh = jnp.array([fxy[0], fxy[1], fz, tx, ty, 0.0], jnp.float32)
    redraw = ((step + 1) % period == 0) & jax.random.bernoulli(ks[7], d.redraw_prob)
    return jnp.where(redraw, fresh, current)


def draw_payload(task: TaskConfig, rng):
    """(force (3,), offset (3,)) float32: the payload as a trunk load, its weight m·g (N, world;
    m uniform in [0, payload_max_kg]) acting at a point drawn in the task's box
    (payload_offset_low/high; m, trunk frame)."""
    k1, k2 = jax.random.split(rng)
    mass = jax.random.uniform(k1, minval=0.0, maxval=task.payload_max_kg)
    offset = jax.random.uniform(k2, (3,), minval=jnp.array(task.payload_offset_low),
                                maxval=jnp.array(task.payload_offset_high))
    return jnp.array([0.0, 0.0, -9.81], jnp.float32) * mass, offset.astype(jnp.float32)
