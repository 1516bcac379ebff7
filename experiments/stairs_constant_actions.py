"""Can the policy's action space climb the 13 cm stairs at all? Constant hand-made actions in MJX.

    python experiments/stairs_constant_actions.py [seconds=20] [draws=4]
        [out=results/eval/stairs_constant_actions.txt]

Runs the `stairs` task (A1, 13 cm flight, swing height 8 cm, 0.3 m/s) for one episode, `draws`
envs (reset draws, the same for every action) for each constant action (normalised, so ±1 is the
task's bound: Δq ±0.3 rad, Δa ±2 m/s², Δα_pitch ±10 rad/s²; Δq goes to the swing legs only), once
with the controller referred to the world floor and once following the ground from its stance
feet (`ground_from_stance_feet`). Per action, over its envs: mean distance made (trunk x at the end
or the fall), the furthest trunk x, survivals, and the highest tread a front / rear foot stood
on (0 = floor, 4 = landing). A foot more than 5 cm deep inside a step is flagged: MJX then pushes
it out through the box's bottom and the robot walks inside the stairs (counted up to that moment).
Output of the committed run: results/eval/stairs_constant_actions.txt.
"""
from __future__ import annotations

import pathlib
import sys
import time

import numpy as np

# Action indices: 0-2 Δα (roll, pitch, yaw), 3-5 Δa (x, y, z),
# 6-17 Δq (FR, FL, RR, RL: hip, thigh, calf).
VARIANTS = (("zero action", {}),
            ("dq thigh +0.3", {"thigh": 1.0}),
            ("dq thigh +0.3, calf -0.3", {"thigh": 1.0, "calf": -1.0}),
            ("dq calf -0.3", {"calf": -1.0}),
            ("da_z +2", {"accel_z": 1.0}))


def constant_action(spec: dict) -> np.ndarray:
    """(18,) normalised action from a variant's {name: value}."""
    action = np.zeros(18, np.float32)
    action[1] = spec.get("alpha_pitch", 0.0)
    action[3] = spec.get("accel_x", 0.0)
    action[5] = spec.get("accel_z", 0.0)
    for leg in range(4):
        action[6 + 3 * leg + 1] = spec.get("thigh", 0.0)
        action[6 + 3 * leg + 2] = spec.get("calf", 0.0)
    return action


def tread_heights(terrain):
    """ground(x) -> height of the terrain top under x (m), for arrays of x."""
    from rlmpc_jax import scene

    boxes = scene.terrain_boxes(terrain)

    def ground(x):
        h = np.zeros_like(x)
        for centre, half in boxes:
            inside = (x >= centre[0] - half[0]) & (x <= centre[0] + half[0])
            h = np.where(inside, np.maximum(h, centre[2] + half[2]), h)
        return h

    edges = np.array(sorted({c[0] - h[0] for c, h in boxes} | {c[0] + h[0] for c, h in boxes}))
    return ground, edges


def run(ground_from_stance_feet: bool, seconds: float, draws: int):
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import envs

    env = envs.make("stairs", episode_s=seconds, terrain_height_range=(0.13, 0.13),
                    ground_from_stance_feet=ground_from_stance_feet)
    chunk = 25
    actions = jnp.asarray(np.repeat(np.stack([constant_action(spec) for _, spec in VARIANTS]),
                                    draws, axis=0))  # env i runs variant i // draws
    foot_ids = jnp.asarray(env._foot_ids)
    # The same reset draws for every action (and for both controllers): env i has draw i % draws.
    keys = jnp.tile(jax.random.split(jax.random.PRNGKey(0), draws), (len(VARIANTS), 1))
    state = jax.jit(jax.vmap(env.reset))(keys)
    x0 = np.asarray(state.pipeline_state.qpos[:, 0])
    step = jax.vmap(env.step)

    @jax.jit
    def roll(state):
        def body(s, _):
            s = step(s, actions)
            d = s.pipeline_state
            return s, (d.qpos[:, 0], d.geom_xpos[:, foot_ids, :], s.metrics["survival"])
        return jax.lax.scan(body, state, None, length=chunk)

    steps = int(round(seconds / env.controller.mpc.dt))
    records, done, start = [], 0, time.perf_counter()
    while done < steps:
        state, rec = roll(state)
        records.append(jax.tree_util.tree_map(np.asarray, rec))
        done += chunk
        print(f"\r  ground_from_stance_feet={ground_from_stance_feet}: {min(done, steps)}/{steps} "
              f"steps {time.perf_counter() - start:5.0f} s", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    x, feet, alive = (np.concatenate([r[i] for r in records])[:steps] for i in range(3))
    return env, x0, x, feet, alive > 0.5


def summarise(env, x0, x, feet, alive):
    terrain = env._terrain(env.task, env.env_config)  # the scene the env was built from
    ground, edges = tread_heights(terrain)
    radius = env.robot.foot_radius
    depth = ground(feet[..., 0]) + radius - feet[..., 2]  # (T, n, 4) below the surface under it
    near_edge = np.abs(feet[..., 0][..., None] - edges).min(-1) < 0.03
    inside = (depth > 0.05) & ~near_edge
    standing = np.abs(depth) < 0.015  # foot centre on the surface under it
    tread = np.rint(ground(feet[..., 0]) / terrain.step_height).astype(int)
    dt = env.controller.mpc.dt  # record k is the state after step k + 1, at (k + 1)·dt
    rows = []
    for i in range(x.shape[1]):
        end = int(np.argmin(alive[:, i])) if not alive[:, i].all() else len(x)
        tunnel = np.flatnonzero(inside[:end, i].any(-1))
        end_ok = int(tunnel[0]) if len(tunnel) else end
        last = max(end_ok - 1, 0)
        on = np.where(standing[:end_ok, i], tread[:end_ok, i], 0)
        rows.append({"distance": float(x[last, i] - x0[i]),
                     "survived": bool(alive[:, i].all()),
                     "fell_s": None if alive[:, i].all() else (end + 1) * dt,
                     "x_max": float(x[:max(end_ok, 1), i].max()),
                     "front_tread": int(on[:, :2].max(initial=0)),
                     "rear_tread": int(on[:, 2:].max(initial=0)),
                     "inside_step_s": float((tunnel[0] + 1) * dt) if len(tunnel) else None})
    return rows


def main(argv) -> int:
    args = dict(a.split("=", 1) for a in argv)
    unknown = set(args) - {"seconds", "draws", "out"}
    if unknown:
        print(f"unknown argument(s) {sorted(unknown)}; allowed: seconds, draws, out",
              file=sys.stderr)
        return 2
    seconds = float(args.get("seconds", 20.0))
    draws = int(args.get("draws", 4))
    lines = [f"stairs 13 cm, A1, 0.3 m/s, swing height 8 cm, {seconds:g} s, {draws} envs (reset "
             "draws) per constant action (MJX, CPU); distance = trunk x at the end or fall, mean "
             "over the envs; x max: furthest over them; tread: highest a front / rear foot stood "
             "on (4 = landing); per env, in reset-draw order: tread F/R, survived or fall time"]
    for follow in (False, True):
        rows = summarise(*run(follow, seconds, draws))
        lines.append(f"\nground_from_stance_feet={follow}")
        lines.append(f"  {'action':26s} {'distance':>8s} {'x max':>6s}  "
                     "tread F/R  survived  per env")
        for v, (label, _) in enumerate(VARIANTS):
            group = rows[v * draws:(v + 1) * draws]
            per_env = []
            for r in group:
                outcome = "ok" if r["survived"] else f"fell {r['fell_s']:.1f} s"
                if r["inside_step_s"] is not None:
                    outcome += f", foot inside a step at {r['inside_step_s']:.1f} s"
                per_env.append(f"{r['front_tread']}/{r['rear_tread']} {outcome}")
            lines.append(f"  {label:26s} {np.mean([r['distance'] for r in group]):8.3f} "
                         f"{max(r['x_max'] for r in group):6.3f}  "
                         f"{max(r['front_tread'] for r in group):4d} / "
                         f"{max(r['rear_tread'] for r in group)}  "
                         f"{sum(r['survived'] for r in group):4d}/{draws}    " + "; ".join(per_env))
    text = "\n".join(lines)
    print(text)
    out = args.get("out")
    if out:
        pathlib.Path(out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
