"""MuJoCo scenes around a robot model: flat ground, stairs, discrete blocks, payloads.

Terrain kinds: "flat"; "stairs" (a flight up, a landing and down); "blocks" (the authors' random
boxes, a fixed layout from the seed, static); "field" (a block field for training: the authors'
box sizes and heights by distance band, concentrated on the robot's path, the boxes on mocap
bodies so that MJX moves them at every reset, `field_layout`, and the CPU loop builds the seed's
layout from the same function).

`build_model(robot, terrain, payload)` compiles a scene with MuJoCo's model editing API
(`mujoco.MjSpec`): the robot MJCF, a floor plane, terrain boxes, a contact sensor per foot
(robots.FOOT_CONTACT_SENSORS) and an optional payload welded to the trunk. Contact filtering
(see assets/mjcf): the floor has contype 1, terrain boxes contype 3; feet have conaffinity 1 and
shins conaffinity 2, so feet touch floor and terrain, shins only terrain, and nothing of the
robot touches itself. Boxes, spheres, capsules and planes are the collision pairs MJX supports.

`scene_terrain` builds every loop's TerrainConfig from one description; `ground_height` is the
true ground under a point (numpy or jax.numpy), on which both loops' `fall_test` stands.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from rlmpc_jax.robots import FOOT_CONTACT_SENSORS, FOOT_GEOMS, RobotConfig

TERRAIN_KINDS = ("flat", "stairs", "blocks", "field")
# The block field's distance bands (m ahead of the start, relative to start_x - 1 as the blocks'),
# the authors' first three, the last cut at 8 m (a 20-s episode at 0.3 m/s makes 6 m).
FIELD_BANDS = ((1.0, 4.0), (4.0, 6.0), (6.0, 8.0))
FIELD_SIZE_SEED = 0x5EED  # the boxes' footprints: fixed (MJX cannot change a geom's size)
# Contact priority of floor and terrain geoms, above the robot's (0): see `build_spec`.
GROUND_PRIORITY = 1
# MuJoCo's constraint solver (Newton) in both loops: its iterations and line-search iterations
# a step. `build_spec` sets them on every scene (the CPU loop's MuJoCo C) and the MJX env's
# TaskConfig defaults to them; chosen by a convergence check (docs/env.md, "Plant solver",
# tools/plant_settings.py, results/bench/plant_settings_cpu.md).
SOLVER_ITERATIONS = 4
LS_ITERATIONS = 8
# MJX's broad phase on terrain boxes (MuJoCo C has its own and ignores these): per geom-type
# group, only the MJX_MAX_GEOM_PAIRS pairs whose bounding spheres are closest are collided, and
# of their contacts the MJX_MAX_CONTACT_POINTS most penetrating are kept. Exact while no more
# pairs overlap and no more contacts are active than that. Measured on the block field
# (tools/field_contacts.py, results/bench/field_contacts_cpu.json: 48 robots x 250 policy
# steps, fallen ones included): at most 8 overlapping pairs in a group (p99 3) and 6 active
# contacts (p99 4), so 2x and 4x those.
MJX_MAX_GEOM_PAIRS = 16
MJX_MAX_CONTACT_POINTS = 24


@dataclasses.dataclass(frozen=True)
class TerrainConfig:
    """Parameters of the ground.

    kind: "flat", "stairs" (a flight up, a landing and a flight down, ahead of the start),
      "blocks" (random discrete boxes in bands ahead of the start, the authors' layout, one
      static draw per seed, the same in every loop) or "field" (the training block field,
      `field_layout`; the task `blocks` trains on it).
    step_height: riser height of stairs (m).
    step_length: tread length of stairs (m).
    num_steps: steps up (and as many down). Four, as the MJX training scene has them (13 cm risers:
      a 52 cm climb, 1.2 m of treads before the landing); training and the CPU loop share the scene.
    start_x: distance from the start to the first step or block band (m).
    block_heights: (near, mid, far) maximum block heights of the three bands (m).
    num_blocks: number of random blocks.
    friction: sliding friction of floor and terrain, and so of every contact with the robot
      (the ground geoms take priority over the robot's in contact mixing, see `build_spec`).
    seed: random layout of the blocks (and the field's layout in the CPU loop).
    field_half_width: the field's boxes lie within |y| <= this (m): 0.96 m puts the authors'
      density (80 boxes on 9 m x 5 m) in 24 boxes over 7 m, on the robot's path.
    flat_fraction: share of the field's boxes each layout sinks below the floor (flat patches).
    field_boxes: the field's box count (the MJX env's env.num_terrain_boxes, 24 by default).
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
    field_half_width: float = 0.96
    flat_fraction: float = 0.1
    field_boxes: int = 24

    def __post_init__(self):
        if self.kind not in TERRAIN_KINDS:
            raise ValueError(f"unknown terrain {self.kind!r}; valid: {', '.join(TERRAIN_KINDS)}")
        if not 0.0 <= self.step_height <= 0.3:
            raise ValueError(f"step_height={self.step_height} m outside [0, 0.3]")
        if not 0.0 < self.friction <= 3.0:
            raise ValueError(f"friction={self.friction} outside (0, 3]")
        if not 0.0 <= self.flat_fraction <= 1.0:
            raise ValueError(f"flat_fraction={self.flat_fraction} outside [0, 1]")
        if not 1 <= self.field_boxes <= 200:
            raise ValueError(f"field_boxes={self.field_boxes} outside [1, 200]")
        if not 0.1 <= self.field_half_width <= 2.5:
            raise ValueError(f"field_half_width={self.field_half_width} m outside [0.1, 2.5]")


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


def field_band_counts(terrain: TerrainConfig) -> list[int]:
    """Boxes per FIELD_BANDS band, in proportion to the band's length (24: 11, 7, 6)."""
    lengths = np.array([hi - lo for lo, hi in FIELD_BANDS])
    counts = np.floor(terrain.field_boxes * lengths / lengths.sum()).astype(int)
    counts[: terrain.field_boxes - counts.sum()] += 1
    return [int(c) for c in counts]


def field_half_sizes(terrain: TerrainConfig) -> np.ndarray:
    """(N, 3) half sizes of the field's boxes: footprints in the authors' ranges (x 0.1-0.2 m,
    y 0.1-0.5 m), drawn once (FIELD_SIZE_SEED); all as tall as the highest band, a layout
    setting each box's exposed height by how far it stands out of the floor."""
    rng = np.random.default_rng(FIELD_SIZE_SEED)
    n = terrain.field_boxes
    return np.stack([rng.uniform(0.1, 0.2, n) / 2, rng.uniform(0.1, 0.5, n) / 2,
                     np.full(n, max(terrain.block_heights) / 2)], axis=1)


def field_layout(key, terrain: TerrainConfig):
    """(N, 3) float32 centres of the field's boxes for PRNG `key` (jax): in band b, x uniform
    over the band, y uniform within ±field_half_width, the exposed height uniform in
    [0.07, block_heights[b]] (the authors'); each box sunk 1 cm below the floor with probability
    flat_fraction. The MJX env draws one at every reset (data.mocap_pos); the CPU loop's scene
    is `field_layout(PRNGKey(seed))`."""
    import jax
    import jax.numpy as jnp

    counts = field_band_counts(terrain)
    lo = np.concatenate([np.full(c, FIELD_BANDS[b][0]) for b, c in enumerate(counts)])
    hi = np.concatenate([np.full(c, FIELD_BANDS[b][1]) for b, c in enumerate(counts)])
    top = np.concatenate([np.full(c, terrain.block_heights[b]) for b, c in enumerate(counts)])
    half_z = field_half_sizes(terrain)[:, 2]
    n = terrain.field_boxes
    k_x, k_y, k_h, k_flat = jax.random.split(key, 4)
    u = jax.random.uniform(k_x, (n,))
    x = terrain.start_x - 1.0 + lo + (hi - lo) * u
    y = jax.random.uniform(k_y, (n,), minval=-terrain.field_half_width,
                           maxval=terrain.field_half_width)
    low = np.minimum(0.07, top)
    exposed = low + (top - low) * jax.random.uniform(k_h, (n,))
    flat = jax.random.uniform(k_flat, (n,)) < terrain.flat_fraction
    exposed = jnp.where(flat, -0.01, exposed)
    return jnp.stack([x, y, exposed - half_z], axis=1).astype(jnp.float32)


def scene_terrain(kind: str = "flat", step_height: float = 0.13, step_length: float = 0.3,
                  num_steps: int = 4, friction: float = 0.8, seed: int = 0,
                  env_boxes: int | None = None) -> TerrainConfig:
    """The one TerrainConfig of a scene description, for every loop: the CPU loop's run
    (`deploy.episode._run_conditions`), an MJX case of it (`evaluate.cases._case_scenes`) and the
    MJX env's own scene (`QuadrupedEnv._terrain`, from its task), so that a held-out flight
    (riser, tread, steps) is the same flight in all three.

    kind: TERRAIN_KINDS; step_height, step_length, num_steps: the stairs' riser (m), tread (m)
    and steps up; friction: the ground's; seed: the blocks' (and the CPU loop's field) layout.
    env_boxes: the field's box count in the MJX env (EnvConfig.num_terrain_boxes), None for the
    CPU loop's 24 (TerrainConfig.field_boxes). Every other kind is the same scene in every loop:
    "blocks" is always the authors' static layout of the seed (80 boxes in three height bands,
    the paper table's blocks row), in MJX too; the random field that the task `blocks` trains
    on is the kind "field"."""
    common = dict(kind=kind, step_height=step_height, friction=friction, seed=seed,
                  step_length=step_length, num_steps=num_steps)
    if env_boxes is None or kind != "field":
        return TerrainConfig(**common)
    return TerrainConfig(field_boxes=env_boxes, **common)


def ground_height(xy, centres, half_sizes, xp=np):
    """The true ground's height (m) under world point(s) xy (..., 2): the top of the highest
    terrain box whose footprint holds the point, the floor (0) where none does (a box sunk below
    the floor, as a field's flat patches, leaves the floor). The boxes are the scene's, axis-
    aligned as `build_spec` makes them: centres (N, 3) world (the geoms' xpos: a field's at its
    layout, an MJX env's at its own scale), half_sizes (N, 3). xp: numpy or jax.numpy (the CPU
    loop and the MJX env use the same function)."""
    xy = xp.asarray(xy)
    if centres.shape[0] == 0:
        return xp.zeros(xy.shape[:-1], xy.dtype)
    offset = xp.abs(xy[..., None, :] - centres[:, :2])  # (..., N, 2)
    inside = xp.all(offset <= half_sizes[:, :2], axis=-1)
    tops = centres[:, 2] + half_sizes[:, 2]
    return xp.maximum(xp.max(xp.where(inside, tops, -xp.inf), axis=-1), 0.0).astype(xy.dtype)


def terrain_height(terrain: TerrainConfig, xy) -> np.ndarray:
    """`ground_height` of a TerrainConfig's own boxes (the field's at the seed's layout), numpy
    float64: the ground a CPU-loop scene of `terrain` has under world point(s) xy (..., 2)."""
    if terrain.kind == "field":
        import jax

        centres = np.asarray(field_layout(jax.random.PRNGKey(terrain.seed), terrain), np.float64)
        half_sizes = field_half_sizes(terrain)
    else:
        boxes = terrain_boxes(terrain)
        centres = np.array([c for c, _ in boxes]).reshape(-1, 3)
        half_sizes = np.array([h for _, h in boxes]).reshape(-1, 3)
    return ground_height(np.asarray(xy, np.float64), centres, half_sizes)


def scene_boxes(model, data, box_ids):
    """(centres (N, 3), half_sizes (N, 3)) of a scene's terrain boxes `box_ids`
    (`terrain_geom_ids`) in a MuJoCo or an MJX model and data, for `ground_height`: the geoms'
    world positions (geom_xpos, so mocap boxes at their layout) and sizes (an MJX env's own,
    scaled by its terrain randomisation)."""
    return data.geom_xpos[box_ids], model.geom_size[box_ids]


def fall_test(trunk_pos, roll, pitch, centres, half_sizes, fall_height: float, xp=np):
    """The fall rule of both loops (`deploy.fall_reason`, the MJX env's `_fallen`), from the
    true state: (too_low, tipped), too_low when the trunk (trunk_pos (3,), world) is less than
    fall_height above the true ground under its x-y (`ground_height` of the scene's boxes, not
    the controller's estimate of the ground), tipped when |roll| or |pitch| exceeds 1 rad."""
    too_low = trunk_pos[2] - ground_height(trunk_pos[:2], centres, half_sizes, xp) < fall_height
    tipped = (xp.abs(roll) > 1.0) | (xp.abs(pitch) > 1.0)
    return too_low, tipped


def terrain_geom_ids(model) -> list[int]:
    """Geom ids of a compiled scene's terrain boxes (named terrain_<i> by `build_spec`)."""
    return [g for g in range(model.ngeom) if model.geom(g).name.startswith("terrain_")]


def build_spec(robot: RobotConfig, terrain: TerrainConfig | None = None,
               payload: Payload | None = None):
    """A `mujoco.MjSpec` of the robot on the given terrain, with an optional payload."""
    import mujoco

    terrain = terrain or TerrainConfig()
    spec = mujoco.MjSpec.from_file(robot.mjcf_path)
    spec.option.iterations = SOLVER_ITERATIONS
    spec.option.ls_iterations = LS_ITERATIONS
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
    if terrain.kind == "field":  # one mocap body a box, at the seed's layout
        import jax

        centres = np.asarray(field_layout(jax.random.PRNGKey(terrain.seed), terrain))
        for i, (centre, half) in enumerate(zip(centres, field_half_sizes(terrain))):
            body = world.add_body(name=f"terrain_body_{i}", pos=centre.tolist(), mocap=True)
            body.add_geom(name=f"terrain_{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=half,
                          contype=3, conaffinity=0, rgba=[0.6, 0.5, 0.4, 1], **ground)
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


def add_mjx_broad_phase(spec) -> None:
    """Adds MJX's collision limits (MJX_MAX_GEOM_PAIRS, MJX_MAX_CONTACT_POINTS) to a
    `mujoco.MjSpec` as the custom numerics MJX reads (mujoco/mjx/_src/collision_driver.py);
    MuJoCo C ignores them."""
    spec.add_numeric(name="max_geom_pairs", data=[float(MJX_MAX_GEOM_PAIRS)])
    spec.add_numeric(name="max_contact_points", data=[float(MJX_MAX_CONTACT_POINTS)])


MUJOCO_LOG = "MUJOCO_LOG.TXT"


def log_mujoco_into(folder=None) -> None:
    """MuJoCo's warning log (MUJOCO_LOG.TXT, which MuJoCo C writes into the current folder by
    default) goes into `folder` (an output folder of the run); None: no log file, unless a
    caller in this process chose a folder already (the warnings still print on the console)."""
    import pathlib

    import mujoco

    if not hasattr(mujoco, "MjLogConfig"):  # MuJoCo before 3.4 has no log settings
        return
    config = mujoco.MjLogConfig.get()
    if folder is not None:
        config.logfile = str(pathlib.Path(folder).absolute() / MUJOCO_LOG)
        config.logto_file = True
    elif not pathlib.Path(config.logfile).is_absolute():
        config.logto_file = False
    config.set()


def build_model(robot: RobotConfig, terrain: TerrainConfig | None = None,
                payload: Payload | None = None, mjx_broad_phase: bool = False):
    """A compiled `mujoco.MjModel` of the scene (see `build_spec`); mjx_broad_phase: with MJX's
    collision limits on a scene with terrain boxes (`add_mjx_broad_phase`)."""
    spec = build_spec(robot, terrain, payload)
    if mjx_broad_phase and terrain is not None and terrain.kind != "flat":
        add_mjx_broad_phase(spec)
    return spec.compile()
