"""Convergence check of MuJoCo's constraint solver settings, in both loops (issue 32, item 10).

    python tools/plant_settings.py [mujoco|mjx|all|report] [OUT_DIR]   # all, results/bench
    (report: the .md again from the .json)

MuJoCo C (the CPU loop, `deploy.run`, PIQP): the same 3 s runs (the baseline trot at 0.8 m/s and
the turning policy at 5 rad/s) with the solver's (iterations, ls_iterations) at 2/6, 4/8 and a
converged reference 20/40 (`scene.SOLVER_ITERATIONS`, `scene.LS_ITERATIONS` set for the run);
trunk trajectories compared with the reference's: the largest horizontal position and yaw
deviation over the run, the height RMS deviation, and the mean speed and yaw rate. Also
`mj_step`'s time per setting (the robot standing under its controller's first torques).

MJX (the env, CPU): the turning task with its committed policy, 4 envs from PRNGKey(0) x 100 MPC
steps (3 s), at 2/6, 4/8 and 20/40 (TaskConfig.solver_iterations, ls_iterations); the same
deviations against the env's 20/40, and the env step's median wall time (a rough relative cost of
each setting; the GPU's is to be timed on the GPU).

Writes OUT_DIR/plant_settings_cpu.json and .md (each part rewritten when it finishes).
"""
from __future__ import annotations

import json
import os
import pathlib
import sys
import time
from unittest import mock

import numpy as np

SETTINGS = ((2, 6), (4, 8), (20, 40))
REFERENCE = (20, 40)
DEPLOY_RUNS = {
    "trot_0.8": ["vx=0.8", "duration=3.0"],
    "turning_5": ["policy=policies/a1_turning.npz", "yaw_rate=5", "duration=3.0"],
}
MJX_TASK, MJX_ENVS, MJX_STEPS = "turning", 4, 100


def _yaw(quat):
    w, x, y, z = np.asarray(quat, np.float64).T
    return np.unwrap(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)), axis=0)


def deviations(pos, quat, ref_pos, ref_quat) -> dict:
    """Trunk trajectory against the reference's: pos (T, ..., 3), quat (T, ..., 4)."""
    n = min(len(pos), len(ref_pos))
    dxy = np.linalg.norm(pos[:n, ..., :2] - ref_pos[:n, ..., :2], axis=-1)
    dz = pos[:n, ..., 2] - ref_pos[:n, ..., 2]
    dyaw = np.abs(_yaw(quat[:n]) - _yaw(ref_quat[:n]))
    return {"max_xy_dev_m": float(dxy.max()), "final_xy_dev_m": float(np.mean(dxy[-1])),
            "max_yaw_dev_rad": float(dyaw.max()),
            "height_rms_dev_m": float(np.sqrt(np.mean(dz**2)))}


def mujoco_part() -> dict:
    import mujoco

    from rlmpc_jax import deploy, robots, scene

    out = {"runs": {}, "mj_step_us": {}}
    for it, ls in SETTINGS:
        with mock.patch.object(scene, "SOLVER_ITERATIONS", it), \
                mock.patch.object(scene, "LS_ITERATIONS", ls):
            model = scene.build_model(robots.get("a1"))
            assert (model.opt.iterations, model.opt.ls_iterations) == (it, ls)
            data = mujoco.MjData(model)
            robot = robots.get("a1")
            data.qpos[2], data.qpos[3], data.qpos[7:] = robot.nominal_height, 1.0, robot.nominal_q
            data.ctrl[:] = 0.0
            start = time.perf_counter()
            for _ in range(2000):
                mujoco.mj_step(model, data)
            out["mj_step_us"][f"{it}/{ls}"] = 1e6 * (time.perf_counter() - start) / 2000
            for name, argv in DEPLOY_RUNS.items():
                summary, series = deploy.run(deploy.parse_args([*argv, "progress=false"]))
                out["runs"].setdefault(name, {})[f"{it}/{ls}"] = {
                    "pos": series["base_pos"], "quat": series["base_quat"],
                    "fell": summary["fell"], "mean_vx_body": summary["mean_vx_body"],
                    "mean_yaw_rate": summary["mean_yaw_rate"]}
                print(f"mujoco {it}/{ls} {name}: vx {_num(summary['mean_vx_body'])} yaw rate "
                      f"{_num(summary['mean_yaw_rate'])} fell {summary['fell']}", file=sys.stderr)
    ref = f"{REFERENCE[0]}/{REFERENCE[1]}"
    table = {}
    for name, runs in out["runs"].items():
        for key, r in runs.items():
            table.setdefault(name, {})[key] = {
                **deviations(r["pos"], r["quat"], runs[ref]["pos"], runs[ref]["quat"]),
                "fell": r["fell"], "mean_vx_body": r["mean_vx_body"],
                "mean_yaw_rate": r["mean_yaw_rate"]}
    return {"deviations": table, "mj_step_us": out["mj_step_us"]}


def mjx_part() -> dict:
    import jax
    import jax.numpy as jnp

    from rlmpc_jax import envs
    from rlmpc_jax import policy as policy_lib

    policy = policy_lib.load_npz(f"policies/a1_{MJX_TASK}.npz")
    trajectories, times, survived = {}, {}, {}
    for it, ls in SETTINGS:
        env = envs.make(MJX_TASK, robot=policy.robot, solver_iterations=it, ls_iterations=ls,
                        ground_from_stance_feet=policy.ground_from_stance_feet)
        assert (env.mj_model.opt.iterations, env.mj_model.opt.ls_iterations) == (it, ls)
        keys = jax.random.split(jax.random.PRNGKey(0), MJX_ENVS)
        state = jax.jit(jax.vmap(env.reset))(keys)
        step = jax.jit(jax.vmap(env.step))
        act = jax.jit(lambda obs: policy.forward(obs, jnp))
        pos, quat, wall = [], [], []
        alive = np.ones(MJX_ENVS, bool)
        t0 = time.perf_counter()
        for i in range(MJX_STEPS):
            start = time.perf_counter()
            state = step(state, act(state.obs))
            q = np.asarray(state.pipeline_state.qpos)
            wall.append(time.perf_counter() - start)
            pos.append(q[:, :3])
            quat.append(q[:, 3:7])
            alive &= np.asarray(state.metrics["survival"]) > 0.5
            if i == 0:
                print(f"mjx {it}/{ls}: compiled in {time.perf_counter() - t0:.0f} s",
                      file=sys.stderr)
        key = f"{it}/{ls}"
        trajectories[key] = (np.stack(pos), np.stack(quat))
        times[key] = 1e3 * float(np.median(wall[1:]))
        survived[key] = int(alive.sum())
        print(f"mjx {key}: env step {times[key]:.1f} ms ({MJX_ENVS} envs), survived "
              f"{survived[key]}/{MJX_ENVS}", file=sys.stderr)
    ref = trajectories[f"{REFERENCE[0]}/{REFERENCE[1]}"]
    return {"task": MJX_TASK, "envs": MJX_ENVS, "steps": MJX_STEPS,
            "deviations": {k: {**deviations(*v, *ref), "survived": survived[k]}
                           for k, v in trajectories.items()},
            "env_step_ms": times}


def _num(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def report(result: dict) -> str:
    lines = ["# MuJoCo's solver settings: convergence check (CPU)", "",
             "`python tools/plant_settings.py` on the 2-core CPU development machine; each "
             "setting's trunk trajectory against the converged 20/40 one (docs/env.md, "
             "\"Plant solver\"). xy, yaw: largest deviation over the run; height: RMS deviation.",
             ""]
    head = ["| run | iterations / ls | max xy dev (m) | final xy dev (m) | max yaw dev (rad) | "
            "height RMS dev (mm) | ", "|---|---|---|---|---|---|"]
    if "mujoco" in result:
        m = result["mujoco"]
        lines += ["## MuJoCo C (the CPU loop, PIQP), 3 s runs", "",
                  head[0] + "fell | mean vx (m/s) | mean yaw rate (rad/s) |",
                  head[1] + "---|---|---|"]
        for name, rows in m["deviations"].items():
            for key, d in rows.items():
                lines.append(f"| {name} | {key} | {d['max_xy_dev_m']:.1e} | "
                             f"{d['final_xy_dev_m']:.1e} | {d['max_yaw_dev_rad']:.1e} | "
                             f"{1e3 * d['height_rms_dev_m']:.1e} | {d['fell']} | "
                             f"{_num(d['mean_vx_body'])} | {_num(d['mean_yaw_rate'])} |")
        lines += ["", "mj_step (µs, the robot under zero torque): "
                  + ", ".join(f"{k}: {v:.0f}" for k, v in m["mj_step_us"].items()), ""]
    if "mjx" in result:
        x = result["mjx"]
        lines += [f"## MJX (the env, CPU): {x['task']} with its policy, {x['envs']} envs x "
                  f"{x['steps']} MPC steps", "",
                  head[0] + "survived | env step (ms, median) |", head[1] + "---|---|"]
        for key, d in x["deviations"].items():
            lines.append(f"| {x['task']} | {key} | {d['max_xy_dev_m']:.1e} | "
                         f"{d['final_xy_dev_m']:.1e} | {d['max_yaw_dev_rad']:.1e} | "
                         f"{1e3 * d['height_rms_dev_m']:.1e} | {d['survived']}/{x['envs']} | "
                         f"{x['env_step_ms'][key]:.0f} |")
        lines.append("")
    return "\n".join(lines) + "\n"


def main(argv) -> int:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    part = argv[0] if argv else "all"
    out = pathlib.Path(argv[1] if len(argv) > 1 else "results/bench")
    if part not in ("mujoco", "mjx", "all", "report"):
        print(__doc__, file=sys.stderr)
        return 2
    path = out / "plant_settings_cpu.json"
    result = json.loads(path.read_text()) if path.is_file() else {}
    for name, fn in (("mujoco", mujoco_part), ("mjx", mjx_part)):
        if part in (name, "all"):
            result[name] = fn()
            out.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(result, indent=1))
            (out / "plant_settings_cpu.md").write_text(report(result))
    if part == "report":
        (out / "plant_settings_cpu.md").write_text(report(result))
    print(report(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
