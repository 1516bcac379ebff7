"""Statistics of a scenario cell: success with a Wilson interval, metrics over the runs that
stayed up.

All numbers come from per-run rows (`scenarios.execute`); a cell is one case × robot × controller
over its seeds.
"""
from __future__ import annotations

import math

import numpy as np

from rlmpc_jax.intervals import Z95, wilson  # noqa: F401  (re-exported)


def describe_values(values) -> dict | None:
    """{"n", "mean", "std", "p5", "ci95"} of finite values (std with n − 1; ci95: the mean's 95 %
    Student-t interval, mean ± t(0.975, n − 1)·std/√n, None below two values); None when there
    are no values."""
    from scipy import stats as scipy_stats

    v = np.asarray([x for x in values if x is not None], np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    mean = float(v.mean())
    std = float(v.std(ddof=1)) if v.size > 1 else 0.0
    ci = None
    if v.size > 1:
        half = float(scipy_stats.t.ppf(0.975, v.size - 1)) * std / math.sqrt(v.size)
        ci = (mean - half, mean + half)
    return {"n": int(v.size), "mean": mean, "std": std, "p5": float(np.percentile(v, 5)),
            "ci95": ci}


def cell(rows: list[dict], metric: str | None = None) -> dict:
    """Summary of one cell's runs: success k/n with its Wilson interval, the metric over the runs
    that stayed up, and the falls apart (how many, time to fall)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    k = sum(bool(r["success"]) for r in ok)
    n = len(ok)
    up = [r for r in ok if r["survived"]]
    falls = [r["time_to_fall_s"] for r in ok if not r["survived"]]
    out = {"n": n, "success": k, "rate": k / n if n else None, "wilson95": wilson(k, n),
           "survived": len(up), "falls": len(falls), "time_to_fall": describe_values(falls)}
    if metric is not None:
        out["metric"] = metric
        out["values"] = describe_values(r.get(metric) for r in up)
    return out


def intervals_apart(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """True when the closed intervals a and b do not overlap."""
    return a[1] < b[0] or b[1] < a[0]
