"""Value checks for the config dataclasses (lowest layer, no imports of the package): each
raises ValueError with one line naming the field, the value and what is allowed."""
from __future__ import annotations

import math
import numbers


def choice(name: str, value, options) -> None:
    """value one of options."""
    if value not in tuple(options):
        raise ValueError(f"{name}={value!r} unknown; allowed: {', '.join(map(str, options))}")


def flag(name: str, value) -> None:
    """A real bool (not a string such as 'maybe', not 0/1)."""
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r} must be true or false")


def number(name: str, value, lo: float = -math.inf, hi: float = math.inf,
           lo_open: bool = False) -> None:
    """A finite real in [lo, hi] (or (lo, hi] with lo_open)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name}={value!r} must be a finite number")
    if value < lo or value > hi or (lo_open and value == lo):
        left = "(" if lo_open else "["
        raise ValueError(f"{name}={value!r} outside the allowed range {left}{lo:g}, {hi:g}]")


def whole(name: str, value, lo: int = 0, hi: int = 2**31 - 1) -> None:
    """An integer (not a float such as 1.5 or 2.0, not a bool) in [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}={value!r} must be a whole number")
    if not lo <= value <= hi:
        raise ValueError(f"{name}={value!r} outside the allowed range [{lo}, {hi}]")


def ordered(name: str, pair, lo: float = -math.inf, hi: float = math.inf) -> None:
    """(low, high) with lo <= low <= high <= hi."""
    if not isinstance(pair, (tuple, list)) or len(pair) != 2:
        raise ValueError(f"{name}={pair!r} must be a pair (low, high)")
    for v in pair:
        number(name, v, lo, hi)
    if pair[0] > pair[1]:
        raise ValueError(f"{name}={tuple(pair)!r}: low > high; give (low, high) with low <= high")


def vector(name: str, values, size: int, lo: float = -math.inf, hi: float = math.inf,
           lo_open: bool = False) -> None:
    """size numbers, each in range."""
    if not isinstance(values, (tuple, list)) or len(values) != size:
        raise ValueError(f"{name}={values!r} must be {size} numbers")
    for v in values:
        number(name, v, lo, hi, lo_open)
