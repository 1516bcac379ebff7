"""Reproduce the paper's experiments in the CPU deployment loop, as distributions over seeds.

    python -m rlmpc_jax.experiments <name|all> [out=results/paper] [table=<out>/paper_table.md]
        [quick=false] [seeds=20] [seed=<k>] [jobs=1] [policies=policies]
        [estimator=truth|kalman] [bars=false] [draw.<field>=<value> ...]

names: turning, running, run_steer, payload, offset_load, stairs, transfer, compute.
Every scenario runs the baseline (zero action) and the RL-augmented MPC for `seeds` seeds; each
seed draws the conditions the robot meets (`rlmpc_jax.conditions`, recorded in every row), and
`seed=k` replays that one draw alone (into results/replay_seed<k> unless out= is given);
`draw.<field>=<value>` changes a field of every scenario's ranges (`conditions.ConditionRanges`,
e.g. `draw.friction=0.3,0.5 draw.pushes=0`). `jobs=N` runs the deployments in N processes
(progress with an ETA on stderr). Writes <out>/<name>.json (one row per run and a summary per cell:
success k/n with a 95 % Wilson interval, the metric over the runs that stayed up, the falls),
<out>/timeseries/<name>/<case>_<robot>_<controller>_seed0.csv (50 Hz, seed 0 of each cell), and
regenerates the paper table (`table=`, default <out>/paper_table.md) from every scenario JSON in
<out>. `quick=true` shortens every run (the small results set the notebooks are tested on).

`mjx=N` also runs every cell's case in the batched MJX env (ADMM), N envs at once, env i with
seed i's draw (`evaluate.evaluate_case`), into <out>/<name>_mjx.json; the table sets the MJX
success rate beside the CPU loop's and their gap: the sim-to-sim fidelity figure (on a GPU:
N >= 1024). `cpu=false` runs only the MJX part.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import pathlib
import sys
import time

import numpy as np

from rlmpc_jax import conditions
from rlmpc_jax.experiments import runner
from rlmpc_jax.experiments.scenarios import SCENARIO_NAMES, SCENARIOS, Context, success
from rlmpc_jax.experiments.table import cells, paper_table

ALLOWED = ("out", "table", "quick", "seeds", "seed", "jobs", "policies", "estimator", "bars", "mjx",
           "cpu")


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


def _whole(options, key, default, lo, hi) -> int:
    text = options.get(key, default)
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not lo <= value <= hi:
        raise ExperimentError(f"{key}={text!r}; allowed: a whole number {lo} .. {hi}")
    return value


def parse(argv):
    if not argv:
        raise ExperimentError(f"name the experiment: one of {', '.join(SCENARIO_NAMES)}, or all")
    names, options = [], {}
    for item in argv:
        if "=" in item:
            key, value = item.split("=", 1)
            if key.startswith("draw.") and key[5:] in RANGE_FIELDS:
                options[key] = value
                continue
            if key not in ALLOWED:
                raise ExperimentError(f"unknown option {key!r}; allowed: {', '.join(ALLOWED)}")
            options[key] = value
        elif item == "all":
            names.extend(SCENARIO_NAMES)
        elif item in SCENARIOS:
            names.append(item)
        else:
            raise ExperimentError(f"unknown experiment {item!r}; allowed: {', '.join(SCENARIO_NAMES)}, all")
    if not names:
        raise ExperimentError(f"name the experiment: one of {', '.join(SCENARIO_NAMES)}, or all")
    for key in ("quick", "bars"):
        if options.get(key, "false") not in ("true", "false"):
            raise ExperimentError(f"{key}={options[key]!r}; allowed: true, false")
    seeds = _whole(options, "seeds", "20", 1, 100)
    if "seed" in options:
        _whole(options, "seed", "0", 0, 2**31 - 1)
    _whole(options, "jobs", "1", 1, 256)
    _whole(options, "mjx", "0", 0, 65536)
    if options.get("cpu", "true") not in ("true", "false"):
        raise ExperimentError(f"cpu={options['cpu']!r}; allowed: true, false")
    ranges_override(options)
    estimator = options.get("estimator", "truth")
    if estimator not in ("truth", "kalman"):
        raise ExperimentError(f"estimator={estimator!r}; allowed: truth, kalman")
    off_flat = [n for n in ("stairs", "transfer") if n in names]
    if estimator == "kalman" and off_flat:
        raise ExperimentError(f"estimator=kalman with {', '.join(off_flat)}: the filter assumes flat "
                              f"ground, and these run stairs and blocks; run them with estimator=truth")
    return list(dict.fromkeys(names)), options, seeds, estimator


def write_series(directory: pathlib.Path, series: dict) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for name, cols in series.items():
        keys = list(cols)
        with (directory / f"{name}.csv").open("w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(keys)
            for row in zip(*(cols[k] for k in keys)):
                writer.writerow([f"{v:.5g}" for v in row])


def _assemble(name, ctx, planned, results) -> tuple[list, dict]:
    """Rows (the runs, then the controllers that could not run) and the seed-0 series."""
    specs, missing = planned
    rows, series = [], {}
    for spec, (row, table) in zip(specs, results):
        rows.append(row)
        if table is not None:
            series[spec.series_name] = table
    return rows + missing, series


def mjx_cells(name: str, specs: list, envs: int, ctx: Context) -> list[dict]:
    """Each cell's case (its seed-0 spec) in MJX with `envs` envs: success k/n and its Wilson
    interval (the table sets them beside the CPU loop's cells). A row's baseline and RL cells
    whose cases differ only in policy= run as one batch of 2·envs (`evaluate_case`
    with_baseline: one compilation for the pair)."""
    from rlmpc_jax import evaluate

    def case_argv(spec):
        return [a for a in spec.argv if not a.startswith("seed=")]

    def without_policy(argv):
        return [a for a in argv if not a.startswith("policy=")]

    first = [s for s in specs if s.seed == 0]
    paired = {}  # baseline spec index -> its RL spec
    for i, b in enumerate(first):
        if b.controller != "baseline":
            continue
        for r in first:
            if (r.controller == "rl" and (r.case, r.robot) == (b.case, b.robot)
                    and without_policy(case_argv(r)) == without_policy(case_argv(b))):
                paired[i] = r
    in_pair = {id(r) for r in paired.values()}
    out = []
    for i, spec in enumerate(first):
        if id(spec) in in_pair:
            continue
        argv = case_argv(spec)
        draw = next(a.split("=", 1)[1] for a in argv if a.startswith("draw="))
        if i in paired:
            rl = paired[i]
            print(f"  MJX {name} {spec.case} {spec.robot} baseline + rl: 2 x {envs} envs", flush=True)
            both = evaluate.evaluate_case(case_argv(rl), envs, ranges=ctx.ranges(draw),
                                          with_baseline=True)
            out += [_mjx_cell(spec, both["baseline"]), _mjx_cell(rl, both["rl"])]
        else:
            print(f"  MJX {name} {spec.case} {spec.robot} {spec.controller}: {envs} envs", flush=True)
            out.append(_mjx_cell(spec, evaluate.evaluate_case(argv, envs, ranges=ctx.ranges(draw))))
    return out


def _mjx_cell(spec, per_env: dict) -> dict:
    """A table cell from an MJX case's per-env results: success (the CPU rows' rule) k/n."""
    from rlmpc_jax.experiments import stats

    ok = success(spec, per_env["survived"], per_env["max_x"])
    k, n = int(ok.sum()), int(ok.size)
    print(f"    {spec.controller}: {k}/{n} succeeded ({per_env.get('wall_s', 0):.0f} s)", flush=True)
    return {"case": spec.case, "robot": spec.robot, "controller": spec.controller, "n": n,
            "success": k, "rate": k / n, "wilson95": stats.wilson(k, n),
            "falls": int(n - np.asarray(per_env["survived"], bool).sum()),
            "device": per_env.get("device"), "wall_s": per_env.get("wall_s"),
            "argv": per_env.get("argv", [a for a in spec.argv if not a.startswith("seed=")])}


def run(names, out: pathlib.Path, ctx_kwargs: dict, table_path: pathlib.Path | None = None,
        jobs: int = 1, only_seed: int | None = None, command: str | None = None,
        mjx_envs: int = 0, cpu: bool = True) -> dict:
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
        for m in missing:  # said, not only written into the table
            if "policy file unusable" in str(m.get("status", "")):
                print(f"experiments: note: {name} {m['case']} {m['robot']} {m['controller']} not run: "
                      f"{m['status']}", file=sys.stderr)
    if not cpu:
        _write_mjx(names, out, planned, mjx_envs, command, ctx)
        table_path = pathlib.Path(table_path) if table_path else out / "paper_table.md"
        table_path.write_text(paper_table(out))
        return {}
    everything = [s for specs, _ in planned.values() for s in specs]
    print(f"{len(everything)} CPU-loop runs ({sum(s.sim_s for s in everything):.0f} s simulated) in "
          f"{len(planned)} scenarios, {ctx.seeds if only_seed is None else 1} seed(s) a cell, "
          f"{jobs} job(s)", flush=True)
    results_all = runner.run_specs(everything, jobs, "experiments")
    results, cursor = {}, 0
    for name in names:
        t = time.perf_counter()
        if name == "compute":
            rows, series = SCENARIOS[name](ctx)  # timing: alone, after the pool has stopped
            wall = time.perf_counter() - t
        else:
            specs, _ = planned[name]
            rows, series = _assemble(name, ctx, planned[name], results_all[cursor:cursor + len(specs)])
            cursor += len(specs)
            wall = None
        errors = [r for r in rows if str(r.get("status", "")).startswith("error")]
        result = {"scenario": name, "quick": ctx.quick, "seeds": ctx.seeds if only_seed is None else 1,
                  "replayed_seed": only_seed, "estimator": ctx.estimator, "command": command,
                  "policies_dir": str(ctx.policies_dir), "jobs": jobs,
                  "wall_s": wall if wall is not None else time.perf_counter() - start,
                  "cells": cells(name, rows) if name != "compute" else [], "rows": rows}
        (out / f"{name}.json").write_text(json.dumps(result, indent=1, default=float))
        write_series(out / "timeseries" / name, series)
        results[name] = result
        print(f"{name}: {len(rows)} rows, {len(series)} time series"
              + (f"; {len(errors)} runs failed: {errors[0]['status']}" if errors else ""), flush=True)
    if mjx_envs:
        _write_mjx(names, out, planned, mjx_envs, command, ctx)
    table = paper_table(out, command=command)
    table_path = pathlib.Path(table_path) if table_path else out / "paper_table.md"
    table_path.parent.mkdir(parents=True, exist_ok=True)
    table_path.write_text(table)
    print(table)
    print(f"wrote {out}/<scenario>.json and {table_path} ({time.perf_counter() - start:.0f} s)")
    return results


def _write_mjx(names, out, planned, envs, command, ctx) -> None:
    """<out>/<name>_mjx.json: the MJX cells of each scenario (the table reads them beside the CPU
    loop's <name>.json)."""
    import jax

    for name in names:
        if name == "compute":
            continue
        t = time.perf_counter()
        mjx = mjx_cells(name, planned[name][0], envs, ctx)
        (out / f"{name}_mjx.json").write_text(json.dumps(
            {"scenario": name, "envs": envs, "device": jax.devices()[0].device_kind,
             "command": command, "wall_s": time.perf_counter() - t, "cells": mjx}, indent=1,
            default=float))


def main(argv) -> int:
    try:
        names, options, seeds, estimator = parse(argv)
    except ExperimentError as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    # A replay of one seed goes beside the full results by default, never over them.
    default_out = f"results/replay_seed{options['seed']}" if "seed" in options else "results/paper"
    out = pathlib.Path(options.get("out", default_out))
    try:  # before any run, not after the last
        from rlmpc_jax import files

        files.check_writable_dir(out, "out")
        if options.get("table"):
            files.check_writable(options["table"], "table")
    except ValueError as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    ctx_kwargs = {"policies_dir": pathlib.Path(options.get("policies", "policies")),
                  "quick": options.get("quick", "false") == "true", "seeds": seeds,
                  "estimator": estimator, "bars": options.get("bars", "false") == "true",
                  "ranges_override": ranges_override(options)}
    only = int(options["seed"]) if "seed" in options else None
    run(names, out, ctx_kwargs, options.get("table"), int(options.get("jobs", "1")), only,
        command="python -m rlmpc_jax.experiments " + " ".join(argv),
        mjx_envs=int(options.get("mjx", "0")), cpu=options.get("cpu", "true") == "true")
    return 0
