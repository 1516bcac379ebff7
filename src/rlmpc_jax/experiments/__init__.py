"""Reproduce the paper's experiments in the CPU deployment loop.

    python -m rlmpc_jax.experiments <name|all> [out=results/paper] [table=<out>/paper_table.md]
        [quick=false] [seeds=1] [policies=policies] [estimator=truth|kalman] [bars=true]

names: turning, running, run_steer, payload, offset_load, stairs, transfer, compute.
Writes <out>/<name>.json (rows of metrics, baseline and RL-augmented side by side),
<out>/timeseries/<name>/<case>_<robot>_<controller>_seed<k>.csv (50 Hz), and regenerates
the paper table (`table=`, default <out>/paper_table.md) from every scenario JSON found in <out>. `quick=true` shortens every run
(the small results set the notebooks are tested on); the committed full results use the defaults.
"""
from __future__ import annotations

import csv
import json
import pathlib
import sys
import time

from rlmpc_jax.experiments.scenarios import SCENARIO_NAMES, SCENARIOS, Context
from rlmpc_jax.experiments.table import paper_table

ALLOWED = ("out", "table", "quick", "seeds", "policies", "estimator", "bars")


class ExperimentError(ValueError):
    """A bad experiment argument."""


def parse(argv):
    if not argv:
        raise ExperimentError(f"name the experiment: one of {', '.join(SCENARIO_NAMES)}, or all")
    names, options = [], {}
    for item in argv:
        if "=" in item:
            key, value = item.split("=", 1)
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
    try:
        seeds = int(options.get("seeds", "1"))
    except ValueError:
        seeds = 0
    if not 1 <= seeds <= 100:
        raise ExperimentError(f"seeds={options.get('seeds')!r}; allowed: 1 .. 100")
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


def run(names, out: pathlib.Path, ctx_kwargs: dict, table_path: pathlib.Path | None = None) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    count = {"runs": 0}

    def progress(message):
        count["runs"] += 1
        elapsed = time.perf_counter() - start
        print(f"  [{count['runs']:3d}] {message:<48s} {elapsed:6.0f} s", flush=True)

    ctx = Context(progress=progress, **ctx_kwargs)
    results = {}
    for i, name in enumerate(names):
        print(f"[{i + 1}/{len(names)}] {name}: {SCENARIOS[name].__doc__.splitlines()[0]}", flush=True)
        t = time.perf_counter()
        rows, series = SCENARIOS[name](ctx)
        result = {"scenario": name, "quick": ctx.quick, "seeds": ctx.seeds,
                  "estimator": ctx.estimator, "policies_dir": str(ctx.policies_dir),
                  "wall_s": time.perf_counter() - t, "rows": rows}
        (out / f"{name}.json").write_text(json.dumps(result, indent=1, default=float))
        write_series(out / "timeseries" / name, series)
        results[name] = result
        print(f"      {len(rows)} rows, {len(series)} time series, {result['wall_s']:.0f} s", flush=True)
    table = paper_table(out)
    table_path = pathlib.Path(table_path) if table_path else out / "paper_table.md"
    table_path.parent.mkdir(parents=True, exist_ok=True)
    table_path.write_text(table)
    print(table)
    return results


def main(argv) -> int:
    try:
        names, options, seeds, estimator = parse(argv)
    except ExperimentError as err:
        print(f"experiments: {err}", file=sys.stderr)
        return 2
    out = pathlib.Path(options.get("out", "results/paper"))
    ctx_kwargs = {"policies_dir": pathlib.Path(options.get("policies", "policies")),
                  "quick": options.get("quick", "false") == "true", "seeds": seeds,
                  "estimator": estimator, "bars": options.get("bars", "false") == "true"}
    run(names, out, ctx_kwargs, options.get("table"))
    return 0
