"""Short CPU demo: each robot settles and stands on flat ground under joint PD.

    python -m rlmpc_jax.demo [robot=a1|go1|aliengo|all] [duration=2.0]
"""
from __future__ import annotations

import sys
import time

import mujoco
import numpy as np

from rlmpc_jax import robots, scene


def stand(name: str, duration: float) -> dict:
    robot = robots.get(name)
    model = scene.build_model(robot)
    data = mujoco.MjData(model)
    data.qpos[:3] = [0.0, 0.0, robot.nominal_height + 0.02]
    data.qpos[3:7] = [1, 0, 0, 0]
    data.qpos[7:] = robot.nominal_q
    steps = int(round(duration / model.opt.timestep))
    start = time.perf_counter()
    for _ in range(steps):
        tau = robot.gains.stand_kp * (robot.nominal_q - data.qpos[7:]) - robot.gains.stand_kd * data.qvel[6:]
        data.ctrl[:] = np.clip(tau, -robot.torque_limits, robot.torque_limits)
        mujoco.mj_step(model, data)
    wall = time.perf_counter() - start
    return {"robot": name, "height": float(data.qpos[2]), "nominal_height": robot.nominal_height,
            "realtime_factor": duration / wall}


def main(argv: list[str]) -> int:
    args = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = set(args) - {"robot", "duration"}
    if unknown:
        print(f"unknown argument(s) {sorted(unknown)}; allowed: robot, duration", file=sys.stderr)
        return 2
    name = args.get("robot", "all")
    if name != "all" and name not in robots.ROBOT_NAMES:
        print(f"robot={name!r} unknown; allowed: all, {', '.join(robots.ROBOT_NAMES)}", file=sys.stderr)
        return 2
    duration = float(args.get("duration", 2.0))
    for n in robots.ROBOT_NAMES if name == "all" else (name,):
        r = stand(n, duration)
        print(f"{r['robot']:8s} height {r['height']:.3f} m (nominal {r['nominal_height']:.3f}), "
              f"{r['realtime_factor']:.0f}x real time")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
