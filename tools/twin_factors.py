"""Which part of the robot twin costs the running baseline its speed: one factor at a time.

    python tools/twin_factors.py [seeds=5] [jobs=2] [out=results/twin/factors_running.json]

The paper's running row (flying trot, command ramped to 3.5 m/s, 10 s, A1, baseline = zero
action, CPU loop, PIQP, true state) for seeds 0 .. seeds-1 of its randomised draws, on the ideal
plant, on twin=realistic, and on the ideal plant with one of the twin's parts switched on through
deploy's twin.<field>= values. Prints, per plant, the runs that stayed up and their peak speed.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import pathlib
import sys

import numpy as np

# Each plant's DeployArgs fields (twin_set: deploy's twin.<field>= values).
FACTORS = {
    "ideal": {"twin": "ideal"},
    "realistic": {"twin": "realistic"},
    "envelope only": {"twin_set": (("motor_envelope", True),)},
    "drive train only": {"twin_set": (("drive_train", True),)},
    "delays only (torque 1, compute 4)": {"twin_set": (("torque_delay_steps", 1),
                                                       ("compute_delay_steps", 4))},
    "nominal MPC model only": {"twin_set": (("mpc_model", "nominal"),)},
}
BASE = dict(gait="flying_trot", vx=3.5, ramp_s=5.2, duration=10.0, robot="a1", policy="none",
            estimator="truth", draw="running", progress=False)


def _one(job):
    name, seed = job
    from rlmpc_jax import deploy

    summary, _ = deploy.run(deploy.DeployArgs(**BASE, seed=seed, **FACTORS[name]))
    return name, seed, bool(summary["fell"]), float(summary["peak_vx_body"])


def main(argv) -> int:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = sorted(set(options) - {"seeds", "jobs", "out"})
    if unknown or any("=" not in a for a in argv):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    seeds, jobs = int(options.get("seeds", "5")), int(options.get("jobs", "2"))
    out = pathlib.Path(options.get("out", "results/twin/factors_running.json"))
    work = [(name, k) for name in FACTORS for k in range(seeds)]
    with mp.get_context("spawn").Pool(jobs) as pool:
        rows = pool.map(_one, work)
    result = {"command": "python tools/twin_factors.py " + " ".join(argv), "base": BASE,
              "factors": FACTORS, "rows": [dict(zip(("plant", "seed", "fell", "peak_vx_body"), r))
                                           for r in rows]}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    for name in FACTORS:
        mine = [r for r in rows if r[0] == name]
        peaks = np.array([r[3] for r in mine if not r[2]])
        spread = f" ± {peaks.std(ddof=1):.2f}" if len(peaks) > 1 else ""
        print(f"{name:36s} up {len(peaks)}/{len(mine)}  peak {peaks.mean():.2f}{spread} m/s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
