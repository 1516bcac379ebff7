"""The robot twin: what stands between the controller and an ideal plant.

The paper's residual policy exists to make up for what the convex MPC's single-rigid-body model
gets wrong (Sec. II-A, II-B). On the ideal plant (`twin=ideal`, every number committed before
the twin) there is little to make up for: the MPC knows the exact composite mass and inertia, a
motor gives its peak torque at any speed, commands act at once and the sensors are exact.
`twin=realistic` adds, in the MJX env and the CPU loop alike (one implementation, here):

- the drives (`robots.MotorModel`): each joint's torque-speed envelope (the DC-motor line from
  the peak torque at stall to zero at the no-load speed, for the driving quadrant; braking gets
  the peak), a motor-strength scale, and in the scene the rotor armature, viscous damping and
  Coulomb friction (`apply_drive_train`);
- latency: the torque command takes effect `torque_delay_steps` sim steps late; the MPC and the
  policy at a tick use the estimate of `compute_delay_steps` sim steps before it (their output
  acts that long after the state it was computed from); with `estimator=kalman` the IMU and the
  encoders reach the filter `imu_delay_steps` / `encoder_delay_steps` late;
- the MPC's model is the nominal one (`robots.nominal_model`): the vendor's mass, a simple
  diagonal inertia, the COM at the trunk origin;
- sensors (with `estimator=kalman`): gyro and accelerometer bias random walks and encoder
  quantisation on top of the white noise the filter already meets.

Defaults and why: compute delay 4 ms = the paper's compute times on the robot's computer (policy
≈ 1 ms + MPC ≈ 3 ms, Raspberry Pi 4, Sec. III); one 1 kHz cycle of torque delay (the command
reaches the motor driver over the bus in the next cycle); IMU 2 ms and encoders 1 ms; gyro bias
walk 5e-4 rad/s/√s and accelerometer 2e-3 m/s²/√s (MEMS-grade); encoders quantised at 2π/2^16 rad.
These are assumptions of the model, not measurements of a robot.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from rlmpc_jax import checks
from rlmpc_jax.robots import MPC_MODELS, RobotConfig

TWINS = ("ideal", "realistic")


@dataclasses.dataclass(frozen=True)
class TwinConfig:
    """The plant's departures from the ideal robot (see the module docstring).

    name: "ideal", "realistic" or a label of the caller's.  motor_envelope: limit each joint's
    torque by its torque-speed envelope.  drive_train: the scene's armature, damping and Coulomb
    friction from robot.motor (else the MJCF's shared 0.01 / 0.1 / none).  motor_strength: scale
    of every motor's torque and envelope.  torque_delay_steps, compute_delay_steps,
    imu_delay_steps, encoder_delay_steps: latencies in sim steps (1 ms each at 1 kHz).
    mpc_model: "exact" or "nominal".  gyro_bias_walk (rad/s/√s), accel_bias_walk (m/s²/√s):
    bias random walks.  encoder_resolution: quantisation step of the joint angles (rad, 0: none).
    """

    name: str = "ideal"
    motor_envelope: bool = False
    drive_train: bool = False
    motor_strength: float = 1.0
    torque_delay_steps: int = 0
    compute_delay_steps: int = 0
    imu_delay_steps: int = 0
    encoder_delay_steps: int = 0
    mpc_model: str = "exact"
    gyro_bias_walk: float = 0.0
    accel_bias_walk: float = 0.0
    encoder_resolution: float = 0.0

    def __post_init__(self):
        checks.number("twin.motor_strength", self.motor_strength, 0.1, 2.0)
        for name in ("torque_delay_steps", "compute_delay_steps", "imu_delay_steps",
                     "encoder_delay_steps"):
            checks.whole(f"twin.{name}", getattr(self, name), 0, 29)
        checks.choice("twin.mpc_model", self.mpc_model, MPC_MODELS)
        checks.number("twin.gyro_bias_walk", self.gyro_bias_walk, 0.0, 0.1)
        checks.number("twin.accel_bias_walk", self.accel_bias_walk, 0.0, 1.0)
        checks.number("twin.encoder_resolution", self.encoder_resolution, 0.0, 0.01)

    @property
    def sensor_delay_steps(self) -> int:
        return max(self.imu_delay_steps, self.encoder_delay_steps)


REALISTIC = TwinConfig(name="realistic", motor_envelope=True, drive_train=True,
                       torque_delay_steps=1, compute_delay_steps=4, imu_delay_steps=2,
                       encoder_delay_steps=1, mpc_model="nominal", gyro_bias_walk=5e-4,
                       accel_bias_walk=2e-3, encoder_resolution=2 * np.pi / 2 ** 16)


def get(name: str) -> TwinConfig:
    """The named twin: "ideal" (the plant of every number before the twin) or "realistic"."""
    checks.choice("twin", name, TWINS)
    return TwinConfig() if name == "ideal" else REALISTIC


def is_ideal(twin: TwinConfig) -> bool:
    """True when `twin` departs from the ideal plant in nothing (whatever its name): the loops
    then run exactly the code of before the twin."""
    return dataclasses.replace(twin, name="ideal") == TwinConfig()


def controller_robot(robot: RobotConfig, twin: TwinConfig) -> RobotConfig:
    """The RobotConfig the controller (MPC, leg control, filter, observation) uses on this twin."""
    from rlmpc_jax import robots

    return robots.mpc_model(robot.name, twin.mpc_model)


# --- The drives -------------------------------------------------------------------------------
def apply_drive_train(model, robot: RobotConfig, twin: TwinConfig):
    """Set the scene's joint armature, damping and Coulomb friction (MuJoCo's frictionloss, a
    constraint in MuJoCo C and MJX alike) from robot.motor when twin.drive_train; in place on the
    `mujoco.MjModel`, which is returned. The robot's 12 joints are the dofs 6..17."""
    if twin.drive_train:
        motor = robot.motor
        model.dof_armature[6:18] = motor.armature
        model.dof_damping[6:18] = motor.damping
        model.dof_frictionloss[6:18] = motor.frictionloss
    return model


def motor_torque(robot: RobotConfig, twin: TwinConfig, tau, qd, strength=1.0):
    """(12,) the torque the motors deliver for the command `tau` (12,) at joint speeds `qd` (12,):
    within ±peak·strength, and, with twin.motor_envelope, within the DC-motor envelope: driving
    (τ·ω > 0) at most τ_sat·strength·(1 − |ω|/ω_nl) (zero beyond the no-load speed), braking up to
    the peak. `strength` (scalar or (12,)) multiplies twin.motor_strength."""
    motor = robot.motor
    scale = twin.motor_strength * strength
    peak = jnp.asarray(motor.peak_torque, tau.dtype) * scale
    if not twin.motor_envelope:
        return jnp.clip(tau, -peak, peak)
    sat = jnp.asarray(motor.saturation_torque, tau.dtype) * scale
    ratio = qd / jnp.asarray(motor.no_load_speed, tau.dtype)
    upper = jnp.clip(sat * (1.0 - ratio), -peak, peak)    # the most positive torque at speed ω
    lower = jnp.clip(sat * (-1.0 - ratio), -peak, peak)   # the most negative
    # Beyond the no-load speed the motor cannot drive at all: upper < 0 < lower would otherwise
    # force a torque; braking (the other sign) stays available.
    upper = jnp.maximum(upper, jnp.where(ratio > 1.0, 0.0, -peak))
    lower = jnp.minimum(lower, jnp.where(ratio < -1.0, 0.0, peak))
    return jnp.clip(tau, lower, upper)


# --- Latency ----------------------------------------------------------------------------------
def delay_init(steps: int, value):
    """(steps, *value.shape) a delay line full of `value` (steps 0: an empty line)."""
    value = jnp.asarray(value)
    return jnp.broadcast_to(value, (steps,) + value.shape)


def delay_push(line, value):
    """Push `value` into the delay line `line` (steps, ...) and return (the value `steps` pushes
    ago, the new line); a line of 0 steps returns `value` itself."""
    if line.shape[0] == 0:
        return value, line
    out = line[0]
    return out, jnp.concatenate([line[1:], value[None]], axis=0)


class PlantState(NamedTuple):
    """The twin's state beside the simulator's: torque_line (torque_delay_steps, 12) the torque
    commands not yet applied, oldest first; sensor_line (sensor_delay_steps, 34) the last sensor
    vectors, oldest first; bias (34,) the sensors' random-walk biases (the gyro's and the
    accelerometer's entries move); held: the estimate the next MPC tick uses (compute delay)."""

    torque_line: jnp.ndarray
    sensor_line: jnp.ndarray
    bias: jnp.ndarray
    held: object


def plant_init(twin: TwinConfig, estimate, sensor_vector0=None, dtype=jnp.float32) -> PlantState:
    """The twin's state at rest: no torque pending, the line full of the first sensor vector
    (34,) (zeros when None), no bias, `estimate` held."""
    sensors = jnp.zeros(34, dtype) if sensor_vector0 is None else jnp.asarray(sensor_vector0, dtype)
    return PlantState(delay_init(twin.torque_delay_steps, jnp.zeros(12, dtype)),
                      delay_init(twin.sensor_delay_steps, sensors), jnp.zeros(34, dtype), estimate)


def plant_torque(robot: RobotConfig, twin: TwinConfig, plant: PlantState, tau, qd, strength=1.0):
    """One sim step of the drives: the command `tau` (12,) enters the delay line, the one
    torque_delay_steps old leaves it and is limited by `motor_torque` at the true joint speeds
    `qd` (12,). Returns (applied torque (12,), plant)."""
    late, line = delay_push(plant.torque_line, tau)
    return motor_torque(robot, twin, late, qd, strength), plant._replace(torque_line=line)


def hold_estimate(plant: PlantState, estimate, capture):
    """The estimate the next MPC tick will use: `estimate` where `capture` (a bool, true
    compute_delay_steps sim steps before the tick, or at the tick when there is no delay)."""
    import jax

    held = jax.tree_util.tree_map(lambda new, old: jnp.where(capture, new, old), estimate, plant.held)
    return plant._replace(held=held)


def capture_step(twin: TwinConfig, substeps: int):
    """The sim step within an MPC period (0 = the tick) at which the next tick's estimate is
    captured: substeps − compute_delay_steps, 0 without delay."""
    d = twin.compute_delay_steps
    if d >= substeps:
        raise ValueError(f"twin.compute_delay_steps={d} must be below the MPC period's "
                         f"{substeps} sim steps")
    return 0 if d == 0 else substeps - d


# --- Sensors ----------------------------------------------------------------------------------
def bias_walk_std(twin: TwinConfig, dt: float) -> np.ndarray:
    """(34,) standard deviation of one step of the bias random walk per sensor entry (quaternion
    4, gyro 3, accelerometer 3, joint angles 12, joint rates 12)."""
    std = np.zeros(34)
    std[4:7] = twin.gyro_bias_walk * np.sqrt(dt)
    std[7:10] = twin.accel_bias_walk * np.sqrt(dt)
    return std


def corrupt_sensors(twin: TwinConfig, plant: PlantState, vector, noise_std, z_noise, z_bias,
                    dt: float):
    """The sensor vector (34,) the filter receives: `vector` (this step's true readings) plus
    the bias walk (advanced by the standard normal draws z_bias (34,)) plus white noise
    noise_std · z_noise, then delayed (IMU entries 0..9 by imu_delay_steps, encoder entries by
    encoder_delay_steps) and the joint angles quantised. Returns (vector, plant). Each loop draws
    its own normals (numpy in the CPU loop, jax.random in MJX); the arithmetic is this."""
    bias = plant.bias + jnp.asarray(bias_walk_std(twin, dt), vector.dtype) * z_bias
    noisy = vector + bias + jnp.asarray(noise_std, vector.dtype) * z_noise
    line = plant.sensor_line  # (n, 34), oldest first: line[n - k] is k steps old
    if line.shape[0]:
        n, a, b = line.shape[0], twin.imu_delay_steps, twin.encoder_delay_steps
        imu = line[n - a, 0:10] if a else noisy[0:10]
        enc = line[n - b, 10:34] if b else noisy[10:34]
        line = jnp.concatenate([line[1:], noisy[None]], axis=0)
        noisy = jnp.concatenate([imu, enc])
    if twin.encoder_resolution > 0:
        res = twin.encoder_resolution
        noisy = noisy.at[10:22].set(jnp.round(noisy[10:22] / res) * res)
    return noisy, plant._replace(sensor_line=line, bias=bias)
