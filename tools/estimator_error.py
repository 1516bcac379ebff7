"""How far each estimator's estimate is from the truth in CPU-loop runs (docs/estimation.md).

    python tools/estimator_error.py OUT.json [seeds=5] [jobs=2] [only=TERRAIN:ESTIMATOR]

Runs the A1 trotting at 0.3 m/s for 20 s (the stairs scenario's command and swing height), on
flat ground, the 13 cm stairs and the random blocks (each seed its own layout), baseline (zero
action) and the stairs policy (policies/a1_stairs.npz), with estimator=kalman (flat ground only)
and estimator=kalman_uneven, each with the stairs scenario's per-seed draw (friction, start pose,
joint noise, push). Per run: whether it fell or reached the top (the experiments' test: the top
step's x, 3 m into the blocks), the RMSE of the trunk's world height (z) and of its world
velocity against the truth over the run, the height error at the end over the run's duration
(the drift rate), and the same in the horizontal plane. Writes the rows and a per-case summary
(mean, min and max over the seeds) to OUT.json and prints the summary. only=flat:kalman runs
that terrain and estimator alone (both controllers).
"""
from __future__ import annotations

import concurrent.futures as futures
import json
import multiprocessing
import os
import pathlib
import sys
import time
import types

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
COMMON = ["gait=trot", "vx=0.3", "swing_height=0.08", "duration=20.0", "robot=a1",
          "ground_from_stance_feet=true", "progress=false"]
TERRAINS = {"flat": ["terrain=flat", "draw=stairs"],
            "stairs13": ["terrain=stairs", "step_height=0.13", "draw=stairs"],
            "blocks": ["terrain=blocks", "draw=blocks"]}
CONTROLLERS = {"baseline": "policy=none", "rl": "policy=policies/a1_stairs.npz"}


def cases(seeds: int, only: str | None = None) -> list[dict]:
    out = []
    for terrain, extra in TERRAINS.items():
        for estimator in ("kalman", "kalman_uneven"):
            if estimator == "kalman" and terrain != "flat":
                continue  # refused: it measures the feet against a flat floor
            if only is not None and only != f"{terrain}:{estimator}":
                continue
            for controller, policy in CONTROLLERS.items():
                for seed in range(seeds):
                    out.append({"terrain": terrain, "estimator": estimator,
                                "controller": controller, "seed": seed,
                                "top_x": top_x(terrain),
                                "argv": COMMON + extra + [policy, f"seed={seed}",
                                                          f"estimator={estimator}"]})
    return out


def top_x(terrain: str) -> float | None:
    """The x the trunk must reach (as `experiments.scenarios.stairs` tests it), None on flat."""
    from rlmpc_jax.experiments import scenarios

    if terrain == "flat":
        return None
    stairs, top = scenarios.stairs_terrain()
    return top if terrain == "stairs13" else stairs.start_x + 3.0


def run_case(case: dict) -> dict:
    from rlmpc_jax import deploy

    summary, log = deploy.run(deploy.parse_args(case["argv"]))
    pos, est_pos = np.asarray(log["base_pos"]), np.asarray(log["estimated_pos"])
    vel, est_vel = np.asarray(log["base_vel_world"]), np.asarray(log["estimated_vel"])
    dz = est_pos[:, 2] - pos[:, 2]
    dxy = np.linalg.norm(est_pos[:, :2] - pos[:, :2], axis=1)
    dv = np.linalg.norm(est_vel - vel, axis=1)
    duration = float(summary["duration_s"])
    row = {k: v for k, v in case.items() if k != "argv"}
    reached = case["top_x"] is None or bool(pos[:, 0].max() >= case["top_x"])
    row.update(argv=case["argv"], fell=bool(summary["fell"]),
               success=bool(not summary["fell"] and reached),
               distance_m=float(summary["distance_m"]), final_z_m=float(pos[-1, 2]),
               z_rmse_m=float(np.sqrt(np.mean(dz ** 2))), z_end_error_m=float(dz[-1]),
               z_drift_m_per_s=float(dz[-1] / duration),
               vel_rmse_m_s=float(np.sqrt(np.mean(dv ** 2))),
               vz_mean_error_m_s=float(np.mean(est_vel[:, 2] - vel[:, 2])),
               xy_end_error_m=float(dxy[-1]), duration_s=duration)
    return row


def summarise(rows: list[dict]) -> list[dict]:
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["terrain"], r["estimator"], r["controller"]), []).append(r)
    out = []
    for (terrain, estimator, controller), rs in groups.items():
        entry = {"terrain": terrain, "estimator": estimator, "controller": controller,
                 "n": len(rs), "fell": sum(r["fell"] for r in rs),
                 "success": sum(r["success"] for r in rs)}
        for key in ("z_rmse_m", "z_drift_m_per_s", "vel_rmse_m_s", "vz_mean_error_m_s",
                    "xy_end_error_m", "distance_m"):
            values = np.array([r[key] for r in rs])
            entry[key] = {"mean": float(values.mean()), "min": float(values.min()),
                          "max": float(values.max())}
        out.append(entry)
    return out


def main(argv: list[str]) -> None:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    if not argv or "=" in argv[0]:
        raise SystemExit("usage: python tools/estimator_error.py OUT.json [seeds=5] [jobs=2] "
                         "[only=TERRAIN:ESTIMATOR]")
    out = pathlib.Path(argv[0])
    options = dict(a.split("=", 1) for a in argv[1:])
    unknown = set(options) - {"seeds", "jobs", "only"}
    if unknown:
        raise SystemExit(f"unknown options {sorted(unknown)}; allowed: seeds=, jobs=, only=")
    seeds, jobs = int(options.get("seeds", 5)), int(options.get("jobs", 2))
    if not (1 <= seeds <= 100 and 1 <= jobs <= 64):
        raise SystemExit(f"seeds={seeds} (1-100), jobs={jobs} (1-64)")
    only = options.get("only")
    allowed = [f"{t}:{e}" for t in TERRAINS for e in ("kalman", "kalman_uneven")
               if e != "kalman" or t == "flat"]
    if only is not None and only not in allowed:
        raise SystemExit(f"only={only}; allowed: {', '.join(allowed)}")
    os.chdir(ROOT)  # the policy path in each row's argv is relative to the repository root
    from rlmpc_jax.experiments import runner

    todo = cases(seeds, only)
    start, rows = time.perf_counter(), [None] * len(todo)
    run_s = types.SimpleNamespace(sim_s=20.0)  # every run simulates 20 s (COMMON)
    progress = runner.Progress(len(todo), run_s.sim_s * len(todo), "estimator_error")
    context = multiprocessing.get_context("spawn")
    with futures.ProcessPoolExecutor(jobs, mp_context=context,
                                     initializer=runner.worker_init) as pool:
        pending = {pool.submit(run_case, case): i for i, case in enumerate(todo)}
        for future in futures.as_completed(pending):
            rows[pending[future]] = future.result()
            progress.update(run_s)
    result = {"command": "python tools/estimator_error.py " + " ".join(argv),
              "wall_s": time.perf_counter() - start, "summary": summarise(rows), "rows": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result["summary"], indent=1))


if __name__ == "__main__":
    main(sys.argv[1:])
