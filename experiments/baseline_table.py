"""Baseline MPC (policy=none) on flat ground: the scenario table of the controller issue.

    python experiments/baseline_table.py [robots=a1,go1,aliengo] [duration=20]
        [variants=piqp-truth,admm-truth,piqp-kalman] [out=results/baseline]

Every scenario runs in the CPU deployment loop (rlmpc_jax.deploy); one summary JSON per run and a
markdown table (<out>/table.md) with the pass/fail of the criteria: no fall, mean body velocity
within 0.1 m/s (yaw rate within 0.2 rad/s) of the command, trunk height within 3 cm of nominal,
and, for the ADMM runs, mean velocity within 0.05 m/s of the PIQP run.
"""
from __future__ import annotations

import pathlib
import sys

from rlmpc_jax import deploy

SCENARIOS = (
    ("stand", "gait=stand"),
    ("trot 0.5", "gait=trot vx=0.5"),
    ("trot 1.0", "gait=trot vx=1.0"),
    ("trot vy 0.3", "gait=trot vy=0.3"),
    ("trot yaw 1.5", "gait=trot yaw_rate=1.5"),
    ("flying trot 1.5", "gait=flying_trot vx=1.5"),
)


def criteria(summary, command):
    ok_v = (abs(summary["mean_vx_body"] - command["vx"]) <= 0.1
            and abs(summary["mean_vy_body"] - command["vy"]) <= 0.1
            and abs(summary["mean_yaw_rate"] - command["yaw_rate"]) <= 0.2)
    ok_h = abs(summary["height_mean"] - summary["nominal_height"]) <= 0.03
    return (not summary["fell"]) and ok_v and ok_h


def main(argv):
    args = dict(a.split("=", 1) for a in argv)
    robot_names = args.get("robots", "a1,go1,aliengo").split(",")
    duration = args.get("duration", "20")
    variants = args.get("variants", "piqp-truth,admm-truth,piqp-kalman").split(",")
    out = pathlib.Path(args.get("out", "results/baseline"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for robot in robot_names:
        for name, spec in SCENARIOS:
            results = {}
            for variant in variants:
                qp_name, estimator = variant.split("-")
                tag = f"{robot}_{name.replace(' ', '_').replace('.', 'p')}_{variant}"
                argv_run = (f"robot={robot} {spec} duration={duration} ramp_s=1 qp={qp_name} "
                            f"estimator={estimator} progress=false "
                            f"out={out / (tag + '.json')}").split()
                summary, _ = deploy.run(deploy.parse_args(argv_run))
                results[variant] = summary
                print(f"{robot:8s} {name:16s} {variant:12s} fell={summary['fell']!s:5s} "
                      f"vx={summary['mean_vx_body']:+.3f} vy={summary['mean_vy_body']:+.3f} "
                      f"wz={summary['mean_yaw_rate']:+.3f} h={summary['height_mean']:.3f} "
                      f"rtf={summary['realtime_factor']:.2f} "
                      f"qp={summary['mpc_solve_ms_median']:.2f} ms",
                      flush=True)
            rows.append((robot, name, results))
    lines = ["| robot | scenario | variant | fell | vx | vy | yaw rate | height (nominal) | "
             "meets criteria | Δv to PIQP | QP ms | real-time factor |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for robot, name, results in rows:
        piqp = results.get("piqp-truth")
        for variant, s in results.items():
            ok = criteria(s, s["command"])
            delta = ""
            if piqp is not None and variant != "piqp-truth":
                dv = max(abs(s["mean_vx_body"] - piqp["mean_vx_body"]),
                         abs(s["mean_vy_body"] - piqp["mean_vy_body"]))
                within = variant.startswith("piqp") or dv <= 0.05
                delta = f"{dv:.3f}" + ("" if within else " (over 0.05)")
            lines.append(f"| {robot} | {name} | {variant} | {s['fell']} | "
                         f"{s['mean_vx_body']:+.3f} | "
                         f"{s['mean_vy_body']:+.3f} | {s['mean_yaw_rate']:+.3f} | "
                         f"{s['height_mean']:.3f} ({s['nominal_height']:.3f}) | "
                         f"{'yes' if ok else 'NO'} | "
                         f"{delta} | {s['mpc_solve_ms_median']:.2f} | {s['realtime_factor']:.2f} |")
    (out / "table.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
