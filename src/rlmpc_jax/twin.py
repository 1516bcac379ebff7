"""The robot twin: what stands between the controller and an ideal plant.

The paper's residual policy exists to make up for what the convex MPC's single-rigid-body model
gets wrong (Sec. II-A, II-B). On the ideal plant (`twin=ideal`, every number committed before
the twin) there is little to make up for: the MPC knows the exact composite mass and inertia, a
motor gives its peak torque at any speed, commands act at once and the sensors are exact.
`twin=realistic` adds, in the MJX env and the CPU loop alike (one implementation, here):

- the drives (`robots.MotorModel`): each joint's torque-speed envelope (the DC-motor line from
  the peak torque at stall to zero at the no-load speed, for the driving quadrant; braking gets
  the peak), a motor-strength scale (of the delivered torque and of the envelope), and in the
  scene the rotor armature, viscous damping and Coulomb friction (`apply_to_model`); the
  envelope is the only torque clip (the scene's ctrlrange is widened past it);
- latency: the torque command takes effect `torque_delay_steps` sim steps late; the MPC and the
  policy at a tick use the estimate of `compute_delay_steps` sim steps before it (their output
  acts that long after the state it was computed from); with `estimator=kalman` the IMU and the
  encoders reach the filter `imu_delay_steps` / `encoder_delay_steps` late;
- the MPC's model is the nominal one (`robots.nominal_model`): the vendor's mass, a simple
  diagonal inertia, the COM at the trunk origin;
- sensors (with `estimator=kalman`): gyro and accelerometer bias random walks and encoder
  quantisation on top of the white noise the filter already meets;
- domain randomisation in training (`RandomizeConfig`, env.randomize.*): per episode the motor
  strength, gain scales, delays and noise scale (`TwinDraw`) and the ground friction and the
  trunk's mass and COM (`BodyDraw`); deploy's twin.<field>= replays one draw in the CPU loop.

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

from rlmpc_jax import checks, cli
from rlmpc_jax.robots import JOINT_NAMES, MPC_MODELS, RobotConfig

TWINS = ("ideal", "realistic")
# The largest motor strength a twin or a randomisation may give: the scenes' ctrlrange is set to
# ±peak × this (`apply_to_model`), so that `motor_torque` is the only clip of the torque.
MAX_MOTOR_STRENGTH = 2.0


@dataclasses.dataclass(frozen=True)
class TwinConfig:
    """The plant's departures from the ideal robot (see the module docstring).

    name: "ideal", "realistic" or a label of the caller's.  motor_envelope: limit each joint's
    torque by its torque-speed envelope.  drive_train: the scene's armature, damping and Coulomb
    friction from robot.motor (else the MJCF's shared 0.01 / 0.1 / none).  motor_strength: scale
    of every motor's torque and envelope (`motor_torque`).  torque_delay_steps, compute_delay_steps,
    imu_delay_steps, encoder_delay_steps: latencies in sim steps (1 ms each at 1 kHz).
    mpc_model: "exact" or "nominal".  gyro_bias_walk (rad/s/√s), accel_bias_walk (m/s²/√s):
    bias random walks.  encoder_resolution: quantisation step of the joint angles (rad, 0: none).
    kp_scale, kd_scale: scales of the leg controller's joint gains (swing Kp; swing and stance
    Kd).  noise_scale: scale of the sensors' white noise (estimator=kalman).  trunk_mass_kg,
    com_shift (3,): mass added to the trunk body and the shift of its COM (m), in the scene.
    motor_strength, the two delays, the gain scales and noise_scale (`TwinDraw`), and friction,
    trunk_mass_kg and com_shift (`BodyDraw`) are what `RandomizeConfig` draws per episode in MJX;
    a draw replays in the CPU loop as deploy's twin.<field>= values (and friction=).
    """

    name: str = "ideal"
    motor_envelope: bool = cli.meaning("limit each joint's torque by its torque-speed envelope",
                                       default=False)
    drive_train: bool = cli.meaning("the robot's armature, damping and Coulomb friction",
                                    default=False)
    motor_strength: float = cli.meaning("scale of every motor's torque and envelope", default=1.0)
    torque_delay_steps: int = cli.meaning("torque latency (sim steps, 1 ms each)", default=0)
    compute_delay_steps: int = cli.meaning("controller compute latency (sim steps)", default=0)
    imu_delay_steps: int = cli.meaning("IMU latency (sim steps)", default=0)
    encoder_delay_steps: int = cli.meaning("joint encoder latency (sim steps)", default=0)
    mpc_model: str = cli.meaning("the MPC's body model: exact or nominal", default="exact")
    gyro_bias_walk: float = cli.meaning("gyro bias random walk (rad/s/√s)", default=0.0)
    accel_bias_walk: float = cli.meaning("accelerometer bias random walk (m/s²/√s)", default=0.0)
    encoder_resolution: float = cli.meaning("joint angle quantisation step (rad, 0: none)",
                                          default=0.0)
    kp_scale: float = cli.meaning("scale of the swing legs' joint Kp", default=1.0)
    kd_scale: float = cli.meaning("scale of the legs' joint Kd (swing and stance)", default=1.0)
    noise_scale: float = cli.meaning("scale of the sensors' white noise (estimator=kalman)",
                                   default=1.0)
    trunk_mass_kg: float = cli.meaning("mass added to the trunk body (kg)", default=0.0)
    com_shift: tuple = cli.meaning("shift of the trunk's COM (m)", default=(0.0, 0.0, 0.0))

    def __post_init__(self):
        checks.number("twin.trunk_mass_kg", self.trunk_mass_kg, -2.0, 20.0)
        checks.vector("twin.com_shift", self.com_shift, 3, -0.1, 0.1)
        checks.number("twin.motor_strength", self.motor_strength, 0.1, MAX_MOTOR_STRENGTH)
        for name in ("kp_scale", "kd_scale"):
            checks.number(f"twin.{name}", getattr(self, name), 0.1, 3.0)
        checks.number("twin.noise_scale", self.noise_scale, 0.0, 10.0)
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
def apply_to_model(model, robot: RobotConfig, twin: TwinConfig):
    """The twin's scene, in place on the `mujoco.MjModel` (returned): with twin.drive_train the
    joints' armature, damping and Coulomb friction (MuJoCo's frictionloss, a constraint in MuJoCo
    C and MJX alike) from robot.motor (the robot's 12 joints are the dofs 6..17); the trunk's
    extra mass and COM shift (`apply_body_draw`). Off the ideal plant the actuators' ctrlrange
    is ±peak × MAX_MOTOR_STRENGTH, beyond any torque `motor_torque` delivers, so that the
    twin's envelope (strength included) is the only clip in MuJoCo C and MJX alike; the ideal
    plant keeps the MJCF's ±rated limit (robot.torque_limits, read from the MJCF file, stays
    the robot's rated limit either way)."""
    if not is_ideal(twin):
        import mujoco

        for j, name in enumerate(JOINT_NAMES):
            act = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
            bound = float(robot.motor.peak_torque[j]) * MAX_MOTOR_STRENGTH
            model.actuator_ctrlrange[act] = (-bound, bound)
    if twin.drive_train:
        motor = robot.motor
        model.dof_armature[6:18] = motor.armature
        model.dof_damping[6:18] = motor.damping
        model.dof_frictionloss[6:18] = motor.frictionloss
    if twin.trunk_mass_kg != 0.0 or any(twin.com_shift):
        apply_body_draw(model, twin.trunk_mass_kg, twin.com_shift)
    return model


def apply_body_draw(model, trunk_mass_kg: float, com_shift):
    """Add `trunk_mass_kg` to the trunk body's mass and shift its COM by `com_shift` (3,) (m,
    trunk frame), in place on a `mujoco.MjModel`: the CPU loop's replay of an episode's
    `BodyDraw` (`QuadrupedEnv.episode_model` does the same on the MJX model's fields)."""
    import mujoco

    trunk = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    if model.body_mass[trunk] + trunk_mass_kg <= 0:
        raise ValueError(f"twin.trunk_mass_kg={trunk_mass_kg} leaves the trunk no mass "
                         f"({model.body_mass[trunk]:.3f} kg)")
    model.body_mass[trunk] += trunk_mass_kg
    model.body_ipos[trunk] += np.asarray(com_shift, np.float64)
    mujoco.mj_setConst(model, mujoco.MjData(model))  # the derived constants (subtree masses, ...)
    return model


def motor_torque(robot: RobotConfig, twin: TwinConfig, tau, qd, strength=None):
    """(12,) the torque the motors deliver for the command `tau` (12,) at joint speeds `qd` (12,):
    strength·τ (a motor `strength` times as strong gives that much more torque for the same
    command, as a larger torque constant behind the same driver current), within ±peak·strength,
    and, with twin.motor_envelope, within the DC-motor envelope: driving (τ·ω > 0) at most
    τ_sat·strength·(1 − |ω|/ω_nl) (zero beyond the no-load speed), braking up to the peak.
    So a command at the rated limit (the leg controller's clip, robot.torque_limits) delivers
    strength × the rated torque at stall. `strength` (scalar or (12,), may be traced): the
    motors' strength, default twin.motor_strength; nothing clips after this (`apply_to_model`)."""
    motor = robot.motor
    scale = twin.motor_strength if strength is None else strength
    peak = jnp.asarray(motor.peak_torque, tau.dtype) * scale
    tau = tau * scale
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


# --- Latency and the per-episode draw -------------------------------------------------------
class TwinDraw(NamedTuple):
    """One episode's values of the parameters that vary between episodes (scalars, arrays under
    vmap): motor_strength, kp_scale, kd_scale, noise_scale (float32); torque_delay and
    compute_delay (int32, sim steps)."""

    motor_strength: jnp.ndarray
    kp_scale: jnp.ndarray
    kd_scale: jnp.ndarray
    noise_scale: jnp.ndarray
    torque_delay: jnp.ndarray
    compute_delay: jnp.ndarray


def fixed_draw(twin: TwinConfig) -> TwinDraw:
    """The TwinDraw of the twin's own values (the CPU loop's, and MJX's without randomisation)."""
    f, i = jnp.float32, jnp.int32
    return TwinDraw(jnp.asarray(twin.motor_strength, f), jnp.asarray(twin.kp_scale, f),
                    jnp.asarray(twin.kd_scale, f), jnp.asarray(twin.noise_scale, f),
                    jnp.asarray(twin.torque_delay_steps, i),
                    jnp.asarray(twin.compute_delay_steps, i))


class PlantState(NamedTuple):
    """The twin's state beside the simulator's: torque_line (L, 12) the last L torque commands,
    oldest first (L = the largest torque delay + 1); sensor_line (sensor_delay_steps, 34) the
    last sensor vectors, oldest first; bias (34,) the sensors' random-walk biases (the gyro's and
    the accelerometer's entries move); held: the estimate the next MPC tick uses (compute
    delay); draw: the episode's TwinDraw; body: the episode's BodyDraw (MJX with randomisation;
    else None: the scene's own friction, mass and COM)."""

    torque_line: jnp.ndarray
    sensor_line: jnp.ndarray
    bias: jnp.ndarray
    held: object
    draw: TwinDraw
    body: BodyDraw | None = None


def plant_init(twin: TwinConfig, estimate, sensor_vector0=None, draw: TwinDraw | None = None,
               max_torque_delay: int | None = None, dtype=jnp.float32,
               body: BodyDraw | None = None) -> PlantState:
    """The twin's state at rest: no torque pending, the sensor line full of the first sensor
    vector (34,) (zeros when None), no bias, `estimate` held, the episode's `draw` (default the
    twin's own values) and `body` draw. max_torque_delay: the largest torque delay a draw may
    hold (default the twin's)."""
    sensors = jnp.zeros(34, dtype) if sensor_vector0 is None else jnp.asarray(sensor_vector0, dtype)
    longest = twin.torque_delay_steps if max_torque_delay is None else int(max_torque_delay)
    line = jnp.zeros((longest + 1, 12), dtype)
    sensor_line = jnp.broadcast_to(sensors, (twin.sensor_delay_steps, 34))
    return PlantState(line, sensor_line, jnp.zeros(34, dtype), estimate,
                      fixed_draw(twin) if draw is None else draw, body)


def plant_torque(robot: RobotConfig, twin: TwinConfig, plant: PlantState, tau, qd):
    """One sim step of the drives: the command `tau` (12,) enters the delay line, the one
    draw.torque_delay steps old leaves it and is limited by `motor_torque` (strength
    draw.motor_strength) at the true joint speeds `qd` (12,). Returns (applied (12,), plant)."""
    line = jnp.concatenate([plant.torque_line[1:], tau[None]], axis=0)  # newest last
    late = line[line.shape[0] - 1 - plant.draw.torque_delay]
    return (motor_torque(robot, twin, late, qd, plant.draw.motor_strength),
            plant._replace(torque_line=line))


def hold_estimate(plant: PlantState, estimate, capture):
    """The estimate the next MPC tick will use: `estimate` where `capture` (a bool, true
    compute_delay sim steps before the tick, or at the tick when there is no delay)."""
    import jax

    held = jax.tree_util.tree_map(lambda new, old: jnp.where(capture, new, old), estimate,
                                  plant.held)
    return plant._replace(held=held)


def _capture_index(delay, substeps: int):
    """The sim step within an MPC period (0 = the tick) at which the next tick's estimate is
    captured under a compute delay of `delay` sim steps (an int, or traced): substeps − delay,
    0 without delay."""
    return (substeps - delay) * (delay != 0)


def capture_step(twin: TwinConfig, substeps: int) -> int:
    """`_capture_index` of the twin's own compute delay (the CPU loop's draw), checked to be
    below the MPC period (ValueError in one line otherwise)."""
    d = twin.compute_delay_steps
    if d >= substeps:
        raise ValueError(f"twin.compute_delay_steps={d} must be below the MPC period's "
                         f"{substeps} sim steps")
    return _capture_index(d, substeps)


def captures(plant: PlantState, j, substeps: int):
    """Whether sim step j of an MPC period (0 = the tick; j may be traced) captures the next
    tick's estimate under the episode's compute delay (`_capture_index`)."""
    return j == _capture_index(plant.draw.compute_delay, substeps)


# --- Domain randomisation ---------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RandomizeConfig:
    """Domain randomisation of the MJX env on the twin (`env.randomize.*`): each field a
    (low, high) range, drawn uniformly (delays: whole steps, both ends included).

    Per episode (at every reset, from the reset's key): motor_strength, kp_scale, kd_scale,
    noise_scale, torque_delay_steps, compute_delay_steps (`draw_episode`), and friction (the
    ground's), trunk_mass_kg (added to the trunk body), com_shift (half-widths (x, y, z) of the
    box the trunk COM moves in, m) (`draw_body`; the MJX env sets them on each episode's model,
    `QuadrupedEnv.episode_model`). Pushes and payloads are the tasks' own
    (TaskConfig.disturbances, payload_max_kg). enabled: draw at all (False: the twin's own
    values everywhere).
    """

    enabled: bool = False
    motor_strength: tuple = (0.9, 1.1)
    kp_scale: tuple = (0.8, 1.2)
    kd_scale: tuple = (0.8, 1.2)
    noise_scale: tuple = (0.5, 1.5)
    torque_delay_steps: tuple = (0, 2)
    compute_delay_steps: tuple = (2, 8)
    friction: tuple = (0.4, 1.0)
    trunk_mass_kg: tuple = (-0.5, 1.5)
    com_shift: tuple = (0.02, 0.01, 0.01)

    def __post_init__(self):
        checks.flag("randomize.enabled", self.enabled)
        checks.ordered("randomize.motor_strength", self.motor_strength, 0.1, MAX_MOTOR_STRENGTH)
        checks.ordered("randomize.kp_scale", self.kp_scale, 0.1, 3.0)
        checks.ordered("randomize.kd_scale", self.kd_scale, 0.1, 3.0)
        checks.ordered("randomize.noise_scale", self.noise_scale, 0.0, 10.0)
        for name in ("torque_delay_steps", "compute_delay_steps"):
            pair = getattr(self, name)
            checks.ordered(f"randomize.{name}", pair, 0, 29)
            if any(v != int(v) for v in pair):
                raise ValueError(f"randomize.{name}={tuple(pair)} must be whole numbers of sim "
                                 "steps")
        checks.ordered("randomize.friction", self.friction, 0.05, 3.0)
        checks.ordered("randomize.trunk_mass_kg", self.trunk_mass_kg, -2.0, 20.0)
        checks.vector("randomize.com_shift", self.com_shift, 3, 0.0, 0.1)

    @staticmethod
    def from_value(value) -> "RandomizeConfig":
        """A RandomizeConfig from itself, or from a dict (a config file's env.randomize; lists
        become tuples); unknown keys are refused in one line."""
        if isinstance(value, RandomizeConfig):
            return value
        if not isinstance(value, dict):
            raise ValueError(f"randomize={value!r}: expected a mapping of "
                             f"{', '.join(f.name for f in dataclasses.fields(RandomizeConfig))}")
        names = {f.name for f in dataclasses.fields(RandomizeConfig)}
        unknown = sorted(set(value) - names)
        if unknown:
            raise ValueError(f"randomize.{unknown[0]} unknown; allowed: {', '.join(sorted(names))}")
        return RandomizeConfig(**{k: tuple(v) if isinstance(v, list) else v
                                  for k, v in value.items()})


def draw_episode(twin: TwinConfig, randomize: RandomizeConfig, key) -> TwinDraw:
    """One episode's TwinDraw: uniform in `randomize`'s ranges when enabled, else the twin's."""
    import jax

    if not randomize.enabled:
        return fixed_draw(twin)
    ks = jax.random.split(key, 6)

    def uniform(k, pair):
        return jax.random.uniform(k, (), jnp.float32, pair[0], pair[1])

    def steps(k, pair):
        return jax.random.randint(k, (), int(pair[0]), int(pair[1]) + 1, jnp.int32)

    return TwinDraw(uniform(ks[0], randomize.motor_strength), uniform(ks[1], randomize.kp_scale),
                    uniform(ks[2], randomize.kd_scale), uniform(ks[3], randomize.noise_scale),
                    steps(ks[4], randomize.torque_delay_steps),
                    steps(ks[5], randomize.compute_delay_steps))


class BodyDraw(NamedTuple):
    """One episode's scene draw (scalars, arrays under vmap; float32): friction () of the ground
    (the floor's and the terrain's geoms), trunk_mass_kg () added to the trunk body, com_shift
    (3,) of the trunk's COM (m, trunk frame). The CPU loop replays it as deploy's friction= and
    twin.trunk_mass_kg= / twin.com_shift= (`apply_body_draw`)."""

    friction: jnp.ndarray
    trunk_mass_kg: jnp.ndarray
    com_shift: jnp.ndarray


def draw_body(randomize: RandomizeConfig, key) -> BodyDraw:
    """One episode's BodyDraw, uniform in `randomize`'s friction and trunk_mass_kg ranges and the
    com_shift box, from `key` (the episode's reset key: in training a function of the run's seed
    and the global env index, `ppo_loop.env_keys`)."""
    import jax

    ks = jax.random.split(key, 3)
    half = jnp.asarray(randomize.com_shift, jnp.float32)
    return BodyDraw(jax.random.uniform(ks[0], (), jnp.float32, *randomize.friction),
                    jax.random.uniform(ks[1], (), jnp.float32, *randomize.trunk_mass_kg),
                    jax.random.uniform(ks[2], (3,), jnp.float32, -half, half))


def longest_torque_delay(twin: TwinConfig, randomize: RandomizeConfig) -> int:
    return int(randomize.torque_delay_steps[1]) if randomize.enabled else twin.torque_delay_steps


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
    noise_std · draw.noise_scale · z_noise, then delayed (IMU entries 0..9 by imu_delay_steps,
    encoder entries by encoder_delay_steps) and the joint angles quantised. Returns (vector,
    plant). Each loop draws its own normals (numpy in the CPU loop, jax.random in MJX); the
    arithmetic is this."""
    bias = plant.bias + jnp.asarray(bias_walk_std(twin, dt), vector.dtype) * z_bias
    noise = jnp.asarray(noise_std, vector.dtype) * plant.draw.noise_scale
    noisy = vector + bias + noise * z_noise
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
