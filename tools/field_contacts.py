"""How many collision pairs and contacts the MJX block field really uses, and whether MJX's
broad-phase limits (`scene.MJX_MAX_GEOM_PAIRS`, `scene.MJX_MAX_CONTACT_POINTS`) can cut them
without changing the physics.

    python tools/field_contacts.py [task=blocks] [terrain=] [envs=32] [steps=300] [seeds=2]
        [out=results/bench/field_contacts_cpu.json]

MJX collides every candidate pair of a scene at every sim step (no broad phase unless the model
asks for one): on the 24-box field that is 4 foot spheres and 4 shin capsules against each box,
192 pairs giving 292 contacts (condim 3, 4 constraint rows each), against 4 on flat ground. With
`max_geom_pairs` = k, MJX first keeps the k pairs of each geom-type group whose bounding spheres
are closest (mujoco/mjx/_src/collision_driver.py); with `max_contact_points` = c, it keeps the c
most penetrating contacts of a condim group. Both are exact when nothing they drop could touch:
a pair whose bounding spheres are apart has no contact, and a contact at a positive distance
(margin 0 here) exerts no force. This tool rolls the env out (zero action, the task's commands)
from `seeds` reset keys and records, at every policy step, per group the number of
pairs whose bounding spheres overlap, and the number of active contacts (distance < 0); it
writes their maxima and distribution, so the limits can be set with a stated margin.
Then it rolls the same starts out with the limits on and reports the largest qpos differences
by step (the culled contacts come back in another order, so float sums differ in their last
bits and contact-rich rollouts drift apart over seconds, as any rounding change makes them) and
what matters for training, the falls and the distance walked with and without the limits.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from rlmpc_jax import cli, envs, scene
from rlmpc_jax.bench import cli as bench_cli


@dataclasses.dataclass(frozen=True)
class Args:
    task: str = cli.arg("blocks", bench_cli.choice(envs.TASK_NAMES),
                        help="the task whose scene's contacts are counted")
    terrain: str = cli.arg("", cli.Text(about="a terrain kind, or empty for the task's"),
                           help="the scene instead of the task's (e.g. blocks: the authors' "
                                "static layout)")
    envs: int = cli.arg(32, bench_cli.whole(1, 4096), help="parallel environments")
    steps: int = cli.arg(300, bench_cli.whole(1, 100000), help="sim steps per rollout")
    seeds: int = cli.arg(2, bench_cli.whole(1, 100), help="rollouts with different seeds")
    out: str = cli.arg("results/bench/field_contacts_cpu.json", cli.Text(),
                       help="write the result here (JSON)")

    def __post_init__(self):
        cli.check_fields(self)


def _group_counts(m, d) -> dict:
    """Per geom-type group of the model: the number of pairs whose bounding spheres overlap."""
    import mujoco
    from mujoco.mjx._src import collision_driver as cd

    counts = {}
    for key, pairs in cd._geom_groups(m).items():
        pairs = np.asarray(pairs)
        if len(pairs) == 0 or set(key.types) & cd._GEOM_NO_BROADPHASE:
            continue  # the floor plane: never culled
        g1, g2 = pairs[:, 0], pairs[:, 1]
        gap = (jnp.linalg.norm(d.geom_xpos[g2] - d.geom_xpos[g1], axis=-1)
               - (m.geom_rbound[g1] + m.geom_rbound[g2]))
        name = "-".join(mujoco.mjtGeom(t).name[7:].lower() for t in key.types)
        counts[name] = (gap <= 0).sum()
    return counts


def _rollout(env, keys, steps: int, record: bool):
    """Rolls `env` out from `keys` (B,) for `steps` policy steps; per step the overlap counts
    and active contact counts (B,) (record=True), and the final qpos."""
    m = env.mjx_model

    def body(states, _):
        states = jax.vmap(env.step)(states, jnp.zeros((states.obs.shape[0], env.action_size)))
        d = states.pipeline_state
        rec = {}
        if record:
            rec = jax.vmap(lambda d: _group_counts(m, d))(d)
            rec["active_contacts"] = (d._impl.contact.dist < 0).sum(-1)
        return states, (rec, d.qpos, states.done)

    states = jax.vmap(env.reset)(keys)
    return jax.lax.scan(body, states, None, length=steps)[1]


def _outcome(qpos, done) -> dict:
    """Falls (done before the end) and the forward distance (m, at the fall or the end) of a
    rollout's robots: qpos (T, B, nq), done (T, B)."""
    qpos, done = np.asarray(qpos), np.asarray(done) > 0
    fell = done.any(0)
    last = np.where(fell, done.argmax(0), len(done) - 1)
    x = qpos[last, np.arange(qpos.shape[1]), 0] - qpos[0, :, 0]
    return {"falls": int(fell.sum()), "robots": int(len(fell)), "distance_m": x.tolist()}


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = bench_cli.parse(argv, Args)
    out = pathlib.Path(args.out)
    t0 = time.perf_counter()
    from mujoco.mjx._src import collision_driver as cd

    scene_kw = {"terrain": args.terrain} if args.terrain else {}
    env_plain = envs.make(args.task, mjx_broad_phase=False, **scene_kw)
    limited = envs.make(args.task, mjx_broad_phase=True, **scene_kw)
    result = {"task": args.task, "terrain": limited.task.terrain,
              "envs": args.envs, "steps": args.steps, "seeds": args.seeds,
              "limits": {"max_geom_pairs": scene.MJX_MAX_GEOM_PAIRS,
                         "max_contact_points": scene.MJX_MAX_CONTACT_POINTS},
              "contacts_without_limits": len(cd.make_condim(env_plain.mjx_model)),
              "contacts_with_limits": len(cd.make_condim(limited.mjx_model))}
    run_plain = jax.jit(lambda k: _rollout(env_plain, k, args.steps, True))
    run_limited = jax.jit(lambda k: _rollout(limited, k, args.steps, False))
    stats: dict = {}
    gaps = []
    outcomes = {"without_limits": [], "with_limits": []}
    for seed in range(args.seeds):
        keys = jax.random.split(jax.random.PRNGKey(seed), args.envs)
        rec, q_plain, done = run_plain(keys)
        _, q_lim, done_lim = run_limited(keys)
        alive = np.asarray(jnp.cumsum(done, 0) == 0) & np.asarray(jnp.cumsum(done_lim, 0) == 0)
        for name, v in rec.items():
            stats.setdefault(name, []).append(np.asarray(v).ravel())
        dq = np.abs(np.asarray(q_plain) - np.asarray(q_lim)).max(-1)  # (T, B)
        gaps.append(np.where(alive, dq, 0.0))
        outcomes["without_limits"].append(_outcome(q_plain, done))
        outcomes["with_limits"].append(_outcome(q_lim, done_lim))
        elapsed = time.perf_counter() - t0
        print(f"seed {seed + 1}/{args.seeds} done, {elapsed:.0f} s, ETA "
              f"{elapsed / (seed + 1) * (args.seeds - seed - 1):.0f} s", flush=True)
    gaps = np.concatenate(gaps, axis=1)
    result["counts"] = {}
    for name, parts in stats.items():
        v = np.concatenate(parts)
        result["counts"][name] = {"max": int(v.max()), "p99": float(np.percentile(v, 99)),
                                  "mean": float(v.mean()),
                                  "histogram": np.bincount(v).tolist()}
    result["qpos_gap_with_limits"] = {
        "max": float(gaps.max()), "at_step_10": float(gaps[min(9, len(gaps) - 1)].max()),
        "at_step_50": float(gaps[min(49, len(gaps) - 1)].max()),
        "note": "largest |qpos| difference (m or rad) of robots that have not fallen in either"}
    result["outcomes"] = {}
    for name, parts in outcomes.items():
        dist = np.concatenate([o["distance_m"] for o in parts])
        result["outcomes"][name] = {"falls": sum(o["falls"] for o in parts),
                                    "robots": sum(o["robots"] for o in parts),
                                    "mean_distance_m": float(dist.mean()),
                                    "distance_m": dist.tolist()}
    result["wall_s"] = time.perf_counter() - t0
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    print(json.dumps({k: v for k, v in result.items() if k not in ("counts", "outcomes")},
                     indent=1))
    for name, o in result["outcomes"].items():
        print(f"{name:16s} falls {o['falls']}/{o['robots']}, mean distance "
              f"{o['mean_distance_m']:.2f} m")
    for name, c in result["counts"].items():
        print(f"{name:24s} max {c['max']:3d}  p99 {c['p99']:6.1f}  mean {c['mean']:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
