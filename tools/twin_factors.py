"""Which part of the robot twin costs a row of the paper table: one factor at a time.

    python tools/twin_factors.py [case=running] [seeds=5] [jobs=2] [out=<json>]

case=running (default): the paper's running row (flying trot, command ramped to 3.5 m/s, 10 s,
A1, baseline = zero action), read as the peak speed of the runs that stayed up.
case=aliengo_stairs: the zero-shot transfer's stairs row on AlienGo (the A1 stairs policy,
policies/a1_stairs.npz, trot at 0.3 m/s onto the 13 cm flight, 20 s): the table's own runs
(`experiments.scenarios.transfer`, scored by `scenarios.execute`), read as the runs that reach
the top (the table's success) and their furthest x.
Each: CPU loop, PIQP, true state, seeds 0 .. seeds-1 of the row's randomised draws (the table's
own: seed k here is seed k there), on the ideal plant, on twin=realistic, and on the ideal plant
with one of the twin's parts switched on through deploy's twin.<field>= values. Prints, per
plant, the runs that stayed up and the row's reading; writes every run to out (default
results/twin/factors_<case>.json).
"""
from __future__ import annotations

import dataclasses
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
# The running case's deploy arguments (the table row's command line, less the seed and the plant).
RUNNING = dict(gait="flying_trot", vx=3.5, ramp_s=5.2, duration=10.0, robot="a1", policy="none",
               estimator="truth", draw="running", progress=False)
CASES = ("running", "aliengo_stairs")


def _aliengo_stairs_spec(seed: int):
    """The paper table's own run of the transfer's AlienGo stairs row, RL, seed `seed`
    (`experiments.scenarios.transfer`: its deploy settings, draw and success rule)."""
    from rlmpc_jax.experiments import scenarios

    ctx = scenarios.Context(policies_dir=pathlib.Path("policies"), only_seed=seed,
                            controllers=("rl",))
    return next(s for s in scenarios.transfer(ctx)[0]
                if s.robot == "aliengo" and s.case == "stairs_stairs13cm")


def _one(job):
    """(plant, seed, fell, peak speed (m/s), furthest x of the trunk (m), reached the top)."""
    case, name, seed = job
    if case == "running":
        from rlmpc_jax import deploy

        summary, _ = deploy.run(deploy.DeployArgs(**RUNNING, seed=seed, **FACTORS[name]))
        return name, seed, bool(summary["fell"]), float(summary["peak_vx_body"]), None, None
    from rlmpc_jax.experiments import scenarios

    spec = _aliengo_stairs_spec(seed)  # the plant's fields after the row's own settings
    row, _ = scenarios.execute(dataclasses.replace(
        spec, settings=spec.settings + tuple(FACTORS[name].items())))
    return (name, seed, bool(row["fell"]), float(row["peak_vx_body"]), float(row["max_x"]),
            bool(row["reached_top"]))


def _reading(case: str, mine: list) -> str:
    """One plant's line: the runs up and the case's reading over them."""
    up = [r for r in mine if not r[2]]
    if case == "running":
        peaks = np.array([r[3] for r in up])
        spread = f" ± {peaks.std(ddof=1):.2f}" if len(peaks) > 1 else ""
        return f"up {len(up)}/{len(mine)}  peak {peaks.mean():.2f}{spread} m/s"
    top = sum(1 for r in up if r[5])
    reach = ", ".join(f"{r[4]:.2f}" for r in mine)
    return f"up {len(up)}/{len(mine)}  at the top {top}/{len(mine)}  furthest x (m): {reach}"


def main(argv) -> int:
    from rlmpc_jax import script_cli  # light: the standard library only

    script_cli.answer_doc_help(argv, __doc__, words=False)
    options = dict(a.split("=", 1) for a in argv if "=" in a)
    unknown = sorted(set(options) - {"case", "seeds", "jobs", "out"})
    case = options.get("case", "running")
    if unknown or any("=" not in a for a in argv) or case not in CASES:
        what = (f"case={case} is not one of {', '.join(CASES)}" if case not in CASES
                else __doc__.strip().splitlines()[2].strip())
        print(f"twin_factors: {what}", file=sys.stderr)
        return 2
    seeds, jobs = int(options.get("seeds", "5")), int(options.get("jobs", "2"))
    out = pathlib.Path(options.get("out", f"results/twin/factors_{case}.json"))
    work = [(case, name, k) for name in FACTORS for k in range(seeds)]
    with mp.get_context("spawn").Pool(jobs) as pool:
        rows = pool.map(_one, work)
    keys = ("plant", "seed", "fell", "peak_vx_body", "max_x", "reached_top")
    base = RUNNING if case == "running" else list(_aliengo_stairs_spec(0).argv)
    result = {"command": "python tools/twin_factors.py " + " ".join(argv), "case": case,
              "base": base, "factors": FACTORS,
              "rows": [dict(zip(keys, r)) for r in rows]}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    for name in FACTORS:
        print(f"{name:36s} {_reading(case, [r for r in rows if r[0] == name])}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
