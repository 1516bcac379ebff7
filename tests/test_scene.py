"""Scenes and the robots standing on them."""
import mujoco
import numpy as np
import pytest

from rlmpc_jax import robots, scene


@pytest.mark.parametrize("name", robots.ROBOT_NAMES)
def test_stands_three_seconds_under_joint_pd(name):
    robot = robots.get(name)
    model = scene.build_model(robot)
    data = mujoco.MjData(model)
    data.qpos[:3] = [0.0, 0.0, robot.nominal_height + 0.01]
    data.qpos[3:7] = [1, 0, 0, 0]
    data.qpos[7:] = robot.nominal_q
    kp, kd = robot.gains.stand_kp, robot.gains.stand_kd
    heights = []
    for step in range(3000):
        tau = kp * (robot.nominal_q - data.qpos[7:]) - kd * data.qvel[6:]
        data.ctrl[:] = np.clip(tau, -robot.torque_limits, robot.torque_limits)
        mujoco.mj_step(model, data)
        if step >= 2000:
            heights.append(data.qpos[2])
    up = data.xmat[1].reshape(3, 3)[:, 2]
    assert up[2] > 0.99  # trunk level
    # PD alone sags under gravity by tau/kp; at about the nominal height means within 4 cm.
    assert abs(np.mean(heights) - robot.nominal_height) < 0.04
    assert np.std(heights) < 2e-3  # and still


def test_feet_touch_floor_only_shins_touch_terrain():
    robot = robots.get("a1")
    model = scene.build_model(robot, scene.TerrainConfig(kind="stairs"))
    floor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    foot = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "FR_foot")
    shin = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "FR_shin")
    box = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "terrain_0")

    def collides(a, b):
        return bool((model.geom_contype[a] & model.geom_conaffinity[b])
                    or (model.geom_contype[b] & model.geom_conaffinity[a]))

    assert collides(floor, foot) and collides(box, foot) and collides(box, shin)
    assert not collides(floor, shin) and not collides(foot, shin)
    robot_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    for a in robot_geoms:
        for b in robot_geoms:
            assert not collides(a, b)


def test_stairs_blocks_and_payload():
    robot = robots.get("a1")
    stairs = scene.build_model(robot, scene.TerrainConfig(kind="stairs", step_height=0.13))
    tops = [stairs.geom_pos[g, 2] + stairs.geom_size[g, 2] for g in range(stairs.ngeom)
            if stairs.geom(g).name.startswith("terrain_")]
    np.testing.assert_allclose(sorted(tops), 0.13 * np.arange(1, 5), atol=1e-9)
    blocks = scene.build_model(robot, scene.TerrainConfig(kind="blocks", seed=3))
    assert sum(blocks.geom(g).name.startswith("terrain_") for g in range(blocks.ngeom)) == 80
    loaded = scene.build_model(robot, payload=scene.Payload(5.0, (0.1, 0.0, 0.05)))
    assert loaded.body_mass.sum() == pytest.approx(robot.mass + 5.0)
    with pytest.raises(ValueError, match="terrain"):
        scene.TerrainConfig(kind="lava")


def _standing(model, robot):
    """qpos of the robot standing with its feet 1 mm into the floor (at exactly the nominal
    height the feet only touch, distance 0, and MuJoCo makes no contact at zero margin)."""
    qpos = np.zeros(model.nq)
    qpos[2] = robot.nominal_height - 1e-3
    qpos[3:7] = [1, 0, 0, 0]
    qpos[7:] = robot.nominal_q
    return qpos


def test_ground_friction_is_the_contact_friction():
    """MuJoCo takes the max of two geoms' frictions at equal priority, so without the ground's
    priority the feet's 0.8 would win over a floor at 0.3 (CPU and MJX alike)."""
    import jax
    from mujoco import mjx

    robot = robots.get("a1")
    model = scene.build_model(robot, scene.TerrainConfig(friction=0.3))
    feet = {mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot")
            for leg in ("FR", "FL", "RR", "RL")}
    assert max(model.geom_friction[list(feet), 0]) > 0.3  # the feet's own is higher
    data = mujoco.MjData(model)
    data.qpos[:] = _standing(model, robot)
    mujoco.mj_forward(model, data)
    on_feet = [c for c in data.contact[:data.ncon] if {c.geom1, c.geom2} & feet]
    assert len(on_feet) == 4
    for c in on_feet:
        np.testing.assert_allclose(c.friction[:2], 0.3)

    mx = mjx.put_model(model)
    dx = mjx.make_data(mx).replace(
        qpos=jax.numpy.asarray(_standing(model, robot), jax.numpy.float32))
    dx = jax.jit(mjx.forward)(mx, dx)
    con = dx._impl.contact if hasattr(dx, "_impl") else dx.contact  # as QuadrupedEnv reads it
    geom, dist, friction = (np.asarray(v) for v in (con.geom, con.dist, con.friction))
    active = (dist < 1e-3) & (np.isin(geom[:, 0], list(feet)) | np.isin(geom[:, 1], list(feet)))
    assert active.sum() == 4
    np.testing.assert_allclose(friction[active, :2], 0.3, rtol=1e-6)


def test_terrain_takes_priority_over_every_robot_geom():
    robot = robots.get("a1")
    model = scene.build_model(robot, scene.TerrainConfig(kind="stairs", friction=0.3))
    ground = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")]
    ground += scene.terrain_geom_ids(model)
    robot_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] > 0]
    assert min(model.geom_priority[ground]) > max(model.geom_priority[robot_geoms])
    np.testing.assert_allclose(model.geom_friction[ground, 0], 0.3)


def test_fast_trot_slips_and_falls_on_low_friction():
    """The MPC plans ground forces inside a μ = 0.4 pyramid; at 2 m/s on μ = 0.2 those forces
    leave the friction cone, the stance feet slide and the trunk goes down, while μ = 0.8 holds.
    (Before the ground's friction reached the contacts both runs were bit-identical.)"""
    from rlmpc_jax import deploy

    def trot(mu):
        return deploy.run(deploy.DeployArgs(robot="a1", gait="flying_trot", vx=2.0, ramp_s=1.0,
                                            duration=3.0, friction=mu, progress=False))

    (low, low_series), (high, _) = trot(0.2), trot(0.8)
    assert not high["fell"] and high["mean_vx_body"] > 1.5
    assert low["fell"]
    assert high["mean_vx_body"] - low["mean_vx_body"] > 0.1
    assert len(low_series["time"]) < 3000  # stopped at the fall


# --- The block field (scene.field_layout: training terrain redrawn at every reset) ------------
FIELD = scene.TerrainConfig(kind="field")


def test_field_layout_is_the_authors_bands_on_the_robots_path():
    """Each band's boxes lie in the band (x), within ±field_half_width (y), stand 0.07 m to the
    band's top out of the floor or are sunk 1 cm (flat patches, about flat_fraction of them);
    another key gives another layout, the same key the same."""
    import jax

    half = scene.field_half_sizes(FIELD)
    counts = scene.field_band_counts(FIELD)
    assert counts == [11, 7, 6] and sum(counts) == FIELD.field_boxes
    np.testing.assert_array_less(0.05 - 1e-9, half[:, 0])
    np.testing.assert_array_less(half[:, 0], 0.1 + 1e-9)
    np.testing.assert_array_less(half[:, 1], 0.25 + 1e-9)
    sunk = []
    for seed in range(20):
        centres = np.asarray(scene.field_layout(jax.random.PRNGKey(seed), FIELD))
        exposed = centres[:, 2] + half[:, 2]
        start = 0
        for (lo, hi), top, n in zip(scene.FIELD_BANDS, FIELD.block_heights, counts):
            x = centres[start:start + n, 0] - (FIELD.start_x - 1.0)
            assert np.all((x >= lo) & (x <= hi))
            e = exposed[start:start + n]
            up = e > 0
            assert np.all((e[up] >= 0.07 - 1e-6) & (e[up] <= top + 1e-6))
            np.testing.assert_allclose(e[~up], -0.01, atol=1e-6)
            start += n
        assert np.all(np.abs(centres[:, 1]) <= FIELD.field_half_width)
        sunk.append(np.mean(exposed < 0))
    assert 0.03 < np.mean(sunk) < 0.2  # flat_fraction 0.1
    a, b = (np.asarray(scene.field_layout(jax.random.PRNGKey(k), FIELD)) for k in (0, 1))
    assert np.abs(a - b).max() > 0.1
    np.testing.assert_array_equal(a, np.asarray(scene.field_layout(jax.random.PRNGKey(0), FIELD)))


def test_the_cpu_loops_field_is_the_seeds_layout_and_feet_stand_on_it():
    """terrain=field seed=k: the scene's boxes (mocap bodies) at field_layout(PRNGKey(k)) with
    field_half_sizes; a foot sphere pushed 1 mm into a box's top is found by its contact
    sensor (terrain contact), one 1 mm above is not."""
    import jax

    terrain = scene.TerrainConfig(kind="field", seed=3)
    model = scene.build_model(robots.get("a1"), terrain)
    data = mujoco.MjData(model)
    centres = np.asarray(scene.field_layout(jax.random.PRNGKey(3), terrain))
    np.testing.assert_allclose(data.mocap_pos, centres, atol=1e-6)
    ids = scene.terrain_geom_ids(model)
    np.testing.assert_allclose(model.geom_size[ids], scene.field_half_sizes(terrain), atol=1e-6)
    box = int(np.argmax(centres[:, 2]))  # a box that stands out of the floor
    top = centres[box, 2] + scene.field_half_sizes(terrain)[box, 2]
    foot = model.geom(robots.FOOT_GEOMS[0]).id
    sensor = model.sensor(robots.FOOT_CONTACT_SENSORS[0]).adr[0]
    found = []
    for gap in (-1e-3, 1e-3):
        data.qpos[:] = model.qpos0
        data.qpos[7:] = robots.get("a1").nominal_q
        data.qpos[2] = 0.5
        mujoco.mj_kinematics(model, data)
        offset = data.geom_xpos[foot] - data.qpos[:3]
        radius = model.geom_size[foot, 0]
        data.qpos[:3] = [centres[box, 0] - offset[0], centres[box, 1] - offset[1],
                         top + radius + gap - offset[2]]
        mujoco.mj_forward(model, data)
        found.append(data.sensordata[sensor])
    assert found[0] > 0 and found[1] == 0, found


def _foot_on_box(model, data, centres, half, box: int, gap: float, foot_index: int = 0):
    """Puts the robot (nominal joints) so that foot `foot_index` is `gap` m above box `box`'s top
    (negative: into it)."""
    foot = model.geom(robots.FOOT_GEOMS[foot_index]).id
    data.qpos[:] = model.qpos0
    data.qpos[7:] = robots.get("a1").nominal_q
    data.qpos[2] = 0.5
    mujoco.mj_kinematics(model, data)
    offset = data.geom_xpos[foot] - data.qpos[:3]
    radius = model.geom_size[foot, 0]
    top = centres[box, 2] + half[box, 2]
    data.qpos[:3] = [centres[box, 0] - offset[0], centres[box, 1] - offset[1],
                     top + radius + gap - offset[2]]


def test_mjx_broad_phase_keeps_every_active_contact():
    """MJX's collision limits on a field (scene.add_mjx_broad_phase) cut its contact slots
    (4 feet on the floor + per box 4 feet and 4 shins of 2 contacts: 100 for the 8 boxes here,
    292 for the training's 24) to MJX_MAX_CONTACT_POINTS, flat ground keeps its 4, MuJoCo C is
    unchanged (it ignores them), and on states with feet pushed into boxes, the limited MJX
    model finds the same active contacts (distance < 0) as the full one and as MuJoCo C. (8
    boxes, not 24, so that the full model compiles in a third of the time; both groups, 32 pairs
    each, are still culled to 16.)"""
    import jax
    from mujoco import mjx
    from mujoco.mjx._src import collision_driver as cd

    a1 = robots.get("a1")
    terrain = scene.TerrainConfig(kind="field", seed=3, field_boxes=8)
    full = scene.build_model(a1, terrain)
    limited = scene.build_model(a1, terrain, mjx_broad_phase=True)
    flat = scene.build_model(a1, scene.TerrainConfig(), mjx_broad_phase=True)
    assert len(cd.make_condim(full)) == 4 + 12 * 8
    assert len(cd.make_condim(scene.build_model(a1, scene.TerrainConfig(kind="field")))) == 292
    assert 2 * 8 * 4 // 2 > scene.MJX_MAX_GEOM_PAIRS  # each group has more pairs than kept
    assert len(cd.make_condim(limited)) == scene.MJX_MAX_CONTACT_POINTS
    assert len(cd.make_condim(flat)) == 4 and flat.nnumeric == 0
    centres = np.asarray(scene.field_layout(jax.random.PRNGKey(3), terrain))
    half = scene.field_half_sizes(terrain)
    order = np.argsort(-centres[:, 2])  # the boxes standing highest out of the floor
    states, mocaps = [], []
    data = mujoco.MjData(full)
    for box, gap, foot in ((order[0], -1e-3, 0), (order[1], -4e-3, 2), (order[2], 2e-3, 1)):
        _foot_on_box(full, data, centres, half, int(box), gap, foot)
        states.append(data.qpos.copy())
        mocaps.append(centres.copy())
    # Every foot 1-4 mm into a box of its own (four boxes moved under the feet, the mocap bodies
    # as the MJX env moves them): four sphere-box contacts at once, in one group.
    data.qpos[:] = full.qpos0
    data.qpos[7:] = a1.nominal_q
    data.qpos[2] = a1.nominal_height + 0.12
    mujoco.mj_kinematics(full, data)
    moved = centres.copy()
    for k, name in enumerate(robots.FOOT_GEOMS):
        foot = full.geom(name).id
        bottom = data.geom_xpos[foot, 2] - full.geom_size[foot, 0]
        moved[k] = [data.geom_xpos[foot, 0], data.geom_xpos[foot, 1],
                    bottom + 1e-3 * (k + 1) - half[k, 2]]
    states.append(data.qpos.copy())
    mocaps.append(moved)
    qpos, mocap = np.stack(states), np.stack(mocaps).astype(np.float32)

    def active_c(model):
        d = mujoco.MjData(model)
        out = []
        for q, b in zip(qpos, mocap):
            d.qpos[:], d.mocap_pos[:] = q, b
            mujoco.mj_forward(model, d)
            c = [(d.contact.geom[i].tolist(), d.contact.dist[i]) for i in range(d.ncon)
                 if d.contact.dist[i] < 0]
            out.append(sorted((tuple(g), round(float(x), 6)) for g, x in c))
        return out

    def active_mjx(model):
        m = mjx.put_model(model)

        def contacts(q, b):  # kinematics then collision: what the contacts depend on
            d = mjx.kinematics(m, mjx.make_data(m).replace(qpos=q, mocap_pos=b))
            return mjx.collision(m, d)

        d = jax.jit(jax.vmap(contacts))(qpos, mocap)
        geom, dist = np.asarray(d._impl.contact.geom), np.asarray(d._impl.contact.dist)
        return [sorted((tuple(sorted(g.tolist())), round(float(x), 6))
                       for g, x in zip(geom[k], dist[k]) if x < 0) for k in range(len(qpos))]

    truth = [[(tuple(sorted(g)), x) for g, x in row] for row in active_c(full)]
    assert active_c(limited) == active_c(full)
    assert truth[0] and truth[1] and len(truth[2]) < len(truth[0]) + len(truth[1])
    assert len(truth[3]) == 4  # the four feet, each in its box
    for got in (active_mjx(full), active_mjx(limited)):
        assert [[g for g, _ in row] for row in got] == [sorted(g for g, _ in row)
                                                        for row in truth]
        for row_got, row_truth in zip(got, truth):
            np.testing.assert_allclose([x for _, x in row_got],
                                       [x for _, x in sorted(row_truth)], atol=2e-5)


HEIGHT_SCENES = [scene.TerrainConfig(kind="stairs"),
                 scene.TerrainConfig(kind="stairs", step_height=0.15, step_length=0.35,
                                     num_steps=6),
                 scene.TerrainConfig(kind="blocks", seed=3),
                 scene.TerrainConfig(kind="field", seed=5)]


@pytest.mark.parametrize("terrain", HEIGHT_SCENES, ids=lambda t: t.kind)
def test_ground_height_is_mujocos_ray_down_onto_the_scene(terrain):
    """scene.ground_height of the compiled scene's boxes (and scene.terrain_height of the
    TerrainConfig) against mj_ray cast straight down from 2 m onto the floor and terrain geoms
    at 600 random points ahead of the robot (x >= 0.7 m, clear of it), in numpy and jax.numpy."""
    import jax.numpy as jnp

    model = scene.build_model(robots.get("a1"), terrain)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    centres, half_sizes = scene.scene_boxes(model, data, scene.terrain_geom_ids(model))
    rng = np.random.default_rng(1)
    points = np.stack([rng.uniform(0.7, 9.0, 600), rng.uniform(-2.0, 2.0, 600)], axis=1)
    geom = np.zeros(1, np.int32)
    ray = np.array([2.0 - mujoco.mj_ray(model, data, np.array([x, y, 2.0]),
                                        np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
                    for x, y in points])
    assert np.mean(ray > 0.0) > 0.02  # the points meet the terrain, not just the floor
    np.testing.assert_allclose(scene.ground_height(points, centres, half_sizes), ray, atol=1e-9)
    np.testing.assert_allclose(scene.terrain_height(terrain, points), ray, atol=1e-6)
    as_f32 = scene.ground_height(jnp.asarray(points, jnp.float32),
                                 jnp.asarray(centres, jnp.float32),
                                 jnp.asarray(half_sizes, jnp.float32), jnp)
    inside = np.abs(np.asarray(as_f32) - ray) < 1e-5
    assert inside.mean() > 0.99  # float32 may flip a point within 1e-7 m of an edge


def test_ground_height_of_a_flight_by_hand():
    """The 13 cm flight of 4 treads of 0.3 m from x = 1 m (hand-computed): the floor before it,
    tread k at 0.13·k, the landing at 0.52 m, the way down, the floor after it and beside it."""
    terrain = scene.TerrainConfig(kind="stairs")
    x = np.array([0.9, 1.15, 1.45, 1.75, 2.05, 2.35, 2.65, 2.95, 3.25, 3.55, 3.65, 2.0])
    y = np.array([0.0] * 11 + [1.6])
    expected = [0.0, 0.13, 0.26, 0.39, 0.52, 0.52, 0.39, 0.26, 0.13, 0.0, 0.0, 0.0]
    np.testing.assert_allclose(scene.terrain_height(terrain, np.stack([x, y], 1)), expected,
                               atol=1e-12)
    assert scene.terrain_height(scene.TerrainConfig(), [[3.0, 0.0]]) == 0.0


def test_one_scene_description_for_the_mjx_training_scene():
    """scene.scene_terrain with the MJX env's box count: it sets the field's count only; the
    blocks are the authors' 80 in three height bands in every loop (one meaning of "blocks")."""
    env_blocks = scene.scene_terrain("blocks", 0.11, seed=4, env_boxes=24)
    cpu_blocks = scene.scene_terrain("blocks", 0.11, seed=4)
    assert env_blocks == cpu_blocks
    assert cpu_blocks.num_blocks == 80 and cpu_blocks.block_heights == (0.10, 0.12, 0.15)
    assert len(scene.terrain_boxes(cpu_blocks)) == 80 and cpu_blocks.seed == 4
    assert scene.scene_terrain("field", env_boxes=30).field_boxes == 30
    flight = scene.scene_terrain("stairs", 0.15, 0.35, 6, friction=0.6)
    assert (flight.step_height, flight.step_length, flight.num_steps, flight.friction) == (
        0.15, 0.35, 6, 0.6)
