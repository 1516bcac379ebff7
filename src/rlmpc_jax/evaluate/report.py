"""The evaluation's tables and JSON: a case's summary, the task table of policy against baseline."""
from __future__ import annotations

import numpy as np

from rlmpc_jax.evaluate.case_rollout import CASE_ARRAYS
from rlmpc_jax.intervals import wilson


def format_case(result: dict) -> str:
    """Survival with its 95 % Wilson interval and the medians of the per-env metrics."""
    n = result["envs"]
    k = int(np.sum(result["survived"]))
    lo, hi = wilson(k, n)
    seeds = result["seeds"]
    lines = [f"{' '.join(result['argv'])}: {n} envs (seeds {seeds[0]}..{seeds[-1]}), "
             f"{result['device']}, {result['wall_s']:.0f} s",
             f"survival {k}/{n} = {k / n:.3f} (95 % Wilson interval {lo:.3f} .. {hi:.3f})"]
    for key in CASE_ARRAYS[1:]:
        values = np.asarray(result[key], np.float64)
        finite = values[np.isfinite(values)]
        if finite.size:
            p10, p90 = np.percentile(finite, [10, 90])
            lines.append(f"  {key:<15s} median {np.median(finite):+.3f}  (p10 {p10:+.3f}, "
                         f"p90 {p90:+.3f}, {finite.size} envs)")
        else:
            lines.append(f"  {key:<15s} -")
    return "\n".join(lines)


def jsonable(value):
    """numpy arrays and scalars as JSON values, nan as null."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return None if not np.isfinite(value) else float(value)
    return value


def format_table(result: dict) -> str:
    rows = ["episode_reward", "vel_error", "yaw_rate_error", "survival", "late_vx",
            "late_abs_yaw_rate", "distance_x", "nonfinite"]
    rows += [k for k in result["baseline"] if k.startswith("reward/")]
    lines = [f"{result['task']} on {result['robot']}: {result['envs']} envs, "
             f"{result['episode_s']} s episodes, seed {result['seed']}",
             "| metric | baseline (zero action) | policy |", "|---|---|---|"]
    pol = result.get("policy_metrics", {})
    for r in rows:
        b = result["baseline"].get(r, float("nan"))
        p = pol.get(r, float("nan"))
        if r == "nonfinite":  # a count of envs, not a mean
            lines.append(f"| nonfinite envs (NaN/inf, reset as falls) | {b} | "
                         f"{p if 'nonfinite' in pol else '-'} |")
            continue
        lines.append(f"| {r} | {b:.3f} | {p:.3f} |")
    return "\n".join(lines)
