"""Each env's own scene and conditions: the per-env terrain of training, the twin's randomised
body on an episode's model, and, for the evaluation of the CPU loop's randomised scenarios
(`rlmpc_jax.conditions`, `evaluate.evaluate_case`), each env's scene as deploy builds it and the
start and pushes of its draw as deploy applies them.

Pure functions of MuJoCo / MJX models, draws and arrays; `QuadrupedEnv` calls them with its own
model (`scene_batch`, `episode_conditions`, `episode_model`, `terrain_randomization`).
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import conditions as cond_lib
from rlmpc_jax import scene
from rlmpc_jax import twin as twin_lib


class EpisodeConditions(NamedTuple):
    """What one episode starts from and meets, as the CPU loop applies a draw
    (`episode_conditions`); leaves are arrays, batched with a leading env axis.

    qpos (nq,) initial position (trunk pose and joints).  phase () initial gait phase (on a
    segment boundary).  push_start, push_stop (P,) int32: push p acts on the sim steps i with
    push_start[p] <= i < push_stop[p] (i counts from 0 at reset; an unused slot has start = stop).
    push_force (P, 2) world horizontal force on the trunk (N), summed where pushes overlap.
    """

    qpos: jax.Array
    phase: jax.Array
    push_start: jax.Array
    push_stop: jax.Array
    push_force: jax.Array


# --- Training: each env's terrain, each episode's body ---------------------------------------
def terrain_randomization(terrain_kind: str, height_range, mj_model):
    """Brax `randomization_fn(sys, rng (B, 2)) -> (sys batched over B envs, in_axes)` that
    gives each env its own terrain scale: env k's boxes (heights and centres) are the built
    scene's (`mj_model`'s), made at the range's top, scaled by lo/hi + (1 − lo/hi)·(k + ½)/B,
    so that the step height (stairs) covers height_range (lo, hi), the task's
    terrain_height_range, evenly; blocks, drawn in [0.07, hi] each, are scaled alike. None for
    flat ground, a field or a single height.

    The scales depend on B only, not on `rng`: the batched model is a constant of the
    compiled training step, and one that changed with the seed (which a resume advances)
    would miss the compilation cache on every resume. Scaling only lowers boxes, so MJX's
    bounding volumes from the built model stay valid.
    """
    lo, hi = height_range
    if terrain_kind in ("flat", "field") or not lo < hi:
        return None  # (a field's heights are drawn at every reset: `QuadrupedEnv._reset`)
    box_ids = np.array(scene.terrain_geom_ids(mj_model))

    def randomize(sys, rng):
        batch = rng.shape[0]
        scale = lo / hi + (1.0 - lo / hi) * (jnp.arange(batch, dtype=jnp.float32) + 0.5) / batch
        size = jnp.broadcast_to(sys.geom_size, (batch,) + sys.geom_size.shape)
        pos = jnp.broadcast_to(sys.geom_pos, (batch,) + sys.geom_pos.shape)
        size = size.at[:, box_ids, 2].multiply(scale[:, None])
        pos = pos.at[:, box_ids, 2].multiply(scale[:, None])
        batched = sys.tree_replace({"geom_size": size, "geom_pos": pos})
        in_axes = jax.tree_util.tree_map(lambda _: None, sys)
        return batched, in_axes.tree_replace({"geom_size": 0, "geom_pos": 0})

    return randomize


def episode_model(sys, trunk_id: int, ground_ids, body: twin_lib.BodyDraw | None):
    """The MJX model `sys` (one env's) with an episode's BodyDraw set, None: `sys` as it is.
    The ground geoms' (ground_ids) friction (the floor's and the terrain's: they set the
    contact's, see scene.build_spec), the trunk's mass (added; its subtree's and the world's
    with it, as mj_setConst adds them) and COM (shifted): what `twin.apply_body_draw` and
    deploy's friction= make of the CPU loop's model. Traced per env: the same cost as a batched
    model."""
    if body is None:
        return sys
    subtree = sys.body_subtreemass.at[np.array([0, trunk_id])].add(body.trunk_mass_kg)
    return sys.tree_replace({
        "geom_friction": sys.geom_friction.at[ground_ids, 0].set(body.friction),
        "body_mass": sys.body_mass.at[trunk_id].add(body.trunk_mass_kg),
        "body_ipos": sys.body_ipos.at[trunk_id].add(body.com_shift),
        "body_subtreemass": subtree})


# --- Evaluation: each env's scene and draw, as the CPU loop's ---------------------------------
def scene_batch(mj_model, sys, models, batch: int):
    """(MJX model batched over `batch` envs, in_axes): env k's model is `models[k]` (MuJoCo
    MjModels, each built as `mj_model`, the env's own, with its settings), set on the env's MJX
    model `sys`. The models after the first `batch` are probes, not in the batch, whose
    differing fields are batched too.

    The models must have the env's structure (same bodies and geoms). Every model field that
    differs between them is batched (in_axes 0); one that MJX keeps static raises ValueError."""
    base = mj_model
    names = [f.name for f in dataclasses.fields(sys)
             if f.name not in ("opt", "stat", "_impl", "_sizes") and hasattr(base, f.name)]
    base_values = {n: np.asarray(getattr(base, n)) for n in names}
    differing: dict[str, list] = {}
    for k, model in enumerate(models):
        if (model.nbody, model.ngeom, model.nq) != (base.nbody, base.ngeom, base.nq):
            raise ValueError(f"scene_batch: scene {k}'s ({model.nbody} bodies, {model.ngeom} "
                             f"geoms) differs in structure from the env's ({base.nbody}, "
                             f"{base.ngeom}): same terrain kind and payload presence needed")
        for n in names:
            value = np.asarray(getattr(model, n))
            if n in differing:
                differing[n].append(value)
            elif (value.shape != base_values[n].shape
                  or not np.array_equal(value, base_values[n])):
                differing[n] = [base_values[n]] * k + [value]
    replace, axes = {}, {}
    for n, values in differing.items():
        current = getattr(sys, n)
        if not isinstance(current, jax.Array) or not np.allclose(
                np.asarray(current), base_values[n].astype(np.asarray(current).dtype)):
            raise ValueError(f"scene_batch: model field {n} differs between the envs' scenes, "
                             "but MJX keeps it static (not batchable)")
        values = values + [base_values[n]] * (len(models) - len(values))
        replace[n] = jnp.asarray(np.stack(values[:batch]), current.dtype)
        axes[n] = 0
    in_axes = jax.tree_util.tree_map(lambda _: None, sys)
    if not replace:
        return sys, in_axes
    return sys.tree_replace(replace), in_axes.tree_replace(axes)


def first_sim_step(t_s: float, dt: float) -> int:
    """The first sim step i with i·dt >= t_s (s), on the CPU loop's float64 clock."""
    i = max(0, int(np.ceil(t_s / dt)))
    while i > 0 and (i - 1) * dt >= t_s:
        i -= 1
    while i * dt < t_s:
        i += 1
    return i


def episode_conditions(draw, robot, mj_model, segments, pushes: int | None = None
                       ) -> EpisodeConditions:
    """The EpisodeConditions (numpy) of a `conditions.Conditions` draw, applied as deploy.run
    applies it on `robot` (robots.Robot) in `mj_model` (its qpos0 and sim step dt): trunk at
    (base_xy, nominal height + base_dz), orientation from (roll, pitch, base_yaw), joints
    nominal + joint_offsets, the gait phase on the boundary below gait_start of the gait's
    `segments`, each push on the sim steps i with start_s <= i·dt < start_s + duration_s (i·dt
    in float64, as the CPU loop's clock). draw None: the nominal start, no push.
    pushes: push slots (>= the draw's pushes; default the draw's count), so that envs batch."""
    dt = float(mj_model.opt.timestep)
    qpos = cond_lib.start_qpos(draw, robot.nominal_height, robot.nominal_q, mj_model.qpos0)
    phase = 0.0 if draw is None else draw.gait_phase(segments)
    drawn = () if draw is None else tuple(draw.pushes)
    slots = len(drawn) if pushes is None else int(pushes)
    if slots < len(drawn):
        raise ValueError(f"episode_conditions: {len(drawn)} pushes drawn, {slots} slots")
    start = np.zeros(slots, np.int32)
    stop = np.zeros(slots, np.int32)
    force = np.zeros((slots, 2), np.float32)
    for p, push in enumerate(drawn):
        start[p] = first_sim_step(push.start_s, dt)
        stop[p] = first_sim_step(push.start_s + push.duration_s, dt)
        force[p] = (push.fx, push.fy)
    return EpisodeConditions(qpos.astype(np.float32), np.float32(phase), start, stop, force)


def push_wrench(conditions: EpisodeConditions, sim_step):
    """(6,) float32 world wrench on the trunk of the conditions' pushes acting at sim step
    `sim_step` (int32 ()): their summed horizontal force, no vertical force or moment."""
    active = (sim_step >= conditions.push_start) & (sim_step < conditions.push_stop)
    fxy = jnp.sum(jnp.where(active[:, None], conditions.push_force, 0.0), axis=0)
    return jnp.concatenate([fxy, jnp.zeros(4, fxy.dtype)]).astype(jnp.float32)
