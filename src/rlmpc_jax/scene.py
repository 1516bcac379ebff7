"""MuJoCo scenes around a robot model: flat ground, stairs, discrete blocks, payloads.

`build_model(robot, terrain, payload)` compiles a scene with MuJoCo's model editing API
(`mujoco.MjSpec`): the robot MJCF, a floor plane, terrain boxes, a contact sensor per foot
(robots.FOOT_CONTACT_SENSORS) and an optional payload welded to the trunk. Contact filtering
(see assets/mjcf): the floor has contype 1, terrain boxes contype 3; feet have conaffinity 1 and
shins conaffinity 2, so feet touch floor and terrain, shins only terrain, and nothing of the
robot touches itself. Boxes, spheres, capsules and planes are the collision pairs MJX supports.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rlmpc_jax.robots import FOOT_CONTACT_SENSORS, FOOT_GEOMS, RobotConfig

TERRAIN_KINDS = ("flat", "stairs", "blocks")
# Contact priority of floor and terrain geoms, above the robot's (0): see `build_spec`.
GROUND_PRIORITY = 1


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """Parameters of the ground.

    kind: "flat", "stairs" (a flight up, a landing and a flight down, ahead of the start) or
      "blocks" (random discrete boxes in bands ahead of the start, the authors' layout).
    step_height: riser height of stairs (m).
    step_length: tread length of stairs (m).
    num_steps: steps up (and as many down). Four, as the MJX training scene has them (13 cm risers:
      a 52 cm climb, 1.2 m of treads before the landing); training and the CPU loop share the scene.
    start_x: distance from the start to the first step or block band (m).
    block_heights: (near, mid, far) maximum block heights of the three bands (m).
    num_blocks: number of random blocks.
    friction: sliding friction of floor and terrain, and so of every contact with the robot
      (the ground geoms take priority over the robot's in contact mixing, see `build_spec`).
    seed: random layout of the blocks.
    """

    kind: str = "flat"
    step_height: float = 0.13
    step_length: float = 0.3
    num_steps: int = 4
    start_x: float = 1.0
    block_heights: tuple[float, float, float] = (0.10, 0.12, 0.15)
    num_blocks: int = 80
    friction: float = 0.8
    seed: int = 0

    def __post_init__(self):
        if self.kind not in TERRAIN_KINDS:
            raise ValueError(f"unknown terrain {self.kind!r}; valid: {', '.join(TERRAIN_KINDS)}")
        if not 0.0 <= self.step_height <= 0.3:
            raise ValueError(f"step_height={self.step_height} m outside [0, 0.3]")
        if not 0.0 < self.friction <= 3.0:
            raise ValueError(f"friction={self.friction} outside (0, 3]")


@dataclasses.dataclass(frozen=True)
class Payload:
    """An extra mass welded to the trunk, unknown to the controller."""

    mass: float = 0.0
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # trunk frame (m)

    def __post_init__(self):
        if not 0.0 <= self.mass <= 50.0:
            raise ValueError(f"payload mass={self.mass} kg outside [0, 50]")


def terrain_boxes(terrain: TerrainConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    """Boxes of a terrain as (centre (3,), half-size (3,)) pairs; empty for flat ground."""
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    if terrain.kind == "stairs":
        half_width = 1.5
        n = terrain.num_steps
        for i in range(n):  # flight up: step i spans from its front edge to the landing
            top = (i + 1) * terrain.step_height
            x0 = terrain.start_x + i * terrain.step_length
            x1 = terrain.start_x + (2 * n) * terrain.step_length  # through the far flight
            x1 -= i * terrain.step_length
            boxes.append((np.array([(x0 + x1) / 2, 0.0, top / 2]),
                          np.array([(x1 - x0) / 2, half_width, top / 2])))
    elif terrain.kind == "blocks":
        rng = np.random.default_rng(terrain.seed)
        bands = ((1.0, 4.0, terrain.block_heights[0]), (4.0, 6.0, terrain.block_heights[1]),
                 (6.0, 10.0, terrain.block_heights[2]))
        per_band = [terrain.num_blocks // 3 + (1 if b < terrain.num_blocks % 3 else 0)
                    for b in range(3)]
        for (x_lo, x_hi, h_max), count in zip(bands, per_band):
            for _ in range(count):
                height = rng.uniform(min(0.07, h_max), h_max)
                size_x, size_y = rng.uniform(0.1, 0.2), rng.uniform(0.1, 0.5)
                x = terrain.start_x - 1.0 + rng.uniform(x_lo, x_hi)
                y = rng.uniform(-2.5, 2.5)
                boxes.append((np.array([x, y, height / 2]),
                              np.array([size_x / 2, size_y / 2, height / 2])))
    return boxes


def terrain_geom_ids(model) -> list[int]:
    """Geom ids of a compiled scene's terrain boxes (named terrain_<i> by `build_spec`)."""
    return [g for g in range(model.ngeom) if model.geom(g).name.startswith("terrain_")]


def build_spec(robot: RobotConfig, terrain: TerrainConfig | None = None,
               payload: Payload | None = None):
    """A `mujoco.MjSpec` of the robot on the given terrain, with an optional payload."""
    import mujoco

    terrain = terrain or TerrainConfig()
    spec = mujoco.MjSpec.from_file(robot.mjcf_path)
    world = spec.worldbody
    world.add_light(pos=[0, 0, 3], dir=[0, 0, -1])
    # The ground's friction is the contact's. MuJoCo mixes two geoms' contact parameters by
    # priority: at equal priority a contact takes the element-wise max of their frictions (and
    # the max condim, solmix-weighted solref/solimp), so with the feet at friction 0.8 (foot
    # class in assets/mjcf) any ground friction below 0.8 would be ignored. A geom of higher
    # priority gives the contact its own friction, condim, solref and solimp outright, so
    # floor and terrain get GROUND_PRIORITY above the robot's geoms (priority 0): feet and
    # shins on the ground then slide at terrain.friction, lower or higher than their own.
    # MJX does the same (mujoco/mjx/_src/collision_driver.py, _contact_groups: "use priority
    # geom when specified instead of mixing"; _geom_groups takes condim likewise). Both sides
    # use condim 3 and the default solref/solimp, so only the friction changes.
    ground = dict(condim=3, priority=GROUND_PRIORITY, friction=[terrain.friction, 0.02, 0.01])
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                   contype=1, conaffinity=0, rgba=[0.8, 0.8, 0.8, 1], **ground)
    for i, (centre, half) in enumerate(terrain_boxes(terrain)):
        world.add_geom(name=f"terrain_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, pos=centre,
                       size=half, contype=3, conaffinity=0, rgba=[0.6, 0.5, 0.4, 1], **ground)
    add_foot_contact_sensors(spec)
    if payload is not None and payload.mass > 0.0:
        trunk = spec.body("trunk")
        body = trunk.add_body(name="payload", pos=list(payload.offset))
        radius = 0.04
        inertia = 0.4 * payload.mass * radius**2
        body.explicitinertial = True
        body.mass = payload.mass
        body.inertia = [inertia, inertia, inertia]
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0],
                      contype=0, conaffinity=0, group=2, rgba=[0.9, 0.2, 0.2, 1])
    return spec


def add_foot_contact_sensors(spec) -> None:
    """Adds robots.FOOT_CONTACT_SENSORS to a `mujoco.MjSpec`: per foot geom a contact sensor
    matching every contact of that geom (MJCF `<contact geom1="FR_foot" data="found"
    reduce="mindist"/>`, as MuJoCo Playground's `{geom}_floor_found`), one value: the count of
    the foot's active contacts, those whose distance is below the contact's margin (0 in these
    scenes: penetrating). MJX computes it too (mjx/_src/sensor.py, _sensor_contact: geom
    matching; no body, subtree or site matching). Sensors only read the state: the dynamics
    are unchanged."""
    import mujoco

    for name, geom in zip(FOOT_CONTACT_SENSORS, FOOT_GEOMS):
        sensor = spec.add_sensor()
        sensor.name = name
        sensor.type = mujoco.mjtSensor.mjSENS_CONTACT
        sensor.objtype = mujoco.mjtObj.mjOBJ_GEOM
        sensor.objname = geom
        sensor.intprm = [1, 1, 1]  # data "found" (bit 0), reduce "mindist" (1), num 1


def build_model(robot: RobotConfig, terrain: TerrainConfig | None = None,
                payload: Payload | None = None):
    """A compiled `mujoco.MjModel` of the scene (see `build_spec`)."""
    return build_spec(robot, terrain, payload).compile()
