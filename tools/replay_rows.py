"""Replay rows of a capability-curve file in this machine's CPU loop: does a table made elsewhere
(a GPU machine's CPU cores) reproduce here?

    python tools/replay_rows.py <curve.json> out=<check.json>
        pick=<controller>:<seed>:<param>=<value>[;<param>=<value>...][,<controller>:<seed>:...]
        [policies=policies] [jobs=2]

e.g. pick="rl:0:riser_m=0.1;tread_m=0.3;steps=6;vx=0.4,baseline:3:riser_m=0.15;tread_m=0.3;\
steps=1;vx=0.3" (one argument)

The curve's own runs are built again (`experiments.curves.points` and the scenario's specs, with
the curve file's seeds, estimator and twin, and policies= for the RL half), the picked ones run
through `experiments.runner.run_specs` (PIQP) and scored by the curve's rule
(`curves.point_success`). The check file lists, per row, the recorded and the replayed fell,
success, distance_m, max_x and mean_vx_body. Exit 0 when every replayed outcome (fell, success)
equals the recorded one, 1 otherwise, 2 on bad arguments.
"""
from __future__ import annotations

import json
import pathlib
import sys
import time

KEYS = ("fell", "success", "distance_m", "max_x", "mean_vx_body")


def _parse(argv: list[str]) -> dict:
    opts = {"policies": "policies", "jobs": "2", "out": "", "pick": ""}
    paths = []
    for a in argv:
        key, eq, value = a.partition("=")
        if not eq:
            paths.append(a)
        elif key in opts:
            opts[key] = value
        else:
            raise ValueError(f"unknown option {key}= (allowed: {', '.join(opts)})")
    if len(paths) != 1 or not opts["out"] or not opts["pick"]:
        raise ValueError("give one curve file, out=<check.json> and pick=...")
    if not opts["jobs"].isdigit() or int(opts["jobs"]) < 1:
        raise ValueError(f"jobs={opts['jobs']!r}; give a whole number >= 1")
    return {**opts, "curve": pathlib.Path(paths[0]), "jobs": int(opts["jobs"]),
            "picks": [_pick(item) for item in opts["pick"].split(",")]}


def _pick(item: str) -> tuple[str, int, dict]:
    try:
        controller, seed, params = item.split(":", 2)
        values = dict(kv.split("=") for kv in params.split(";"))
        return controller, int(seed), {k: float(v) for k, v in values.items()}
    except ValueError:
        raise ValueError(f"pick item {item!r}; expected <controller>:<seed>:<param>=<value>"
                         f"[;...]") from None


def _same_params(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(abs(float(a[k]) - float(b[k])) < 1e-9 for k in a)


def main(argv: list[str]) -> int:
    from rlmpc_jax import script_cli

    script_cli.answer_doc_help(argv, __doc__, words=False)
    try:
        opts = _parse(argv)
    except ValueError as err:
        print(f"replay_rows: {err}", file=sys.stderr)
        return 2
    from rlmpc_jax.experiments import curves, runner
    from rlmpc_jax.experiments.scenarios import Context, _cases

    curve = json.loads(opts["curve"].read_text())
    ctx = Context(policies_dir=pathlib.Path(opts["policies"]), quick=bool(curve["quick"]),
                  seeds=int(curve["seeds"]), estimator=curve["estimator"], twin=curve["twin"],
                  controllers=("baseline", "rl"))
    chosen = []  # (pick, point, spec, recorded row)
    for controller, seed, params in opts["picks"]:
        point = next((p for p in curves.points(curve["curve"], ctx)
                      if _same_params(p.params, params)), None)
        row = next((r for r in curve["rows"] if r["controller"] == controller
                    and r["seed"] == seed and _same_params(r["params"], params)), None)
        if point is None or row is None:
            print(f"replay_rows: no {controller} row of seed {seed} at {params} in "
                  f"{opts['curve']}", file=sys.stderr)
            return 2
        specs, _ = _cases(ctx, point.draw, point.task, point.robot, point.args, row["case"],
                          point.extras, point.extra_params, draw=point.draw)
        spec = next(s for s in specs if s.controller == controller and s.seed == seed)
        chosen.append(((controller, seed, params), point, spec, row))
    t = time.perf_counter()
    results = runner.run_specs([s for _, _, s, _ in chosen], opts["jobs"], "replay")
    checks, agree = [], True
    for (pick, point, spec, recorded), (row, _) in zip(chosen, results):
        row["success"] = curves.point_success(point, row)
        same = (row["fell"], row["success"]) == (recorded["fell"], recorded["success"])
        agree &= same
        checks.append({"controller": pick[0], "seed": pick[1], "params": pick[2],
                       "argv": list(spec.argv), "same_outcome": same,
                       "recorded": {k: recorded.get(k) for k in KEYS},
                       "here": {k: row.get(k) for k in KEYS}})
        print(f"{pick[0]} seed {pick[1]} {pick[2]}: recorded fell={recorded['fell']} "
              f"success={recorded['success']} max_x={recorded.get('max_x')}; here "
              f"fell={row['fell']} success={row['success']} max_x={row.get('max_x')}", flush=True)
    from rlmpc_jax import files

    files.write_atomic(opts["out"], json.dumps(
        {"what": f"rows of {opts['curve']} replayed in the CPU loop (PIQP) of the machine that "
                 f"wrote this file, {opts['jobs']} job(s), {time.perf_counter() - t:.0f} s",
         "curve_command": curve.get("command"), "policies": opts["policies"],
         "all_same_outcome": agree, "rows": checks}, indent=1, default=float) + "\n")
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
