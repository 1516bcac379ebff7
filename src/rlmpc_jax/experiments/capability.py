"""When did a training run reach its task's paper capability (Sec. III)? The speed goal of training.

    python -m rlmpc_jax.experiments.capability <run dir> [out=<run dir>/capability.json]
                                               [estimator=truth|kalman] [twin=ideal|realistic]

Reads the run's kept exports (<run dir>/exports/policy_<step>.npz, written with `export_every=N`;
the latest policy.npz too) and runs each, RL-augmented, in the CPU deployment loop with PIQP on the
paper scenario of its task (the same commands as `rlmpc_jax.experiments`):

  turning      yaw-rate command ramped to +7 and to -7 rad/s, flying trot, 10 s: the mean yaw rate
               after the ramp is at least 7 rad/s in magnitude for both signs, without a fall
  running      forward command ramped to 3.5 m/s, flying trot, 10 s: peak speed >= 3 m/s, no fall
  uncertainty  a 10 kg payload at the trunk's COM, trot at 0.3 m/s, 20 s: no fall
  stairs       13 cm stairs, trot at 0.3 m/s, 8 cm swing height, 20 s: the base reaches the top step

estimator=kalman runs the loop on the Kalman filter's state with sensor noise (seed 0), for a
run trained with `env.estimator=kalman`; the default is the true state, as the paper table.
twin= is the plant (rlmpc_jax.twin); unset, the one the run was trained on (the exports' `twin`
field), so a policy trained on the twin is read on the twin (seed 0's draw of its conditions).
Each export is matched to the run's progress.csv row of the same step for the training wall-clock
(compilation included). Writes a JSON with one row per export and the first step that meets the
capability; prints a line per export.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import pathlib
import re
import sys

from rlmpc_jax import cli, files, signals
from rlmpc_jax.estimator import ESTIMATORS
from rlmpc_jax.experiments.scenarios import (
    Context,
    _stairs_metrics,
    _survives,
    base_metrics,
    run_deploy,
    running_args,
    stairs_args,
    stairs_terrain,
    turning_args,
)
from rlmpc_jax.twin import TWINS

TASKS = ("turning", "running", "uncertainty", "stairs")
# The full-length scenarios (quick=False), as the committed paper table.
CONTEXT = Context(policies_dir=pathlib.Path("."))
USAGE = ("python -m rlmpc_jax.experiments.capability <run dir> [out=<file>] "
         f"[estimator={'|'.join(ESTIMATORS)}] [twin={'|'.join(TWINS)}]")


@dataclasses.dataclass(frozen=True)
class CapabilityArgs:
    """`python -m rlmpc_jax.experiments.capability <run dir> [out=<file>] [estimator=...]
    [twin=...]`."""

    out: str | None = cli.arg(None, cli.Text(),
                              help="write the JSON here (unset: <run dir>/capability.json)")
    estimator: str = cli.arg("truth", cli.Choice(ESTIMATORS),
        help="the state the loop runs on (kalman: for a run trained with env.estimator=kalman)")
    twin: str | None = cli.arg(None, cli.Choice(TWINS),
        help="the plant (rlmpc_jax.twin); unset: the one the run's exports were trained on")


def parse(argv) -> tuple[pathlib.Path, CapabilityArgs]:
    """(run dir, CapabilityArgs) of the command line; ValueError with one line (--help or -h
    anywhere, before the run dir is read: the help text, SystemExit(0))."""
    cli.answer_help(argv, CapabilityArgs, usage="<run dir> key=value ...")
    if not argv or "=" in argv[0]:
        raise ValueError(f"usage: {USAGE}")
    unknown = f"unknown arguments {argv[1:]}; usage: {USAGE}".replace("{", "{{").replace("}", "}}")
    args = cli.parse(argv[1:], CapabilityArgs, cli.Messages(not_pair=unknown, unknown=unknown))
    return pathlib.Path(argv[0]), args


def check(task: str, policy, ground_from_stance_feet: bool = False,
          estimator: str = "truth", twin: str = "ideal") -> dict:
    """{"met": bool, "metric": float, "detail": ...} for one policy file (or "none": the baseline
    MPC) on its task's capability, with the deployment loop's `estimator` (truth | kalman) on the
    plant `twin` (ideal | realistic)."""
    ctx = dataclasses.replace(CONTEXT, estimator=estimator, twin=twin)
    ground = [("ground_from_stance_feet", True)] if ground_from_stance_feet else []
    common = ground + [("robot", "a1"), ("policy", str(policy)), ("seed", 0),
                       ("estimator", estimator), ("twin", twin)]
    if task == "turning":
        means, falls = [], []
        for sign in (+1, -1):
            m = base_metrics(*run_deploy(ctx, turning_args(ctx, sign) + common))
            means.append(sign * m["mean_yaw_rate"])
            falls.append(m["fell"])
        worst = min(means)
        return {"met": worst >= 7.0 and not any(falls), "metric": worst,
                "detail": {"mean_yaw_rate_plus": means[0], "mean_yaw_rate_minus": -means[1],
                           "fell": falls}}
    if task == "running":
        m = base_metrics(*run_deploy(ctx, running_args(ctx) + common))
        return {"met": m["peak_vx_body"] >= 3.0 and not m["fell"], "metric": m["peak_vx_body"],
                "detail": {"mean_vx_body": m["mean_vx_body"], "fell": m["fell"]}}
    if task == "uncertainty":
        survived, summary = _survives(ctx, "a1", policy, 10.0, 20.0, extra=ground)
        return {"met": survived,
                "metric": summary["duration_s"] if survived else summary["time_to_fall_s"],
                "detail": {"fell": not survived, "mean_vx_body": summary["mean_vx_body"]}}
    if task == "stairs":
        terrain, top_x = stairs_terrain()
        summary, series = run_deploy(ctx, stairs_args(ctx) + common +
                                     [("terrain", "stairs"), ("step_height", terrain.step_height)])
        s = _stairs_metrics(top_x)(summary, series)
        return {"met": s["reached_top"] and not summary["fell"], "metric": s["max_x"],
                "detail": {"fell": summary["fell"], "trap_events": s["trap_events"]}}
    raise ValueError(f"task {task!r}; allowed: {', '.join(TASKS)}")


def exports_of(run: pathlib.Path) -> list[tuple[int, pathlib.Path]]:
    """[(step, path)] of a run's kept exports and its latest policy.npz, by step, one per step."""
    from rlmpc_jax import policy as policy_lib

    found = {}
    for path in sorted((run / "exports").glob("policy_*.npz")):
        match = re.fullmatch(r"policy_(\d+)\.npz", path.name)
        if match:
            found[int(match.group(1))] = path
    latest = run / "policy.npz"
    if latest.is_file():
        found.setdefault(policy_lib.load_npz(latest).train_steps, latest)
    return sorted(found.items())


def wall_clock(run: pathlib.Path) -> dict[int, float]:
    """step -> training wall-clock (s) from progress.csv."""
    path = run / "progress.csv"
    if not path.is_file():
        return {}
    with path.open() as f:
        return {int(float(r["step"])): float(r["wall_s"]) for r in csv.DictReader(f)}


@signals.stops_cleanly("capability",
                       "the exports checked so far are printed above; no file written")
def main(argv=None) -> int:
    """`python -m rlmpc_jax.experiments.capability ...`: the exit status (0; 2 bad arguments)."""
    from rlmpc_jax import policy as policy_lib

    argv = sys.argv[1:] if argv is None else argv
    try:
        run, args = parse(argv)
    except ValueError as err:
        print(err, file=sys.stderr)
        return 2
    from rlmpc_jax.deploy.loop import run_calls_inline

    run_calls_inline(args.estimator)  # before the process's first computation
    estimator = args.estimator

    out = pathlib.Path(args.out if args.out is not None else run / "capability.json")
    try:
        files.check_writable(out, "out")
        exports = exports_of(run) if run.is_dir() else []
        if not exports:
            print(f"{run}: no exports (exports/policy_<step>.npz or policy.npz) found",
                  file=sys.stderr)
            return 2
        policies = [policy_lib.load_npz(path) for _, path in exports]
    except ValueError as err:  # an unwritable out= or a damaged export: one line, before any run
        print(f"capability: {err}", file=sys.stderr)
        return 2
    first = policies[0]
    task = first.task
    if task not in TASKS:
        print(f"{run}: task {task!r} has no capability check; allowed: {', '.join(TASKS)}",
              file=sys.stderr)
        return 2
    twin = args.twin if args.twin is not None else first.twin
    walls = wall_clock(run)
    rows, first_met = [], None
    print(f"[capability] {task}: {len(exports)} exports, estimator {estimator}, plant {twin}",
          flush=True)
    for (step, path), loaded in zip(exports, policies):
        result = check(task, path, loaded.ground_from_stance_feet, estimator, twin)
        row = {"step": step, "wall_s": walls.get(step), "file": path.name, **result}
        rows.append(row)
        if result["met"] and first_met is None:
            first_met = row
        wall = f"{row['wall_s']:.0f} s" if row["wall_s"] is not None else "wall-clock unknown"
        print(f"[capability] {task} step {step:>11,} ({wall}): metric {result['metric']:.3f} "
              f"{'MET' if result['met'] else 'not met'}", flush=True)
    files.write_atomic(out, json.dumps({"run": str(run), "task": task, "robot": first.robot,
                                        "estimator": estimator, "twin": twin,
                                        "first_met": first_met,
                                        "rows": rows}, indent=1) + "\n")
    if first_met is None:
        print(f"[capability] {task}: not reached by step {exports[-1][0]:,}")
    else:
        print(f"[capability] {task}: first reached at step {first_met['step']:,}, wall-clock "
              f"{first_met['wall_s']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
