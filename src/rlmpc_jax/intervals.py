"""Confidence intervals of success rates, shared by the CPU-loop experiments and the MJX
evaluation."""
from __future__ import annotations

import math

Z95 = 1.959963984540054  # two-sided 95 % normal quantile


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """95 % Wilson score interval (lo, hi) of a success rate k/n; (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    if not 0 <= k <= n:
        raise ValueError(f"k={k} successes of n={n}: need 0 <= k <= n")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # The interval contains p; the clamps only undo float rounding at k = 0 and k = n.
    return min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half))
