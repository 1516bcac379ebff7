"""Reproduce the paper's experiments in the CPU deployment loop, as distributions over seeds.

    python -m rlmpc_jax.experiments <name|all> [out=results/paper] [table=<a copy's path>]
        [quick=false] [seeds=20] [seed=<k>] [jobs=1] [policies=policies]
        [estimator=truth|kalman|kalman_uneven] [twin=ideal|realistic] [bars=false]
        [draw.<field>=<value> ...]

names: turning, running, run_steer, payload, offset_load, stairs, transfer, compute.
Every scenario runs the baseline (zero action) and the RL-augmented MPC for `seeds` seeds; each
seed draws the conditions the robot meets (`rlmpc_jax.conditions`, recorded in every row), and
`seed=k` replays that one draw alone (into results/replay_seed<k> unless out= is given);
`draw.<field>=<value>` changes a field of every scenario's ranges (`conditions.ConditionRanges`,
e.g. `draw.friction=0.3,0.5 draw.pushes=0`). `jobs=N` runs the deployments in N processes
(progress with an ETA on stderr). Writes <out>/<name>.json (one row per run and a summary per cell:
success k/n with a 95 % Wilson interval, the metric over the runs that stayed up, the falls),
<out>/timeseries/<name>/<case>_<robot>_<controller>_seed0.csv (50 Hz, seed 0 of each cell), and
regenerates the paper table <out>/paper_table.md from every scenario JSON in <out> (`table=`:
and a copy there, e.g. `out=results/twin table=results/paper_table.md`, the headline table).
`quick=true` shortens every run (the small results set the notebooks are tested on). `twin=` is
the plant every run meets (`rlmpc_jax.twin`; default ideal, the plant the policies before the
controller fingerprint were trained on; results/twin and the headline table are twin=realistic).

`mjx=N` also runs every cell's case in the batched MJX env (ADMM), N envs at once, env i with
seed i's draw (`evaluate.evaluate_case`), into <out>/<name>_mjx.json; the table sets the MJX
success rate beside the CPU loop's and their gap: the sim-to-sim fidelity figure (on a GPU:
N >= 1024). `cpu=false` runs only the MJX part. `mjx_jobs=K` runs the MJX cases (one compilation
each, a row's baseline and RL in one batch) in K processes sharing the accelerator, so that their
compilations overlap; each scenario's JSON is written as soon as its cases are done.
"""
from __future__ import annotations

import csv
import dataclasses
import io
import json
import pathlib
import sys
import time

import numpy as np

from rlmpc_jax import cli, conditions, files, scene, signals
from rlmpc_jax.estimator import ESTIMATORS, flat_ground_only
from rlmpc_jax.experiments import runner
from rlmpc_jax.experiments.scenarios import SCENARIO_NAMES, SCENARIOS, Context, success
from rlmpc_jax.experiments.table import cells, paper_table, policy_controller
from rlmpc_jax.twin import TWINS


class ExperimentError(ValueError):
    """A bad experiment argument."""


RANGE_FIELDS = tuple(f.name for f in dataclasses.fields(conditions.ConditionRanges))


def ranges_override(options) -> tuple:
    """`draw.<field>=<value>` options as ConditionRanges fields, checked on every scenario's
    ranges (ExperimentError with ConditionRanges' one-line message)."""
    import ast

    out = {}
    for key, text in options.items():
        if not key.startswith("draw."):
            continue
        try:
            value = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            raise ExperimentError(f"{key}={text!r} is not a number or a tuple of numbers") from None
        out[key[5:]] = tuple(value) if isinstance(value, (list, tuple)) else value
    defaults = {f.name: f.default for f in dataclasses.fields(conditions.ConditionRanges)}
    for field, value in out.items():
        if field not in defaults:
            raise ExperimentError(f"draw.{field}: no such range; allowed: "
                                  + ", ".join(f"draw.{n}" for n in defaults))
        pair = isinstance(defaults[field], tuple) and len(defaults[field]) == 2
        if pair and not (isinstance(value, tuple) and len(value) == 2):
            lo, hi = defaults[field]
            raise ExperimentError(f"draw.{field}={options['draw.' + field]}: give a range lo,hi "
                                  f"(e.g. draw.{field}={lo},{hi})")
    try:
        for name in conditions.SCENARIO_NAMES:
            dataclasses.replace(conditions.scenario_ranges(name), **out)
    except (conditions.ConditionError, TypeError) as err:
        raise ExperimentError(f"draw.{err}") from None
    return tuple(sorted(out.items()))


def whole(lo: int, hi: int) -> cli.Number:
    """A whole-number option in [lo, hi] (the experiments' wording)."""
    message = "{name}={text!r}; allowed: a whole number {lo} .. {hi}"
    return cli.Number(lo, hi, whole=True, bad=message, outside=message)


def flag() -> cli.Flag:
    """A true/false option (the experiments' wording)."""
    return cli.Flag(message="{name}={text!r}; allowed: {options}")


def choice(options) -> cli.Choice:
    """One of options (the experiments' wording)."""
    return cli.Choice(tuple(options), message="{name}={text!r}; allowed: {options}")


@dataclasses.dataclass(frozen=True)
class ExperimentArgs:
    """`python -m rlmpc_jax.experiments <name|all> ... key=value ...` (see the module's doc)."""

    out: str | None = cli.arg(None, cli.folder(),
        help="results folder (unset: results/paper; a replay: results/replay_seed<k>)")
    table: str | None = cli.arg(None, cli.Text(),
                                help="also write the paper table here (always: <out>/...)")
    quick: bool = cli.arg(False, flag(), help="short runs (a smoke test, not the table's numbers)")
    seeds: int = cli.arg(20, whole(1, 100), help="seeds (randomised draws) per cell")
    seed: int | None = cli.arg(None, whole(0, 2**31 - 1), help="replay this seed alone")
    jobs: int = cli.arg(1, whole(1, 256), help="CPU-loop runs in parallel processes")
    policies: str = cli.arg("policies", cli.Text(),
                            help="the folder of the exported policies (<robot>_<task>.npz)")
    estimator: str = cli.arg("truth", choice(ESTIMATORS),
        help="the state the controller runs on: the true state or a filter's estimate")
    twin: str = cli.arg("ideal", choice(TWINS),
                        help="the plant: the ideal robot or the realistic twin")
    bars: bool = cli.arg(False, flag(), help="also write the bar-chart series")
    mjx: int = cli.arg(0, whole(0, 65536),
                       help="also run each cell in MJX with this many envs (0: none)")
    mjx_jobs: int = cli.arg(1, whole(1, 16), help="MJX cells in parallel processes")
    cpu: bool = cli.arg(True, flag(), help="run the CPU-loop cells (false: MJX only)")
    names: tuple = ()  # the experiments, in order, once each
    ranges: tuple = ()  # (field, text) of draw.<field>=<text>, unchecked (`ranges_override`)

    def __post_init__(self):
        cli.check_fields(self)


MESSAGES = cli.Messages(unknown="unknown option {key!r}; allowed: {keys}")


def _names(word: str) -> tuple:
    if word == "all":
        return SCENARIO_NAMES
    if word in SCENARIOS:
        return (word,)
    raise ExperimentError(f"unknown experiment {word!r}; allowed: {', '.join(SCENARIO_NAMES)}, all")


def _range_item(field: str, text: str) -> tuple:
    if field not in RANGE_FIELDS:
        raise ExperimentError(f"unknown option {'draw.' + field!r}; allowed: "
                              + ", ".join(cli.rules(ExperimentArgs)))
    return field, text


GROUPS = {"draw.": cli.Group("ranges", _range_item, conditions.ConditionRanges,
                             "a range of every scenario's randomised conditions (defaults shown "
                             "are ConditionRanges'; each scenario sets its own)")}
POSITIONAL = cli.Positional("names", _names, SCENARIO_NAMES + ("all",), "experiment",
                            "the paper scenarios to run, in order")


def parse(argv) -> ExperimentArgs:
    """The command line -> ExperimentArgs; ExperimentError with one line (--help, -h or help:
    the help text, SystemExit(0))."""
    none = f"name the experiment: one of {', '.join(SCENARIO_NAMES)}, or all"
    if not argv:
        raise ExperimentError(none)
    try:
        values = cli.parse_values(argv, ExperimentArgs, MESSAGES, groups=GROUPS,
                                  positional=POSITIONAL)
    except ValueError as err:
        raise ExperimentError(str(err)) from None
    values["names"] = tuple(dict.fromkeys(values["names"]))
    values["ranges"] = tuple(dict(values["ranges"]).items())  # a later draw.<field>= wins
    if not values["names"]:
        raise ExperimentError(none)
    args = ExperimentArgs(**values)
    ranges_override(draw_options(args))
    off_flat = [n for n in ("stairs", "transfer") if n in args.names]
    if flat_ground_only(args.estimator) and off_flat:
        raise ExperimentError(f"estimator={args.estimator} with {', '.join(off_flat)}: the "
                              f"filter assumes flat ground, and these run stairs and blocks; run "
                              f"them with estimator=kalman_uneven or estimator=truth")
    return args


def draw_options(args: ExperimentArgs) -> dict:
    """{"draw.<field>": text} of the command line's range overrides."""
    return {f"draw.{field}": text for field, text in args.ranges}


def write_series(directory: pathlib.Path, series: dict) -> None:
    for name, cols in series.items():
        keys = list(cols)
        text = io.StringIO(newline="")
        writer = csv.writer(text)
        writer.writerow(keys)
        for row in zip(*(cols[k] for k in keys)):
            writer.writerow([f"{v:.5g}" for v in row])
        files.write_atomic(directory / f"{name}.csv", text.getvalue())


def _assemble(name, ctx, planned, results) -> tuple[list, dict]:
    """Rows (the runs, then the controllers that could not run) and the seed-0 series."""
    specs, missing = planned
    rows, series = [], {}
    for spec, (row, table) in zip(specs, results):
        rows.append(row)
        if table is not None:
            series[spec.series_name] = table
    return rows + missing, series


def _case_argv(spec) -> list[str]:
    """A spec's deploy arguments without its seed= (an MJX case: env i runs seed i)."""
    return [a for a in spec.argv if not a.startswith("seed=")]


def _draw_of(spec) -> str:
    """The scenario whose condition ranges a spec draws from (its draw= argument)."""
    return spec.args.draw


def mjx_tasks(specs: list) -> list[tuple]:
    """The MJX work of a scenario: one (baseline spec, RL spec) pair per row whose two cases differ
    only in policy= (one batch of 2·N envs, one compilation: `evaluate_case` with_baseline), and
    (spec, None) for a cell without its pair. Seed-0 specs stand for their cells."""
    def without_policy(spec):
        return [a for a in spec.argv if not a.startswith(("seed=", "policy="))]

    first = [s for s in specs if s.seed == 0]
    tasks, used = [], set()
    for b in first:
        if b.controller != "baseline":
            continue
        rl = next((r for r in first if r.controller == "rl"
                   and (r.case, r.robot) == (b.case, b.robot)
                   and without_policy(r) == without_policy(b)), None)
        tasks.append((b, rl))
        used.update({id(b), id(rl)})
    tasks += [(s, None) for s in first if id(s) not in used]
    return tasks


def run_mjx_task(task: tuple, envs: int, ranges) -> list[dict]:
    """The MJX cells of one task (`mjx_tasks`): success k/n and its Wilson interval per controller;
    a failure becomes cells with status "error: ..." (the others go on)."""
    from rlmpc_jax import evaluate

    spec, rl = task
    argv = _case_argv(spec)
    try:
        if rl is not None:
            both = evaluate.evaluate_case(_case_argv(rl), envs, ranges=ranges, with_baseline=True)
            return [_mjx_cell(spec, both["baseline"]), _mjx_cell(rl, both["rl"])]
        return [_mjx_cell(spec, evaluate.evaluate_case(argv, envs, ranges=ranges))]
    except Exception as err:  # noqa: BLE001  one bad case must not lose the others
        import traceback

        last = traceback.format_exception_only(type(err), err)[-1].strip()
        return [{"case": s.case, "robot": s.robot, "controller": s.controller, "n": 0,
                 "status": f"error: {last}", "argv": argv} for s in (spec, rl) if s is not None]


def mjx_cells(name: str, specs: list, envs: int, ctx: Context) -> list[dict]:
    """Each cell's case (its seed-0 spec) in MJX with `envs` envs, in this process (`mjx_tasks`:
    a row's pair in one batch)."""
    out = []
    for task in mjx_tasks(specs):
        spec, rl = task
        label = "baseline + rl: 2 x" if rl is not None else f"{spec.controller}:"
        print(f"  MJX {name} {spec.case} {spec.robot} {label} {envs} envs", flush=True)
        out += run_mjx_task(task, envs, ctx.ranges(_draw_of(spec)))
    return out


def _mjx_cell(spec, per_env: dict) -> dict:
    """A table cell from an MJX case's per-env results: success (the CPU rows' rule) k/n."""
    from rlmpc_jax.experiments import stats

    ok = success(spec, per_env["survived"], per_env["max_x"])
    k, n = int(ok.sum()), int(ok.size)
    print(f"    {spec.controller}: {k}/{n} succeeded ({per_env.get('wall_s', 0):.0f} s)",
          flush=True)
    return {"case": spec.case, "robot": spec.robot, "controller": spec.controller, "n": n,
            "success": k, "rate": k / n, "wilson95": stats.wilson(k, n),
            "falls": int(n - np.asarray(per_env["survived"], bool).sum()),
            "device": per_env.get("device"), "wall_s": per_env.get("wall_s"),
            "argv": per_env.get("argv", _case_argv(spec))}


def _say_stale_policies(planned: dict) -> None:
    """One line (`policy.controller_mismatch`) for each policy of the planned runs that was
    trained on an older controller; the table marks their rows."""
    from rlmpc_jax import policy as policy_lib

    paths = dict.fromkeys(a[len("policy="):] for specs, _ in planned.values() for s in specs
                          for a in s.argv if a.startswith("policy=") and a != "policy=none")
    for path in paths:
        try:
            stale = policy_lib.controller_mismatch(policy_lib.load_npz(path), path)
        except policy_lib.PolicyFileError:
            continue  # its runs fail with the file's own message
        if stale:
            print(f"[experiments] {stale}; its rows are marked", file=sys.stderr)


def run(names, out: pathlib.Path, ctx_kwargs: dict, table_path: pathlib.Path | None = None,
        jobs: int = 1, only_seed: int | None = None, command: str | None = None,
        mjx_envs: int = 0, cpu: bool = True, mjx_jobs: int = 1) -> dict:
    """Run the scenarios `names`; writes <out>/<name>.json and the paper table; returns the results.

    only_seed: run that seed alone (`seed=k`: a replay of one draw). command: the command line
    the table names as its source (default: none named). mjx_envs: also run each cell in MJX
    with that many envs (`mjx_cells`); cpu=False: only that, into the JSONs already in `out`."""
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(**ctx_kwargs, only_seed=only_seed)
    planned, start = {}, time.perf_counter()
    for name in names:
        if name == "compute":
            continue
        specs, missing = SCENARIOS[name](ctx)
        planned[name] = (specs, missing)
        for m in missing:  # said, not only written into the table (a missing or unusable file)
            print(f"experiments: note: {name} {m['case']} {m['robot']} {m['controller']} "
                  f"not run: {m['status']}", file=sys.stderr)
    _say_stale_policies(planned)
    if not cpu:
        _write_mjx(names, out, planned, mjx_envs, command, ctx, mjx_jobs)
        _write_table(out, table_path, paper_table(out))
        return {}
    everything = [s for specs, _ in planned.values() for s in specs]
    print(f"{len(everything)} CPU-loop runs ({sum(s.sim_s for s in everything):.0f} s simulated) "
          f"in {len(planned)} scenarios, {ctx.seeds if only_seed is None else 1} seed(s) a cell, "
          f"{jobs} job(s)", flush=True)
    # A kill keeps the finished runs: the same command again runs only the rest.
    from rlmpc_jax.policy import git_revision

    journal = runner.Journal(out / ".experiments_runs.jsonl", git_revision())
    results_all = runner.run_specs(everything, jobs, "experiments", journal=journal)
    results, cursor = {}, 0
    for name in names:
        t = time.perf_counter()
        if name == "compute":
            rows, series = SCENARIOS[name](ctx)  # timing: alone, after the pool has stopped
            wall = time.perf_counter() - t
        else:
            specs, _ = planned[name]
            rows, series = _assemble(name, ctx, planned[name],
                                     results_all[cursor:cursor + len(specs)])
            for row in rows:  # the policy's controller fingerprint: "current", "older", "absent"
                status = policy_controller(row)
                if status is not None:
                    row["policy_controller"] = status
            cursor += len(specs)
            wall = None
        errors = [r for r in rows if str(r.get("status", "")).startswith("error")]
        result = {"scenario": name, "quick": ctx.quick,
                  "seeds": ctx.seeds if only_seed is None else 1,
                  "replayed_seed": only_seed, "estimator": ctx.estimator, "twin": ctx.twin,
                  "command": command,
                  "policies_dir": str(ctx.policies_dir), "jobs": jobs,
                  "wall_s": wall if wall is not None else time.perf_counter() - start,
                  "cells": cells(name, rows) if name != "compute" else [], "rows": rows}
        files.write_atomic(out / f"{name}.json", json.dumps(result, indent=1, default=float))
        write_series(out / "timeseries" / name, series)
        results[name] = result
        print(f"{name}: {len(rows)} rows, {len(series)} time series"
              + (f"; {len(errors)} runs failed: {errors[0]['status']}" if errors else ""),
              flush=True)
    if mjx_envs:
        _write_mjx(names, out, planned, mjx_envs, command, ctx, mjx_jobs)
    table = paper_table(out, command=command)
    written = _write_table(out, table_path, table)
    journal.remove()
    print(table)
    print(f"wrote {out}/<scenario>.json and {written} ({time.perf_counter() - start:.0f} s)")
    return results


def _write_table(out: pathlib.Path, table_path, table: str) -> str:
    """<out>/paper_table.md, and the same text at table_path where one is given (the headline
    copy, e.g. results/paper_table.md of results/twin). Returns the paths written, for the log."""
    paths = [out / "paper_table.md"]
    if table_path and pathlib.Path(table_path).resolve() != paths[0].resolve():
        paths.append(pathlib.Path(table_path))
    for path in paths:
        files.write_atomic(path, table)
    return " and ".join(str(p) for p in paths)


def _mjx_worker_init(fraction: float):
    import os

    os.environ.setdefault("XLA_PYTHON_CLIENT_MEM_FRACTION", f"{fraction:.2f}")


def _write_mjx(names, out, planned, envs, command, ctx, jobs: int = 1) -> None:
    """<out>/<name>_mjx.json: the MJX cells of each scenario (the table reads them beside the CPU
    loop's <name>.json), each written as soon as its scenario's cases are done. jobs > 1: the
    cases (one compilation each) run in that many spawned processes sharing the accelerator, each
    given 0.9/jobs of its memory, so that compilations overlap."""
    import jax

    names = [n for n in names if n != "compute"]
    device = jax.devices()[0].device_kind
    work = [(name, task) for name in names for task in mjx_tasks(planned[name][0])]
    draws = {id(task): _draw_of(task[0]) for _, task in work}
    # A controller that cannot run (its policy file missing or unusable) is a cell that says why,
    # in the MJX column as in the CPU loop's, never a row without its RL half.
    results = {name: [{"case": m["case"], "robot": m["robot"], "controller": m["controller"],
                       "status": f"not run: {m['status']}"} for m in planned[name][1]]
               for name in names}
    left = {name: sum(1 for n, _ in work if n == name) for name in names}
    start = {name: time.perf_counter() for name in names}

    def finish(name):
        cells_ = sorted(results[name], key=lambda c: (c["case"], c["robot"], c["controller"]))
        files.write_atomic(out / f"{name}_mjx.json", json.dumps(
            {"scenario": name, "envs": envs, "device": device, "command": command, "jobs": jobs,
             "wall_s": time.perf_counter() - start[name], "cells": cells_}, indent=1,
            default=float))
        print(f"  MJX {name}: {len(cells_)} cells -> {out / (name + '_mjx.json')}", flush=True)

    t0 = time.perf_counter()

    def done_one(name, cells_, k):
        results[name] += cells_
        left[name] -= 1
        elapsed = time.perf_counter() - t0
        eta = elapsed * (len(work) - k) / k
        print(f"  MJX [{k}/{len(work)} cases] {name}: "
              + ", ".join(f"{c['case']} {c['robot']} {c['controller']} "
                          + (f"{c['success']}/{c['n']}" if "success" in c else c.get("status", "?"))
                          for c in cells_)
              + f"  ({elapsed:.0f} s elapsed, ETA {eta:.0f} s)", flush=True)
        if left[name] == 0:
            finish(name)

    for name in names:
        if left[name] == 0:
            finish(name)
    if jobs <= 1:
        for k, (name, task) in enumerate(work, 1):
            done_one(name, run_mjx_task(task, envs, ctx.ranges(draws[id(task)])), k)
        return
    import concurrent.futures as futures

    with runner.worker_pool(jobs, _mjx_worker_init, (0.9 / jobs,)) as pool:
        pending = {pool.submit(run_mjx_task, task, envs, ctx.ranges(draws[id(task)])): name
                   for name, task in work}
        for k, future in enumerate(futures.as_completed(pending), 1):
            done_one(pending[future], future.result(), k)


@signals.stops_cleanly("experiments", runner.KEPT_ON_SIGNAL)
def main(argv=None) -> int:
    """`python -m rlmpc_jax.experiments ...` (`rlmpc-experiments`): the exit status (0; 2 bad
    arguments, one line on stderr)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = parse(argv)
    except ExperimentError as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    from rlmpc_jax.deploy.loop import run_calls_inline

    run_calls_inline(args.estimator)  # before the process's first computation
    if not pathlib.Path(args.policies).is_dir():
        print(f"experiments: policies={args.policies!r} is not a folder (it holds the RL half's "
              f"<robot>_<task>.npz; default policies)", file=sys.stderr)
        return 2
    # A replay of one seed goes beside the full results by default, never over them.
    default_out = f"results/replay_seed{args.seed}" if args.seed is not None else "results/paper"
    out = pathlib.Path(args.out if args.out is not None else default_out)
    try:  # before any run, not after the last
        files.check_writable_dir(out, "out")
        if args.table:
            files.check_writable(args.table, "table")
    except ValueError as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    scene.log_mujoco_into(out)  # the runs of jobs=1 (a worker's deploy sets its own)
    if args.seed is not None:  # said, so that seed= given for seeds= is seen at once
        print(f"experiments: seed={args.seed} replays that one draw alone (seeds= sets how many "
              f"draws a cell runs), into {out}", file=sys.stderr, flush=True)
    ctx_kwargs = {"policies_dir": pathlib.Path(args.policies), "quick": args.quick,
                  "seeds": args.seeds, "estimator": args.estimator, "twin": args.twin,
                  "bars": args.bars, "ranges_override": ranges_override(draw_options(args))}
    try:  # one experiments process a folder: two would share the journal and the tables
        with files.folder_lock(out, LOCK_FILE, "experiments run"):
            run(list(args.names), out, ctx_kwargs, args.table, args.jobs, args.seed,
                command="python -m rlmpc_jax.experiments " + " ".join(argv),
                mjx_envs=args.mjx, cpu=args.cpu, mjx_jobs=args.mjx_jobs)
    except files.FolderBusy as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    return 0


LOCK_FILE = ".experiments.lock"
